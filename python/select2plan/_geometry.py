"""Moved to :mod:`select2plan.keypoints`; this old path re-exports its names."""

from select2plan.keypoints import Keypoints, concentric_keypoints, shortest_paths

__all__ = ["Keypoints", "concentric_keypoints", "shortest_paths"]
