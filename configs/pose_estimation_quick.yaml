# Toy-size pose estimation (about a minute on a 2-core CPU): two objects, 30° label steps, 67 px crops,
# fewer traced filters. Same protocol and outputs as configs/pose_estimation.yaml.
#   atgjax run configs/pose_estimation_quick.yaml --out results/pose_estimation_quick
experiment: pose_estimation
seed: 0
data:
  source: turntable
  turntable:
    size: tiny               # box + mug, one instance each, 160x120 frames
    frames_per_turn: 36      # with label_every 3: 12 labelled frames per elevation (30° apart)
    label_every: 3
features:
  input_size_px: 67          # CaffeNet's minimum
  n_per_layer: [8, 2, 0]     # fewer than the paper's (30, 5, 0), for speed
baselines:
  fc7: false                 # fc7 needs 227 px for caffenet
fit:
  steps: 6
  batch: 4
output:
  n_match_examples: 2
