"""Datasets: the Washington RGB-D Objects loader and a synthetic MuJoCo turntable set in the same layout."""

from atgjax.data.turntable import CATEGORIES, SIZES, TurntableSpec, generate_turntable
from atgjax.data.washington import (
    KINECT_FOCAL_PX,
    VIDEO_ELEVATION_DEG,
    FrameRecord,
    WashingtonFormatError,
    WashingtonNotFoundError,
    WashingtonFrame,
    WashingtonIndex,
    crop_intrinsics,
    fill_missing_depth,
    load_frame,
    parse_name,
    scan_dataset,
)

__all__ = [
    "CATEGORIES",
    "KINECT_FOCAL_PX",
    "SIZES",
    "VIDEO_ELEVATION_DEG",
    "FrameRecord",
    "TurntableSpec",
    "WashingtonFormatError",
    "WashingtonNotFoundError",
    "WashingtonFrame",
    "WashingtonIndex",
    "crop_intrinsics",
    "fill_missing_depth",
    "generate_turntable",
    "load_frame",
    "parse_name",
    "scan_dataset",
]
