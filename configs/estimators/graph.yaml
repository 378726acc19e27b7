# The factor graph shared by online iSAM2 (isam2.yaml) and batch smoothing (batch.yaml): schema
# factors.config.GraphConfig; loaded as their `graph:` section before their own file, which may override any key
# (and the command line after it: isam2.graph.imu.gyro_noise_density_radps_rthz=2e-3). See docs/estimators.md.
# IMU noise: continuous-time densities as GTSAM takes them, all above the KITTI OXTS figures of gtsam's example
# metadata (geoloc.sim.imu.ImuNoiseConfig's defaults) on purpose: a real IMU is noisier than its datasheet
# (vibration, scale and misalignment errors), and an overconfident IMU factor costs far more than a conservative
# one (docs/estimators.md, "IMU noise above the configured"); from a datasheet's units: README, "Your own IMU".
imu:
  accel_noise_density_mps2_rthz: 0.03        # (m/s^2)/sqrt(Hz); 3x the datasheet's 0.01
  gyro_noise_density_radps_rthz: 5.25e-4     # (rad/s)/sqrt(Hz); 3x the 1.75e-4
  accel_bias_rw_mps2_rts: 1.0e-3             # (m/s^2)/sqrt(s); 6x the datasheet's 1.67e-4 (as the EKF's): IMUs
  gyro_bias_rw_radps_rts: 1.0e-5             # (rad/s)/sqrt(s); 3.4x the 2.91e-6: ... whose bias wanders more
                                             # cost nothing measurable, a too-tight figure a lot (docs/estimators.md)
  integration_noise_density_mps_rthz: 1.0e-4 # (m/s)/sqrt(Hz), velocity noise integrated into position
  gravity_mps2: 9.81
  max_gap_s: 0.5                    # longer IMU gaps are logged (and bridged)
prior:                              # first state, beyond InitialState's x, y, yaw covariance and velocity sigma
  z_sigma_m: 1.0
  roll_pitch_sigma_rad: 0.05
  accel_bias_sigma_mps2: 0.1
  gyro_bias_sigma_radps: 5.0e-3
measurement:
  robust: cauchy                    # none | huber | cauchy (why: docs/estimators.md, "Robustness")
  robust_k: 3.0                     # kernel threshold, sigmas of the whitened (x, y, yaw) error
  loose_sigma: 1000.0               # roll, pitch (rad) and z (m) of the registration factor
  cov_scale: 1.0
motion:                             # relative motions (lidar odometry of the closed loop)
  robust: huber                     # none | huber | cauchy: a scan pair matched wrongly is down-weighted
  robust_k: 3.0
constraints:
  z_sigma_m: 5.0                    # weak height prior around the initial height (0: off)
  roll_pitch_sigma_rad: 0.1         # weak attitude prior, body z near world up (0: off)
  nonholonomic: true                # no sideways / vertical body motion
  nonholonomic_form: chord          # chord (between consecutive poses, nothing frozen) | velocity (frozen heading)
  lateral_sigma_mps: 0.1            # body velocity sideways and vertically, m/s
  vertical_sigma_mps: 0.1
  correlation_s: null               # null: the chord's sigma is the velocity sigma times dt; seconds: how long a
                                    # violation lasts (braking, a bend), sigma x sqrt(2 correlation_s dt), the same
                                    # information per second at any epoch rate (measured, not the default: README)
