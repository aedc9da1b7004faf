"""Fuzzing the weights loaders (atgjax.vision.weights): atgjax's own .npz / .safetensors, torchvision state dicts
in .npz / .safetensors / .pth, CaffeNet .npz. Every corrupted file must end in `WeightsError` naming the file.

The loaders check every tensor against the architecture's shape table; to keep ~1,200 cases within seconds the
table is replaced by a tiny one here (`TINY`, different per architecture as the real ones are), so the files are
a few hundred bytes. Reading, key mapping, layouts, dtype / NaN / checksum / metadata checks are the real code.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zipfile

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import _fuzz as F
from atgjax.vision import weights as W
from atgjax.vision.alexnet import CONV_LAYERS, FC_LAYERS

# HWIO conv / (in, out) fc shapes, one table per architecture (they differ, as the real ones do)
TINY = {
    "caffenet": {"conv1": (2, 2, 3, 4), "conv2": (2, 2, 2, 5), "conv3": (1, 1, 5, 3), "conv4": (1, 1, 3, 3),
                 "conv5": (1, 1, 3, 2), "fc6": (2, 3), "fc7": (3, 3), "fc8": (3, 2)},
    "torchvision": {"conv1": (3, 3, 3, 2), "conv2": (1, 1, 2, 3), "conv3": (1, 1, 3, 4), "conv4": (1, 1, 4, 2),
                    "conv5": (2, 2, 2, 2), "fc6": (8, 3), "fc7": (3, 3), "fc8": (3, 4)},
}
FORMATS = ("own.npz", "own.safetensors", "torchvision.npz", "torchvision.safetensors", "torchvision.pth",
           "caffenet.npz")


@pytest.fixture(scope="module", autouse=True)
def tiny_shapes():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(W, "_expected_shapes", lambda arch: {
            layer: {"w": shape, "b": (shape[-1],)} for layer, shape in TINY[arch].items()})
        yield


def _params(arch: str, with_fc: bool, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    layers = CONV_LAYERS + (FC_LAYERS if with_fc else ())
    return {layer: {"w": rng.normal(size=TINY[arch][layer]).astype(np.float32),
                    "b": rng.normal(size=TINY[arch][layer][-1:]).astype(np.float32)} for layer in layers}


def _foreign_tensors(params: dict, arch: str) -> dict[str, np.ndarray]:
    """The same parameters under torchvision's or CaffeNet's key names and layouts (OIHW, (out, in))."""
    names = {v: k for k, v in W.TORCHVISION_KEYS.items()} if arch == "torchvision" else {l: l for l in params}
    out = {}
    for layer, d in params.items():
        w = d["w"].transpose(3, 2, 0, 1) if layer in CONV_LAYERS else d["w"].T
        out[f"{names[layer]}.weight"] = np.ascontiguousarray(w)
        out[f"{names[layer]}.bias"] = d["b"]
    return out


def _npz_bytes(arrays: dict, compress: bool = False) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    return buf.getvalue()


def _safetensors_bytes(arrays: dict, metadata=None) -> bytes:
    from safetensors.numpy import save

    return save({k: np.ascontiguousarray(v) for k, v in arrays.items()}, metadata=metadata)


def _pth_bytes(obj) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _torch_state(arrays: dict):
    import torch

    return {k: torch.from_numpy(np.array(v)) for k, v in arrays.items()}


def _npy_member(descr: str, shape: tuple, body: bytes) -> bytes:
    """A .npy file whose header claims `descr` / `shape` (whatever the body holds)."""
    header = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape!r}, }}"
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1") + body


def _zip_of(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _safetensors_raw(header: dict, data: bytes, header_len: int | None = None) -> bytes:
    hb = json.dumps(header).encode()
    return struct.pack("<Q", len(hb) if header_len is None else header_len) + hb + data


class Case:
    """One format's valid file and how to load it."""

    def __init__(self, fmt: str, with_fc: bool):
        self.fmt = fmt
        kind, self.suffix = fmt.split(".")
        self.own = kind == "own"
        self.arch = "torchvision" if kind == "torchvision" else "caffenet"
        if self.own:
            self.arch = "torchvision" if with_fc else "caffenet"  # exercise both archs in the own format
        self.params = _params(self.arch, with_fc)
        self.tensors = _foreign_tensors(self.params, self.arch) if not self.own else None

    def valid_bytes(self, tmp) -> bytes:
        if self.own:
            p = W.save_params(tmp / f"valid.{self.suffix}", self.params, self.arch, trained=True, note="fuzz",
                              provenance={"method": "fuzz"})
            return p.read_bytes()
        if self.suffix == "npz":
            return _npz_bytes(self.tensors)
        if self.suffix == "safetensors":
            return _safetensors_bytes(self.tensors)
        return _pth_bytes(_torch_state(self.tensors))

    def load(self, path, entry: int):
        """Entry 0: resolve_weights (what the studies call); 1: the format's own loader."""
        if entry == 0:
            params, _ = W.resolve_weights(path, self.arch, include_fc=True)
            return params
        if self.own:
            return W.load_params(path)[0]
        if self.arch == "torchvision":
            return W.load_torchvision_alexnet(path)
        return W.load_caffenet(path)

    def same(self, params) -> None:
        assert set(params) == set(self.params)
        for layer, d in self.params.items():
            for k, v in d.items():
                np.testing.assert_array_equal(np.asarray(params[layer][k]), v)

    def sane(self, params) -> None:
        """Formats without a checksum (foreign .safetensors / .pth): a flipped value byte is undetectable, but
        what loads must still be complete, correctly shaped and finite."""
        assert set(params) == set(self.params)
        for layer, d in self.params.items():
            for k, v in d.items():
                got = np.asarray(params[layer][k])
                assert got.shape == v.shape and got.dtype == np.float32 and np.all(np.isfinite(got))


# --------------------------------------------------------------------------------- content corruptions
@st.composite
def content_corruption(draw, case: Case):
    """A rewritten file (a well-formed container) whose content is wrong; returns (label, bytes)."""
    arrays = dict(case.tensors) if not case.own else {
        f"{layer}/{k}": v for layer, d in case.params.items() for k, v in d.items()}
    keys = sorted(arrays)
    meta = None
    if case.own:
        meta = {"format": W.FORMAT_NAME, "version": W.FORMAT_VERSION, "arch": case.arch, "trained": True,
                "sha256": W.params_sha256(case.params), "note": "fuzz", "provenance": {"method": "fuzz"}}
    what = draw(st.sampled_from(["drop", "extra", "rename", "dtype", "shape", "nonfinite", "swap_arch"]
                                + (["meta"] * 4 if case.own else [])))
    key = draw(st.sampled_from(keys))
    label = f"{what} {key}"
    if what == "drop":
        del arrays[key]
        if case.own:  # keep the checksum consistent with what is left, so the key check itself must refuse
            meta["sha256"] = "0" * 64
    elif what == "extra":
        arrays[draw(st.sampled_from(["extra", key + "x", "features.99.weight", "conv9.bias", "conv1/q"]))] = \
            np.zeros(2, np.float32)
    elif what == "rename":
        arrays[key.replace("weight", "wieght").replace("/w", "/W").replace("bias", "b1as").replace("/b", "/B")] = \
            arrays.pop(key)
    elif what == "dtype":
        dt = draw(st.sampled_from(["int32", "int8", "uint8", "bool", "complex64", "int64"]))
        arrays[key] = arrays[key].astype(dt)
    elif what == "shape":
        v = arrays[key]
        how = draw(st.sampled_from(["add_dim", "drop_dim", "grow", "empty"]))
        if how == "add_dim":
            arrays[key] = v[None]
        elif how == "drop_dim":
            arrays[key] = v.reshape(-1) if v.ndim > 1 else v[:0]
        elif how == "grow":
            arrays[key] = np.concatenate([v, v[:1]], axis=0)
        else:
            arrays[key] = np.zeros((0,) + v.shape[1:], v.dtype)
        label += f" {how}"
    elif what == "nonfinite":
        v = arrays[key].copy()
        v.reshape(-1)[draw(st.integers(0, v.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        arrays[key] = v
    elif what == "swap_arch":  # the other architecture's tensors under this one's names
        other = _params("caffenet" if case.arch == "torchvision" else "torchvision", "fc6" in case.params)
        arrays = _foreign_tensors(other, case.arch) if not case.own else {
            f"{layer}/{k}": v for layer, d in other.items() for k, v in d.items()}
        if case.own:
            meta["sha256"] = W.params_sha256(other)
    elif what == "meta":
        field = draw(st.sampled_from(["version", "format", "arch", "trained", "sha256", "provenance", "whole"]))
        bad = {
            "version": st.sampled_from([0, 2, 99, -1, 1.5, True, None, "x", [1], "2", ""]),
            "format": st.sampled_from(["atgjax-alexnet2", "", None, 7]),
            "arch": st.sampled_from(["alexnet", "", None, 3, ["caffenet"]]),
            "trained": st.sampled_from(["yes", "no", "True", 1, 0, None, [], "1"]),
            "sha256": st.sampled_from(["", "0" * 64, None, 5, "ab" * 31]),
            "provenance": st.sampled_from(["not json {", "[1, 2]", "3", [1], 5, "null"]),
            "whole": st.sampled_from(["list", "number", "string", "badjson", "badutf8", "missing"]),
        }[field]
        value = draw(bad)
        label = f"meta {field}={value!r}"
        if field == "whole":
            meta = {"__whole__": value}
        elif value is None and field != "provenance":
            meta.pop(field)
        else:
            meta[field] = value
    return label, _write_own(arrays, meta, case.suffix) if case.own else _write_foreign(arrays, case.suffix)


def _write_foreign(arrays: dict, suffix: str) -> bytes:
    if suffix == "npz":
        return _npz_bytes(arrays)
    if suffix == "safetensors":
        return _safetensors_bytes(arrays)
    return _pth_bytes(_torch_state(arrays))


def _write_own(arrays: dict, meta: dict, suffix: str) -> bytes:
    whole = meta.get("__whole__")
    if suffix == "npz":
        raw = {"list": b"[1, 2]", "number": b"3", "string": b'"x"', "badjson": b"{\"format\": ",
               "badutf8": b"\xff\xfe{}"}.get(whole) if whole else json.dumps(meta).encode()
        if whole != "missing":
            arrays = {**arrays, W._META_KEY: np.frombuffer(raw, np.uint8)}
        return _npz_bytes(arrays)

    def text(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        return json.dumps(v) if isinstance(v, (dict, list)) else str(v)

    if whole:  # safetensors metadata is a flat string -> string map; the library refuses anything else
        md = None if whole == "missing" else {"format": W.FORMAT_NAME, "version": "1", "arch": "x" + whole}
    else:
        md = {k: text(v) for k, v in meta.items()}
    return _safetensors_bytes(arrays, md)


# -------------------------------------------------------------------------------- crafted containers
@st.composite
def crafted_container(draw, case: Case):
    """Files whose container itself is malformed in ways a random flip rarely finds."""
    kinds = {"npz": ["huge_shape", "short_body", "object_array", "npy_not_npz", "deflate_flip", "bad_descr",
                     "fortran_huge", "nested_zip"],
             "safetensors": ["st_huge_shape", "st_offsets_past_end", "st_header_len_huge", "st_header_not_json",
                             "st_overlap", "st_bad_dtype", "st_header_list"],
             "pth": ["pth_not_dict", "pth_nested", "pth_int_tensor", "pth_non_str_key", "pth_evil",
                     "pth_evil_legacy", "pth_complex", "pth_sparse", "pth_list"]}[case.suffix]
    kind = draw(st.sampled_from(kinds))
    key = draw(st.sampled_from(sorted(case.tensors or {f"{l}/{k}": 0 for l in case.params for k in "wb"})))
    meta = ({W._META_KEY + ".npy": _npy_member("|u1", (2,), b"{}")} if case.own else {})
    if kind == "huge_shape":
        dim = draw(st.sampled_from([2 ** 31, 2 ** 40, 10 ** 12, 2 ** 62]))
        return kind, _zip_of({**meta, key + ".npy": _npy_member("<f4", (dim, dim), b"\0" * 16)})
    if kind == "short_body":
        return kind, _zip_of({**meta, key + ".npy": _npy_member("<f4", (4, 4), b"\0" * draw(st.integers(0, 63)))})
    if kind == "object_array":
        return kind, _npz_bytes_pickled(key)
    if kind == "npy_not_npz":
        buf = io.BytesIO()
        np.save(buf, np.zeros(3, np.float32))
        return kind, buf.getvalue()
    if kind == "deflate_flip":
        data = bytearray(_npz_bytes(case.tensors or {"conv1/w": np.ones(64, np.float32)}, compress=True))
        i = draw(st.integers(40, len(data) - 30))
        data[i] ^= draw(st.integers(1, 255))
        return kind, bytes(data)
    if kind == "bad_descr":
        descr = draw(st.sampled_from(["<f99", "O", "|V0", "<U0", "xyz", "<c32"]))
        return kind, _zip_of({**meta, key + ".npy": _npy_member(descr, (2,), b"\0" * 16)})
    if kind == "fortran_huge":
        return kind, _zip_of({**meta, key + ".npy": _npy_member("<f8", (2 ** 33,), b"")})
    if kind == "nested_zip":
        return kind, _zip_of({key + ".npy": _zip_of({"x.npy": b"\0"})})
    if kind == "st_huge_shape":
        dim = draw(st.sampled_from([2 ** 31, 2 ** 40, 2 ** 62]))
        return kind, _safetensors_raw({key: {"dtype": "F32", "shape": [dim, dim], "data_offsets": [0, 16]}},
                                      b"\0" * 16)
    if kind == "st_offsets_past_end":
        return kind, _safetensors_raw({key: {"dtype": "F32", "shape": [4], "data_offsets": [0, 10 ** 9]}},
                                      b"\0" * 16)
    if kind == "st_header_len_huge":
        return kind, _safetensors_raw({key: {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]}},
                                      b"\0" * 16, header_len=draw(st.sampled_from([2 ** 63, 2 ** 40, 10 ** 6])))
    if kind == "st_header_not_json":
        hb = draw(st.binary(min_size=1, max_size=40))
        return kind, struct.pack("<Q", len(hb)) + hb + b"\0" * 8
    if kind == "st_overlap":
        return kind, _safetensors_raw({key: {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]},
                                       key + "2": {"dtype": "F32", "shape": [4], "data_offsets": [8, 24]}},
                                      b"\0" * 24)
    if kind == "st_bad_dtype":
        return kind, _safetensors_raw({key: {"dtype": draw(st.sampled_from(["X99", "BF16", "F8_E4M3", ""])),
                                             "shape": [4], "data_offsets": [0, 8]}}, b"\0" * 8)
    if kind == "st_header_list":
        return kind, _safetensors_raw([1, 2], b"")  # type: ignore[arg-type]
    import torch

    if kind == "pth_not_dict":
        return kind, _pth_bytes(torch.zeros(3))
    if kind == "pth_nested":
        return kind, _pth_bytes({"state_dict": _torch_state(case.tensors)})
    if kind == "pth_int_tensor":
        state = _torch_state(case.tensors)
        state[key] = state[key].to(torch.int32)
        return kind, _pth_bytes(state)
    if kind == "pth_non_str_key":
        state = _torch_state(case.tensors)
        state[7] = state.pop(key)
        return kind, _pth_bytes(state)
    if kind == "pth_evil":
        return kind, _pth_bytes({key: _Evil()})
    if kind == "pth_evil_legacy":
        import pickle

        return kind, pickle.dumps({key: _Evil()}, protocol=2)
    if kind == "pth_complex":
        state = _torch_state(case.tensors)
        state[key] = state[key].to(torch.complex64)
        return kind, _pth_bytes(state)
    if kind == "pth_sparse":
        state = _torch_state(case.tensors)
        state[key] = state[key].reshape(-1).to_sparse()
        return kind, _pth_bytes(state)
    return kind, _pth_bytes([state for state in [_torch_state(case.tensors)]])


EVIL_MARKER = {"path": None}


class _Evil:
    """Unpickling this would create a file: the loader must never get that far."""

    def __reduce__(self):
        return (open, (EVIL_MARKER["path"], "w"))


def _npz_bytes_pickled(key: str) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{key: np.array([{"a": 1}], dtype=object)})
    return buf.getvalue()


# ------------------------------------------------------------------------------------------- the tests
@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_weights")
    EVIL_MARKER["path"] = str(d / "EVIL_RAN")
    return d


@pytest.mark.parametrize("fmt", FORMATS)
def test_fuzz_weights(fmt, work):
    loader = f"weights {fmt}"
    if fmt.endswith(".pth"):
        import torch  # noqa: F401  (make setup-dev installs it: missing, this fails instead of skipping)
    cases = {fc: Case(fmt, fc) for fc in (False, True)}
    valid = {fc: c.valid_bytes(work) for fc, c in cases.items()}

    @F.FUZZ
    @given(data=st.data(), with_fc=st.booleans(), entry=st.integers(0, 1), odd_name=st.booleans(),
           family=st.sampled_from(["bytes", "bytes", "content", "crafted"]))
    def run(data, with_fc, entry, odd_name, family):
        case = cases[with_fc]
        name = (F.NON_UTF8 if odd_name else "w") + "." + case.suffix
        path = work / name
        ok = None
        if family == "bytes":
            corruption = data.draw(F.byte_corruption())
            F.apply_bytes(path, valid[with_fc], corruption)
            checked = case.own or case.suffix == "npz"  # sha256 / zip CRC: any change that loads changed nothing
            ok = case.same if checked else case.sane
        elif family == "content":
            _, content = data.draw(content_corruption(case))
            F.place(path, content)
        else:
            kind, content = data.draw(crafted_container(case))
            F.place(path, content)
            ok = case.same if kind == "deflate_flip" else None  # a flip in a zip header field may change nothing
        F.check_case(loader, lambda: case.load(path, entry), W.WeightsError, path, ok)
        assert not os.path.exists(EVIL_MARKER["path"]), "a pickled object was executed"

    run()
    F.assert_counted(loader)


def test_valid_tiny_files_load(work):
    """The fuzzed formats load their uncorrupted files exactly (so the refusals above are about corruption)."""
    for fmt in FORMATS:
        for fc in (False, True):
            case = Case(fmt, fc)
            for name in ("ok." + case.suffix, F.NON_UTF8 + "." + case.suffix):
                path = F.place(work / name, case.valid_bytes(work))
                for entry in (0, 1):
                    case.same(case.load(path, entry))
