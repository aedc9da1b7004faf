"""Synthetic turntable set: the Washington layout, labels, seeding."""

import dataclasses

import numpy as np
import pytest

from atgjax.data import TurntableSpec, generate_turntable, load_frame, scan_dataset

TINY = TurntableSpec(categories=("mug", "can"), instances_per_category=1, frames_per_turn=10, label_every=5,
                     width=96, height=72, crop_margin_px=2, seed=3)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("turntable")
    manifest = generate_turntable(root, TINY)
    return root, manifest


def test_layout_labels_and_angles(tiny_set):
    root, manifest = tiny_set
    index = scan_dataset(root)
    # 2 objects x 3 videos x frames {1, 6} labelled.
    assert len(index.records) == 12 and index.objects() == ["can_1", "mug_1"]
    assert manifest["labelled_written"] == 12 and manifest["frames_written"] == 12
    phase = {o["object_id"]: o["phase_deg"] for o in manifest["objects"]}
    for rec in index.records:
        frame = load_frame(rec)
        # frame k (1-based) is at phase + 360 (k - 1) / frames_per_turn degrees.
        expected = (phase[rec.object_id][rec.video] + 36.0 * (rec.frame - 1)) % 360.0
        assert frame.angle_deg == pytest.approx(expected, abs=1e-3)
        assert frame.mask.any() and not frame.mask.all()
        assert np.all(frame.depth > 0.2) and np.all(frame.depth < 5.0)
        # the object is about distance_m = 0.6 m from the camera
        assert 0.4 < np.median(frame.depth[frame.mask]) < 0.8
        # the crop lies inside the full frame
        h, w = frame.rgb.shape[:2]
        assert 0 <= frame.loc[0] and frame.loc[0] + w <= TINY.width
        assert 0 <= frame.loc[1] and frame.loc[1] + h <= TINY.height
    # the camera looks from above: the object's top is visible, so the image changes with elevation
    assert manifest["camera"]["focal_px"] == pytest.approx(TINY.focal_px)
    assert any(not load_frame(r).depth_valid.all() for r in index.records)  # sensor holes were simulated


def test_same_seed_same_files(tiny_set, tmp_path):
    root, _ = tiny_set
    small = dataclasses.replace(TINY, categories=("mug",))
    generate_turntable(tmp_path / "a", small)
    generate_turntable(tmp_path / "b", dataclasses.replace(small, seed=4))
    for path in sorted((root / "mug" / "mug_1").iterdir()):
        a = tmp_path / "a" / "mug" / "mug_1" / path.name
        assert a.read_bytes() == path.read_bytes(), path.name
    other = tmp_path / "b" / "mug" / "mug_1"
    assert any((other / p.name).read_bytes() != p.read_bytes() for p in (root / "mug" / "mug_1").iterdir())


def test_unlabelled_frames_are_written_when_asked(tmp_path):
    spec = dataclasses.replace(TINY, categories=("ball",), frames_per_turn=6, label_every=3, write_unlabelled=True)
    manifest = generate_turntable(tmp_path, spec)
    assert manifest["frames_written"] == 18 and manifest["labelled_written"] == 6
    assert len(scan_dataset(tmp_path).records) == 6
    assert len(scan_dataset(tmp_path, labelled_only=False).records) == 18


def test_bad_spec():
    with pytest.raises(ValueError, match="categories"):
        TurntableSpec(categories=("teapot",))
    with pytest.raises(ValueError, match="frames_per_turn"):
        TurntableSpec(frames_per_turn=0)
