# CPU variant of train_view_consistent.yaml (the 2-core machine, under an hour): smaller images, fewer steps.
# atgjax train configs/train_view_consistent_quick.yaml --out results/train_view_consistent_quick
experiment: train_view_consistent
seed: 0
init: untrained
steps: 500
batch_pairs: 6
optimizer:
  learning_rate: 1.0e-4
  warmup_steps: 50
  weight_decay: 1.0e-4
  clip_norm: 1.0
  b1: 0.9
  b2: 0.999
data:
  image_size: 131            # conv3-5 grid 7 x 7
  min_parts: 2
  camera_distance_m: 0.5
  camera_elevation_deg: 45.0
  fovy_deg: 40.0
  distance_jitter_m: [-0.15, 0.2]
  lateral_jitter_m: 0.03
  max_view_deg: 35.0
  max_inplane_deg: 20.0
  max_shift_m: 0.02
  visible_tol_m: 0.005
  mask_dilate_px: 1
loss:
  nce_weights: [1.0, 1.0, 0.5]
  temperature: 0.1
  rank_weight: 0.5
  rank_temperature: 0.5
  var_weight: 1.0
  var_gamma: [0.5, 0.5, 0.5]
run:
  log_every: 10
  checkpoint_every: 50
  max_minutes: null
  stop_at_step: null
  plot: true
  progress: true
