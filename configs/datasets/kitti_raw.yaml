# A KITTI raw drive (docs/formats/kitti.md); schema: geoloc.io.dataset_config.DatasetConfig.
# The calibration files are read from the drive folder's parent (<date>/calib_*.txt).
path: data/kitti_raw/2011_09_26/2011_09_26_drive_0001_sync   # <date>_drive_<nnnn>_sync or _extract
format: kitti_raw
ground_truth: oxts                     # the only ground truth of KITTI raw
imu_source: oxts                       # the only IMU of KITTI raw
oxts_imu_axes: body                    # body (ax ay az / wx wy wz) | level (af al au / wf wl wu)
