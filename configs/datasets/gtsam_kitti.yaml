# The real KITTI IMU (100 Hz) and GPS (1 Hz) logs that ship in the gtsam wheel, read directly (no conversion);
# schema: geoloc.io.dataset_config.DatasetConfig. What is known of their frames: docs/formats/generic_csv.md.
path: ""                               # empty: the files in the gtsam wheel; else a folder holding them
format: gtsam_kitti
gps_every_n: 10                        # every 10th GPS epoch is a position-only measurement (as GTSAM's example)
gps_sigma_m: null                      # null: sqrt(0.07) m, GTSAM's example's GPS sigma
