"""Fuzzing the demonstration loader (atgjax.learn.load_demonstration): every corrupted folder ends in
`DemonstrationError` naming the file, or loads exactly the original demonstration (for damage that changes
nothing, e.g. a flipped byte of JSON whitespace).

Besides byte damage to `demo.json` and `keyframes.npz` (caught by the header digest and the arrays' SHA-256),
the fuzzer rewrites folders *consistently* -- it edits the header or an array and recomputes the checksums -- so
the loader's own checks (header fields and types, steps, camera, the arrays' names, shapes, dtypes and values)
are what must refuse it.
"""

from __future__ import annotations

import io
import json
import shutil

import jax
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
from atgjax.geometry import Camera
from atgjax.learn import Demonstration, DemonstrationError, load_demonstration, save_demonstration
from atgjax.learn import demonstration as D
from atgjax.utils import sha256_bytes
from test_learn_synthetic import socket_demo


def _same(a: Demonstration, b: Demonstration) -> None:
    assert (a.task, a.frame_names, a.steps, a.meta) == (b.task, b.frame_names, b.steps, b.meta)
    assert (a.camera is None) == (b.camera is None)
    if a.camera is not None:
        assert (float(a.camera.fx), a.camera.width, a.camera.height) == (float(b.camera.fx), b.camera.width,
                                                                          b.camera.height)
    la, ta = jax.tree_util.tree_flatten(a.keyframes)
    lb, tb = jax.tree_util.tree_flatten(b.keyframes)
    assert ta == tb
    for x, y in zip(la, lb):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _valid(d: Demonstration) -> None:
    """What a consistently edited folder may load as: finite where the learners read values, saveable, and
    reloading the same."""
    import tempfile
    from pathlib import Path

    kf = d.keyframes
    fv = np.asarray(kf.feature_valid)
    for name in ("feature_xyz", "feature_uv", "feature_response"):
        assert np.all(np.isfinite(np.asarray(getattr(kf, name))[fv])), name
    for name in ("frame_pos", "frame_rot", "cam_pos", "cam_rot"):
        assert np.all(np.isfinite(np.asarray(getattr(kf, name)))), name
    assert all(s.search_sigma_m >= 0 and np.isfinite(s.search_sigma_m) for s in d.steps)
    with tempfile.TemporaryDirectory() as tmp:
        _same(d, load_demonstration(save_demonstration(d, Path(tmp) / "again")))


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_demo")


@pytest.fixture(scope="module")
def original(work):
    d = socket_demo(r_xy=(0.01, 0.0), r_theta=0.1, seed=3)
    kf = d.keyframes.replace(rgb=np.full((2, 3, 4, 3), 0.5, np.float32), depth=np.ones((2, 3, 4), np.float32))
    d = Demonstration(d.task, d.frame_names, kf, d.steps, camera=Camera.from_fovy(45.0, 67, 67), meta=d.meta)
    folder = save_demonstration(d, work / "original")
    header = json.loads((folder / "demo.json").read_text())
    with np.load(folder / "keyframes.npz") as f:
        arrays = {k: f[k] for k in f.files}
    return d, (folder / "demo.json").read_bytes(), (folder / "keyframes.npz").read_bytes(), header, arrays


def _write(folder, header: dict, arrays: dict | None, npz: bytes | None = None, *, sign: bool = True) -> None:
    """A consistent folder: the npz, then demo.json with arrays_sha256 / shapes / header_sha256 recomputed."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    if npz is None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        npz = buf.getvalue()
    (folder / "keyframes.npz").write_bytes(npz)
    if sign and isinstance(header, dict):
        header = dict(header)
        header["arrays_sha256"] = sha256_bytes(npz)
        if arrays is not None:
            header["shapes"] = {k: [list(v.shape), str(v.dtype)] for k, v in arrays.items()}
        if "header_sha256" in header:
            header["header_sha256"] = D._header_digest(header)
    (folder / "demo.json").write_text(json.dumps(header))


@st.composite
def header_edit(draw, header: dict):
    h = {k: v for k, v in header.items() if k != "header_sha256"}
    h = draw(F.json_edit(h, skip=("arrays_sha256",)))
    if isinstance(h, dict) and draw(st.booleans()):  # signed (today's files) or unsigned (earlier files)
        h["header_sha256"] = ""
    return h


@st.composite
def array_edit(draw, arrays: dict):
    arrays = dict(arrays)
    key = draw(st.sampled_from(sorted(arrays)))
    v = arrays[key]
    how = draw(st.sampled_from(["dtype", "shape", "nonfinite", "huge", "drop", "extra", "empty", "flip_mask"]))
    if how == "dtype":
        arrays[key] = v.astype(draw(st.sampled_from(["float64", "int8", "uint8", "bool", "complex64", "float16",
                                                     "int64", "U3"])))
    elif how == "shape":
        arrays[key] = draw(st.sampled_from([v[None], v.reshape(-1), np.concatenate([v.reshape(-1)] * 2)]))
    elif how == "nonfinite" and v.dtype.kind == "f" and v.size:
        v = v.copy()
        v.reshape(-1)[draw(st.integers(0, v.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        arrays[key] = v
    elif how == "huge" and v.dtype.kind in "if" and v.size:
        arrays[key] = np.full_like(v, np.iinfo(v.dtype).max if v.dtype.kind == "i" else 3e38)
    elif how == "drop":
        del arrays[key]
    elif how == "extra":
        arrays[draw(st.sampled_from(["bogus", key + "2", "rgb_left"]))] = np.zeros(3, np.float32)
    elif how == "flip_mask" and v.dtype.kind == "b":
        arrays[key] = ~v
    else:
        arrays[key] = np.zeros((0,) * max(v.ndim, 1), v.dtype)
    return f"{how} {key}", arrays


def test_fuzz_demonstration(work, original):
    d0, head_raw, npz_raw, header, arrays = original
    loader = "demonstration"
    same = lambda d: _same(d0, d)  # noqa: E731

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["json_bytes", "npz_bytes", "fs", "header", "header", "arrays",
                                                   "arrays", "crafted"]), odd_name=st.booleans())
    def run(data, family, odd_name):
        folder = work / (F.NON_UTF8 if odd_name else "d")
        if folder.is_dir():
            shutil.rmtree(folder)
        elif folder.exists():
            folder.unlink()
        folder.mkdir()
        head, npz = folder / "demo.json", folder / "keyframes.npz"
        F.place(head, head_raw)
        F.place(npz, npz_raw)
        ok, named = None, folder
        if family == "json_bytes":
            F.apply_bytes(head, head_raw, data.draw(F.byte_corruption()))
            ok = same
        elif family == "npz_bytes":
            F.apply_bytes(npz, npz_raw, data.draw(F.byte_corruption()))
            ok = same
        elif family == "fs":
            kind = data.draw(st.sampled_from(["no_folder", "folder_is_file", "json_dir", "npz_dir", "no_json",
                                              "no_npz", "empty_folder"]))
            if kind in ("no_folder", "folder_is_file"):
                shutil.rmtree(folder)
                if kind == "folder_is_file":
                    folder.write_bytes(head_raw)
            elif kind == "empty_folder":
                head.unlink()
                npz.unlink()
            else:
                F.place(head if "json" in kind else npz, None, "directory" if kind.endswith("dir") else "missing")
        elif family == "header":
            _write(folder, data.draw(header_edit(header)), arrays, npz_raw)
            ok = _valid
        elif family == "arrays":
            _, edited = data.draw(array_edit(arrays))
            _write(folder, header, edited)
            ok = _valid
        else:
            kind = data.draw(st.sampled_from(["npy", "object", "deflate", "truncated_signed", "deep_json",
                                              "not_utf8"]))
            if kind == "npy":
                buf = io.BytesIO()
                np.save(buf, np.zeros(3))
                _write(folder, header, None, buf.getvalue())
            elif kind == "object":
                buf = io.BytesIO()
                np.savez(buf, **arrays, meta=np.array([{"x": 1}], dtype=object))
                _write(folder, header, None, buf.getvalue())
            elif kind == "deflate":
                buf = io.BytesIO()
                np.savez_compressed(buf, **arrays)
                b = bytearray(buf.getvalue())
                b[data.draw(st.integers(0, len(b) - 1))] ^= data.draw(st.integers(1, 255))
                _write(folder, header, None, bytes(b))
                ok = same
            elif kind == "truncated_signed":  # a truncated npz whose checksum was recomputed
                _write(folder, header, None, npz_raw[: data.draw(st.integers(0, len(npz_raw) - 1))])
            elif kind == "deep_json":
                head.write_bytes(b"[" * 100_000 + b"]" * 100_000)
            else:
                head.write_bytes(b"\xff\xfe" + head_raw)
        F.check_case(loader, lambda: load_demonstration(folder), DemonstrationError, folder, ok, name_in_message=named)

    run()
    F.assert_counted(loader)


def test_consistent_rewrite_loads(work, original):
    """The rewriting helper keeps an unedited folder loadable (so the refusals are about the edits), and a
    folder written before the header digest existed still loads."""
    d0, _, npz_raw, header, arrays = original
    folder = work / "same"
    _write(folder, header, arrays, npz_raw)
    _same(d0, load_demonstration(folder))
    old = {k: v for k, v in header.items() if k != "header_sha256"}
    _write(folder, old, arrays, npz_raw)
    _same(d0, load_demonstration(folder))
