"""Crash-safe writes (issue 18): every results, weights, ATG and demonstration file is written through
`atgjax.utils.io.atomic_write_bytes` (temp file + fsync + rename + folder fsync). A writer killed at any moment
leaves the previous file (or folder) intact and loadable, and files keep the mode a plain write gives them.

Two kinds of test: a crash injected at every fsync of every writer (in-process, deterministic: the writer stops
exactly there, as a kill would stop it), and real SIGKILLs of writer subprocesses.
"""

from __future__ import annotations

import ast
import hashlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from atgjax.utils import io as aio

REPO = Path(__file__).resolve().parents[1]


class Crash(BaseException):
    """Stands in for the process dying at that instant (a BaseException, like KeyboardInterrupt)."""


def crash_at_fsync(monkeypatch, k: int) -> list:
    """Make the k-th os.fsync (1-based) of the writer raise `Crash`; returns the call log."""
    calls = []
    real = os.fsync

    def fsync(fd):
        calls.append(fd)
        if len(calls) == k:
            raise Crash(f"crash at fsync {k}")
        return real(fd)

    monkeypatch.setattr(aio.os, "fsync", fsync)
    return calls


# ------------------------------------------------------------------ the writers and their loaders
_NP_PARAMS = r"""
def np_params(seed):
    import numpy as np
    from atgjax.vision import weights as W
    rng = np.random.default_rng(seed)
    shapes = W._expected_shapes("caffenet")
    return {layer: {k: rng.normal(size=shapes[layer][k]).astype(np.float32) for k in ("w", "b")}
            for layer in ("conv1", "conv2", "conv3", "conv4", "conv5")}
"""
exec(_NP_PARAMS)  # noqa: S102 (defines np_params here; the subprocess below runs the same text)


def _weights(seed: int):
    return np_params(seed)  # noqa: F821 (real CaffeNet conv shapes, 9 MB)


def _weights_sha(path):
    from atgjax.vision import weights as W

    return W.load_params(path)[1]["sha256"]


def _write_weights(path, version: int):
    from atgjax.vision import weights as W

    return W.save_params(path, PARAMS[version], "caffenet", trained=False, note=f"v{version}")


def _atg(version: int):
    from test_graph_io import _sample_atg

    g = _sample_atg()
    g.name = f"v{version}"
    return g


def _demo(version: int):
    from test_learn_synthetic import socket_demo

    return socket_demo(seed=version)


def _rows(version: int):
    from atgjax.studies import results as R

    return R.trial_rows(1, [version], np.zeros((1, 5)), [0.001 * (version + 1)], [True], [1])


PARAMS: dict = {}


@pytest.fixture(scope="module")
def params():
    PARAMS.update({0: _weights(0), 1: _weights(1)})
    return PARAMS


def _state(kind: str, target: Path):
    """What a reader sees now: a comparable summary of the file / folder, or raises when it is unusable."""
    if kind == "weights":
        return _weights_sha(target)
    if kind == "atg":
        from atgjax.graph import load_atg

        return load_atg(target).name
    if kind == "demo":
        from atgjax.learn import load_demonstration

        return load_demonstration(target).meta["seed"]
    from atgjax.studies import results as R

    store = R.TrialStore(target, {"fp": 1})
    return tuple(r["trial"] for r in store.get("main"))


def _write(kind: str, target: Path, version: int):
    if kind == "weights":
        return _write_weights(target, version)
    if kind == "atg":
        from atgjax.graph import save_atg

        return save_atg(_atg(version), target)
    if kind == "demo":
        from atgjax.learn import save_demonstration

        return save_demonstration(_demo(version), target)
    from atgjax.studies import results as R

    R.TrialStore(target, {"fp": 1}).add("main", _rows(version))


def _expected(kind: str, version: int):
    if kind == "weights":
        from atgjax.vision import weights as W

        return W.params_sha256({k: {n: np.asarray(v, np.float32) for n, v in d.items()} for k, d in PARAMS[version].items()})
    if kind == "atg":
        return f"v{version}"
    if kind == "demo":
        return version
    return (0,) if version == 0 else (0, 1)  # results accumulate: the second write adds trial 1


# fsyncs per write: file + folder per atomic file; the demonstration writes 2 files; the results store 1 on
# opening (its record) and 3 per chunk (record with the pending checksum, CSV, record)
FSYNCS = {"weights": 2, "atg": 2, "demo": 4, "results": 8}
# after which fsync the new version is committed (its rename happened): the last file's, or the CSV's
COMMITTED_FROM = {"weights": 2, "atg": 2, "demo": 4, "results": 6}


@pytest.mark.parametrize("kind", ["weights", "atg", "demo", "results"])
def test_a_crash_at_any_fsync_leaves_the_previous_version(kind, tmp_path, monkeypatch, params):
    name = {"weights": "w.npz", "atg": "g.atg.npz", "demo": "demo", "results": "out"}[kind]
    for k in range(1, FSYNCS[kind] + 1):
        target = tmp_path / f"{k}" / name
        _write(kind, target, 0)
        assert _state(kind, target) == _expected(kind, 0)
        with monkeypatch.context() as mp:
            calls = crash_at_fsync(mp, k)
            with pytest.raises(Crash):
                _write(kind, target, 1)
            assert len(calls) == k
        # the reader sees exactly the previous version, or (once the new one's rename happened) the new one
        want = _expected(kind, 1 if k >= COMMITTED_FROM[kind] else 0)
        assert _state(kind, target) == want, (kind, k)
        # and a new write after the crash works (no stale lock, temp file or half-committed state in the way)
        _write(kind, target, 1)
        assert _state(kind, target) == _expected(kind, 1)
    # every fsync point of the writer was tried: one more fsync than counted would mean an untested window
    with monkeypatch.context() as mp:
        calls = crash_at_fsync(mp, 10 ** 6)
        _write(kind, tmp_path / "count" / name, 0)
        assert len(calls) == FSYNCS[kind]


def test_crash_leaves_no_temp_file_and_keeps_modes(tmp_path, monkeypatch):
    old = os.umask(0o027)
    try:
        fresh = aio.atomic_write_bytes(tmp_path / "fresh.bin", b"x")
        assert (fresh.stat().st_mode & 0o777) == 0o640  # 0666 less the umask, as open() gives, not 0600
        kept = tmp_path / "kept.bin"
        kept.write_bytes(b"old")
        kept.chmod(0o604)
        aio.atomic_write_bytes(kept, b"new")
        assert (kept.stat().st_mode & 0o777) == 0o604 and kept.read_bytes() == b"new"  # an existing file's mode
        with monkeypatch.context() as mp:
            crash_at_fsync(mp, 1)
            with pytest.raises(Crash):
                aio.atomic_write_bytes(kept, b"newer")
        assert kept.read_bytes() == b"new"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["fresh.bin", "kept.bin"]  # the temp file went
    finally:
        os.umask(old)


def test_results_csvs_are_readable_by_others(tmp_path):
    """The issue saw results files come out -rw------- (the temp file's mode)."""
    from atgjax.studies import results as R

    old = os.umask(0o022)
    try:
        R.TrialStore(tmp_path, {"fp": 1}).add("main", _rows(0))
        for name in ("results.csv", "run_state.json"):
            assert ((tmp_path / name).stat().st_mode & 0o777) == 0o644, name
    finally:
        os.umask(old)


# ------------------------------------------------------------------------------------ real SIGKILLs
_CHILD_LOOP = r"""
import hashlib, os, sys
from atgjax.utils.io import atomic_write_bytes
path, size = sys.argv[1], int(sys.argv[2])
i = 0
while True:
    payload = hashlib.sha256(str(i).encode()).digest() * (size // 32)
    atomic_write_bytes(path, payload + hashlib.sha256(payload).digest())
    if i == 0:
        print("first", flush=True)
    i += 1
"""


def _intact(data: bytes, size: int) -> bool:
    payload, tail = data[:-32], data[-32:]
    return len(payload) == size // 32 * 32 and hashlib.sha256(payload).digest() == tail


def test_sigkill_during_large_writes_never_leaves_a_partial_file(tmp_path):
    """A writer rewriting a 16 MB file in a loop, killed at seeded random moments (mostly inside a write)."""
    size = 16 << 20
    rng = random.Random(18)
    for trial in range(3):
        path = tmp_path / f"big{trial}.bin"
        child = subprocess.Popen([sys.executable, "-c", _CHILD_LOOP, str(path), str(size)], stdout=subprocess.PIPE,
                                 cwd=REPO, env={**os.environ, "JAX_PLATFORMS": "cpu"})
        assert child.stdout.readline().strip() == b"first"
        time.sleep(rng.uniform(0.02, 0.4))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        assert _intact(path.read_bytes(), size), trial
        leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(f".big{trial}.bin.")]
        assert len(leftovers) <= 1  # at most the temp file of the write that was killed


_CHILD_WEIGHTS = _NP_PARAMS + r"""
import os, sys, time
from atgjax.utils import io as aio
from atgjax.vision import save_params
path = sys.argv[1]
save_params(path, np_params(0), "caffenet", trained=False, note="v0")
new = np_params(1)
real = os.fsync
def fsync(fd):  # the new file is fully written to its temp name: be killed before the rename
    print("writing", flush=True)
    time.sleep(120)
aio.os.fsync = fsync
save_params(path, new, "caffenet", trained=False, note="v1")
print("finished", flush=True)
"""


def test_sigkill_of_the_weights_writer_keeps_the_previous_file(tmp_path, params):
    path = tmp_path / "weights.npz"
    child = subprocess.Popen([sys.executable, "-c", _CHILD_WEIGHTS, str(path)], stdout=subprocess.PIPE, cwd=REPO,
                             env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert child.stdout.readline().strip() == b"writing"
    temp = [p for p in tmp_path.iterdir() if p.name.startswith(".weights.npz.")]
    assert len(temp) == 1 and temp[0].stat().st_size > 8 << 20  # killed with the whole new file in its temp
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    assert _weights_sha(path) == _expected("weights", 0)


# -------------------------------------------------------------------- every writer goes through it
# (module, function) pairs allowed to write files directly: the atomic helper itself.
_ALLOWED = {("atgjax/utils/io.py", "atomic_write_bytes"), ("atgjax/utils/io.py", "_fsync_dir")}
_WRITE_METHODS = {"write_text", "write_bytes", "savez", "savez_compressed", "save", "savefig", "tofile", "dump",
                  "to_csv", "imwrite", "save_file"}


def _direct_writes(source: str, rel: str) -> list[str]:
    found = []
    tree = ast.parse(source)
    skip = {id(n) for func in ast.walk(tree) if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef))
            and (rel, func.name) in _ALLOWED for n in ast.walk(func)}
    for func in [tree]:
        for node in ast.walk(func):
            if not isinstance(node, ast.Call) or id(node) in skip:
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name == "open" and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) \
                    and any(c in str(node.args[1].value) for c in "wax+"):
                found.append(f"{rel}:{node.lineno} open(..., {node.args[1].value!r})")
            elif name in _WRITE_METHODS:
                first = node.args[0] if node.args else None
                # writing into an in-memory buffer (then handed to the atomic helper) is fine
                if isinstance(first, ast.Name) and first.id in ("buf", "b", "bio", "buffer"):
                    continue
                if isinstance(first, ast.Constant) and first.value == "<bytes>":  # imageio: encode to bytes
                    continue
                if name == "save" and isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                        and f.value.id in ("np", "numpy", "torch"):
                    found.append(f"{rel}:{node.lineno} {f.value.id}.save")
                elif name != "save":
                    found.append(f"{rel}:{node.lineno} .{name}(...)")
            elif name in ("replace", "rename") and isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) \
                    and f.value.id == "os":
                found.append(f"{rel}:{node.lineno} os.{name}")
    return found


def test_every_writer_in_the_package_uses_the_atomic_helper():
    offenders = []
    for path in sorted((REPO / "atgjax").rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        offenders += _direct_writes(path.read_text(encoding="utf-8"), rel)
    assert not offenders, "direct file writes (use atgjax.utils.io.atomic_write_*):\n" + "\n".join(offenders)


def test_the_writer_scan_finds_direct_writes():
    """The scan above can fail: it flags each kind of direct write it looks for."""
    src = ("import numpy as np, os\n"
           "def f(p):\n"
           "    open(p, 'w').write('x')\n"
           "    p.write_text('x')\n"
           "    np.savez(p, a=1)\n"
           "    np.save(p, 1)\n"
           "    os.replace(p, p)\n"
           "    np.savez(buf, a=1)\n")
    assert len(_direct_writes(src, "x.py")) == 5


def test_text_with_undecodable_file_names_is_written(tmp_path):
    """A report naming a weights file whose name is not UTF-8 used to fail at the very end of a run."""
    name = os.fsdecode(b"caf\xe9.npz")
    path = aio.atomic_write_text(tmp_path / "report.md", f"weights: {name}\n")
    assert path.read_text(encoding="utf-8") == "weights: caf\\udce9.npz\n"
