"""Convert a CaffeNet `.caffemodel` into the `.npz` that `load_caffenet` reads.

    python -m atgjax.vision.caffe_convert bvlc_reference_caffenet.caffemodel caffenet.npz

A `.caffemodel` is a binary protobuf `NetParameter`. This reads its wire format directly (no Caffe, no
generated `caffe_pb2`, no protobuf package needed): only the fields below, everything else is skipped.

    NetParameter:      layer = 100 (LayerParameter, current)   layers = 2 (V1LayerParameter, old files)
    LayerParameter:    name = 1 (string)   blobs = 7 (BlobProto)
    V1LayerParameter:  name = 4 (string)   blobs = 6 (BlobProto)
    BlobProto:         num = 1, channels = 2, height = 3, width = 4 (legacy 4-D shape)
                       data = 5 (packed float)   shape = 7 (BlobShape: dim = 1, packed int64)

Blob 0 of a layer is its weights (conv: (out, in/groups, kh, kw); InnerProduct: (out, in)), blob 1 its biases.
The output has keys `<layer>.weight` / `<layer>.bias` in those Caffe layouts for conv1..conv5 and fc6..fc8.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from atgjax.utils.io import atomic_savez

LAYERS = ("conv1", "conv2", "conv3", "conv4", "conv5", "fc6", "fc7", "fc8")


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise ValueError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


def _fields(buf: memoryview):
    """Yield (field_number, wire_type, value) with value an int (varint/fixed) or a memoryview (bytes)."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = int.from_bytes(buf[pos:pos + 8], "little"), pos + 8
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > len(buf):
                raise ValueError("truncated length-delimited field")
            value, pos = buf[pos:pos + length], pos + length
        elif wire == 5:
            value, pos = int.from_bytes(buf[pos:pos + 4], "little"), pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        if pos > len(buf):
            raise ValueError("truncated field")
        yield field, wire, value


def _blob(buf: memoryview) -> np.ndarray:
    legacy = {1: 1, 2: 1, 3: 1, 4: 1}
    have_legacy = False
    dims: list[int] = []
    chunks: list[np.ndarray] = []
    for field, wire, value in _fields(buf):
        if field in legacy and wire == 0:
            legacy[field], have_legacy = value, True
        elif field == 5 and wire == 2:  # packed floats
            chunks.append(np.frombuffer(bytes(value), "<f4"))
        elif field == 5 and wire == 5:  # one unpacked float
            chunks.append(np.array([value], np.uint32).view("<f4"))
        elif field == 7 and wire == 2:
            for f2, w2, v2 in _fields(value):
                if f2 == 1 and w2 == 2:
                    sub, pos = memoryview(bytes(v2)), 0
                    while pos < len(sub):
                        d, pos = _varint(sub, pos)
                        dims.append(d)
                elif f2 == 1 and w2 == 0:
                    dims.append(v2)
    data = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros((0,), np.float32)
    shape = tuple(dims) if dims else (tuple(legacy[k] for k in (1, 2, 3, 4)) if have_legacy else (data.size,))
    if int(np.prod(shape)) != data.size:
        raise ValueError(f"blob has {data.size} values but shape {shape}")
    return data.reshape(shape)


def read_caffemodel(path) -> dict[str, list[np.ndarray]]:
    """{layer name: [blob arrays]} for every layer of a `.caffemodel` that has blobs."""
    raw = memoryview(Path(path).read_bytes())
    layers: dict[str, list[np.ndarray]] = {}
    try:
        for field, wire, value in _fields(raw):
            if wire != 2 or field not in (100, 2):
                continue
            name_field, blob_field = (1, 7) if field == 100 else (4, 6)
            name, blobs = None, []
            for f2, w2, v2 in _fields(value):
                if f2 == name_field and w2 == 2:
                    name = bytes(v2).decode("utf-8")
                elif f2 == blob_field and w2 == 2:
                    blobs.append(_blob(v2))
            if name is not None and blobs:
                layers[name] = blobs
    except ValueError as e:
        raise ValueError(f"{path}: not a readable .caffemodel: {e}") from None
    return layers


def convert_caffemodel(src, dst) -> Path:
    """Write CaffeNet's conv1..fc8 weights from `src` (.caffemodel) to `dst` (.npz) in Caffe layouts.

    The fc layers are copied when present (a conv-only file is fine for conv features).

    Raises:
      ValueError: a conv layer is missing, or a layer has no bias blob.
    """
    layers = read_caffemodel(src)
    arrays = {}
    for name in LAYERS:
        if name.startswith("fc") and name not in layers:
            continue
        if name not in layers or len(layers[name]) < 2:
            raise ValueError(f"{src}: layer {name!r} missing or without weights and bias; found {sorted(layers)}")
        weight, bias = layers[name][0], layers[name][1]
        if name.startswith("fc"):
            weight = weight.reshape(weight.shape[-2], weight.shape[-1])  # legacy (1, 1, out, in) -> (out, in)
        arrays[f"{name}.weight"] = weight
        arrays[f"{name}.bias"] = bias.reshape(-1)
    return atomic_savez(dst, arrays)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m atgjax.vision.caffe_convert IN.caffemodel OUT.npz", file=sys.stderr)
        return 2
    out = convert_caffemodel(argv[0], argv[1])
    print(f"wrote {out}; load it with atgjax.vision.load_caffenet or pass it as the 'weights' config key")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
