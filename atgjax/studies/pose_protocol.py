"""The instance pose estimation protocol of ICRA'17 §IV-A (Table I), as pure functions.

- Frames of the 30° and 60° videos (1 and 4) are the memorized aspects; the 45° frames (video 2) are the
  observations. Only labelled frames (every 5th, with a turntable angle) take part.
- The estimate for an observation is the turntable angle of its MAP aspect.
- The error is the absolute angular difference wrapped to [0°, 180°]; median and mean are reported over
  every labelled test frame, overall and per object.

Everything here is NumPy on the host; scores come from whatever matcher the study runs.
"""

from __future__ import annotations

import numpy as np

TRAIN_VIDEOS = (1, 4)  # 30° and 60° elevation
TEST_VIDEOS = (2,)  # 45° elevation


def angular_error_deg(estimate_deg, true_deg) -> np.ndarray:
    """|estimate - true| on the circle, in [0, 180] degrees (359° vs 1° is 2°).

    Args:
      estimate_deg, true_deg: broadcastable arrays of angles in degrees (any range).

    Returns:
      float64 array of wrapped absolute differences.
    """
    d = np.mod(np.asarray(estimate_deg, np.float64) - np.asarray(true_deg, np.float64), 360.0)
    return np.minimum(d, 360.0 - d)


def split_train_test(records, *, train_videos=TRAIN_VIDEOS, test_videos=TEST_VIDEOS):
    """Split labelled `FrameRecord`s into (train, test) lists by video, keeping their order.

    Raises:
      ValueError: a record is unlabelled, or one side is empty.
    """
    train, test = [], []
    for r in records:
        if not r.labelled:
            raise ValueError(f"records: {r.name} has no turntable angle (only labelled frames take part)")
        if r.video in train_videos:
            train.append(r)
        elif r.video in test_videos:
            test.append(r)
    if not train or not test:
        raise ValueError(f"records: need frames of videos {train_videos} (memory) and {test_videos} (test); "
                         f"got {len(train)} memory and {len(test)} test frames")
    return train, test


def map_estimates(scores, memory_angle_deg, memory_valid=None):
    """MAP aspect and its angle for every observation.

    Args:
      scores: (T, A) log posterior (or any score, higher = better) of each observation against each aspect.
      memory_angle_deg: (A,) the aspects' turntable angles, degrees.
      memory_valid: (A,) bool, aspects that may be chosen (e.g. same object); None = all. May also be
        (T, A) for a per-observation restriction.

    Returns:
      (index (T,) int of the MAP aspect, angle (T,) degrees). Ties go to the lowest index.
    """
    s = np.asarray(scores, np.float64)
    if s.ndim != 2 or s.shape[1] != np.shape(memory_angle_deg)[0]:
        raise ValueError(f"scores: expected shape (T, {np.shape(memory_angle_deg)[0]}), got {s.shape}")
    if memory_valid is not None:
        s = np.where(np.broadcast_to(memory_valid, s.shape), s, -np.inf)
    s = np.where(np.isnan(s), -np.inf, s)
    idx = np.argmax(s, axis=1)
    return idx, np.asarray(memory_angle_deg, np.float64)[idx]


def summarize_errors(errors_deg, object_ids) -> dict:
    """Median and mean error overall and per object.

    Args:
      errors_deg: (T,) wrapped errors in degrees.
      object_ids: (T,) object id of each test frame.

    Returns:
      {"median_deg", "mean_deg", "n", "per_object": {object_id: {"median_deg", "mean_deg", "n"}}}.
    """
    e = np.asarray(errors_deg, np.float64)
    ids = np.asarray(object_ids)
    if e.ndim != 1 or ids.shape != e.shape:
        raise ValueError(f"errors_deg/object_ids: expected two (T,) arrays, got {e.shape} and {ids.shape}")

    def stats(x):
        return {"median_deg": float(np.median(x)) if len(x) else float("nan"),
                "mean_deg": float(np.mean(x)) if len(x) else float("nan"), "n": int(len(x))}

    out = stats(e)
    out["per_object"] = {str(o): stats(e[ids == o]) for o in sorted(set(ids.tolist()))}
    return out


def nearest_memory_targets(query_angle_deg, query_object, memory_angle_deg, memory_object):
    """For each query, the memory index of the same object with the closest angle (the "correct" aspect).

    Used to fit the likelihood on training views: the held-out view's correct aspect is the nearest-angle
    frame of the same object at the other training elevation.

    Returns:
      (Q,) int index into the memory; -1 where the object has no memory frame.
    """
    qa = np.asarray(query_angle_deg, np.float64)
    ma = np.asarray(memory_angle_deg, np.float64)
    qo, mo = np.asarray(query_object), np.asarray(memory_object)
    err = angular_error_deg(qa[:, None], ma[None, :])
    err = np.where(qo[:, None] == mo[None, :], err, np.inf)
    idx = np.argmin(err, axis=1)
    return np.where(np.isfinite(err[np.arange(len(qa)), idx]), idx, -1)


def chance_errors(test_angle_deg, test_object, memory_angle_deg, memory_object, seed: int, draws: int = 100):
    """Chance baseline: the angle of a uniformly random memory frame of the same object.

    Returns:
      (T,) mean error over `draws` random picks per test frame (its expectation is about 90°).
    """
    rng = np.random.default_rng(seed)
    ta, ma = np.asarray(test_angle_deg, np.float64), np.asarray(memory_angle_deg, np.float64)
    to, mo = np.asarray(test_object), np.asarray(memory_object)
    out = np.empty(len(ta))
    for i in range(len(ta)):
        pool = ma[mo == to[i]]
        if len(pool) == 0:
            pool = ma
        out[i] = angular_error_deg(rng.choice(pool, size=draws), ta[i]).mean()
    return out
