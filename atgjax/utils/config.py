"""Experiment configs: YAML files with every knob named, merged over a study's `default_config()`,
plus dotted `key=value` overrides from the command line (`--set trials.n=10`)."""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import yaml


def load_config(path: str | os.PathLike) -> dict[str, Any]:
    """Load a YAML config file into a dict.

    Raises:
      FileNotFoundError: the file does not exist.
      ValueError: the file is not valid YAML, or not a YAML mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config: no such file {str(path)!r}")
    with open(path, encoding="utf-8") as f:
        try:
            data = yaml.safe_load(f)
        except yaml.YAMLError as exc:
            raise ValueError(f"config {str(path)!r}: not valid YAML ({exc})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"config {str(path)!r}: expected a YAML mapping at the top level, got {type(data).__name__}")
    return data


def deep_merge(base: dict[str, Any], update: dict[str, Any], *, strict: bool = True, _prefix: str = "") -> dict[str, Any]:
    """Recursively merge `update` into a copy of `base`.

    With `strict=True`, keys of `update` not present in `base` raise `KeyError` (typos in configs
    fail loudly instead of being ignored).
    """
    out = copy.deepcopy(base)
    for key, value in update.items():
        dotted = f"{_prefix}{key}"
        if strict and key not in out:
            known = ", ".join(sorted(out)) or "(none)"
            raise KeyError(f"config: unknown key {dotted!r}; known keys here: {known}")
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value, strict=strict, _prefix=dotted + ".")
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Turn ['a.b=1', 'c=[1, 2]'] into a nested dict; values parsed as YAML scalars/lists."""
    result: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set: expected key=value, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"--set: empty key in {item!r}")
        value = yaml.safe_load(raw) if raw.strip() else ""
        node = result
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set: {key!r} conflicts with an earlier override")
        node[parts[-1]] = value
    return result


def apply_overrides(config: dict[str, Any], items: list[str] | None) -> dict[str, Any]:
    """Apply dotted `key=value` overrides to `config` (unknown keys raise `KeyError`)."""
    return deep_merge(config, parse_overrides(items), strict=True)


def check_known_fields(cls, cfg: dict, section: str) -> None:
    """Raise ValueError naming the keys of `cfg` that are not fields of the dataclass `cls` (a config section)."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(cfg) - names)
    if unknown:
        raise ValueError(f"{section}: unknown keys {unknown}; expected some of {sorted(names)}")
