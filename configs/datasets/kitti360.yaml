# A KITTI-360 sequence (docs/formats/kitti.md); schema: geoloc.io.dataset_config.DatasetConfig.
# Override on the command line, e.g. path=/data/KITTI-360 ground_truth=poses
path: data/KITTI-360                   # the KITTI-360 root: calibration/, data_2d_raw/, data_3d_raw/, data_poses*/
format: kitti360
sequence: 2013_05_28_drive_0000_sync   # null: the only sequence under data_poses*/
ground_truth: oxts                     # oxts (every OXTS record) | poses (data_poses/<seq>/poses.txt)
imu_source: auto                       # auto (imu.csv if present, else OXTS) | imu_csv | oxts
oxts_imu_axes: body                    # body (ax ay az / wx wy wz) | level (af al au / wf wl wu)
