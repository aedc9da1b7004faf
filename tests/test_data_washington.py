"""Washington RGB-D loader on a tiny fixture written by the test in the official layout."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from atgjax.data import WashingtonFormatError, fill_missing_depth, load_frame, parse_name, scan_dataset


def _write_frame(folder: Path, stem: str, rgb, depth_mm, mask, loc, angle):
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(folder / f"{stem}_crop.png")
    Image.fromarray(depth_mm.astype(np.uint16)).save(folder / f"{stem}_depthcrop.png")
    Image.fromarray(mask).save(folder / f"{stem}_maskcrop.png")
    (folder / f"{stem}_loc.txt").write_text(f"{loc[0]},{loc[1]}\n")
    if angle is not None:
        (folder / f"{stem}_pose.txt").write_text(f"{angle}\n")


def _make_dataset(root: Path) -> dict:
    """Category with an underscore (as the real 'food_bag'), two instances, videos 1/2/4, frames 1 and 6 labelled,
    frame 2 unlabelled, and frame 11 of video 2 whose pose file is missing."""
    rng = np.random.default_rng(0)
    truth = {}
    for inst in (1, 2):
        folder = root / "food_bag" / f"food_bag_{inst}"
        for video in (1, 2, 4):
            for frame, angle in ((1, 10.0 * inst + video), (2, None), (6, 100.0 + video), (11, 200.0)):
                if video == 2 and frame == 11:
                    angle = None  # the missing pose file
                h, w = 6 + inst, 5
                rgb = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
                depth = np.full((h, w), 700 + 10 * video, np.int64)
                depth[:, 0] = 650
                depth[2, 2] = 0  # a hole inside: nearest valid pixels are all 700 + 10*video
                depth[0:2, 0:2] = 0  # a hole in the corner: nearest valid are (0,2)/(1,2) or (2,0)/(2,1)
                mask = np.zeros((h, w), np.uint8)
                mask[1:-1, 1:-1] = 255
                stem = f"food_bag_{inst}_{video}_{frame}"
                _write_frame(folder, stem, rgb, depth, mask, (100 + inst, 50 + video), angle)
                truth[stem] = (rgb, depth, mask, angle)
    return truth


@pytest.fixture()
def dataset(tmp_path):
    root = tmp_path / "rgbd-dataset"
    return root, _make_dataset(root)


def test_parse_name_with_underscored_category():
    assert parse_name("food_bag_3_4_121_depthcrop.png") == {
        "category": "food_bag", "instance": 3, "video": 4, "frame": 121, "kind": "depthcrop"}
    for bad in ("apple_1_x_1_crop.png", "apple_1_1_crop.png", "apple_1_1_1_crop.txt", "apple_1_1_1_pose.png"):
        with pytest.raises(WashingtonFormatError, match="file name"):
            parse_name(bad)


def test_scan_finds_labelled_frames_and_reports_the_rest(dataset):
    root, truth = dataset
    index = scan_dataset(root)
    names = [r.name for r in index.records]
    # 2 instances x 3 videos x frames {1, 6, 11}, minus video 2 frame 11 (pose file missing) = 16.
    assert len(names) == 16
    assert "food_bag_1_2_11" not in names and "food_bag_1_1_11" in names
    assert not any(r.frame == 2 for r in index.records)  # unlabelled frames are left out
    assert any("food_bag_1_2_11" in s and "unlabelled" in s for s in index.skipped)
    assert index.objects() == ["food_bag_1", "food_bag_2"]
    assert {r.elevation_deg for r in index.records} == {30.0, 45.0, 60.0}
    # only video 2 and one object
    index2 = scan_dataset(root, videos=(2,), objects=["food_bag_2"])
    assert [r.name for r in index2.records] == ["food_bag_2_2_1", "food_bag_2_2_6"]
    # everything, labelled or not
    assert len(scan_dataset(root, labelled_only=False).records) == 24


def test_load_frame_values_and_depth_filling(dataset):
    root, truth = dataset
    index = scan_dataset(root, objects=["food_bag_2"], videos=(4,))
    rec = index.records[0]
    frame = load_frame(rec)
    rgb, depth, mask, angle = truth[rec.name]
    np.testing.assert_allclose(frame.rgb, rgb / 255.0, atol=1e-6)
    assert frame.rgb.dtype == np.float32 and frame.depth.dtype == np.float32
    assert frame.angle_deg == pytest.approx(angle)
    np.testing.assert_array_equal(frame.loc, [102, 54])
    np.testing.assert_array_equal(frame.mask, mask > 0)
    np.testing.assert_array_equal(frame.depth_valid, depth > 0)
    # interior hole (2, 2): its 4-neighbours are all 740 mm -> 0.74 m.
    assert frame.depth[2, 2] == pytest.approx(0.740)
    # corner hole: (0,0) is nearest to (0,2)=0.74 and (2,0)=0.65 at the same distance 2 -> either; (1,0) is
    # nearest to (2,0) at distance 1 -> 0.65; (0,1) nearest to (0,2) at distance 1 -> 0.74.
    assert frame.depth[1, 0] == pytest.approx(0.650)
    assert frame.depth[0, 1] == pytest.approx(0.740)
    assert frame.depth[0, 0] in (pytest.approx(0.740), pytest.approx(0.650))
    assert np.all(frame.depth > 0)
    raw = load_frame(rec, fill_depth=False)
    assert raw.depth[2, 2] == 0.0 and raw.depth[3, 3] == pytest.approx(0.740)


def test_fill_missing_depth_matches_brute_force():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 1.5, size=(9, 11)).astype(np.float32)
    valid = rng.uniform(size=depth.shape) > 0.6
    filled = fill_missing_depth(depth, valid)
    vi, vj = np.nonzero(valid)
    for i in range(9):
        for j in range(11):
            d2 = (vi - i) ** 2 + (vj - j) ** 2
            nearest = d2 == d2.min()
            assert np.any(np.isclose(filled[i, j], depth[vi[nearest], vj[nearest]])), (i, j)
    assert np.all(fill_missing_depth(depth, np.zeros_like(valid)) == 0)


def test_malformed_names_raise_or_are_skipped(dataset):
    root, _ = dataset
    bad = root / "food_bag" / "food_bag_1" / "food_bag_1_x_6_crop.png"
    bad.write_bytes(b"")
    with pytest.raises(WashingtonFormatError, match="food_bag_1_x_6_crop.png"):
        scan_dataset(root)
    index = scan_dataset(root, strict=False)
    assert len(index.records) == 16 and any("food_bag_1_x_6_crop.png" in s for s in index.skipped)


def test_file_in_wrong_object_folder(dataset):
    root, _ = dataset
    src = root / "food_bag" / "food_bag_1" / "food_bag_1_1_1_loc.txt"
    src.rename(root / "food_bag" / "food_bag_2" / "food_bag_1_1_1_loc.txt")
    with pytest.raises(WashingtonFormatError, match="sits in food_bag/food_bag_2"):
        scan_dataset(root)


def test_missing_crop_of_labelled_frame(dataset):
    root, _ = dataset
    (root / "food_bag" / "food_bag_2" / "food_bag_2_4_6_crop.png").unlink()
    with pytest.raises(WashingtonFormatError, match="food_bag_2_4_6_crop.png"):
        scan_dataset(root)


@pytest.mark.parametrize(
    "kind,content,match",
    [
        ("crop.png", b"not a png at all", "cannot read the rgb image"),
        ("depthcrop.png", "8bit", "must be 16-bit"),
        ("maskcrop.png", b"\x89PNG\r\n\x1a\n garbage", "cannot read the mask image"),
        ("pose.txt", b"about ninety\n", "turntable angle"),
        ("loc.txt", b"12\n", "crop location"),
    ],
)
def test_unreadable_files_give_clear_errors(dataset, kind, content, match):
    root, _ = dataset
    path = root / "food_bag" / "food_bag_1" / f"food_bag_1_1_6_{kind}"
    if content == "8bit":
        Image.fromarray(np.full((7, 5), 70, np.uint8)).save(path)
    else:
        path.write_bytes(content)
    rec = next(r for r in scan_dataset(root).records if r.name == "food_bag_1_1_6")
    with pytest.raises(WashingtonFormatError, match=match) as err:
        load_frame(rec)
    assert str(path) in str(err.value)


def test_missing_root():
    with pytest.raises(FileNotFoundError, match="root"):
        scan_dataset("/nonexistent/rgbd-dataset")


@pytest.mark.parametrize("kind,what", [("depthcrop", "depth"), ("maskcrop", "mask")])
def test_depth_or_mask_of_another_size_than_the_rgb_crop(dataset, kind, what):
    root, truth = dataset
    path = root / "food_bag" / "food_bag_1" / f"food_bag_1_1_6_{kind}.png"
    rgb = truth["food_bag_1_1_6"][0]  # 7 x 5 (rows x columns)
    wrong = np.full((rgb.shape[0] + 1, rgb.shape[1]), 700 if kind == "depthcrop" else 255,
                    np.uint16 if kind == "depthcrop" else np.uint8)
    Image.fromarray(wrong).save(path)
    rec = next(r for r in scan_dataset(root).records if r.name == "food_bag_1_1_6")
    with pytest.raises(WashingtonFormatError) as err:
        load_frame(rec)
    msg = str(err.value)
    # names the file, its size, and the RGB crop it disagrees with (width x height)
    assert msg.startswith(f"{path}: {what} is 5x8 but the RGB crop ") and "food_bag_1_1_6_crop.png is 5x7" in msg
    assert "\n" not in msg


def test_missing_mask_is_an_error_unless_not_required(dataset):
    root, truth = dataset
    path = root / "food_bag" / "food_bag_2" / "food_bag_2_1_6_maskcrop.png"
    path.unlink()
    rec = next(r for r in scan_dataset(root).records if r.name == "food_bag_2_1_6")
    with pytest.raises(WashingtonFormatError, match="food_bag_2_1_6: .* is missing") as err:
        load_frame(rec)
    assert str(path) in str(err.value)
    frame = load_frame(rec, require_mask=False)  # the whole crop counts as object
    assert frame.mask.shape == truth["food_bag_2_1_6"][0].shape[:2] and frame.mask.all()
    path.mkdir()  # a folder where the mask should be
    rec = next(r for r in scan_dataset(root).records if r.name == "food_bag_2_1_6")
    with pytest.raises(WashingtonFormatError) as err:
        load_frame(rec)
    assert str(path) in str(err.value)
