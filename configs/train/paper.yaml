# The paper-sized configuration (IV-B): ConvNeXt-T + UperNet, c = 32, q = 0.2 m/px, 512 x 512 aerial crops, all 21
# rotations per step, the paper's learning rate. For GPUs:
#   torchrun --nproc_per_node=N -m runners.cli train --config train/paper.yaml --out runs/paper
# It needs torchvision's ImageNet convnext_tiny weights as a local file (model.backbone_weights=PATH); nothing is
# downloaded, a missing file is an error; model.backbone_weights=null trains from random weights.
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
  val:
    - {seed: 201, style: urban}
    - {seed: 202, style: suburban}
    - {seed: 203, style: rural}
  duration_s: 120.0
  # Two rendered frames a second at the simulator's default resolution, aerial tiles 120 m around the route.
  sim_overrides:
    - render_every=5
    - aerial.margin_m=120.0
    - preview=false
model:
  backbone: convnext_t
  backbone_weights: weights/convnext_tiny-983f1562.pth
  feature_dim: 32
  mpp: 0.2
  aerial_size_px: 512
  grid_size_px: 512
  search_radius_m: 12.0
  n_rotations: 21
  max_rotation_deg: 8.0
  alpha: 0.6
  ground_pixels: 76800       # 320 x 240
  voxel_m: 0.1
  max_points: 60000
augment:
  shift_frac: 0.4
  rotate: true
  flip: true
  colour_jitter: 0.2
optim:
  lr: 3.0e-4
  weight_decay: 1.0e-3
  layer_decay: 0.8
  ema_decay: 0.999
  warmup_steps: 500
seed: 0
steps: 30000
batch_size: 1
alpha: 0.3
train_rotations: 0            # all 21
cell_m: 75.0
checkpoint_every: 500
val:
  every_steps: 2000
  frames: 200
