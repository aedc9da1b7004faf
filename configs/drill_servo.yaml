# Drill grasping with visual servoing into epsilon-regions (paper 002 §3): an ATG from 5 scripted grasp
# demonstrations at drill yaws 0..180 deg joined by one goal aspect "grasped"; 21 seeded test poses (yaw 0..180 deg,
# within 10 cm of the training position); Broyden's online Jacobian vs the exact jax.jacfwd Jacobian, side by side,
# all trials in one batch of MJX worlds. Every key mirrors atgjax.studies.drill_servo_config.default_config().
experiment: drill_servo
seed: 0
demos:
  n_demos: 5
  yaw_min_rad: 0.0
  yaw_max_rad: 3.141592653589793
  drill_offset_xy_m: [-0.16, 0.12]   # training position relative to the scene's drill (0.6, 0.05): inside the left arm's reach
  move_steps: 60
  settle_steps: 40
  probe_step: 0.002                  # exploratory moves for the demonstrated Jacobian (m / rad)
trials:
  n_trials: 21
  radius_m: 0.10
  yaw_min_rad: 0.0
  yaw_max_rad: 3.141592653589793
camera: {name: head_rgbd, width_px: 400, height_px: 240}   # projection only (nothing is rendered)
perception:
  features: keypoints                # diagnostic: simulator keypoints, matched by identity, noisy
  keypoint_noise_m: 0.001
servo:
  variants: [broyden, exact]
  max_iterations: 10
  move_steps: 20
  gain: 0.6
  damping_px: 2.0
  max_step_slide_m: 0.02
  max_step_hinge_rad: 0.12
  angle_weight_px_per_rad: 30.0
  depth_weight_px_per_m: 300.0       # beyond the paper: RGB-D depth of each hand keypoint (0 = image plane only)
  carry_jacobian: true               # Broyden's estimate carries from the pregrasp into the grasp servo
  eps_pregrasp_px: 4.0
  eps_grasp_px: 2.5
actions: {open_loop_rollouts: 2, close_rollouts: 3, settle_rollouts: 1}
roa:                                 # region of attraction of pregrasp_2 (Broyden servo), batched rollouts
  enabled: true
  demo: 2
  radii_m: [0.01, 0.02, 0.04, 0.06, 0.08]
  n_samples: 8
  min_success: 0.95
metric: {handle_tol_m: 0.012, handle_yaw_tol_rad: 0.3, tilt_tol_rad: 0.2}
run: {progress: true, resume: true}
