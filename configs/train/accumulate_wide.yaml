# Multi-frame accumulation on a longer footprint (issue 20): the default recipe with 6 more rural towns, the
# lifted points of the last 4 s (at most 4 earlier frames, 1 s apart) accumulated into each sample's grid, and a
# ground grid of 88 m (176 px) instead of 56 m, so a frame sees field edges and driveways farther along the road
# (schema: TrainConfig).
# Run: geoloc train --out runs/train_wide_scratch --config train/accumulate_wide.yaml
data:
  # Towns by seed: training and validation never share one; evaluation (benchmarks/bench_registration.py)
  # uses seeds from 3000 on, never listed here.
  train:
    - {seed: 101, style: urban}
    - {seed: 102, style: suburban}
    - {seed: 103, style: rural}
    - {seed: 104, style: urban}
    - {seed: 105, style: suburban}
    - {seed: 106, style: rural}
    - {seed: 107, style: urban}
    - {seed: 108, style: suburban}
    - {seed: 109, style: rural}
    - {seed: 110, style: urban}
    - {seed: 111, style: rural}
    - {seed: 112, style: suburban}
    - {seed: 113, style: rural}
    - {seed: 114, style: urban}
    - {seed: 115, style: rural}
    - {seed: 116, style: suburban}
    - {seed: 117, style: rural}
    - {seed: 118, style: rural}
    - {seed: 119, style: rural}
    - {seed: 120, style: rural}
    - {seed: 121, style: rural}
    - {seed: 122, style: rural}
  val:
    - {seed: 201, style: urban}
    - {seed: 202, style: suburban}
    - {seed: 203, style: rural}
  duration_s: 120.0
  # One rendered frame a second (about 10 m apart), cameras rendered at the model's input resolution
  # (half of the simulator's default), aerial tiles 60 m around the route.
  sim_overrides:
    - render_every=10
    - rig.perspective_width_px=352
    - rig.perspective_height_px=94
    - rig.fisheye_size_px=176
    - aerial.margin_m=60.0
    - preview=false
model:                       # geoloc.model.config.ModelConfig
  backbone: small
  feature_dim: 8
  widths: [16, 24, 48, 96]
  mpp: 0.5
  aerial_size_px: 224
  grid_size_px: 176
  search_radius_m: 12.0
  n_rotations: 21
  max_rotation_deg: 8.0
  alpha: 0.6
  ground_pixels: 25000
  voxel_m: 0.35
  max_points: 12000
  accumulate_s: 4.0
  accumulate_max_frames: 4
augment:
  shift_frac: 0.4
  rotate: true
  flip: true
  colour_jitter: 0.2
optim:
  lr: 1.0e-3                 # the paper's 3e-4 is for pretrained networks; the small net trains from scratch
  weight_decay: 1.0e-3
  layer_decay: 0.8
  ema_decay: 0.999
  warmup_steps: 100
seed: 0
steps: 6000
batch_size: 1
alpha: 0.3
train_rotations: 11
cell_m: 75.0
checkpoint_every: 100
val:
  every_steps: 500
  frames: 120
  select: [recall_1m, recall_3m]   # model.pt: the EMA weights of the best validation (last_model.pt: the last)
