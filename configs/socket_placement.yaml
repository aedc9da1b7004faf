# Socket placement (ratchet paper 000 §IV-C/D): accuracy vs number of demonstrations (Fig. 11) and
# distilled vs single-demonstration ATGs (Table II). Mirrors atgjax.studies.socket_config.default_config()
# key for key (comments on every knob there); units in the key names (_m metres, _rad radians, _px pixels).
# vision.n_per_layer [8, 0, 0]: conv5-only features because the embedded weights are untrained (see the code).
# Run: atgjax run configs/socket_placement.yaml --out results/socket_placement
experiment: socket_placement
seed: 0
scene: {name: socket_placement}
grid:
  r_xy_m:
  - [0.0, 0.0]
  - [0.02, 0.0]
  - [0.0, 0.02]
  - [-0.02, 0.0]
  - [0.0, -0.02]
  r_theta_rad: [-0.2, -0.1, 0.0, 0.1, 0.2]
  b_xy_m:
  - [0.0, 0.0]
  - [0.03, 0.0]
  - [0.0, 0.03]
  - [-0.03, 0.0]
  - [0.0, -0.03]
  max_trials: null
demos:
  pool_size: 5
  n_demos: [1, 2, 3, 4, 5]
  seed: 1000
  # Independent demonstration pools for error bars across pools: pool p draws its own pool_size demos with
  # seed `seed + p` (pool 0 = the single pool of the default run) and learns every ATG from them; all pools
  # run in one sweep (125 trials x n_pools x 8 ATGs). Example: 4 pools (4000 trial episodes):
  #   atgjax run configs/socket_placement.yaml --set demos.n_pools=4 --out results/socket_placement_4pools
  # On a CPU add --set run.pools_per_call=1 (one sweep call per pool; see run.pools_per_call in socket_config).
  n_pools: 1
  r_xy_radius_m: 0.025
  r_theta_range_rad: 0.25
  b_xy_radius_m: 0.04
  table2_pair: [0, 1]
  approach_height_m: 0.01
  press_m: 0.003
camera: {name: overhead, fovy_deg: 30.0, width_px: 99, height_px: 99}
vision:
  arch: caffenet
  weights: null
  n_per_layer: [8, 0, 0]
  features: cnn          # cnn | oracle (diagnostic: simulator object points as perfect features)
  precision: highest     # float32 convs: the GPU reproduces the CPU's feature choices
clusters: {max_clusters: 2, distance_m: 0.03, ransac_iters: 64, ransac_threshold_m: 0.005,
  dilate_px: 2, min_cluster_px: 20}
action: {n_pairs: 5, stability_tol_m: 0.05}
# closed-loop a_VV (re-observe until the move is < converged_m, at most max_iterations); pairs combined by consensus
controller: {max_iterations: 4, converged_m: 0.001, gain: 1.0, move_steps: 50, seat_rollouts: 2,
  settle_steps: 50, combine: consensus, consensus_m: 0.005}
# structural search of the mating a_RP: spiral + force-controlled descent + a sideways seating check (newtons, metres)
search: {enabled: true, radius_m: 0.006, pitch_m: 0.0015, step_m: 0.001, press_n: 4.0, block_n: 3.0, drop_m: 0.005,
  wiggle_m: 0.003, wiggle_n: 4.5, control_every: 5}
metric: {seated_tol_m: 0.002}
refine:
  enabled: true
  steps: 30
  learning_rate: 0.0002
  n_demos: [2, 5]
  move_steps: null       # physics steps of the differentiated a_VV move; null = controller.move_steps
run: {chunk_trials: 5, progress: true, resume: true, pools_per_call: null}  # null: every pool in one sweep call
# trial videos (GIF): one successful and one failed trial per n, linked from report.md (atgjax.studies.videos); off:
# they compile the single-world agent step (minutes on a 2-core CPU); --set output.videos=true turns them on
output: {videos: false}
