# Simulated drive; schema: geoloc.sim.drive.SimulationConfig (docs/simulator.md). Override any key on the
# command line: geoloc simulate --out DIR --seed 1 --style urban --duration-s 300 render_every=5 rig.kind=ring
seed: 0
style: suburban                # urban | suburban | rural (configs/sim/town_<style>.yaml)
duration_s: 60.0               # 30 s to 30 min
sequence: 2013_05_28_drive_0000_sync
start_unix_s: 1369735200.0     # 2013-05-28 10:00:00 UTC, timestamp of frame 0
frame_rate_hz: 10.0            # ground truth, OXTS, frames (KITTI-360)
render_every: 1                # sensor frames for every k-th frame only; IMU and ground truth keep full rate
write_depth: false             # data_2d_depth/<seq>/image_0i/*.png, uint16 = metres * 256
preview: true
town_overrides: []             # e.g. [size_m=600]
rig:
  kind: kitti360               # kitti360 (stereo + 2 MEI fisheyes) | ring (pinhole cameras around)
  perspective_width_px: 704    # KITTI-360: 1408 x 376; halved for simulation speed
  perspective_height_px: 188
  fisheye_size_px: 352         # KITTI-360: 1400
  front_pitch_deg: 5.0
  stereo_baseline_m: 0.6
  ring_cameras: 6
  ring_hfov_deg: 75.0
sensors:
  lidar:                       # HDL-64E-like
    n_beams: 64
    elevation_max_deg: 2.0
    elevation_min_deg: -24.8
    n_azimuth: 1024            # columns per turn (the HDL-64E at 10 Hz: ~2000)
    max_range_m: 120.0
    min_range_m: 1.5
    range_sigma_m: 0.02
    dropout_prob: 0.02
    far_dropout_prob: 0.3
    intensity_sigma: 0.02
    motion_in_sweep: true
    sweep_period_s: 0.1
  camera:
    shadows: true
    haze_distance_m: 200.0
    max_range_m: 300.0
    white_balance_sigma: 0.06
    exposure_sigma: 0.15
    exposure_frame_sigma: 0.08
    noise_sigma: 0.01
    gamma: 2.2
route:
  straight_bias: 1.5
  revisit_penalty: 3.0
  intersection_stop_prob: 0.25
  lane: 0
speed:                         # geoloc.sim.motion.SpeedProfileConfig
  max_speed_mps: 15.0
  cruise_speed_mps: 12.0
  stop_spacing_m: 600.0
  stop_min_s: 2.0
  stop_max_s: 8.0
imu:                           # geoloc.sim.imu.ImuNoiseConfig (KITTI figures; see configs/sim/imu_noise.yaml)
  rate_hz: 100.0
  accel_noise_density_mps2_rthz: 0.01
  gyro_noise_density_radps_rthz: 1.75e-4
  accel_bias_rw_mps2_rts: 1.67e-4
  gyro_bias_rw_radps_rts: 2.91e-6
  accel_bias_sigma_mps2: 0.005
  gyro_bias_sigma_radps: 2.0e-5
aerial:
  enabled: true
  zoom: 19                     # ~0.2 m per pixel at 49 N (20: ~0.1 m)
  margin_m: 100.0
  format: jpg
  jpeg_quality: 70
  misregistration_m: 0.0
  supersample: 2
