"""Pure pursuit (Coulter, CMU-RI-TR-92-01, 1992): the classical path tracker, kept as the
baseline the PD :class:`select2plan.PathTracker` is measured against (tests and
``benches/tpv_geometry.py``), with the same speed limits, turn-in-place and slow-down rules and
goal test, plus the random test paths and the error measure both trackers are judged by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from select2plan import Unicycle

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PursuitLimits:
    """Speed limits (m/s, rad/s), goal tolerance (m) and control period (s) of a tracking run."""

    v_max: float = 0.5
    omega_max: float = 2.0
    goal_tolerance: float = 0.05
    dt: float = 0.02


def random_path(rng: np.random.Generator) -> tuple[FloatArray, tuple[float, float, float]]:
    """Waypoints and a start pose: 2-5 segments of 0.5-2 m, turns up to 120 degrees, a start
    heading error up to 60 degrees (the paths the tracker's tests and benchmark use)."""
    n = int(rng.integers(2, 6))
    heading = rng.uniform(-math.pi, math.pi)
    pts = [np.zeros(2)]
    first = heading
    for i in range(n):
        if i:
            heading += math.radians(rng.uniform(-120, 120))
        pts.append(pts[-1] + rng.uniform(0.5, 2.0) * np.array([math.cos(heading),
                                                               math.sin(heading)]))
    start = (0.0, 0.0, first + math.radians(rng.uniform(-60, 60)))
    return np.array(pts[1:]), start


def distance_to_polyline(p: npt.ArrayLike, poly: npt.ArrayLike) -> FloatArray:
    """Distance of each point of ``p`` [T, 2] to the polyline ``poly`` [K, 2]: the tracking
    error, measured independently of what either tracker reports."""
    pts, line = np.asarray(p, np.float64), np.asarray(poly, np.float64)
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((pts[:, None] - a[None]) * ab[None]).sum(-1) / (ab ** 2).sum(-1)[None], 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.asarray(np.sqrt(((pts[:, None] - proj) ** 2).sum(-1)).min(1))


class PurePursuit:
    """Pure pursuit with look-ahead ``lookahead`` (m) along the polyline ``poly`` [K, 2]."""

    def __init__(self, poly: npt.ArrayLike, lookahead: float,
                 limits: PursuitLimits = PursuitLimits()) -> None:
        self.poly = np.asarray(poly, np.float64)
        self.seg = np.diff(self.poly, axis=0)
        self.len = np.hypot(*self.seg.T)
        self.cum = np.concatenate([[0], np.cumsum(self.len)])
        self.lookahead = lookahead
        self.limits = limits
        self.s = 0.0  # progress along the path (monotone)

    def _point_at(self, s: float) -> FloatArray:
        s = min(s, float(self.cum[-1]))
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.len) - 1)
        return np.asarray(self.poly[i] + (s - self.cum[i]) / self.len[i] * self.seg[i])

    def step(self, x: float, y: float, th: float) -> tuple[float, float, bool]:
        """``(v, omega, done)`` for the pose ``(x, y, th)``."""
        lim = self.limits
        goal = self.poly[-1]
        d_goal = math.hypot(goal[0] - x, goal[1] - y)
        if d_goal <= lim.goal_tolerance:
            return 0.0, 0.0, True
        # progress = the nearest projection within 1 m ahead of the current progress
        p, a = np.array([x, y]), self.poly[:-1]
        t = np.clip(((p - a) * self.seg).sum(-1) / self.len ** 2, 0, 1)
        d = np.hypot(*(a + t[:, None] * self.seg - p).T)
        arc = self.cum[:-1] + t * self.len
        ok = (arc >= self.s - 1e-9) & (arc <= self.s + 1.0)
        if ok.any():
            self.s = float(arc[np.flatnonzero(ok)[np.argmin(d[ok])]])
        tx, ty = self._point_at(self.s + self.lookahead)
        alpha = math.atan2(ty - y, tx - x) - th
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        ld = max(math.hypot(tx - x, ty - y), 1e-9)
        v = lim.v_max * max(0.0, math.cos(alpha)) * min(max(d_goal / 0.4, 0.15), 1.0)
        omega = 2.0 * math.sin(alpha) / ld * max(v, 0.05 * lim.v_max)
        if math.cos(alpha) <= 0:
            omega = math.copysign(lim.omega_max, alpha)
        return v, float(np.clip(omega, -lim.omega_max, lim.omega_max)), False


def run_pure_pursuit(poly: npt.ArrayLike, start: tuple[float, float, float], lookahead: float,
                     *, limits: PursuitLimits = PursuitLimits(), max_steps: int = 6000
                     ) -> tuple[FloatArray, bool]:
    """Drive a unicycle from ``start`` along ``poly``: the poses [T, 3] and whether it arrived."""
    body = Unicycle(*start)
    pp = PurePursuit(poly, lookahead, limits)
    poses = [body.pose]
    for _ in range(max_steps):
        v, w, done = pp.step(*body.pose)
        if done:
            return np.array(poses), True
        body.step(v, w, limits.dt)
        poses.append(body.pose)
    return np.array(poses), False


__all__ = ["PurePursuit", "PursuitLimits", "distance_to_polyline", "random_path",
           "run_pure_pursuit"]
