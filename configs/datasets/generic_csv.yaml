# A generic CSV drive: imu.csv, measurements.csv, optional groundtruth.csv and geo.json
# (docs/formats/generic_csv.md); schema: geoloc.io.dataset_config.DatasetConfig.
# E.g. the folder written by: geoloc convert gtsam-kitti --out data/gtsam_kitti
path: data/gtsam_kitti
format: generic_csv
