"""atgjax: JAX-native, differentiable Aspect Transition Graphs.

Subpackages (imported on demand so that `import atgjax` stays light):

- `atgjax.vision`    AlexNet port (Flax), weight loaders, masked forward, hierarchical features
- `atgjax.geometry`  camera model, depth <-> points, RANSAC plane, clustering, SE(3) helpers
- `atgjax.aspects`   descriptors r, q, l (+ force), GGD likelihood, AspectBank
- `atgjax.graph`     ATG multigraph, planner, Bayes filter, files and drawings
- `atgjax.actions`   control-basis potentials, action edges, controllers
- `atgjax.learn`     demonstrations, ATG construction, distillation
- `atgjax.sim`       MuJoCo scenes, MJX batch worlds, batch RGB-D renderer
- `atgjax.studies`   experiment harness (socket placement, pose estimation)
"""

__version__ = "0.1.0"

import importlib as _importlib

_SUBPACKAGES = ("vision", "geometry", "aspects", "graph", "actions", "learn", "sim", "studies", "data", "utils")


def __getattr__(name):
    if name in _SUBPACKAGES:
        return _importlib.import_module(f"atgjax.{name}")
    raise AttributeError(f"module 'atgjax' has no attribute {name!r}")
