"""Fuzzing the ATG file loader (atgjax.graph.io.load_atg): every corrupted file ends in `ATGFileError` naming
the file, or (for a change that alters nothing that matters) loads exactly the original graph.

Besides random byte damage (caught by the header digest and the per-array SHA-256), the fuzzer rewrites files
*consistently*: it edits the JSON header or an array and recomputes every checksum, as a buggy writer or a
deliberate edit would, so the loader's own sense checks (record fields and types, aspect / action schemas,
node ids, a_VV pairs, leftover arrays) are what must refuse it.
"""

from __future__ import annotations

import io
import json
import math
import zipfile

import jax
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
from atgjax.graph import io as gio
from atgjax.utils import sha256_bytes
from test_graph_io import _same, _sample_atg


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_atg")


@pytest.fixture(scope="module")
def original(work):
    g = _sample_atg()
    path = gio.save_atg(g, work / "original.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    header = json.loads(arrays["__header__"].tobytes())
    return g, path.read_bytes(), header, arrays


def _signed(header: dict, arrays: dict, *, resign_arrays: bool = True) -> bytes:
    """An .npz with `header` and `arrays`, every checksum recomputed (a consistent rewrite)."""
    arrays = {k: v for k, v in arrays.items() if k not in ("__header__", "__digest__")}
    if resign_arrays and isinstance(header.get("arrays"), dict):
        header = {**header, "arrays": {k: {"sha256": sha256_bytes(np.ascontiguousarray(v).tobytes()),
                                           "dtype": v.dtype.str, "shape": list(v.shape)} for k, v in arrays.items()}}
    hb = json.dumps(header, sort_keys=True).encode("utf-8")
    buf = io.BytesIO()
    np.savez(buf, **arrays, __header__=np.frombuffer(hb, np.uint8),
             __digest__=np.frombuffer(sha256_bytes(hb).encode(), np.uint8))
    return buf.getvalue()


@st.composite
def header_edit(draw, header: dict):
    """The header with one node of its JSON tree replaced, deleted, or given a sibling (the large 'arrays'
    spec left alone half the time, so the rest is edited as often)."""
    return draw(F.json_edit(header, skip=("arrays",) if draw(st.booleans()) else ()))


@st.composite
def array_edit(draw, arrays: dict):
    """A copy of the arrays with one changed: dtype, shape, NaN/inf, huge values, dropped, duplicated or new."""
    arrays = {k: v for k, v in arrays.items() if not k.startswith("__")}
    key = draw(st.sampled_from(sorted(arrays)))
    v = arrays[key]
    how = draw(st.sampled_from(["dtype", "shape", "nonfinite", "huge", "drop", "extra", "ids", "empty"]))
    if how == "dtype":
        arrays[key] = v.astype(draw(st.sampled_from(["float64", "int8", "uint8", "bool", "complex64", "float16",
                                                     "int64", "U3"])))
    elif how == "shape":
        arrays[key] = draw(st.sampled_from([v[None], v.reshape(-1), np.concatenate([v.reshape(-1)] * 2)]))
    elif how == "nonfinite" and v.dtype.kind == "f" and v.size:
        v = v.copy()
        v.reshape(-1)[draw(st.integers(0, v.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        arrays[key] = v
    elif how == "huge" and v.size:
        arrays[key] = np.full_like(v, np.iinfo(v.dtype).max if v.dtype.kind in "iu" else 1e38 if v.dtype.kind == "f"
                                   else True)
    elif how == "drop":
        del arrays[key]
    elif how == "extra":
        arrays[draw(st.sampled_from([key + "x", "n99.thumbnail", "e0.action.extra", "n0.aspect.bogus", "z"]))] = \
            np.zeros(3, np.float32)
    elif how == "ids" and v.dtype.kind == "i" and v.size:
        arrays[key] = np.full_like(v, draw(st.sampled_from([-2, 5000, -(2 ** 31)])))
    elif how == "empty":
        arrays[key] = np.zeros((0,) * max(v.ndim, 1), v.dtype)
    else:
        arrays[key] = v[..., :0] if v.ndim else v[None]
    return f"{how} {key}", arrays


def _huge_member(arrays: dict, key: str, dim: int) -> bytes:
    """An npz whose member `key` has a .npy header claiming shape (dim, dim), the ATG header agreeing."""
    import struct

    descr = "<f4"
    hdr = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': ({dim}, {dim}), }}"
    hdr += " " * ((64 - (10 + len(hdr) + 1) % 64) % 64) + "\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode() + b"\0" * 64
    header = json.loads(arrays["__header__"].tobytes())
    header["arrays"][key] = {"sha256": "0" * 64, "dtype": descr, "shape": [dim, dim]}
    hb = json.dumps(header, sort_keys=True).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for k, v in arrays.items():
            if k == key:
                zf.writestr(k + ".npy", npy)
                continue
            b = io.BytesIO()
            np.save(b, np.frombuffer(hb, np.uint8) if k == "__header__" else
                    np.frombuffer(sha256_bytes(hb).encode(), np.uint8) if k == "__digest__" else v)
            zf.writestr(k + ".npy", b.getvalue())
    return buf.getvalue()


@st.composite
def crafted(draw, arrays: dict, raw: bytes):
    kind = draw(st.sampled_from(["npy_not_npz", "object_member", "huge_member", "deflate_flip", "header_dtype",
                                 "digest_garbage", "header_not_utf8", "header_deep"]))
    if kind == "npy_not_npz":
        b = io.BytesIO()
        np.save(b, np.zeros(4))
        return kind, b.getvalue()
    if kind == "object_member":
        b = io.BytesIO()
        np.savez(b, **{k: v for k, v in arrays.items()}, extra=np.array([object()], dtype=object))
        return kind, b.getvalue()
    if kind == "huge_member":
        key = draw(st.sampled_from(sorted(k for k in arrays if not k.startswith("__"))))
        return kind, _huge_member(arrays, key, draw(st.sampled_from([2 ** 31, 2 ** 40, 10 ** 12])))
    if kind == "deflate_flip":
        b = io.BytesIO()
        np.savez_compressed(b, **arrays)
        data = bytearray(b.getvalue())
        data[draw(st.integers(0, len(data) - 1))] ^= draw(st.integers(1, 255))
        return kind, bytes(data)
    if kind == "header_dtype":
        b = io.BytesIO()
        np.savez(b, **{**arrays, "__header__": arrays["__header__"].astype(np.float32)})
        return kind, b.getvalue()
    if kind == "digest_garbage":
        b = io.BytesIO()
        np.savez(b, **{**arrays, "__digest__": np.frombuffer(draw(st.binary(min_size=0, max_size=70)), np.uint8)})
        return kind, b.getvalue()
    if kind == "header_not_utf8":
        hb = b"\xff\xfe" + arrays["__header__"].tobytes()
    else:
        hb = b"[" * 100_000 + b"]" * 100_000  # deep nesting: RecursionError inside json
    b = io.BytesIO()
    np.savez(b, **{**arrays, "__header__": np.frombuffer(hb, np.uint8),
                   "__digest__": np.frombuffer(sha256_bytes(hb).encode(), np.uint8)})
    return kind, b.getvalue()


def _valid_graph(g) -> None:
    """What a consistently edited file may load as: a graph whose aspects the library's own host-boundary
    constructor accepts (`Aspect.from_arrays`: shapes, dtypes, id ranges, finite values), whose device form and
    aspect bank can be built, that the saver accepts, and that reloads the same."""
    import tempfile
    from pathlib import Path

    from atgjax.aspects import Aspect

    for n in g.nodes:
        a = n.aspect
        if a is not None:
            Aspect.from_arrays(np.asarray(a.ids), np.asarray(a.response), np.asarray(a.xyz), np.asarray(a.valid),
                               level=np.asarray(a.level), frames_xyz=np.asarray(a.frames_xyz),
                               frames_valid=np.asarray(a.frames_valid),
                               force=np.asarray(a.force) if bool(a.force_valid) else None,
                               proprio=np.asarray(a.proprio), proprio_valid=np.asarray(a.proprio_valid))
    for e in g.edges:
        assert math.isfinite(e.cost) and e.cost > 0
        for leaf in jax.tree.leaves(e.action):
            leaf = np.asarray(leaf)
            assert leaf.dtype.kind != "f" or np.all(np.isfinite(leaf))
    g.freeze()
    if any(n.aspect is not None for n in g.nodes):
        g.bank()
    with tempfile.TemporaryDirectory() as d:
        again = gio.load_atg(gio.save_atg(g, Path(d) / "again.npz"))
    _same(g, again)


def test_fuzz_atg(work, original):
    g0, raw, header, arrays = original
    loader = "ATG file"

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["bytes", "header", "header", "arrays", "arrays", "crafted"]),
           odd_name=st.booleans(), weights_check=st.booleans())
    def run(data, family, odd_name, weights_check):
        path = work / ((F.NON_UTF8 if odd_name else "g") + ".atg.npz")
        if family == "bytes":
            F.apply_bytes(path, raw, data.draw(F.byte_corruption()))
            ok = lambda g: _same(g0, g)  # noqa: E731 (checksummed: a change that loads changed nothing)
        elif family == "header":
            F.place(path, _signed(data.draw(header_edit(header)), arrays, resign_arrays=False))
            ok = _valid_graph
        elif family == "arrays":
            _, edited = data.draw(array_edit(arrays))
            F.place(path, _signed(header, edited))
            ok = _valid_graph  # e.g. a mask set all True, or float64 for float32, is still a graph
        else:
            kind, content = data.draw(crafted(arrays, raw))
            F.place(path, content)
            ok = (lambda g: _same(g0, g)) if kind == "deflate_flip" else None
        expected = g0.metadata["weights"]["sha256"] if weights_check else None
        F.check_case(loader, lambda: gio.load_atg(path, expected_weights=expected), gio.ATGFileError, path, ok)

    run()
    F.assert_counted(loader)


def test_fuzzed_edits_that_load_are_real_graphs(work, original):
    """The consistent-rewrite helper itself keeps a file loadable (so the refusals are about the edits)."""
    g0, _, header, arrays = original
    path = F.place(work / "same.npz", _signed(header, arrays))
    _same(g0, gio.load_atg(path))
