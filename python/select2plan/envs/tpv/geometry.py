"""Planar geometry on the floor (metres): polygons, segments, rectangles.

Pure numpy helpers shared by the scene (clearance, collisions), the generator (placing
furniture) and the camera (points as [n, 2] arrays).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def as_points(xy: npt.ArrayLike) -> FloatArray:
    """Points as a float64 [n, 2] array (one point becomes [1, 2])."""
    pts = np.asarray(xy, dtype=np.float64)
    return pts.reshape(-1, 2)


def points_in_polygon(points: npt.ArrayLike, polygon: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Crossing-number test of each point against a simple polygon ([k, 2] vertices)."""
    pts = as_points(points)
    poly = np.asarray(polygon, dtype=np.float64)
    x, y = pts[:, :1], pts[:, 1:]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    straddles = (y1 > y) != (y2 > y)
    dy = np.where(y2 == y1, 1.0, y2 - y1)
    x_cross = x1 + (y - y1) * (x2 - x1) / dy
    return ((straddles & (x < x_cross)).sum(axis=1) % 2) == 1


def point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distances [n, m] from points p [n, 2] to segments a->b ([m, 2] each)."""
    ab = b - a
    denom = np.maximum((ab * ab).sum(axis=1), 1e-18)
    ap = p[:, None, :] - a[None, :, :]
    s = np.clip((ap * ab[None]).sum(axis=2) / denom[None], 0.0, 1.0)
    d = ap - s[..., None] * ab[None]
    return np.sqrt((d * d).sum(axis=2))


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (
        a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def segment_distances(p1: npt.ArrayLike, p2: npt.ArrayLike, q1: npt.ArrayLike,
                      q2: npt.ArrayLike) -> FloatArray:
    """Distances [n, m] between segments p1->p2 ([n, 2]) and q1->q2 ([m, 2]); 0 if they cross."""
    p1, p2, q1, q2 = (as_points(v) for v in (p1, p2, q1, q2))
    d = np.minimum.reduce([
        point_segment_distance(p1, q1, q2), point_segment_distance(p2, q1, q2),
        point_segment_distance(q1, p1, p2).T, point_segment_distance(q2, p1, p2).T])
    a, b = p1[:, None, :], p2[:, None, :]
    c, e = q1[None, :, :], q2[None, :, :]
    d1, d2 = _cross(c, e, a), _cross(c, e, b)
    d3, d4 = _cross(a, b, c), _cross(a, b, e)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, d)


def edges(polygon: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Start and end vertices of every edge of a closed polygon."""
    return polygon, np.roll(polygon, -1, axis=0)


def rect(cx: float, cy: float, lx: float, ly: float, yaw: float) -> FloatArray:
    """Corners (counter-clockwise) of a rotated rectangle."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]) / 2.0
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def polygon_area(polygon: npt.ArrayLike) -> float:
    """Shoelace area (positive for counter-clockwise vertices)."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_centroid(poly: FloatArray) -> FloatArray:
    """Area centroid of a simple polygon ([k, 2] vertices)."""
    x, y = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y2 - x2 * y
    a = cr.sum() / 2.0
    return np.array([((x + x2) * cr).sum() / (6 * a), ((y + y2) * cr).sum() / (6 * a)])


__all__ = ["FloatArray", "as_points", "edges", "point_segment_distance", "points_in_polygon",
           "polygon_area", "polygon_centroid", "rect", "segment_distances"]
