"""Experiment configs: YAML files with every knob named, merged over a study's `default_config()`,
plus dotted `key=value` overrides from the command line (`--set trials.n=10`).

Every problem with a config file, an override or a value is a `ConfigError` (a ValueError) whose one-line message
names the file or the dotted key; an unknown key is an `UnknownKeyError` (also a KeyError). A strict merge checks
each value against the type of its default (a mapping stays a mapping, an integer an integer, a number a finite
number, text text, a list a list whose items match the default's items); keys whose default is null take any value
and are checked by the study's own validator.
"""

from __future__ import annotations

import copy
import math
import os
import re
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A config file, a `--set` override or a config value cannot be used; the message names it, on one line."""


class UnknownKeyError(ConfigError, KeyError):
    """A config key the study does not know (also a KeyError)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ConfigFileNotFoundError(ConfigError, FileNotFoundError):
    """The config path names no file (missing, or a folder); also a FileNotFoundError."""


class _SafeLoader(yaml.SafeLoader):
    """yaml.SafeLoader without aliases: `*name` references can expand a small file into an exponentially large
    config (each alias is a shared reference that JSON dumps and deep copies write out in full)."""

    def fetch_alias(self):
        raise yaml.YAMLError(f"aliases (*name) are not allowed in configs ({self.get_mark()})")


def _yaml(text: str):
    return yaml.load(text, Loader=_SafeLoader)  # noqa: S506 (a SafeLoader subclass: no arbitrary objects)


def _short(value: Any, limit: int = 80) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def load_config(path: str | os.PathLike) -> dict[str, Any]:
    """Load a YAML config file into a dict.

    Raises:
      ConfigFileNotFoundError (a ConfigError and a FileNotFoundError): the file does not exist or is a folder.
      ConfigError (a ValueError): the file is unreadable, not UTF-8, not valid YAML (aliases are refused), or not
        a mapping with text keys at the top level.
    """
    path = Path(path)
    if not path.is_file():
        what = "is a folder, not a config file" if path.is_dir() else "no such file"
        raise ConfigFileNotFoundError(f"config: {what} {str(path)!r}")
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config {str(path)!r}: unreadable or not UTF-8 ({type(exc).__name__}: {exc})") from None
    try:
        data = _yaml(text)
    except (yaml.YAMLError, RecursionError, ValueError, TypeError) as exc:
        raise ConfigError(f"config {str(path)!r}: not valid YAML ({' '.join(str(exc).split())[:200]})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config {str(path)!r}: expected a YAML mapping at the top level, got {type(data).__name__}")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise ConfigError(f"config {str(path)!r}: keys must be text, got {_short(bad)}")
    return data


_FLOAT_TEXT = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")


def _typed(value: Any, default: Any, dotted: str) -> Any:
    """`value` checked against the type of `default` (see the module docstring); returns the value to keep
    (numbers written as text that PyYAML leaves a string, `1e-3`, become floats)."""
    if default is None:
        return value

    def fail(expected: str):
        raise ConfigError(f"config: {dotted} = {_short(value)}: expected {expected} (the default is "
                          f"{_short(default)})")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            fail("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, str) and _FLOAT_TEXT.fullmatch(value.strip()):
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            fail("a finite number")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            fail("text")
        return value
    if isinstance(default, (list, tuple)):
        if not isinstance(value, list):
            fail("a list")
        if default:
            return [_typed(v, default[0], f"{dotted}[{i}]") for i, v in enumerate(value)]
        return value
    return value


def deep_merge(base: dict[str, Any], update: dict[str, Any], *, strict: bool = True, _prefix: str = "") -> dict[str, Any]:
    """Recursively merge `update` into a copy of `base`.

    With `strict=True`, keys of `update` not present in `base` raise `UnknownKeyError` (typos in configs fail
    loudly instead of being ignored) and values must fit the type of their default (`ConfigError`).
    """
    if not isinstance(update, dict):
        raise ConfigError(f"config: {_prefix.rstrip('.') or 'the config'} = {_short(update)}: expected a mapping")
    out = copy.deepcopy(base)
    for key, value in update.items():
        dotted = f"{_prefix}{key}"
        if strict and key not in out:
            known = ", ".join(sorted(map(str, out))) or "(none)"
            raise UnknownKeyError(f"config: unknown key {dotted!r}; known keys here: {known}")
        if isinstance(out.get(key), dict) and (strict or isinstance(value, dict)):
            if not isinstance(value, dict):
                raise ConfigError(f"config: {dotted} = {_short(value)}: expected a mapping (a section of keys)")
            out[key] = deep_merge(out[key], value, strict=strict, _prefix=dotted + ".")
        else:
            out[key] = _typed(copy.deepcopy(value), out.get(key), dotted) if strict else copy.deepcopy(value)
    return out


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Turn ['a.b=1', 'c=[1, 2]'] into a nested dict; values parsed as YAML scalars/lists (a value holding bytes
    that are not UTF-8, such as a non-UTF-8 file name, is kept as the text it is).

    Raises:
      ConfigError: an item without '=', an empty key or key part, a value that is not valid YAML, or two
        overrides that conflict (a key set both as a value and as a section).
    """
    result: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set: expected key=value, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or not all(p.strip() for p in parts):
            raise ConfigError(f"--set: empty key or key part in {item!r}")
        try:
            if not raw.strip():
                value = ""
            elif any("\udc80" <= ch <= "\udcff" for ch in raw):
                value = raw  # undecodable bytes of a command-line argument (a non-UTF-8 path): text as given
            else:
                value = _yaml(raw)
        except (yaml.YAMLError, RecursionError, ValueError, TypeError) as exc:
            raise ConfigError(f"--set {key}: the value {raw[:60]!r} is not valid YAML "
                              f"({' '.join(str(exc).split())[:120]})") from None
        node = result
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set: {key!r} conflicts with an earlier override")
        if isinstance(node.get(parts[-1]), dict):
            raise ConfigError(f"--set: {key!r} conflicts with an earlier override of {key}.*")
        node[parts[-1]] = value
    return result


def apply_overrides(config: dict[str, Any], items: list[str] | None) -> dict[str, Any]:
    """Apply dotted `key=value` overrides to `config` (unknown keys raise `UnknownKeyError`)."""
    return deep_merge(config, parse_overrides(items), strict=True)


def check_known_fields(cls, cfg: dict, section: str) -> None:
    """Raise ConfigError naming the keys of `cfg` that are not fields of the dataclass `cls` (a config section)."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(cfg) - names)
    if unknown:
        raise ConfigError(f"{section}: unknown keys {unknown}; expected some of {sorted(names)}")
