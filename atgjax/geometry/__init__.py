"""Geometry: camera model, depth <-> points, SE(3) helpers, RANSAC plane, Euclidean clusters, masks."""

from atgjax.geometry import se3
from atgjax.geometry.camera import Camera, depth_to_points, project_points

__all__ = ["Camera", "depth_to_points", "project_points", "se3"]
