# Instance pose estimation, ICRA'17 §IV-A / Table I: 30° + 60° labelled frames are the memory (aspects),
# 45° frames the observations; estimate = turntable angle of the MAP aspect.
#   atgjax run configs/pose_estimation.yaml [--set key=value ...] [--out results/pose_estimation]
# Real data: --set data.source=washington --set data.root=/path/to/rgbd-dataset
# GPU-sized synthetic set: --set data.turntable.size=large
experiment: pose_estimation
seed: 0                      # offsets the turntable seed, the fit's minibatches and the chance draws
data:
  source: turntable          # turntable (synthetic MuJoCo set, generated if missing) | washington (real files)
  root: null                 # dataset folder; turntable default <out>/turntable_data (reused if the spec matches)
  turntable:
    size: small              # tiny | small (4 categories x 2 instances, 120 frames/turn) | large (6 x 4, 250)
    # null = the size's value; any of these overrides it (see atgjax.data.TurntableSpec)
    categories: null         # subset of box, mug, can, ball, bottle, lshape
    instances_per_category: null
    frames_per_turn: null    # frames per full turn per elevation
    label_every: null        # every n-th frame gets a _pose.txt (5 in the real set)
    width: null              # full frame, pixels
    height: null
    fovy_deg: null
    distance_m: null         # camera to object centre, metres
    crop_margin_px: null
    depth_noise_m: null      # depth noise std at 1 m, metres
    hole_fraction: null      # fraction of silhouette pixels without depth
    write_unlabelled: null   # also render the frames without a label
    seed: null               # generator seed (the top-level seed is added)
  categories: null           # keep only these categories
  objects: null              # keep only these "<category>_<instance>" ids
  max_objects: null          # first n objects (sorted)
  label_stride: 1            # every n-th labelled frame per video (1 = all, as the paper)
  strict: true               # malformed names / incomplete frames raise
camera:
  focal_px: null             # null: turntable.json for synthetic data, 570.3 (Kinect) for Washington
  full_width_px: 640         # full frame the Washington crops were cut from
  full_height_px: 480
features:
  arch: caffenet             # caffenet | torchvision
  weights: null              # weights file; null: $ATGJAX_WEIGHTS, else the embedded seeded UNTRAINED default
  input_size_px: 227         # crop padded to a square and resized to this (227 = CaffeNet's native size)
  n_per_layer: [30, 5, 0]    # N5 = 30, N4 = 5, no conv3 (the paper's pose setting)
  mask_dilate_px: 2          # object mask dilation at the input resolution
  batch: 1                   # frames per feature call; > 1 vmaps over frames (use e.g. 32 on a GPU)
likelihood:
  beta: 0.1                  # GGD shape (paper)
  c_q: 0.1                   # pose descriptor scale, metres (paper)
  w_q: 1.0                   # weight of the pose term (kernel form only; the paper has none, i.e. 1)
  reading: scaled_difference # eq. 3's partition function: scaled_difference = the GGD is the density of
                             # (r^x - r^z) / (r^x + r^z), Z(1, beta); as_written = Z(r^x + r^z, beta), i.e.
                             # atgjax.aspects.log_likelihood (rewards weak responses; studies/pose_kernel.py)
  forms: [normalized, kernel]  # normalized: eqs. 1-8 with the GGD partition function, eq. 3 in `reading`;
                             # kernel: the GGD kernel without any partition function
  main: normalized           # form of matches.png (the headline lists every form)
protocol:
  memory: all                # all: MAP over every object's aspects (paper evaluates every test frame) | same_object
  match_chunk: 8             # observations scored per likelihood call
baselines:
  global_cnn: true           # masked conv5 max/mean pooled descriptors, cosine nearest neighbour
  fc7: true                  # also fc7 (needs fc weights and a 6x6 pool5: 227 px for caffenet)
  depth: true                # depth-only nearest neighbour
  depth_size_px: 24          # depth descriptor side
  chance_draws: 200          # random same-object aspects per test frame
fit:                         # beyond the paper: fit beta, c_q (+ w_q) of every form with optax on TRAINING views
  enabled: true
  steps: 40
  learning_rate: 0.05        # Adam on (log beta, log c_q)
  batch: 8                   # queries per step
  seed: 0
output:
  n_match_examples: 4        # rows of matches.png
