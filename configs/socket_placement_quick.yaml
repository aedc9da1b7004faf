# Quick smoke run of the socket-placement study: a seeded 5-trial subset of the paper grid, ATGs from
# 1, 2 and 5 demonstrations, one a_VV iteration. Merged over default_config() (see socket_placement.yaml).
experiment: socket_placement
grid: {max_trials: 5}
demos:
  n_demos: [1, 2, 5]
controller: {max_iterations: 1}
refine:
  enabled: true
  steps: 5        # through MJX physics: each step is a differentiated move (the compile dominates)
  n_demos: [2]
output: {videos: false}  # no trial videos in the smoke run
