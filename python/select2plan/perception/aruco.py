"""Robot localisation from an ArUco marker on top of the robot (OpenCV, no weights: the offline
default).

Convention: the marker is stuck flat on the robot with its printed "up" side (the edge from
corner 0 to corner 1 in OpenCV's order, the top edge of ``cv2.aruco.generateImageMarker``'s
output) pointing to the robot's front. The robot's forward direction in the image is then the
direction from the marker's centre toward the midpoint of that edge.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan.perception._common import (
    RobotDetection,
    RobotNotFound,
    as_bgr_image,
    cv2_module,
)


def marker_pose(corners: npt.ArrayLike) -> tuple[float, float, float]:
    """Centre and heading of one marker from its 4 corners (OpenCV order, [4, 2] pixels).

    The centre is the intersection of the diagonals (the image of the square's centre, exact
    under perspective), the heading ``atan2(dy, dx)`` (y down) from the centre toward the
    midpoint of the top edge (corners 0 -> 1).
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.size != 8:
        raise ValueError(f"corners: expected 4 (x, y) corners, got shape {c.shape}")
    c = c.reshape(4, 2)
    if not np.isfinite(c).all():
        raise ValueError("corners: must be finite")
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) > 1e-9:
        t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
        centre = p + t * r
    else:  # degenerate quadrilateral: fall back to the corner mean
        centre = c.mean(axis=0)
    top = (c[0] + c[1]) / 2.0
    heading = math.atan2(top[1] - centre[1], top[0] - centre[0])
    return float(centre[0]), float(centre[1]), heading


class ArucoLocator:
    """Find the robot as the ArUco marker it carries (see the module docstring for "forward").

    ``dictionary`` is an OpenCV predefined dictionary name such as ``"DICT_4X4_50"``;
    ``marker_id`` restricts the search to one id (otherwise the largest marker in view wins).
    Corners are refined to sub-pixel accuracy.
    """

    def __init__(self, dictionary: str = "DICT_4X4_50", marker_id: int | None = None) -> None:
        cv2 = cv2_module()
        if not isinstance(dictionary, str) or not dictionary.startswith("DICT_") or not hasattr(
                cv2.aruco, dictionary):
            known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
            raise ValueError(f"dictionary: unknown ArUco dictionary {dictionary!r}; "
                             f"expected one of {', '.join(known)}")
        if marker_id is not None and (not isinstance(marker_id, int | np.integer)
                                      or isinstance(marker_id, bool) or marker_id < 0):
            raise ValueError(f"marker_id: expected a non-negative int or None, got {marker_id!r}")
        self.dictionary = dictionary
        self.marker_id = None if marker_id is None else int(marker_id)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector: Any = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> list[tuple[int, npt.NDArray[np.float32]]]:
        """Every marker of the dictionary in view as ``(id, corners [4, 2])``."""
        img = as_bgr_image(image_bgr)
        corners, ids, _ = self._detector.detectMarkers(img)
        if ids is None:
            return []
        return [(int(i), np.asarray(c, np.float32).reshape(4, 2))
                for i, c in zip(np.asarray(ids).reshape(-1).tolist(), corners, strict=True)]

    def locate(self, image_bgr: npt.NDArray[np.uint8]) -> RobotDetection:
        """The robot pose (marker centre, marker "up" = heading); RobotNotFound when absent."""
        found = self.detect(image_bgr)
        if self.marker_id is not None:
            wanted = [m for m in found if m[0] == self.marker_id]
            if not wanted:
                seen = sorted({m[0] for m in found})
                raise RobotNotFound(
                    f"no ArUco marker with marker_id={self.marker_id} ({self.dictionary}) in the "
                    f"image; ids seen: {seen if seen else 'none'}")
            found = wanted
        if not found:
            raise RobotNotFound(f"no ArUco marker of dictionary {self.dictionary} in the image")

        def area(c: npt.NDArray[np.float32]) -> float:
            x, y = c[:, 0].astype(np.float64), c[:, 1].astype(np.float64)
            return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

        _, corners = max(found, key=lambda m: area(m[1]))
        x, y, heading = marker_pose(corners)
        return RobotDetection(x=x, y=y, heading=heading, confidence=1.0, source="aruco")

    def __repr__(self) -> str:
        return f"ArucoLocator(dictionary={self.dictionary!r}, marker_id={self.marker_id!r})"
