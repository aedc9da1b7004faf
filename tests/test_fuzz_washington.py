"""Fuzzing the Washington RGB-D loader (atgjax.data.washington: `scan_dataset` + `load_frame`) on a tiny dataset
in the official layout: every corrupted file, misnamed or misplaced file, size-mismatched depth or mask,
missing mask, wrong image mode, huge image header or bad text file ends in `WashingtonFormatError` naming the
file, or loads frames that make sense.
"""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

import _fuzz as F
from atgjax.data import WashingtonFormatError, load_frame, scan_dataset

KINDS = ("crop", "depthcrop", "maskcrop", "loc", "pose")
H, W = 6, 5


def _png(arr, mode=None) -> bytes:
    buf = io.BytesIO()
    (Image.fromarray(arr, mode) if mode else Image.fromarray(arr)).save(buf, format="PNG")
    return buf.getvalue()


def _frame_files(rng, frame: int) -> dict[str, bytes]:
    depth = np.full((H, W), 700, np.uint16)
    depth[0, 0] = 0
    mask = np.zeros((H, W), np.uint8)
    mask[1:-1, 1:-1] = 255
    return {"crop": _png(rng.integers(0, 256, (H, W, 3), dtype=np.uint8)), "depthcrop": _png(depth),
            "maskcrop": _png(mask), "loc": f"{100 + frame},{50 + frame}\n".encode(), "pose": f"{10.0 * frame}\n".encode()}


@pytest.fixture(scope="module")
def layout():
    rng = np.random.default_rng(0)
    return {(inst, frame): _frame_files(rng, frame) for inst in (1, 2) for frame in (1, 6)}


def _write(root, layout):
    for (inst, frame), files in layout.items():
        folder = root / "food_bag" / f"food_bag_{inst}"
        folder.mkdir(parents=True, exist_ok=True)
        for kind, data in files.items():
            (folder / f"food_bag_{inst}_1_{frame}_{kind}.{'txt' if kind in ('loc', 'pose') else 'png'}").write_bytes(data)


def _huge_png(width: int, height: int, mode_bits=(8, 2)) -> bytes:
    """A PNG whose header claims width x height (valid chunk CRCs, a tiny IDAT)."""
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, mode_bits[0], mode_bits[1], 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


@st.composite
def image_variant(draw, kind: str) -> bytes:
    """A well-formed PNG that is wrong for `kind` (mode, size), or a header claiming a huge image."""
    how = draw(st.sampled_from(["mode", "size", "huge", "size", "mode"]))
    h, w = (H, W) if how != "size" else draw(st.sampled_from([(H + 1, W), (H, W - 1), (1, 1), (W, H), (200, 3)]))
    if how == "huge":
        return _huge_png(*draw(st.sampled_from([(100_000, 100_000), (2 ** 31 - 1, 1), (1, 2 ** 31 - 1),
                                               (70_000, 3), (30_000, 30_000)])),
                         mode_bits=draw(st.sampled_from([(8, 2), (16, 0), (8, 0), (1, 0)])))
    mode = draw(st.sampled_from(["L", "RGB", "RGBA", "P", "1", "I;16", "I", "F", "LA"]))
    rng = np.random.default_rng(draw(st.integers(0, 100)))
    if mode in ("I;16",):
        arr = rng.integers(0, 65535, (h, w), dtype=np.uint16)
        return _png(arr)
    if mode in ("I", "F"):  # PNG holds neither 32-bit mode; Pillow opens any format whatever the extension
        arr = (rng.integers(-2 ** 31, 2 ** 31 - 1, (h, w), dtype=np.int64).astype(np.int32) if mode == "I"
               else rng.normal(size=(h, w)).astype(np.float32))
        buf = io.BytesIO()
        Image.fromarray(arr).save(buf, format="TIFF")
        return buf.getvalue()
    img = Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


TEXTS = st.sampled_from(["", "nan", "inf", "1e999", "1,2,3", "12", "a,b", "1.5,2", "-5,-7", "1e12,3",
                         "9" * 400 + ",1", "0x10,2", "  7 , 8  ", "7;8", "7\n8", "\x00\x00", "360", "-1e300",
                         "99999999999999999999,1"]) | st.text(max_size=12)


def _sane(frames) -> None:
    for fr in frames:
        h, w = fr.rgb.shape[:2]
        assert fr.rgb.shape == (h, w, 3) and fr.rgb.dtype == np.float32
        assert np.all((fr.rgb >= 0) & (fr.rgb <= 1))
        assert fr.depth.shape == fr.depth_valid.shape == fr.mask.shape == (h, w)
        assert np.all(np.isfinite(fr.depth)) and np.all(fr.depth >= 0)
        assert fr.loc.shape == (2,) and fr.loc.dtype.kind == "i"
        assert fr.angle_deg is None or np.isfinite(fr.angle_deg)


def test_fuzz_washington(tmp_path_factory, layout):
    work = tmp_path_factory.mktemp("fuzz_washington")
    loader = "Washington RGB-D layout"

    @F.FUZZ
    @given(data=st.data(), family=st.sampled_from(["bytes", "image", "image", "text", "names", "fs"]),
           kind=st.sampled_from(KINDS), inst=st.sampled_from([1, 2]), frame=st.sampled_from([1, 6]),
           strict=st.booleans(), require_mask=st.booleans(), fill=st.booleans())
    def run(data, family, kind, inst, frame, strict, require_mask, fill):
        root = F.fresh_dir(work, "rgbd")
        _write(root, layout)
        folder = root / "food_bag" / f"food_bag_{inst}"
        path = folder / f"food_bag_{inst}_1_{frame}_{kind}.{'txt' if kind in ('loc', 'pose') else 'png'}"
        named = path
        if family == "bytes":
            F.apply_bytes(path, layout[(inst, frame)][kind], data.draw(F.byte_corruption()))
        elif family == "image" and kind not in ("loc", "pose"):
            F.place(path, data.draw(image_variant(kind)))
        elif family in ("text", "image"):
            text = data.draw(TEXTS)
            raw = text.encode("utf-8") if data.draw(st.booleans()) else text.encode("utf-8") + b"\xff\xfe"
            F.place(path, raw)
        elif family == "names":
            how = data.draw(st.sampled_from(["misnamed", "wrong_folder", "non_utf8", "stray_dir", "category"]))
            if how == "misnamed":
                named = path.with_name(data.draw(st.sampled_from(
                    [f"food_bag_{inst}_x_{frame}_{kind}.png", f"food_bag_{inst}_1_{frame}_{kind}.jpg",
                     f"food_bag_{inst}_1_{frame}_crop.txt", "Thumbs.db", f"food_bag_{inst}_1_{frame}_{kind}"])))
                path.rename(named)
            elif how == "wrong_folder":
                other = root / "food_bag" / f"food_bag_{3 - inst}"
                named = other / path.name
                path.rename(named)
            elif how == "non_utf8":
                named = folder / (F.NON_UTF8 + ".png")
                named.write_bytes(b"x")
            elif how == "stray_dir":
                (folder / "subfolder").mkdir()
                named = None
            else:
                named = root / (F.NON_UTF8 + "_1")  # a category folder with a non-UTF-8 name (no frames)
                named.mkdir()
                named = None
        else:
            F.place(path, None, data.draw(st.sampled_from(["directory", "missing"])))
            if kind == "maskcrop" and not require_mask:
                named = None  # an absent mask is allowed then; a folder in its place is still refused

        def load():
            index = scan_dataset(root, strict=strict)
            return [load_frame(r, fill_depth=fill, require_mask=require_mask) for r in index.records]

        def ok(frames):
            _sane(frames)

        # a misnamed / misplaced file is named by a strict scan; a lenient one skips it, and the frame it
        # belonged to then lacks that file (named at its expected place)
        F.check_case(loader, load, WashingtonFormatError, root, ok,
                     name_in_message=(named, path) if named is not None else root)

    run()
    F.assert_counted(loader)
