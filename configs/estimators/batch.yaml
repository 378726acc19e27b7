# Batch Levenberg-Marquardt smoothing (factors.batch); schema: factors.config.BatchEstimatorConfig. See docs/estimators.md.
# IMU noise: continuous-time densities as GTSAM takes them; defaults are the KITTI OXTS figures of gtsam's example
# metadata (also geoloc.sim.imu.ImuNoiseConfig's defaults).
graph:
  imu:
    accel_noise_density_mps2_rthz: 0.01        # (m/s^2)/sqrt(Hz)
    gyro_noise_density_radps_rthz: 1.75e-4     # (rad/s)/sqrt(Hz)
    accel_bias_rw_mps2_rts: 1.67e-4            # (m/s^2)/sqrt(s)
    gyro_bias_rw_radps_rts: 2.91e-6            # (rad/s)/sqrt(s)
    integration_noise_density_mps_rthz: 1.0e-4 # (m/s)/sqrt(Hz), velocity noise integrated into position
    gravity_mps2: 9.81
    max_gap_s: 0.5                    # longer IMU gaps are logged (and bridged)
  prior:                              # first state, beyond InitialState's x, y, yaw covariance and velocity sigma
    z_sigma_m: 1.0
    roll_pitch_sigma_rad: 0.05
    accel_bias_sigma_mps2: 0.1
    gyro_bias_sigma_radps: 5.0e-3
  measurement:
    robust: none                      # none | huber | cauchy
    robust_k: 1.345                   # kernel threshold, sigmas
    loose_sigma: 1000.0               # roll, pitch (rad) and z (m) of the registration factor
    cov_scale: 1.0
  constraints:
    z_sigma_m: 5.0                    # weak height prior around the initial height (0: off)
    roll_pitch_sigma_rad: 0.1         # weak attitude prior, body z near world up (0: off)
    nonholonomic: true                # no sideways / vertical body velocity
    lateral_sigma_mps: 0.1
    vertical_sigma_mps: 0.1
batch:
  max_iterations: 100
  relative_error_tol: 1.0e-7
  covariance: true                    # marginal covariances of every pose
  nonholonomic_passes: 1              # refreeze the non-holonomic directions around the solution this often
