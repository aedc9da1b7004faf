"""Geometry: camera model, depth <-> points, SE(3) helpers, RANSAC plane, Euclidean clusters, masks."""

from atgjax.geometry import se3
from atgjax.geometry.camera import Camera, depth_to_points, project_points
from atgjax.geometry.clusters import connected_components, euclidean_clusters
from atgjax.geometry.masks import Segmentation, cluster_masks, dilate, segment_objects
from atgjax.geometry.ransac import ransac_plane

__all__ = [
    "Camera",
    "Segmentation",
    "cluster_masks",
    "connected_components",
    "depth_to_points",
    "dilate",
    "euclidean_clusters",
    "project_points",
    "ransac_plane",
    "se3",
    "segment_objects",
]
