"""TPV geometry side by side: keypoint timing at 1080p and tracking error vs pure pursuit.

    python benches/tpv_geometry.py [--repeat 20] [--paths 300] [--picture tracking.png]
                                   [--only keypoints|geodesic|tracking]

1. Keypoints: `select2plan.concentric_keypoints` (Rust: grid + exact per-point clearance test)
   against the same specification written with numpy + OpenCV (`cv2.distanceTransform` with
   DIST_MASK_PRECISE, then the ring grid filtered with numpy), on the same 1920x1080 mask;
   both results are checked equal. Also the full exact EDT: `select2plan.floor_clearance` vs
   OpenCV.
2. Geodesic cost-to-go: `select2plan.geodesic_distance` on the same mask (pixels, clearance 0
   and 20 px; floor metres through a 90-degree camera 3 m up, clearance 0 and 0.05 m), next to
   `cv2.distanceTransform` (DIST_MASK_PRECISE) of that mask for scale: a different, simpler
   transform, timed in the same run because the shared machine's speed varies.
3. Tracking: `PathTracker` vs pure pursuit (best look-ahead of a grid) on random piecewise
   paths (turns up to 120 degrees, start heading error up to 60), same unicycle, limits and
   goal test; error = distance of every simulated pose to the reference polyline.

The bench needs only the package (numpy, OpenCV): the path generator and the pure-pursuit
baseline are `select2plan.envs.tpv.pure_pursuit` (the tests use the same module); the ring count
below restates the keypoint spec for the numpy + OpenCV contender.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

import select2plan
from select2plan._deps import cv2_module
from select2plan.envs.tpv.pure_pursuit import (
    PursuitLimits,
    distance_to_polyline,
    random_path,
    run_pure_pursuit,
)
from select2plan.errors import MissingDependencyError

try:
    cv2 = cv2_module()
except MissingDependencyError as e:  # one line, no traceback
    sys.exit(f"{Path(__file__).name}: {e}")

V_MAX, OMEGA_MAX, GOAL_TOL, DT = 0.5, 2.0, 0.05, 0.02
LIMITS = PursuitLimits(V_MAX, OMEGA_MAX, GOAL_TOL, DT)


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


def bench_geodesic(repeat: int) -> None:
    """geodesic_distance on the 1080p mask, pixels and floor metres, beside OpenCV's EDT."""
    from select2plan.envs.tpv.camera import PinholeCamera

    mask = mask_1080p()
    goal = (960.0, 900.0)  # floor, 88 px from the nearest obstacle
    cam = PinholeCamera.look_at([0.0, 0.0, 3.0], [0.0, 4.0, 0.0], hfov_deg=90.0, width=1920,
                                height=1080)
    hm = cam.image_to_floor()
    edt = best_of(lambda: cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE),
                  repeat)
    print("\n## geodesic cost-to-go, 1920x1080 mask (as above), goal (960, 900)")
    print(f"cv2.distanceTransform(DIST_MASK_PRECISE), same mask: best / median "
          f"{edt[0] * 1e3:.1f} / {edt[1] * 1e3:.1f} ms (for scale)")
    print("| units | clearance | reachable pixels | farthest | geodesic_distance best / median "
          "(ms) | / cv2 EDT (median) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for units, clearance, h in (("pixels", 0.0, None), ("pixels", 20.0, None),
                                ("metres", 0.0, hm), ("metres", 0.05, hm)):
        d = select2plan.geodesic_distance(mask, goal, clearance=clearance, floor_homography=h)
        fin = np.isfinite(d)
        t = best_of(lambda c=clearance, h=h: select2plan.geodesic_distance(
            mask, goal, clearance=c, floor_homography=h), repeat)
        print(f"| {units} | {clearance:g} | {int(fin.sum())} | {float(d[fin].max()):.1f} | "
              f"{t[0] * 1e3:.1f} / {t[1] * 1e3:.1f} | {t[1] / edt[1]:.2f} |")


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
            poses, done = run_pure_pursuit(poly, start, lookahead, limits=LIMITS)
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
    p.add_argument("--only", choices=["keypoints", "geodesic", "tracking"], default=None,
                   help="run one section")
    a = p.parse_args()
    print(f"select2plan {select2plan.__version__}, OpenCV {cv2.__version__}, numpy "
          f"{np.__version__}")
    if a.only in (None, "keypoints"):
        bench_keypoints(a.repeat)
    if a.only in (None, "geodesic"):
        bench_geodesic(max(3, a.repeat // 2))
    if a.only in (None, "tracking"):
        bench_tracking(a.paths, a.picture)


if __name__ == "__main__":
    main()
