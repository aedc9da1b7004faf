"""Fuzzing configs (atgjax.utils.config + the studies' validators, the path `atgjax run` takes before any
work): corrupted YAML files and random `--set` overrides must end in `ConfigError` -- naming the file for a file
that cannot be read, on one line -- or in a config the study's validator accepts.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
from atgjax.studies import registry
from atgjax.utils.config import ConfigError, deep_merge, load_config, parse_overrides

REPO = Path(__file__).resolve().parents[1]
SHIPPED = ("socket_placement_quick.yaml", "pose_estimation_quick.yaml", "socket_placement.yaml",
           "pose_estimation.yaml")
VALIDATORS = {name: study.resolve for name, study in registry.STUDIES.items() if study.resolver is not None}
DEFAULTS = {name: registry.get(name).default_config() for name in VALIDATORS}


def _leaf_keys(tree, prefix=""):
    for k, v in tree.items():
        if isinstance(v, dict) and v:
            yield from _leaf_keys(v, f"{prefix}{k}.")
        yield f"{prefix}{k}"


KEYS = {name: sorted(_leaf_keys(cfg)) for name, cfg in DEFAULTS.items()}


def validate(config: dict, overrides=None):
    """What `atgjax run` does with a loaded config before any work (cli._cmd_run)."""
    config = deep_merge(config, parse_overrides(overrides), strict=False)
    experiment = config.get("experiment")
    if not isinstance(experiment, str) or experiment not in VALIDATORS:
        return None  # the CLI refuses it by name (tested in test_cli.py)
    return VALIDATORS[experiment](config)


def _accepted(cfg) -> None:
    assert cfg is None or isinstance(cfg, dict)


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative paths a fuzzed value names (weights, data.root) resolve here


YAML_TEXTS = st.sampled_from([
    "experiment: socket_placement\na: &x [1, 2]\nb: *x\n", "!!python/object/apply:os.system ['true']\n",
    "experiment: !!python/name:os.system\n", "[" * 1000 + "]" * 1000, "{" * 400, "experiment: [\n",
    "\t- tab\n", "? [a, b]\n: 1\n", "1: 2\n", "experiment: socket_placement\nexperiment: pose_estimation\n",
    "experiment: socket_placement\n" + "x" * 10_000 + ": 1\n", "---\n---\n", "%YAML 9.9\n---\n", "",
    "experiment: socket_placement\nseed: 1e999\n", "experiment: pose_estimation\ndata: {root: .}\n",
]) | st.text(max_size=40)


def test_fuzz_config_files(tmp_path):
    loader = "config file (YAML)"
    shipped = {n: (REPO / "configs" / n).read_bytes() for n in SHIPPED}

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["bytes", "edit", "edit", "text", "fs"]),
           base=st.sampled_from(SHIPPED), odd_name=st.booleans())
    def run(data, family, base, odd_name):
        path = tmp_path / ((F.NON_UTF8 if odd_name else "config") + ".yaml")
        if family == "bytes":
            F.apply_bytes(path, shipped[base], data.draw(F.byte_corruption()))
        elif family == "edit":
            tree = yaml.safe_load(shipped[base])
            F.place(path, yaml.safe_dump(data.draw(F.json_edit(tree)), allow_unicode=False).encode())
        elif family == "text":
            text = data.draw(YAML_TEXTS)
            F.place(path, text.encode("utf-8") + (b"\xff" if data.draw(st.booleans()) else b""))
        else:
            F.place(path, None, data.draw(st.sampled_from(["directory", "missing"])))
        config = F.check_case(loader, lambda: load_config(path), ConfigError, path, lambda c: None)
        if config is not None:  # what loads must be validated cleanly too
            F.check_case(loader, lambda: validate(config), ConfigError, path, _accepted, name_in_message="")

    run()
    F.assert_counted(loader)


VALUE_TEXTS = st.sampled_from([
    ".inf", "-.inf", ".nan", "[1,", "*x", "&a 1", "!!python/object/apply:os.system ['true']", "1e-3", "1e3",
    "0x10", "~", "null", "'unterminated", "[]", "{}", "[[1]]", "[a]", "true", "99999999999999999999999", "-1",
    "0", "1.5", "abc", "{a: 1}", "[1, 2, 3, 4]", "'1'", "1_000", ".", "/", "configs", "[null]", "[.nan]",
]) | st.text(max_size=10)


@st.composite
def override(draw, experiment: str) -> str:
    key = draw(st.sampled_from(KEYS[experiment]) | st.sampled_from(["bogus", "grid.bogus", "a..b", ".x", "x.",
                                                                      "seed.sub", "", " "]))
    how = draw(st.sampled_from(["yaml", "text", "text"]))
    if how == "yaml":
        value = yaml.safe_dump(draw(F.JSON_VALUES), default_flow_style=True, allow_unicode=False).strip()
        value = value.removesuffix("\n...").strip()
    else:
        value = draw(VALUE_TEXTS)
    return f"{key}={value}" if draw(st.integers(0, 9)) else key  # sometimes no '=' at all


def test_fuzz_set_values():
    loader = "--set overrides"
    bases = {"socket_placement": yaml.safe_load((REPO / "configs" / "socket_placement_quick.yaml").read_text()),
             "pose_estimation": yaml.safe_load((REPO / "configs" / "pose_estimation_quick.yaml").read_text())}

    @F.FUZZ
    @given(data=st.data(), experiment=st.sampled_from(sorted(bases)))
    def run(data, experiment):
        items = data.draw(st.lists(override(experiment), min_size=1, max_size=3))
        F.check_case(loader, lambda: validate(bases[experiment], items), ConfigError, "", _accepted)

    run()
    F.assert_counted(loader)


def test_shipped_configs_validate():
    for name in SHIPPED:
        config = load_config(REPO / "configs" / name)
        assert validate(config)["experiment"] == config["experiment"]
