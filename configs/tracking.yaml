# The closed loop (schema: geoloc.tracking.TrackingConfig). Its calibration section comes from
# configs/calibration.yaml (fitted for the shipped model); a calibration: section here overrides it.
register_every_n: 1
prior_floor_sigma_m: 1.0        # added to the prediction's sigmas (as variances) for the calibration's prior:
prior_floor_sigma_deg: 1.0      # consecutive registrations share errors no estimator models (0: the paper)
second_pass:                    # re-registration around a smoother's trajectory (batch_2nd_pass)
  match_s: 0.05                 # a frame takes the trajectory's nearest epoch within this
  min_sigma_m: 1.0              # the prior where the smoother has no covariance: the floor, at least this
  min_sigma_deg: 1.0
source_loop: isam2              # whose loop registers for batch smoothing alone (geoloc smooth), and wins ties
shared_frames_once: true        # an accumulated registration's R times its frames (no effect on single frames)
lost:
  max_position_sigma_m: null    # lost when the prediction's position sigma exceeds this; null: the model's
                                # search radius over search_n_sigma (4 m for the shipped model's 12 m)
  search_n_sigma: 3.0           # a search spans this many prior sigmas (also the wide search's prior widening)
  max_rejections: 5             # ... or after this many rejected registrations in a row
  wide_search_radius_m: 24.0    # while lost: translations searched, each axis
  wide_n_rotations: 41          # ... and rotations, evenly spaced over +-wide_max_rotation_deg
  wide_max_rotation_deg: 20.0
  wide_min_prominence: null     # ... and how far its best score stands above the median; null: the calibration's
  relocalize: false             # true: the recovering registration judged against the wide search's prior (README)
odometry:                       # lidar odometry between consecutive registered frames (schema:
  enabled: true                 # geoloc.odometry.LidarOdometryConfig): relative motions for the EKF, iSAM2, batch
  min_range_m: 3.0
  max_range_m: 50.0
  ground_clearance_m: 0.3       # ground points dropped: a lidar's rings on flat ground move with it
  downsampling_m: 0.4
  max_correspondence_m: 1.5
  max_iterations: 60
  consistency_offset_m: 0.75    # GICP from the prediction shifted +-0.75 m along the motion ...
  consistency_m: 0.05           # ... must end within 5 cm (else the scans do not fix the motion along the road)
  floor_sigma_m: 0.03           # added to GICP's covariance (fitted by NEES on rural_8003)
  floor_sigma_deg: 0.15
