# Simulated IMU noise; schema: geoloc.sim.imu.ImuNoiseConfig. Units as GTSAM's PreintegrationParams reads them:
# white noise as continuous-time densities (GTSAM divides the covariance by dt), bias random walks as
# continuous-time densities (a bias BetweenFactor over T seconds takes sigma * sqrt(T)). Defaults: gtsam's
# KittiEquivBiasedImu_metadata.txt; the turn-on bias sigmas are ours.
rate_hz: 100.0
accel_noise_density: 0.01         # m/s^2/sqrt(Hz) (AccelerometerSigma)
gyro_noise_density: 1.75e-4       # rad/s/sqrt(Hz) (GyroscopeSigma)
accel_bias_random_walk: 1.67e-4   # m/s^3/sqrt(Hz) (AccelerometerBiasSigma)
gyro_bias_random_walk: 2.91e-6    # rad/s^2/sqrt(Hz) (GyroscopeBiasSigma)
accel_bias_sigma: 0.005           # m/s^2, turn-on bias per axis
gyro_bias_sigma: 2.0e-5           # rad/s, turn-on bias per axis
