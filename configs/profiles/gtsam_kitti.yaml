# The real KITTI IMU (100 Hz) and GPS (1 Hz) logs of the gtsam wheel, as written by `geoloc convert gtsam-kitti`.
# Read by `geoloc compare|track|smooth DRIVE --profile gtsam_kitti` and by benchmarks/bench_kitti_gps.py (one source
# of truth). Each section goes on top of the estimator's file in configs/estimators/ (graph: first, for iSAM2 and
# batch both, then each one's own); command-line overrides (e.g. isam2.isam2.lag_s=10, graph.imu.x=1) come last. Reasons for each figure: docs/estimators.md, "Profiles" and benchmark 1.
measurements:
  position_sigma_m: 0.1               # the OXTS RT3003's differential figure (the files carry GTSAM's 0.265 m)
start:
  velocity: unknown                   # the car moves at the first epoch; 0 +- 10 m/s, as in GTSAM's example
  sigma_xy_m: 0.1
  sigma_yaw_deg: 5.0                  # yaw of the first GPS epochs' chord
metrics: {}
imu_only: {}
ekf: {}
graph:                                # the factor graph of both smoothers (isam2 and batch)
  measurement:
    robust: none                      # 46 GPS fixes 10 s apart, no gross outliers: a kernel whitened by the fix's
                                      # 0.1 m discounts the good ones (the prediction is metres off between them;
                                      # batch with the default Cauchy kernel ends at 3.7 m held-out, 0.60 m without)
  imu:
    gyro_noise_density_radps_rthz: 4.0e-3  # the tuning half's pick for each (benchmarks/tune_kitti_profile.py)
    gyro_bias_rw_radps_rts: 1.0e-5
    accel_bias_rw_mps2_rts: 1.67e-4   # this IMU's figure (the default is 6x it)
  constraints:
    z_sigma_m: 1.0                    # the logs' GPS height stays within -1.9..0.7 m; online it runs away without
isam2:
  graph:
    constraints:
      roll_pitch_sigma_rad: 0.02      # city roads: body z within about 1 deg of up; bounds gravity's leak online
  isam2:
    lag_s: 30.0                       # 1 Hz epochs: 30 states in the window
    gate: false                       # a fix every 10 s: the 10-s prediction is overconfident (38 of 46 fixes
                                      # beyond the 0.9999 gate), and the recovery rule needs fixes within 5 s
batch: {}
