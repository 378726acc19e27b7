# Simulated IMU noise; schema: geoloc.sim.imu.ImuNoiseConfig. Units as GTSAM's PreintegrationParams reads them:
# white noise as continuous-time densities (GTSAM divides the covariance by dt), bias random walks as
# continuous-time random walks (a bias BetweenFactor over T seconds takes sigma * sqrt(T)). Defaults: gtsam's
# KittiEquivBiasedImu_metadata.txt; the turn-on bias sigmas are ours.
rate_hz: 100.0
accel_noise_density_mps2_rthz: 0.01     # (m/s^2)/sqrt(Hz) (AccelerometerSigma)
gyro_noise_density_radps_rthz: 1.75e-4  # (rad/s)/sqrt(Hz) (GyroscopeSigma)
accel_bias_rw_mps2_rts: 1.67e-4         # (m/s^2)/sqrt(s) (AccelerometerBiasSigma)
gyro_bias_rw_radps_rts: 2.91e-6         # (rad/s)/sqrt(s) (GyroscopeBiasSigma)
accel_bias_sigma_mps2: 0.005            # turn-on bias per axis
gyro_bias_sigma_radps: 2.0e-5           # turn-on bias per axis
