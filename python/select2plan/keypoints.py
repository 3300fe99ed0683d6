"""TPV keypoints: the concentric rings of numbered floor points, their parameters and graph.

The geometry runs in the Rust core (``rust/keypoints.rs``); this module wraps its arrays in
:class:`Keypoints` and holds the ONE parameters type, :class:`KeypointParams`, that the dataset
format, the planners and the synthetic world share, with the default layout written once
(:data:`DEFAULT_RING_SPACING`, :data:`DEFAULT_CLEARANCE` at :data:`DEFAULT_WIDTH` pixels).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan._core import concentric_keypoints as _core_keypoints

#: The default layout (the paper-like one for 640x480 frames): rings this many pixels apart...
DEFAULT_RING_SPACING = 45.0
#: ...points kept this many pixels away from non-floor...
DEFAULT_CLEARANCE = 6.0
#: ...at this frame width; :meth:`KeypointParams.default` scales both to other widths.
DEFAULT_WIDTH = 640


def scale_pixels(xy: npt.ArrayLike, sx: float, sy: float) -> npt.NDArray[np.float64]:
    """Pixel point(s) ``[..., 2]`` of a frame in that frame resized by (``sx``, ``sy``):
    pixel centres map to pixel centres (``(x + 0.5) * sx - 0.5``)."""
    p = np.asarray(xy, dtype=np.float64)
    out = np.empty_like(p)
    out[..., 0] = np.maximum((p[..., 0] + 0.5) * sx - 0.5, -0.5)
    out[..., 1] = np.maximum((p[..., 1] + 0.5) * sy - 0.5, -0.5)
    return out


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Numbered candidate points of one frame; label 0 is the robot at ``center``.

    ``xy`` is in image pixels (x = column, y = row). ``ring`` is 1-based, ``angle`` in radians
    (image frame, or the floor frame when the rings were laid on the floor plane, in which case
    ``floor_xy`` holds the floor coordinates of each point).
    """

    labels: npt.NDArray[np.int32]
    xy: npt.NDArray[np.float32]
    ring: npt.NDArray[np.int32]
    angle: npt.NDArray[np.float32]
    center: tuple[float, float]
    floor_xy: npt.NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        n = len(self.labels)
        if self.xy.shape != (n, 2) or self.ring.shape != (n,) or self.angle.shape != (n,):
            raise ValueError(f"keypoints: inconsistent shapes labels {self.labels.shape}, "
                             f"xy {self.xy.shape}, ring {self.ring.shape}, "
                             f"angle {self.angle.shape}")
        if self.floor_xy is not None and self.floor_xy.shape != (n, 2):
            raise ValueError(f"keypoints: floor_xy has shape {self.floor_xy.shape}, "
                             f"expected ({n}, 2)")
        if n and (self.labels.min() < 1 or len(np.unique(self.labels)) != n):
            raise ValueError("keypoints: labels must be distinct integers >= 1 (0 is the robot)")

    def __len__(self) -> int:
        return len(self.labels)

    def label_map(self) -> dict[int, tuple[float, float]]:
        """label -> (x, y) pixel, including 0 -> the robot."""
        out = {0: (float(self.center[0]), float(self.center[1]))}
        for label, (x, y) in zip(self.labels.tolist(), self.xy.tolist(), strict=True):
            out[int(label)] = (float(x), float(y))
        return out

    def point(self, label: int) -> tuple[float, float]:
        """The pixel of one label (0 = the robot); ValueError naming an unknown label."""
        if label == 0:
            return (float(self.center[0]), float(self.center[1]))
        idx = np.flatnonzero(self.labels == label)
        if len(idx) == 0:
            raise ValueError(f"label {label} is not a keypoint of this frame "
                             f"(labels are 0..{int(self.labels.max()) if len(self) else 0})")
        x, y = self.xy[idx[0]]
        return (float(x), float(y))

    def path(self, labels: Iterable[int], *, include_robot: bool = True) -> npt.NDArray[np.float32]:
        """Pixel polyline through ``labels`` (float32 [n, 2]), starting at the robot by default."""
        pts = [self.point(int(lab)) for lab in labels]
        if include_robot:
            pts.insert(0, self.point(0))
        return np.asarray(pts, dtype=np.float32).reshape(-1, 2)

    def scaled(self, sx: float, sy: float) -> Keypoints:
        """The same keypoints in the frame resized by (``sx``, ``sy``) (pixel centres map to
        pixel centres, so a point stays inside the resized image): what the annotator draws
        on the image sent to the model. Labels, rings, angles and floor points are kept."""
        c = scale_pixels(self.center, sx, sy)
        return Keypoints(labels=self.labels,
                         xy=scale_pixels(self.xy, sx, sy).astype(np.float32),
                         ring=self.ring, angle=self.angle, center=(float(c[0]), float(c[1])),
                         floor_xy=self.floor_xy)

    def validate_labels(self, labels: Sequence[int]) -> None:
        """ValueError naming the first label that is not a keypoint of this frame."""
        known = set(self.labels.tolist())
        for lab in labels:
            if int(lab) != 0 and int(lab) not in known:
                raise ValueError(f"label {lab} is not a keypoint of this frame")

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict (the TPV dataset format stores this)."""
        d: dict[str, Any] = {
            "center": [float(self.center[0]), float(self.center[1])],
            "labels": self.labels.tolist(),
            "xy": np.round(self.xy.astype(np.float64), 3).tolist(),
            "ring": self.ring.tolist(),
            "angle": np.round(self.angle.astype(np.float64), 6).tolist(),
        }
        if self.floor_xy is not None:
            d["floor_xy"] = np.round(self.floor_xy.astype(np.float64), 4).tolist()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Keypoints:
        """Inverse of :meth:`to_json`; ValueError naming a missing or malformed field."""
        try:
            center = d["center"]
            labels = np.asarray(d["labels"], dtype=np.int32).reshape(-1)
            xy = np.asarray(d["xy"], dtype=np.float32).reshape(-1, 2)
            ring = np.asarray(d["ring"], dtype=np.int32).reshape(-1)
            angle = np.asarray(d["angle"], dtype=np.float32).reshape(-1)
            floor = d.get("floor_xy")
            floor_xy = None if floor is None else np.asarray(floor, np.float32).reshape(-1, 2)
            cx, cy = (float(center[0]), float(center[1]))
        except KeyError as e:
            raise ValueError(f"keypoints: missing field {e.args[0]!r}") from None
        except (TypeError, ValueError, IndexError) as e:
            raise ValueError(f"keypoints: malformed field ({e})") from None
        return cls(labels=labels, xy=xy, ring=ring, angle=angle, center=(cx, cy),
                   floor_xy=floor_xy)


def concentric_keypoints(
    floor_mask: npt.ArrayLike,
    center: tuple[float, float] | Sequence[float],
    *,
    ring_spacing: float,
    point_spacing: float | None = None,
    max_radius: float | None = None,
    clearance: float = 0.0,
    start_angle: float = 0.0,
    floor_homography: npt.ArrayLike | None = None,
) -> Keypoints:
    """Concentric rings of numbered keypoints around the robot at ``center`` (x, y pixels).

    Ring j has radius ``j * ring_spacing``; each ring holds equally spaced angles whose spacing
    between neighbours is as close as possible to ``point_spacing`` (default ``ring_spacing``)
    and never below 0.9 of it. A point is kept when its pixel is inside the image, on the floor
    mask (non-zero = floor) and at least ``clearance`` pixels (exact Euclidean distance
    transform) from every non-floor pixel. Labels run ring by ring, then by angle from
    ``start_angle``.

    With ``floor_homography`` (3x3, image pixel -> floor plane), the rings are laid on the floor:
    ``ring_spacing``, ``point_spacing`` and ``max_radius`` are then floor units (e.g. metres)
    and far points are not denser on the floor than near ones; ``clearance`` stays in pixels.
    """
    labels, xy, ring, angle, floor_xy = _core_keypoints(
        floor_mask, center, ring_spacing=ring_spacing, point_spacing=point_spacing,
        max_radius=max_radius, clearance=clearance, start_angle=start_angle,
        floor_homography=floor_homography)
    return Keypoints(labels=labels, xy=xy, ring=ring, angle=angle,
                     center=(float(center[0]), float(center[1])), floor_xy=floor_xy)


def shortest_paths(adjacency: Sequence[Sequence[tuple[int, float]]], source: int = 0
                   ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Dijkstra over a keypoint graph: (distance to every node, predecessor or -1).

    ``adjacency[u]`` lists ``(v, length)`` edges; shared by the synthetic ground truth and the
    geometric fallback planner so both mean the same by "shortest safe path"."""
    n = len(adjacency)
    dist = np.full(n, np.inf)
    prev = np.full(n, -1, dtype=np.int64)
    dist[source] = 0.0
    heap: list[tuple[float, int]] = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, w in adjacency[u]:
            if d + w < dist[v] - 1e-12:
                dist[v] = d + w
                prev[v] = u
                heapq.heappush(heap, (d + w, v))
    return dist, prev


@dataclass(frozen=True)
class ChainChoice:
    """The keypoint chain a cost-to-go planner picks (node indices of the graph it was given).

    ``nodes``: the chain from the source (excluded) to ``end``; ``length``: its graph length;
    ``cost``: the cost-to-go at ``end``; ``dist``: every node's graph distance from the source
    (inf where unreachable). ``end`` is None when no node makes progress.
    """

    end: int | None
    nodes: tuple[int, ...]
    length: float
    cost: float
    dist: npt.NDArray[np.float64]


def best_chain(adjacency: Sequence[Sequence[tuple[int, float]]],
               cost_to_go: npt.ArrayLike, source: int = 0) -> ChainChoice:
    """The chain that minimises graph length + cost-to-go from its end (the ONE chain search
    of the synthetic ground truth, the TPV oracle and the geometric fallback).

    Dijkstra (:func:`shortest_paths`) from ``source``; candidate ends are reachable nodes with
    a finite cost-to-go below the source's (progress) that no neighbour improves on (a chain
    that could go on toward the goal is not finished); among them the least length + cost,
    then the least cost, then the lowest index. Cost-to-go is a geodesic distance, so the sum
    never falls along a chain: the choice is between ways around (left or right of a table),
    not how far to go. ``end`` is None when no node makes progress.
    """
    cost = np.asarray(cost_to_go, dtype=np.float64).reshape(-1)
    n = len(adjacency)
    if cost.shape != (n,):
        raise ValueError(f"cost_to_go: has {cost.size} values for {n} nodes")
    dist, prev = shortest_paths(adjacency, source)
    tol = 1e-9
    base = cost[source]
    ok = np.isfinite(dist) & np.isfinite(cost)
    ok[source] = False
    if math.isfinite(base):
        ok &= cost < base - tol
    cand = []
    for v in np.flatnonzero(ok).tolist():
        if not any(np.isfinite(dist[u]) and cost[u] < cost[v] - tol for u, _ in adjacency[v]):
            cand.append(v)
    if not cand:
        return ChainChoice(end=None, nodes=(), length=0.0, cost=float(base), dist=dist)
    arr = np.asarray(cand)
    order = np.lexsort((arr, np.round(cost[arr], 9), np.round(dist[arr] + cost[arr], 9)))
    end = int(arr[order[0]])
    chain = []
    v = end
    while v != source and v >= 0:
        chain.append(v)
        v = int(prev[v])
    return ChainChoice(end=end, nodes=tuple(chain[::-1]), length=float(dist[end]),
                       cost=float(cost[end]), dist=dist)


def cost_to_go(floor_mask: npt.ArrayLike, goal_xy: Sequence[float], *, clearance: float = 0.0,
               floor_homography: npt.ArrayLike | None = None
               ) -> npt.NDArray[np.float32] | None:
    """Geodesic cost-to-go to ``goal_xy`` over the floor (``select2plan.geodesic_distance``)
    for the robot's ``clearance`` (pixels, or floor units with ``floor_homography``).

    Where the goal itself lacks that clearance (it stands near furniture) the clearance is
    halved, then dropped, so the goal stays reachable; None when the goal pixel is outside
    the image or off the floor, or refused even without clearance (callers fall back to
    straight-line distance).
    """
    from select2plan import _core

    mask = np.ascontiguousarray(np.asarray(floor_mask) != 0, dtype=np.uint8)
    h, w = mask.shape
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    c, r = int(math.floor(gx + 0.5)), int(math.floor(gy + 0.5))
    if not (0 <= r < h and 0 <= c < w) or not mask[r, c]:
        return None
    H = None if floor_homography is None else np.asarray(floor_homography, dtype=np.float64)
    for clear in (float(clearance), float(clearance) / 2, 0.0):
        try:
            return _core.geodesic_distance(mask, (gx, gy), clearance=clear,
                                           floor_homography=H)
        except ValueError:
            continue  # the goal lacks this clearance (or is refused): try with less
    return None


def sample_field(field: npt.NDArray[np.float32], xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Values of a per-pixel field at points (x, y) (nearest pixel; inf outside the image)."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    h, w = field.shape
    c = np.floor(pts[:, 0] + 0.5).astype(np.int64)
    r = np.floor(pts[:, 1] + 0.5).astype(np.int64)
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    out = np.full(len(pts), np.inf)
    out[inside] = field[r[inside], c[inside]]
    return out


_PARAM_KEYS = ("ring_spacing", "point_spacing", "max_radius", "clearance", "start_angle",
               "on_floor")


@dataclass(frozen=True)
class KeypointParams:
    """Parameters of :func:`concentric_keypoints` for one frame (the dataset's
    ``keypoint_params``, the planners' layout, the synthetic world's).

    Pixels by default; with ``on_floor`` the rings are laid on the floor plane through the
    frame's homography and ``ring_spacing``, ``point_spacing``, ``max_radius`` are floor units
    (``clearance`` stays in pixels). The field defaults are the dataset format's (a missing key
    means this value); :meth:`default` is the default layout.
    """

    ring_spacing: float
    point_spacing: float | None = None
    max_radius: float | None = None
    clearance: float = 0.0
    start_angle: float = 0.0
    on_floor: bool = False

    def __post_init__(self) -> None:
        def positive(name: str, v: float | None, optional: bool) -> None:
            if v is None and optional:
                return
            if (v is None or isinstance(v, bool) or not isinstance(v, int | float)
                    or not math.isfinite(v) or v <= 0):
                raise ValueError(f"{name}: must be a positive number, got {v!r}")

        positive("ring_spacing", self.ring_spacing, False)
        positive("point_spacing", self.point_spacing, True)
        positive("max_radius", self.max_radius, True)
        for name in ("clearance", "start_angle"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: must be a finite number, got {v!r}")
        if self.clearance < 0:
            raise ValueError(f"clearance: must be >= 0, got {self.clearance!r}")
        if not isinstance(self.on_floor, bool):
            raise ValueError(f"on_floor: must be true or false, got {self.on_floor!r}")

    @classmethod
    def default(cls, width: int = DEFAULT_WIDTH, height: int | None = None) -> KeypointParams:
        """The default layout scaled to a frame ``width`` pixels wide: rings
        :data:`DEFAULT_RING_SPACING` px apart and :data:`DEFAULT_CLEARANCE` px clearance at
        :data:`DEFAULT_WIDTH` px (``height`` is accepted for symmetry and not used)."""
        s = width / float(DEFAULT_WIDTH)
        spacing = round(DEFAULT_RING_SPACING * s, 3)
        return cls(ring_spacing=spacing, point_spacing=spacing,
                   clearance=round(DEFAULT_CLEARANCE * s, 3))

    @classmethod
    def default_for(cls, width: int, height: int) -> KeypointParams:
        """The default layout for a ``width`` x ``height`` frame (same as :meth:`default`)."""
        return cls.default(width, height)

    def to_json(self) -> dict[str, Any]:
        """The parameters as stored in a dataset record's ``keypoint_params``."""
        return {"ring_spacing": self.ring_spacing, "point_spacing": self.point_spacing,
                "max_radius": self.max_radius, "clearance": self.clearance,
                "start_angle": self.start_angle, "on_floor": self.on_floor}

    @classmethod
    def from_json(cls, d: Any) -> KeypointParams:
        """Inverse of :meth:`to_json` (missing keys take the field defaults); ValueError
        naming the bad key."""
        if not isinstance(d, Mapping):
            raise ValueError(f"must be an object, got {type(d).__name__}")
        unknown = set(d) - set(_PARAM_KEYS)
        if unknown:
            raise ValueError(f"unknown key {sorted(unknown)[0]!r}")
        if "ring_spacing" not in d:
            raise ValueError("ring_spacing: missing")
        return cls(**{k: d[k] for k in _PARAM_KEYS if k in d})

    def compute(self, floor_mask: npt.ArrayLike, center: Sequence[float], *,
                homography: npt.ArrayLike | None = None) -> Keypoints:
        """Keypoints of one frame (``homography``: image -> floor, needed with ``on_floor``)."""
        mask = np.ascontiguousarray(np.asarray(floor_mask) != 0, dtype=np.uint8)
        if self.on_floor and homography is None:
            raise ValueError("on_floor: the rings are laid on the floor but there is no "
                             "homography")
        H = np.asarray(homography, dtype=np.float64) if self.on_floor else None
        return concentric_keypoints(
            mask, (float(center[0]), float(center[1])), ring_spacing=float(self.ring_spacing),
            point_spacing=None if self.point_spacing is None else float(self.point_spacing),
            max_radius=None if self.max_radius is None else float(self.max_radius),
            clearance=float(self.clearance), start_angle=float(self.start_angle),
            floor_homography=H)


__all__ = ["DEFAULT_CLEARANCE", "DEFAULT_RING_SPACING", "DEFAULT_WIDTH", "ChainChoice",
           "KeypointParams", "Keypoints", "best_chain", "concentric_keypoints", "cost_to_go",
           "sample_field", "scale_pixels", "shortest_paths"]
