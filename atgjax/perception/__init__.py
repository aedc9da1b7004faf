"""Perception of one simulated world: render → table plane + clusters → hierarchical CNN features → aspects.

    obs, view = observe(mjx_model, data, perception_params(model, cnn), key, PerceptionConfig())
    aspects = observation_aspects(obs)          # (C,) stacked `Aspect`, world frame

Used alike by the scripted demonstrators (`atgjax.learn.demonstrators`), the agent loop (`atgjax.agent`) and
the studies, so demonstrations and test trials see the world the same way. Layering: above `atgjax.vision`,
`atgjax.aspects` and `atgjax.sim`; below `atgjax.actions`, `atgjax.graph`, `atgjax.agent` and `atgjax.learn`.
"""

from atgjax.perception.aspects import LOCATION_FRAMES, observation_aspects
from atgjax.perception.observation import Observation
from atgjax.perception.observe import (
    ORACLE_POINTS,
    PerceptionConfig,
    PerceptionParams,
    View,
    features_on_geoms,
    observe,
    perception_params,
)

__all__ = [
    "LOCATION_FRAMES",
    "ORACLE_POINTS",
    "Observation",
    "PerceptionConfig",
    "PerceptionParams",
    "View",
    "features_on_geoms",
    "observation_aspects",
    "observe",
    "perception_params",
]
