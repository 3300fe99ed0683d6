"""TPV geometry side by side: keypoint timing at 1080p and tracking error vs pure pursuit.

    python benches/tpv_geometry.py [--repeat 20] [--paths 300] [--picture tracking.png]

1. Keypoints: `select2plan.concentric_keypoints` (Rust: grid + exact per-point clearance test)
   against the same specification written with numpy + OpenCV (`cv2.distanceTransform` with
   DIST_MASK_PRECISE, then the ring grid filtered with numpy), on the same 1920x1080 mask;
   both results are checked equal. Also the full exact EDT: `select2plan.floor_clearance` vs
   OpenCV.
2. Tracking: `PathTracker` vs pure pursuit (best look-ahead of a grid) on random piecewise
   paths (turns up to 120 degrees, start heading error up to 60), same unicycle, limits and
   goal test; error = distance of every simulated pose to the reference polyline.

The bench needs only the package (numpy, OpenCV): the path generator, the pure-pursuit baseline
and the ring count below are copies of the ones in tests/test_tracking.py and
tests/test_keypoints.py (the tests assert on them; this script only times them).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

import select2plan
from select2plan import Unicycle
from select2plan._deps import cv2_module
from select2plan.errors import MissingDependencyError

try:
    cv2 = cv2_module()
except MissingDependencyError as e:  # one line, no traceback
    sys.exit(f"{Path(__file__).name}: {e}")

V_MAX, OMEGA_MAX, GOAL_TOL, DT = 0.5, 2.0, 0.05, 0.02


def random_path(rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float, float]]:
    """2-5 segments of 0.5-2 m, turns up to 120 degrees, start heading error up to 60."""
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


def distance_to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point of p [T, 2] to the polyline [K, 2] (the error both trackers are
    judged by; independent of what either tracker reports)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(((p[:, None] - a[None]) * ab[None]).sum(-1) / (ab ** 2).sum(-1)[None], 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.sqrt(((p[:, None] - proj) ** 2).sum(-1)).min(1)


class PurePursuit:
    """Baseline: pure pursuit (Coulter, CMU-RI-TR-92-01, 1992) with look-ahead L along the path,
    the same speed limits, the same turn-in-place and slow-down rules, the same goal test."""

    def __init__(self, poly: np.ndarray, lookahead: float):
        self.poly = poly
        self.seg = np.diff(poly, axis=0)
        self.len = np.hypot(*self.seg.T)
        self.cum = np.concatenate([[0], np.cumsum(self.len)])
        self.L = lookahead
        self.s = 0.0  # progress along the path (monotone)

    def _point_at(self, s: float) -> np.ndarray:
        s = min(s, self.cum[-1])
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.len) - 1)
        return self.poly[i] + (s - self.cum[i]) / self.len[i] * self.seg[i]

    def step(self, x: float, y: float, th: float) -> tuple[float, float, bool]:
        goal = self.poly[-1]
        d_goal = math.hypot(goal[0] - x, goal[1] - y)
        if d_goal <= GOAL_TOL:
            return 0.0, 0.0, True
        # progress = the nearest projection within 1 m ahead of the current progress
        p, a = np.array([x, y]), self.poly[:-1]
        t = np.clip(((p - a) * self.seg).sum(-1) / self.len ** 2, 0, 1)
        d = np.hypot(*(a + t[:, None] * self.seg - p).T)
        arc = self.cum[:-1] + t * self.len
        ok = (arc >= self.s - 1e-9) & (arc <= self.s + 1.0)
        if ok.any():
            self.s = float(arc[np.flatnonzero(ok)[np.argmin(d[ok])]])
        tx, ty = self._point_at(self.s + self.L)
        alpha = math.atan2(ty - y, tx - x) - th
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        ld = max(math.hypot(tx - x, ty - y), 1e-9)
        v = V_MAX * max(0.0, math.cos(alpha)) * min(max(d_goal / 0.4, 0.15), 1.0)
        omega = 2.0 * math.sin(alpha) / ld * max(v, 0.05 * V_MAX)
        if math.cos(alpha) <= 0:
            omega = math.copysign(OMEGA_MAX, alpha)
        return v, float(np.clip(omega, -OMEGA_MAX, OMEGA_MAX)), False


def run_pure_pursuit(poly, start, lookahead, max_steps=6000):
    body = Unicycle(*start)
    pp = PurePursuit(poly, lookahead)
    poses = [body.pose]
    for _ in range(max_steps):
        v, w, done = pp.step(*body.pose)
        if done:
            return np.array(poses), True
        body.step(v, w, DT)
        poses.append(body.pose)
    return np.array(poses), False


def ring_count(r: float, spacing: float) -> int:
    """Arc spacing closest to `spacing`, fewer points while neighbours are under 0.9 spacing."""
    x = 2 * math.pi * r / spacing
    n0 = max(1, math.floor(x))
    n = min((n0, n0 + 1), key=lambda n: (abs(2 * math.pi * r / n - spacing), n))
    while n >= 2 and 2 * r * math.sin(math.pi / n) < 0.9 * spacing:
        n -= 1
    return n


def mask_1080p() -> np.ndarray:
    rng = np.random.default_rng(0)
    m = np.ones((1080, 1920), np.uint8)
    m[:200] = 0
    for _ in range(10):
        x, y = int(rng.integers(0, 1800)), int(rng.integers(200, 1000))
        cv2.rectangle(m, (x, y), (x + int(rng.integers(40, 200)), y + int(rng.integers(40, 160))),
                      0, -1)
    for _ in range(5):
        cv2.circle(m, (int(rng.integers(0, 1920)), int(rng.integers(200, 1080))),
                   int(rng.integers(20, 80)), 0, -1)
    return m


def numpy_opencv_keypoints(mask, center, ring, clearance):
    """The specification with numpy + OpenCV: full EDT, then the grid filtered."""
    h, w = mask.shape
    edt = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    cx, cy = center
    rmax = max(math.hypot(x - cx, y - cy) for x in (0, w - 1) for y in (0, h - 1))
    out = []
    for j in range(1, int(rmax / ring + 1e-9) + 1):
        r = j * ring
        n = ring_count(r, ring)
        a = 2 * np.pi * np.arange(n) / n
        x, y = cx + r * np.cos(a), cy + r * np.sin(a)
        c, rr = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
        ok = (c >= 0) & (c < w) & (rr >= 0) & (rr < h)
        ok[ok] = (mask[rr[ok], c[ok]] != 0) & (edt[rr[ok], c[ok]] >= clearance)
        out.append(np.column_stack([x[ok], y[ok]]))
    return np.vstack(out)


def best_of(fn, repeat):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts))


def bench_keypoints(repeat: int) -> None:
    mask = mask_1080p()
    center = (960.0, 700.0)
    print("## keypoints, 1920x1080 mask, ring_spacing 60 px, center (960, 700)")
    print("| clearance | points | select2plan best / median (ms) | numpy+OpenCV best / median "
          "(ms) | ratio |")
    print("| --- | --- | --- | --- | --- |")
    for clearance in (0.0, 20.0, 60.0):
        kp = select2plan.concentric_keypoints(mask, center, ring_spacing=60, clearance=clearance)
        ref = numpy_opencv_keypoints(mask, center, 60, clearance)
        assert np.allclose(kp.xy, ref, atol=1e-3), "contenders disagree"
        ours = best_of(lambda c=clearance: select2plan.concentric_keypoints(
            mask, center, ring_spacing=60, clearance=c), repeat)
        theirs = best_of(lambda c=clearance: numpy_opencv_keypoints(mask, center, 60, c),
                         max(3, repeat // 4))
        print(f"| {clearance:g} | {len(kp)} | {ours[0] * 1e3:.2f} / {ours[1] * 1e3:.2f} | "
              f"{theirs[0] * 1e3:.1f} / {theirs[1] * 1e3:.1f} | {theirs[0] / ours[0]:.0f}x |")
    d_ours = best_of(lambda: select2plan.floor_clearance(mask), max(3, repeat // 4))
    d_cv = best_of(lambda: cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE),
                   max(3, repeat // 4))
    assert np.allclose(select2plan.floor_clearance(mask),
                       cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), atol=1e-3)
    print(f"\nfull exact EDT 1080p: select2plan.floor_clearance {d_ours[0] * 1e3:.1f} ms, "
          f"cv2.distanceTransform(DIST_MASK_PRECISE) {d_cv[0] * 1e3:.1f} ms (best of "
          f"{max(3, repeat // 4)}; equal to 1e-3 px)")


def bench_tracking(n_paths: int, picture: Path | None) -> None:
    rng = np.random.default_rng(2026)
    paths = [random_path(rng) for _ in range(n_paths)]
    ours_err, ours_t, ours_done, ours_runs = [], [], 0, []
    for wp, start in paths:
        tr = select2plan.PathTracker(wp, v_max=V_MAX, omega_max=OMEGA_MAX,
                                     goal_tolerance=GOAL_TOL)
        poses, _, done = tr.simulate(start, dt=DT, max_steps=6000)
        poly = np.vstack([start[:2], wp])
        ours_done += done
        e = distance_to_polyline(poses[:, :2], poly)
        ours_err.append((e.mean(), e.max()))
        ours_t.append((len(poses) - 1) * DT)
        ours_runs.append(poses)
    print(f"\n## tracking, {n_paths} random paths (2-5 segments of 0.5-2 m, turns <= 120 deg, "
          f"start heading error <= 60 deg), v_max {V_MAX} m/s, omega_max {OMEGA_MAX} rad/s, "
          f"dt {DT} s, goal tolerance {GOAL_TOL} m")
    print("| tracker | reached | mean abs cross-track (m) | mean of per-path max (m) | "
          "mean time to goal (s) |")
    print("| --- | --- | --- | --- | --- |")
    oe = np.array(ours_err)
    print(f"| select2plan.PathTracker (defaults) | {ours_done}/{n_paths} | {oe[:, 0].mean():.4f} "
          f"| {oe[:, 1].mean():.4f} | {np.mean(ours_t):.2f} |")
    pp_runs = {}
    for lookahead in (0.05, 0.1, 0.2, 0.35):
        errs, ts, done_n, runs = [], [], 0, []
        for wp, start in paths:
            poly = np.vstack([start[:2], wp])
            poses, done = run_pure_pursuit(poly, start, lookahead)
            done_n += done
            e = distance_to_polyline(poses[:, :2], poly)
            errs.append((e.mean(), e.max()))
            ts.append((len(poses) - 1) * DT)
            runs.append(poses)
        pe = np.array(errs)
        pp_runs[lookahead] = runs
        print(f"| pure pursuit, look-ahead {lookahead} m | {done_n}/{n_paths} | "
              f"{pe[:, 0].mean():.4f} | {pe[:, 1].mean():.4f} | {np.mean(ts):.2f} |")
    if picture is not None:
        draw(paths[:6], ours_runs[:6], pp_runs[0.2][:6], picture)
        print(f"\npicture: {picture}")


def draw(paths, ours, pp, out: Path) -> None:
    """Six paths: reference (black), PathTracker (blue), pure pursuit 0.2 m (orange)."""
    cell, pad = 320, 20
    img = np.full((2 * cell, 3 * cell, 3), 255, np.uint8)
    for k, ((wp, start), a, b) in enumerate(zip(paths, ours, pp, strict=True)):
        poly = np.vstack([start[:2], wp])
        allp = np.vstack([poly, a[:, :2], b[:, :2]])
        lo, hi = allp.min(0), allp.max(0)
        s = (cell - 2 * pad) / max(hi - lo)
        ox, oy = (k % 3) * cell + pad, (k // 3) * cell + pad

        def px(p, lo=lo, s=s, ox=ox, oy=oy):
            q = (np.asarray(p) - lo) * s
            return np.column_stack([ox + q[:, 0], oy + (cell - 2 * pad) - q[:, 1]]).astype(
                np.int32)

        cv2.rectangle(img, (ox - pad, oy - pad), (ox - pad + cell - 1, oy - pad + cell - 1),
                      (220, 220, 220), 1)
        cv2.polylines(img, [px(poly)], False, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.polylines(img, [px(b[:, :2])], False, (0, 140, 255), 2, cv2.LINE_AA)
        cv2.polylines(img, [px(a[:, :2])], False, (200, 90, 20), 2, cv2.LINE_AA)
    cv2.putText(img, "reference (black), PathTracker (blue), pure pursuit L=0.2 m (orange)",
                (8, 2 * cell - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(out), img)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=20)
    p.add_argument("--paths", type=int, default=300)
    p.add_argument("--picture", type=Path, default=None)
    a = p.parse_args()
    print(f"select2plan {select2plan.__version__}, OpenCV {cv2.__version__}, numpy "
          f"{np.__version__}")
    bench_keypoints(a.repeat)
    bench_tracking(a.paths, a.picture)


if __name__ == "__main__":
    main()
