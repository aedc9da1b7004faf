# DIAGNOSTIC variant of the socket-placement study (not the paper's method): the CNN features are replaced by
# fixed object points read from the simulator (atgjax.perception.ORACLE_POINTS: handle, head, socket
# centre and tip of the ratchet; bolt top/base and plate points), i.e. perfectly re-identified features at
# their exact positions. Everything else (demonstrations, distillation,
# aspect matching, the a_VV loop, MJX physics, seating) is the study's own. It separates the ATG loop's
# accuracy from the perception's (untrained embedded weights). Merged over default_config().
# Run: atgjax run configs/socket_placement_oracle.yaml --out results/socket_placement_oracle
experiment: socket_placement
vision:
  features: oracle
output: {videos: false}  # a diagnostic: no trial videos
