# Quick run of the drill-servo study (002 §3): 7 of the seeded test poses, at most 6 servo iterations per aspect, no
# region-of-attraction measurement.
# Merged over default_config() (see drill_servo.yaml).
experiment: drill_servo
trials: {n_trials: 7}
servo: {max_iterations: 6}
roa: {enabled: false}   # the region-of-attraction rollouts compile another batch size (see drill_servo.yaml)
