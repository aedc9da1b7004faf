"""The registry of studies: name (a config's `experiment:` key) → default config, resolve, run, output check.

The CLI (`atgjax run`) and the tests look a study up here, so adding a study is one entry. Entries name their
functions as "module:function" strings and are imported on first use: listing the studies imports nothing heavy.

    study = registry.get("socket_placement")
    cfg = study.resolve({"grid": {"max_trials": 2}})      # merged over study.default_config(), validated
    summary = study.run(cfg, "results/toy")
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Callable


def _load(target: str | None) -> Callable | None:
    if target is None:
        return None
    module_name, func_name = target.split(":")
    return getattr(importlib.import_module(module_name), func_name)


@dataclasses.dataclass(frozen=True)
class Study:
    """One study. Attributes are "module:function" targets:

      defaults: `() -> dict`, every key of the study's config with its default;
      resolver: `(config) -> resolved config`, merged over the defaults, raising KeyError (unknown key) or
        ValueError (bad value) before anything runs; None = the study validates inside `run`;
      runner: `(config, out_dir) -> summary dict` (with a one-line "headline");
      output_check: `(resolved config, out_dir)`, raising `ResultsError` when the run would replace finished
        results in out_dir (the CLI's --overwrite skips it); None = no check.
    """

    name: str
    defaults: str
    resolver: str | None
    runner: str
    output_check: str | None = None

    def default_config(self) -> dict[str, Any]:
        return _load(self.defaults)()

    def resolve(self, config: dict[str, Any] | None) -> dict[str, Any] | None:
        fn = _load(self.resolver)
        return None if fn is None else fn(config)

    def run(self, config: dict[str, Any], out_dir) -> dict[str, Any]:
        return _load(self.runner)(config, out_dir)

    def check_output(self, resolved: dict[str, Any] | None, out_dir) -> None:
        fn = _load(self.output_check)
        if fn is not None:
            fn(resolved, out_dir)


STUDIES: dict[str, Study] = {s.name: s for s in (
    Study("socket_placement", "atgjax.studies.socket_config:default_config",
          "atgjax.studies.socket_config:resolve_config", "atgjax.studies.socket_placement:run_from_config",
          "atgjax.studies.socket_config:check_output_folder"),
    Study("pose_estimation", "atgjax.studies.pose_estimation:default_config",
          "atgjax.studies.pose_estimation:resolve_config", "atgjax.studies.pose_estimation:run_from_config"),
    Study("demo", "atgjax.studies.demo:default_config", None, "atgjax.studies.demo:run_from_config"),
    Study("drill_servo", "atgjax.studies.drill_servo_config:default_config",
          "atgjax.studies.drill_servo_config:resolve_config", "atgjax.studies.drill_servo:run_from_config",
          "atgjax.studies.drill_servo_config:check_output_folder"),
)}


def get(name: Any) -> Study:
    """The study called `name`; ValueError naming the known ones otherwise."""
    if not isinstance(name, str) or name not in STUDIES:
        raise ValueError(f"experiment: expected one of {', '.join(sorted(STUDIES))}; got {name!r}")
    return STUDIES[name]
