"""The `atgjax` command line: help, clean one-line errors for bad configs (nothing written), shipped configs."""

from __future__ import annotations

import dataclasses
import os
import sys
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
     "vision.weights: weights (argument): 'tests/no_such_weights.npz' no such file"),
    (["run", "configs/socket_placement_quick.yaml", "--set", "vision.weights=README.md"],
     "vision.weights: README.md: unknown weights file type '.md'"),
    (["run", "configs/socket_placement_quick.yaml", "--set", "vision.weights=configs"],
     "vision.weights: weights (argument): 'configs' is a folder, not a weights file"),
    (["run", "configs/pose_estimation_quick.yaml", "--set", "features.weights=tests/no_such_weights.npz"],
     "features.weights: weights (argument): 'tests/no_such_weights.npz' no such file"),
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


# --- every user-caused error: one line, exit 2, nothing written (issue 18) ---

def _corrupt_inputs(tmp_path):
    """Weights files a user might pass by mistake: damaged, foreign, a folder, a pickle, a non-UTF-8 name."""
    import io
    import pickle

    import numpy as np

    made = {}
    buf = io.BytesIO()
    np.savez(buf, **{"conv1.weight": np.zeros((96, 3, 11, 11), np.float32)})
    made["truncated.npz"] = buf.getvalue()[:300]
    made["random.safetensors"] = bytes(range(256)) * 4
    made["pickle.pth"] = pickle.dumps({"features.0.weight": [1, 2, 3]})
    made["empty.npz"] = b""
    made[os.fsdecode(b"caf\xe9.npz")] = b"PK\x03\x04 not really"
    paths = {}
    for name, content in made.items():
        (tmp_path / name).write_bytes(content)
        paths[name] = tmp_path / name
    (tmp_path / "folder.npz").mkdir()
    paths["folder.npz"] = tmp_path / "folder.npz"
    return paths


@pytest.mark.parametrize("name", ["truncated.npz", "random.safetensors", "pickle.pth", "empty.npz", "folder.npz",
                                  "non-utf8"])
@pytest.mark.parametrize("study", ["socket", "pose"])
def test_unusable_weights_file_is_one_line_exit_2(name, study, tmp_path, capsys, monkeypatch):
    import os as _os

    monkeypatch.chdir(REPO)
    paths = _corrupt_inputs(tmp_path)
    path = paths[_os.fsdecode(b"caf\xe9.npz") if name == "non-utf8" else name]
    out = tmp_path / "out"
    key, config = (("vision.weights", "configs/socket_placement_quick.yaml") if study == "socket"
                   else ("features.weights", "configs/pose_estimation_quick.yaml"))
    assert cli.main(["run", config, "--set", f"{key}={path}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"atgjax run: {key}: ") and len(err.strip().splitlines()) == 1, err
    # the file, as given (undecodable bytes of a file name written as \udcXX escapes)
    assert str(path).encode("utf-8", "backslashreplace").decode() in err, err
    assert "Traceback" not in err and "weights_only=False" not in err
    assert not out.exists()


@pytest.mark.parametrize("sets, expected", [
    (["data.source=washington"], "data.root: required"),
    (["data.source=washington", "data.root=/no/such/rgbd-dataset"],
     "data.root: root: '/no/such/rgbd-dataset' no such folder"),
    (["data.source=washington", "data.root=README.md"], "data.root: root: 'README.md' is a file, not a folder"),
    # a folder without the dataset's layout
    (["data.source=washington", "data.root=configs"],
     "data.root: root: no Washington RGB-D frames found under 'configs'"),
    (["data.source=tabletop"], "data.source"),
    (["data.root=README.md"], "data.root: 'README.md' exists and is not a folder"),
    (["data.root=[1, 2]"], "data.root: expected a folder path"),
])
def test_bad_dataset_paths_are_one_line_exit_2(sets, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    out = tmp_path / "out"
    argv = ["run", "configs/pose_estimation_quick.yaml", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert expected in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out.exists()


def test_washington_layout_errors_reach_the_cli(tmp_path, capsys, monkeypatch):
    """A dataset root with a misnamed file (strict) is refused before any work, naming the file."""
    monkeypatch.chdir(REPO)
    obj = tmp_path / "rgbd" / "apple" / "apple_1"
    obj.mkdir(parents=True)
    (obj / "apple_1_1_1_crop.png").write_bytes(b"")
    (obj / "apple_1_x_1_crop.png").write_bytes(b"")
    out = tmp_path / "out"
    assert cli.main(["run", "configs/pose_estimation_quick.yaml", "--set", "data.source=washington",
                     "--set", f"data.root={tmp_path / 'rgbd'}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "apple_1_x_1_crop.png" in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("argv_set, expected", [
    (["demos.pool_size=.inf"], "demos.pool_size"),
    (["seed=.nan"], "seed"),
    (["controller.gain=abc"], "controller.gain"),
    (["grid=5"], "grid"),
    (["camera.width_px=null"], "camera.width_px"),
    (["camera.width_px=100000"], "camera.width_px"),
    (["demos.n_demos=5"], "demos.n_demos"),
    (["demos.n_demos=[a]"], "demos.n_demos[0]"),
    (["grid.r_xy_m=[[1]]"], "grid.r_xy_m"),
    (["clusters.max_clusters=-1"], "clusters.max_clusters"),
    (["vision.weights=[1]"], "vision.weights"),
    (["seed=99999999999999999999999"], "seed"),
    (["grid.max_trials=[1,"], "not valid YAML"),
    (["grid.max_trials=*x"], "not valid YAML"),
    (["a..b=1"], "empty key"),
    (["grid.max_trials=1", "grid=2"], "conflicts"),
])
def test_bad_values_are_one_line_exit_2(argv_set, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    out = tmp_path / "out"
    argv = ["run", "configs/socket_placement_quick.yaml", "--out", str(out)]
    for s in argv_set:
        argv += ["--set", s]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("atgjax run: ") and expected in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_config_file_problems_are_one_line_exit_2(tmp_path, capsys):
    cases = {"not_utf8.yaml": b"experiment: socket_placement\nseed: \xff\n",
             "aliases.yaml": b"experiment: socket_placement\na: &x [1, 2]\nb: *x\n",
             "list.yaml": b"- experiment\n- socket_placement\n",
             "deep.yaml": b"[" * 1000 + b"]" * 1000}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        assert cli.main(["run", str(tmp_path / name), "--out", str(tmp_path / "o")]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("atgjax run: ") and name in err and len(err.strip().splitlines()) == 1, err
    (tmp_path / "dir.yaml").mkdir()
    assert cli.main(["run", str(tmp_path / "dir.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _finished_folder(out, seed: int):
    """An output folder holding finished socket-study results of the quick config with `seed`."""
    import numpy as np

    from atgjax.studies import results

    cfg = socket_config.resolve_config({**_load("socket_placement_quick.yaml"), "seed": seed})
    store = results.TrialStore(out, socket_config.config_fingerprint(cfg))
    store.add("main", results.trial_rows(1, [0, 1], np.zeros((2, 5)), [0.01, 0.02], [True, False], [1, 1]))
    return {p.name: p.read_bytes() for p in out.iterdir()}


@pytest.mark.parametrize("damage", ["other_config", "corrupt_state", "no_state", "edited_csv"])
def test_finished_results_are_never_replaced_without_overwrite(damage, tmp_path, capsys, monkeypatch):
    """Issue 18's data loss: another config (or code) into the same --out, or a corrupt resume record, used to
    delete the results CSVs silently; now the run is refused (one line naming --overwrite, exit 2, nothing
    changed) and --overwrite replaces them, saying so."""
    monkeypatch.chdir(REPO)
    out = tmp_path / "out"
    files = _finished_folder(out, seed=0 if damage != "other_config" else 7)
    if damage == "corrupt_state":
        (out / "run_state.json").write_text('{"fingerprint_sha256": ')
    elif damage == "no_state":
        (out / "run_state.json").unlink()
    elif damage == "edited_csv":
        (out / "results.csv").write_text((out / "results.csv").read_text().replace("0.01", "0.0101"))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    ran = []
    from atgjax.studies import registry

    monkeypatch.setitem(registry.STUDIES, "socket_placement",
                        dataclasses.replace(registry.STUDIES["socket_placement"], runner="test_cli:_fake_socket_run"))
    monkeypatch.setattr(sys.modules[__name__], "_RAN", ran, raising=False)
    assert cli.main(["run", "configs/socket_placement_quick.yaml", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and str(out) in err and len(err.strip().splitlines()) == 1, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before and not ran
    assert "results.csv" in files
    # --overwrite: the old results go (and the CLI says so), the run starts afresh
    assert cli.main(["run", "configs/socket_placement_quick.yaml", "--out", str(out), "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert "--overwrite: removed the earlier results" in err and "results.csv" in err
    assert ran == [0]  # the fake run found an empty store


_RAN: list = []


def _fake_socket_run(config, out_dir):
    """Stands in for the study in the CLI tests: opens the results store as the study does, records what it
    resumed, writes nothing else."""
    from atgjax.studies import results

    cfg = socket_config.resolve_config(config)
    store = results.TrialStore(out_dir, socket_config.config_fingerprint(cfg), resume=cfg["run"]["resume"])
    sys.modules[__name__]._RAN.append(store.resumed)
    return {}


def test_the_issue_example_in_a_subprocess(tmp_path):
    """`atgjax run configs/socket_placement_quick.yaml --set vision.weights=corrupt.npz --out DIR`, as a new user
    types it: one line, exit 2, and no DIR/run_state.json (the issue saw a 20-line traceback and exit 1)."""
    import subprocess

    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    out = tmp_path / "DIR"
    proc = subprocess.run([sys.executable, "-m", "atgjax.cli", "run", "configs/socket_placement_quick.yaml",
                           "--set", f"vision.weights={corrupt}", "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("atgjax run: vision.weights: ") and str(corrupt) in lines[0], lines
    assert not (out / "run_state.json").exists() and not out.exists()
