# atgjax train configs/train_view_consistent.yaml --out results/train_view_consistent
# View-consistent CaffeNet conv1-conv5 trained on procedural view pairs (docs/training.md). One GPU (H100):
# a few minutes; resumable, so runs of at most 10 minutes continue it (run.max_minutes cuts a run cleanly).
experiment: train_view_consistent
seed: 0                      # init = the untrained default (PRNGKey(0)); data stream PRNGKey(1)
init: untrained
steps: 4000
batch_pairs: 32              # view pairs per step (64 renders, rendered on the device inside the step)
optimizer:
  learning_rate: 1.0e-4      # AdamW peak, linear warm-up then cosine to 10 %
  warmup_steps: 200
  weight_decay: 1.0e-4
  clip_norm: 1.0
  b1: 0.9
  b2: 0.999
data:
  image_size: 227            # the head camera's resolution and CaffeNet's native input (conv3-5 grid 13 x 13)
  min_parts: 2               # 2..8 random primitives per object
  camera_distance_m: 0.6
  camera_elevation_deg: 45.0
  fovy_deg: 40.0
  distance_jitter_m: [-0.2, 0.3]
  lateral_jitter_m: 0.04
  max_view_deg: 35.0         # yaw and tilt, each uniform in +-35 deg
  max_inplane_deg: 20.0
  max_shift_m: 0.02
  visible_tol_m: 0.005
  mask_dilate_px: 2          # as the studies' cluster masks
loss:
  nce_weights: [1.0, 1.0, 0.5]   # dense InfoNCE on conv5, conv4, conv3
  temperature: 0.1
  rank_weight: 0.5               # conv5 channel-rank consistency (symmetric KL)
  rank_temperature: 0.5
  var_weight: 1.0                # VICReg variance hinge on log(1 + a) per channel
  var_gamma: [0.5, 0.5, 0.5]
run:
  log_every: 50
  checkpoint_every: 500
  max_minutes: null
  stop_at_step: null
  plot: true
  progress: true
