"""Learning from demonstration (ICRA'17 §III-B, §III-C): keyframed demonstrations, their file format,
ATGs built from one demonstration, and actions distilled from several.

Main entry points:
- `Demonstration`, `Observation`, `Step`, `make_observation`, `save_demonstration`, `load_demonstration`
- `build_atg(demos)` -> `BuildResult` (ATG from one demonstration, or distilled from several)
- `learn_visual_visual(demos, n_pairs)` -> (`VisualVisual`, `VVSelection`); `learn_robot_visual`,
  `learn_robot_proprio`, `learn_step`
- `recorder.observation_from_features` (jit/vmap-able, camera -> world) and
  `recorder.demonstrations_from_batch` to record many demonstrations at once; `Recorder` step by step
- pure selection functions in `atgjax.learn.select` (consistency score, lowest-variance pairs, tool stability)

For the socket-placement study (n demonstrations of "put the socket on top of the bolt"):

    >>> action, sel = learn_visual_visual(demos, n_pairs=5)   # n = 1: single rule; n >= 2: distilled
    >>> sel.tool_ids, sel.target_ids, sel.offsets, sel.valid  # (N, 3), (N, 3), (N, 3) world, target -> tool; (N,)
    >>> res = build_atg(demos, learn_kwargs={0: {"n_pairs": 5}})
    >>> nodes = res.step_nodes[0]                             # {"src": tool, "target": bolt, "dst": interaction}
    >>> tool_aspect = res.atg.nodes[nodes["src"]].aspect; bank = res.atg.bank()
"""

from atgjax.learn import select
from atgjax.learn.demonstration import (
    Demonstration,
    DemonstrationError,
    DemonstrationNotFoundError,
    Observation,
    Step,
    check_observation,
    load_demonstration,
    make_observation,
    save_demonstration,
    stack_observations,
)
from atgjax.learn.distill import (
    RPSelection,
    RVSelection,
    VVSelection,
    check_demonstrations,
    learn_robot_proprio,
    learn_robot_visual,
    learn_step,
    learn_visual_visual,
)
from atgjax.learn.identify import StepNodes, fingertip_frames, identify_step
from atgjax.learn.select import consistency_scores

_LAZY = {"build_atg": "atgjax.learn.build", "BuildResult": "atgjax.learn.build",
         "distilled_aspect": "atgjax.learn.build", "cluster_aspect": "atgjax.learn.build",
         "selection_report": "atgjax.learn.report", "draw_selection": "atgjax.learn.report",
         "Recorder": "atgjax.learn.recorder"}


def __getattr__(name):
    # ATG building needs atgjax.graph / atgjax.aspects; load it on first use so the data model stays light.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'atgjax.learn' has no attribute {name!r}")

__all__ = [
    "Demonstration",
    "Observation",
    "RPSelection",
    "RVSelection",
    "Step",
    "StepNodes",
    "VVSelection",
    "check_demonstrations",
    "check_observation",
    "consistency_scores",
    "fingertip_frames",
    "identify_step",
    "learn_robot_proprio",
    "learn_robot_visual",
    "learn_step",
    "learn_visual_visual",
    "load_demonstration",
    "DemonstrationError",
    "DemonstrationNotFoundError",
    "make_observation",
    "save_demonstration",
    "select",
    "stack_observations",
]
