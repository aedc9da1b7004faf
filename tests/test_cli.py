"""The `atgjax` command line: help, clean one-line errors for bad configs (nothing written), shipped configs."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from atgjax import cli
from atgjax.studies import pose_estimation, socket_config

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for command in ("run", "bench", "demo", "version"):
        assert command in out
    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    out = capsys.readouterr().out
    for name in cli.BENCHMARKS:
        assert name in out


@pytest.mark.parametrize("argv, expected", [
    (["run", "configs/no_such.yaml"], "no such file"),
    (["run", "configs/socket_placement.yaml", "--set", "grid.bogus=1"], "unknown key 'grid.bogus'"),
    (["run", "configs/socket_placement.yaml", "--set", "grid.max_trials=abc"], "grid.max_trials"),
    (["run", "configs/socket_placement.yaml", "--set", "grid.max_trials=0"], "grid.max_trials"),
    (["run", "configs/socket_placement.yaml", "--set", "demos.n_demos=[9]"], "demos.n_demos"),
    (["run", "configs/socket_placement.yaml", "--set", "vision.features=sift"], "vision.features"),
    (["run", "configs/socket_placement.yaml", "--set", "novalue"], "--set: expected key=value"),
    (["run", "configs/socket_placement_quick.yaml", "--set", "camera.width_px=32"], "camera.width_px"),
    (["run", "configs/socket_placement_quick.yaml", "--set", "vision.weights=tests/no_such_weights.npz"],
     "vision.weights"),
    (["run", "configs/socket_placement_quick.yaml", "--set", "vision.weights=README.md"], "vision.weights"),
    (["run", "configs/socket_placement.yaml", "--set", "search.press_n=-1"], "search.press_n"),
    (["run", "configs/socket_placement.yaml", "--set", "controller.combine=vote"], "controller.combine"),
    (["run", "configs/pose_estimation.yaml", "--set", "likelihood.main=zz"], "likelihood.main"),
    (["run", "configs/pose_estimation.yaml", "--set", "protocol.bogus=1"], "unknown key 'protocol.bogus'"),
])
def test_bad_config_is_one_line_exit_2_and_writes_nothing(argv, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    out = tmp_path / "out"
    assert cli.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("atgjax run: ") and expected in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_unknown_experiment_and_bad_yaml(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: nope\n")
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "key 'experiment' must be one of" in capsys.readouterr().err
    broken = tmp_path / "broken.yaml"
    broken.write_text("experiment: [socket_placement\n")
    assert cli.main(["run", str(broken), "--out", str(tmp_path / "o")]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _load(name: str) -> dict:
    return yaml.safe_load((CONFIGS / name).read_text())


def test_the_main_config_is_the_embedded_defaults():
    """`make run` runs configs/socket_placement.yaml: it must say exactly what `default_config()` says."""
    assert socket_config.resolve_config(_load("socket_placement.yaml")) == socket_config.resolve_config({})
    assert _load("socket_placement.yaml") == socket_config.default_config()


@pytest.mark.parametrize("name", ["socket_placement_quick.yaml", "socket_placement_oracle.yaml"])
def test_shipped_socket_configs_resolve(name):
    cfg = socket_config.resolve_config(_load(name))
    assert cfg["experiment"] == "socket_placement"
    if name.endswith("quick.yaml"):  # smoke-size: fewer trials or iterations than the main job
        full = socket_config.default_config()
        assert (cfg["grid"]["max_trials"] is not None
                or cfg["controller"]["max_iterations"] < full["controller"]["max_iterations"])


@pytest.mark.parametrize("name", ["pose_estimation.yaml", "pose_estimation_quick.yaml"])
def test_shipped_pose_configs_resolve(name):
    assert pose_estimation.resolve_config(_load(name))["experiment"] == "pose_estimation"


def test_unwritable_or_non_folder_out_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    import os

    monkeypatch.chdir(REPO)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert cli.main(["run", "configs/socket_placement_quick.yaml", "--out", str(a_file / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("atgjax run: --out") and "is not a folder" in err and len(err.strip().splitlines()) == 1
    if os.geteuid() != 0:  # root writes anywhere: the permission case can only be checked as a normal user
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert cli.main(["run", "configs/socket_placement_quick.yaml", "--out", str(locked / "out")]) == 2
        assert "is not writable" in capsys.readouterr().err
        assert not (locked / "out").exists()
