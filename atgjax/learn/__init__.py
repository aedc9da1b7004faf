"""Learning from demonstration (ICRA'17 §III-B, §III-C): keyframed demonstrations, their file format,
ATGs built from one demonstration, and actions distilled from several.

Main entry points:
- `Demonstration`, `Observation`, `Step`, `make_observation`, `save_demonstration`, `load_demonstration`
- `learn_visual_visual(demos, n_pairs)` -> (`VisualVisual`, `VVSelection`); `learn_robot_visual`,
  `learn_robot_proprio`, `learn_step`
- pure selection functions in `atgjax.learn.select` (consistency score, lowest-variance pairs, tool stability)
"""

from atgjax.learn import select
from atgjax.learn.demonstration import (
    Demonstration,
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
    "make_observation",
    "save_demonstration",
    "select",
    "stack_observations",
]
