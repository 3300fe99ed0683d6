"""select2plan: training-free robot planning with off-the-shelf VLMs (Select2Plan).

The public API. ``import select2plan`` loads only numpy and the native core: heavy optional
back-ends (torch, transformers, ultralytics, segment-anything, google-genai, qdrant-client,
ai2thor) and OpenCV are imported lazily by the components that need them.
"""

from select2plan._core import (
    DifferentialDrive,
    MemoryIndex,
    PathTracker,
    Unicycle,
    __version__,
    floor_clearance,
    geodesic_distance,
    mmr,
)
from select2plan.keypoints import Keypoints, concentric_keypoints

__all__ = [
    "DifferentialDrive",
    "Keypoints",
    "MemoryIndex",
    "PathTracker",
    "Unicycle",
    "__version__",
    "concentric_keypoints",
    "floor_clearance",
    "geodesic_distance",
    "mmr",
]
