# The closed loop (schema: geoloc.tracking.TrackingConfig). Its calibration section comes from
# configs/calibration.yaml (fitted for the shipped model); a calibration: section here overrides it.
register_every_n: 1
prior_floor_sigma_m: 1.0        # added to the prediction's sigmas (as variances) for the calibration's prior:
prior_floor_sigma_deg: 1.0      # consecutive registrations share errors no estimator models (0: the paper)
lost:
  max_position_sigma_m: 4.0     # lost when the prediction's position sigma exceeds this (3 sigma = the search)
  max_rejections: 5             # ... or after this many rejected registrations in a row
  wide_search_radius_m: 24.0    # while lost: translations searched, each axis
  wide_n_rotations: 41          # ... and rotations, evenly spaced over +-wide_max_rotation_deg
  wide_max_rotation_deg: 20.0
