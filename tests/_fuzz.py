"""Shared harness of the loader fuzz tests (tests/test_fuzz_*.py): Hypothesis settings, a per-loader case
counter, the byte-level corruptions every file gets, and `check_case`, the property every case must satisfy.

The property: the loader either raises ITS OWN error type, with a one-line message that names the file, or
returns an object that the test's `ok` callback accepts (a corruption that changed nothing that matters, e.g. a
flipped byte of a zip timestamp; for formats with a checksum `ok` demands exactly the original content). Any
other exception type fails the test, and so does a case that runs longer than `CASE_TIMEOUT_S` (a hang), or
that calls the pickle module (no loader may unpickle).

Examples per test: `ATGJAX_FUZZ_EXAMPLES` (default 200), drawn from a fixed seed (`derandomize=True`) so CI
tries the same cases every run; each test asserts that it tried at least that many.
"""

from __future__ import annotations

import collections
import contextlib
import os
import pickle
import shutil
import signal
from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

N_EXAMPLES = int(os.environ.get("ATGJAX_FUZZ_EXAMPLES", "200"))
CASE_TIMEOUT_S = 20.0
COUNTS: collections.Counter = collections.Counter()

FUZZ = settings(max_examples=N_EXAMPLES, derandomize=True, deadline=None, database=None, print_blob=True,
                suppress_health_check=list(HealthCheck))


class CaseTimeout(BaseException):
    """A loader ran longer than CASE_TIMEOUT_S on one case (a BaseException, so that no loader's `except
    Exception` can swallow it)."""


class Unpickled(BaseException):
    """A loader called the pickle module (a BaseException, for the same reason)."""


def _refuse_pickle(*args, **kwargs):
    raise Unpickled("a loader called the pickle module")


class _RefusingUnpickler:
    def __init__(self, *args, **kwargs):
        raise Unpickled("a loader created a pickle.Unpickler")


@contextlib.contextmanager
def guarded(seconds: float = CASE_TIMEOUT_S):
    """No pickle, and an alarm after `seconds` (a hang becomes a failing `CaseTimeout`)."""
    saved = pickle.load, pickle.loads, pickle.Unpickler

    def on_alarm(signum, frame):
        raise CaseTimeout(f"a loader case ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    pickle.load, pickle.loads, pickle.Unpickler = _refuse_pickle, _refuse_pickle, _RefusingUnpickler
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        pickle.load, pickle.loads, pickle.Unpickler = saved


def names_file(message: str, path) -> bool:
    """The message names `path` (as str(), or as its repr without the quotes)."""
    s = os.fspath(path)
    return s in message or repr(s)[1:-1] in message


def check_case(loader: str, call, error_type, path, ok=None, *, name_in_message=None):
    """Run `call()` under `guarded`; it must raise `error_type` (message naming `name_in_message` -- a path or a
    tuple of acceptable paths -- default `path`, on one line) or return a value `ok` accepts. Returns the value,
    or None when it raised."""
    COUNTS[loader] += 1
    try:
        with guarded():
            value = call()
    except error_type as exc:
        msg = str(exc)
        want = path if name_in_message is None else name_in_message
        wants = want if isinstance(want, tuple) else (want,)
        assert any(names_file(msg, w) for w in wants), \
            f"{loader}: the error does not name {' or '.join(repr(os.fspath(w)) for w in wants)}: {msg!r}"
        assert "\n" not in msg, f"{loader}: the error is not one line: {msg!r}"
        assert "Traceback" not in msg, msg
        return None
    assert ok is not None, f"{loader}: a corrupt input loaded without error ({os.fspath(path)!r})"
    ok(value)
    return value


def assert_counted(loader: str, at_least: int = N_EXAMPLES) -> None:
    assert COUNTS[loader] >= at_least, f"{loader}: only {COUNTS[loader]} cases tried, expected >= {at_least}"


# ------------------------------------------------------------------------------ byte-level corruptions
BYTE_KINDS = ("truncate", "flip", "empty", "garbage", "append", "directory", "missing")


@st.composite
def byte_corruption(draw, kinds=BYTE_KINDS):
    """A (kind, params) pair; `apply_bytes` turns it into the corrupted file."""
    kind = draw(st.sampled_from(kinds))
    if kind == "truncate":
        return kind, {"fraction": draw(st.floats(0.0, 1.0, exclude_max=True))}
    if kind == "flip":
        n = draw(st.integers(1, 4))
        return kind, {"at": draw(st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=n, max_size=n)),
                      "xor": draw(st.lists(st.integers(1, 255), min_size=n, max_size=n))}
    if kind in ("garbage", "append"):
        return kind, {"bytes": draw(st.binary(min_size=1, max_size=64))}
    return kind, {}


def corrupt_bytes(data: bytes, kind: str, params: dict) -> bytes | None:
    """The corrupted content (None for "directory" / "missing", which are not contents)."""
    if kind == "truncate":
        return data[: int(params["fraction"] * len(data))]
    if kind == "flip":
        out = bytearray(data)
        for at, x in zip(params["at"], params["xor"]):
            out[int(at * len(out))] ^= x
        return bytes(out)
    if kind == "empty":
        return b""
    if kind == "garbage":
        return params["bytes"]
    if kind == "append":
        return data + params["bytes"]
    return None


def place(path: Path, content: bytes | None, kind: str = "") -> Path:
    """Put `content` at `path` (replacing what is there); "directory" puts a folder there, "missing" nothing."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "directory":
        path.mkdir()
        (path / "inside").write_bytes(b"x")
    elif kind != "missing":
        path.write_bytes(content if content is not None else b"")
    return path


def apply_bytes(path: Path, data: bytes, corruption) -> Path:
    kind, params = corruption
    return place(path, corrupt_bytes(data, kind, params), kind)


def fresh_dir(root: Path, name: str) -> Path:
    """An empty folder `root/name` (emptied if it exists)."""
    d = Path(root) / name
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    return d


# a non-UTF-8 file name (valid on Linux: any bytes but '/' and NUL), as Python spells it (surrogate escapes)
NON_UTF8 = os.fsdecode(b"caf\xe9-\xff")


# JSON values of every type, including the awkward ones (NaN, huge, negative, nested)
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70) | st.sampled_from([-1, 0, 1, 2, 3, 99, 1.0, 0.5])
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6)


def json_paths(obj, prefix=()):
    """Every (path, value) in a JSON tree."""
    yield prefix, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from json_paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from json_paths(v, prefix + (i,))


@st.composite
def json_edit(draw, tree, skip=()):
    """A copy of a JSON tree with one node replaced by a JSON value of any type, deleted, or given a sibling
    (paths starting with a key in `skip` are left alone)."""
    import json

    t = json.loads(json.dumps(tree))
    paths = [p for p, _ in json_paths(t) if not (p and p[0] in skip)]
    path = draw(st.sampled_from(paths))
    how = draw(st.sampled_from(["replace", "replace", "delete", "extra"]))
    if not path:
        return draw(JSON_VALUES) if how == "replace" else t
    parent = t
    for k in path[:-1]:
        parent = parent[k]
    if how == "replace":
        parent[path[-1]] = draw(JSON_VALUES)
    elif how == "delete":
        del parent[path[-1]]
    elif isinstance(parent, dict):
        parent[draw(st.text(min_size=1, max_size=6))] = draw(JSON_VALUES)
    else:
        parent.append(draw(JSON_VALUES))
    return t


def _report_counts() -> None:
    """With ATGJAX_FUZZ_REPORT=FILE, write the cases tried per loader there as JSON when the run ends."""
    import json

    target = os.environ.get("ATGJAX_FUZZ_REPORT")
    if target and COUNTS:
        Path(target).write_text(json.dumps({"examples_per_test": N_EXAMPLES, "cases": dict(sorted(COUNTS.items()))},
                                           indent=2) + "\n")


import atexit  # noqa: E402

atexit.register(_report_counts)
