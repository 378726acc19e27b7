# The paper's EKF (CTRA driven by the IMU's yaw rate and forward acceleration); schema: geoloc.estimation.ekf.EkfConfig.
# Noise densities are continuous-time (see docs/ekf.md). The input noises are above the KITTI sensor figures on
# purpose: they also cover what the planar model ignores (roll/pitch rates, lever arm).
gyro_noise_density_radps_rthz: 1.0e-2    # (rad/s)/sqrt(Hz), yaw-rate input (covers banked/pitched roads)
accel_noise_density_mps2_rthz: 0.1       # (m/s^2)/sqrt(Hz), forward-acceleration input
gyro_bias_rw_radps_rts: 1.0e-5           # (rad/s)/sqrt(s)
accel_bias_rw_mps2_rts: 1.0e-3           # (m/s^2)/sqrt(s)
position_rw_m_rts: 0.02                  # m/sqrt(s), side slip and other unmodelled motion
speed_rw_mps_rts: 0.02                   # (m/s)/sqrt(s)
yaw_rw_rad_rts: 1.0e-4                   # rad/sqrt(s)
gyro_bias_sigma_radps: 1.0e-3            # initial yaw-rate bias sigma
accel_bias_sigma_mps2: 0.05              # initial forward-acceleration bias sigma
gate: true                               # Mahalanobis gate on measurements
gate_probability: 0.9999                 # chi-square quantile (3 dof for x, y, yaw; 2 for x, y)
reset_after_s: 5.0                       # a rejected measurement after 5 s without an accepted one re-initialises
reset_max_sigma_m: null                  # m: only measurements this sure in every direction count as accepted there
max_gap_s: 0.5                           # an IMU sample is held at most this long, then bridged
gap_yaw_rate_density_radps_rthz: 0.2     # (rad/s)/sqrt(Hz), unknown yaw rate while bridging
gap_accel_density_mps2_rthz: 1.0         # (m/s^2)/sqrt(Hz), unknown acceleration while bridging
allow_reverse: false                     # speed projected onto v >= 0 (a stop without measurements stays a stop)
tilt_from_gyro: false                    # true: gravity's leak removed by the gyro-carried tilt (docs/ekf.md)
tilt_level_time_s: 300.0                 # s, the carried tilt decays towards the level (null: never)
gravity_mps2: 9.81                       # as graph.yaml's imu.gravity_mps2
