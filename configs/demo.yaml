# The interim main job: AlexNet weights -> conv activations of a synthetic image -> a saved picture.
#   atgjax run configs/demo.yaml [--set arch=torchvision] [--out results/demo]
experiment: demo
arch: caffenet          # caffenet | torchvision
weights: null           # weights file; null: $ATGJAX_WEIGHTS, then the embedded seeded (UNTRAINED) default
image_size_px: 227      # side of the square synthetic image, pixels (>= 63)
seed: 0                 # synthetic image colours
n_channels_shown: 4     # strongest channels drawn per conv layer
mask_box_px: [60, 150, 40, 140]   # masked forward pass box: [row0, row1, col0, col1), pixels
dpi: 110
