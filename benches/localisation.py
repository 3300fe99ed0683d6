"""Localisation on synthetic TPV frames: robot detection rate, floor-contact error (px, cm),
heading error and goal detection, before and after issue "Finding the robot and the goal".

Frames come from ``generate_frames`` (the same draw as ``select2plan synth tpv``: every room
and camera of a seed, the robot's marker at its physical size) at each ``--size``. Rows:

- ``before``: the locator and goal detector as they were (OpenCV's default detector
  parameters, the marker centre as the robot's point, the largest round red blob as the goal),
  re-stated here as :func:`before_locate` / :func:`before_goal` so the comparison runs on the
  same frames;
- ``after, no calibration``: ``ArucoLocator()`` (passes 1-2, the marker centre) and
  ``detect_red_goal(image, floor_mask=...)``;
- ``after, calibrated``: ``ArucoLocator(camera=..., marker=..., floor_mask=...)`` with the
  frame's camera model (what ``calibrate tpv --from-dataset`` stores) and
  ``detect_red_goal(..., homography=..., radius=...)``.

A goal counts as found when the returned centre is within the true disc's pixel radius;
"wrong" when a point outside it is returned (a red object taken for the goal); an ambiguity
error is "not found". Exits 1 when a must-hold of the issue fails on the calibrated rows.

    python benches/localisation.py                              # seeds 0-2 at 640x480, 0-1 at 1080p
    python benches/localisation.py --sizes 640x480 --seeds 0 --frames 4
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from _bench import frame_size  # benches/_bench.py (the script folder is on sys.path)

from select2plan._deps import cv2_module
from select2plan.envs import generate_frames
from select2plan.perception import (
    ArucoLocator,
    GoalAmbiguous,
    GoalNotFound,
    RobotNotFound,
    detect_red_goal,
    marker_pose,
)
from select2plan.perception.goal import red_mask

MUST = {"detection": 0.95, "px_640": 4.0, "cm": 3.0, "heading_deg": 8.0, "goal": 0.98}


def before_locate(image: Any) -> tuple[float, float, float] | None:
    """The locator before this issue: default detector parameters (+ sub-pixel corners), the
    largest marker, its centre pixel and image heading."""
    cv2 = cv2_module()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                  params)
    corners, ids, _ = det.detectMarkers(image)
    if ids is None or not len(corners):
        return None
    best = max(corners, key=lambda c: cv2.contourArea(np.asarray(c, np.float32).reshape(4, 2)))
    return marker_pose(np.asarray(best).reshape(4, 2))


def before_goal(image: Any) -> tuple[float, float, float] | None:
    """The goal detector before this issue: the largest red blob with pixel circularity >= 0.6."""
    cv2 = cv2_module()
    m = cv2.morphologyEx(red_mask(image).astype(np.uint8), cv2.MORPH_OPEN,
                         np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    best = None
    for c in contours:
        area = float(cv2.contourArea(c))
        perim = float(cv2.arcLength(c, True))
        if area < 20 or perim <= 0 or 4 * math.pi * area / perim ** 2 < 0.6:
            continue
        filled = np.zeros_like(m)
        cv2.drawContours(filled, [c], -1, 1, -1)
        mom = cv2.moments(filled, binaryImage=True)
        cand = (mom["m00"], mom["m10"] / mom["m00"], mom["m01"] / mom["m00"])
        if best is None or cand[0] > best[0]:
            best = cand
    return None if best is None else (best[1], best[2], math.sqrt(best[0] / math.pi))


def _angle_deg(a: float, b: float) -> float:
    return abs(math.degrees(math.atan2(math.sin(a - b), math.cos(a - b))))


@dataclass
class Tally:
    """One row of the table (a method at a size)."""

    frames: int = 0
    found: int = 0
    px: list[float] = field(default_factory=list)
    cm: list[float] = field(default_factory=list)
    heading: list[float] = field(default_factory=list)
    goal_ok: int = 0
    goal_wrong: int = 0
    goal_ambiguous: int = 0
    seconds: float = 0.0
    missed: list[str] = field(default_factory=list)
    goal_missed: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        def med(v: list[float]) -> float | None:
            return None if not v else round(float(np.median(v)), 2)

        def p90(v: list[float]) -> float | None:
            return None if not v else round(float(np.percentile(v, 90)), 2)

        return {"frames": self.frames, "detection": round(self.found / max(self.frames, 1), 4),
                "px_median": med(self.px), "px_p90": p90(self.px), "cm_median": med(self.cm),
                "cm_p90": p90(self.cm), "heading_median_deg": med(self.heading),
                "heading_p90_deg": p90(self.heading),
                "goal_found": round(self.goal_ok / max(self.frames, 1), 4),
                "goal_wrong": self.goal_wrong, "goal_ambiguous": self.goal_ambiguous,
                "ms_per_frame": round(1000 * self.seconds / max(self.frames, 1), 1),
                "missed": self.missed, "goal_missed": self.goal_missed}


def run(sizes: list[tuple[int, int]], seeds: dict[tuple[int, int], list[int]], frames: int,
        rooms: int, cameras: int) -> dict[str, dict[str, Any]]:
    """Every method on every frame; {"WxH/method": summary}."""
    out: dict[str, dict[str, Any]] = {}
    for w, h in sizes:
        rows = {k: Tally() for k in ("before", "after, no calibration", "after, calibrated")}
        for seed in seeds[(w, h)]:
            t0 = time.perf_counter()
            fr = list(generate_frames(frames, seed, rooms=rooms, cameras=cameras, width=w,
                                      height=h))
            print(f"{w}x{h} seed {seed}: {len(fr)} frames generated in "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
            for f in fr:
                assert f.goal is not None and f.camera_model is not None and f.marker
                truth_h = f.robot.floor.theta
                g = f.goal
                for name, row in rows.items():
                    row.frames += 1
                    t = time.perf_counter()
                    if name == "before":
                        r = before_locate(f.image)
                        pt = None if r is None else (r[0], r[1], None)
                        goal = before_goal(f.image)
                    else:
                        cal = name == "after, calibrated"
                        loc = (ArucoLocator(camera=f.camera_model, marker=f.marker,
                                            floor_mask=f.floor_mask) if cal else ArucoLocator())
                        try:
                            d = loc.locate(f.image)
                            pt = (d.x, d.y, d.floor_xy, d.floor_heading)
                        except RobotNotFound:
                            pt = None
                        try:
                            goal = detect_red_goal(
                                f.image, floor_mask=f.floor_mask,
                                homography=f.image_to_floor if cal else None,
                                radius=g.floor_radius if cal else None)
                        except GoalAmbiguous:
                            goal = None
                            row.goal_ambiguous += 1
                        except GoalNotFound:
                            goal = None
                    row.seconds += time.perf_counter() - t
                    if pt is None:
                        row.missed.append(str(f.frame_id))
                    else:
                        row.found += 1
                        row.px.append(math.hypot(pt[0] - f.robot.x, pt[1] - f.robot.y))
                        if len(pt) == 4 and pt[2] is not None:
                            row.cm.append(100 * math.hypot(pt[2][0] - f.robot.floor.x,
                                                           pt[2][1] - f.robot.floor.y))
                            row.heading.append(_angle_deg(pt[3], truth_h))
                    if goal is not None:
                        if math.hypot(goal[0] - g.x, goal[1] - g.y) <= g.radius:
                            row.goal_ok += 1
                        else:
                            row.goal_wrong += 1
                            row.goal_missed.append(str(f.frame_id))
                    else:
                        row.goal_missed.append(str(f.frame_id))
        for name, row in rows.items():
            out[f"{w}x{h}/{name}"] = row.summary()
    return out


def table(results: dict[str, dict[str, Any]]) -> str:
    """The results as a markdown table."""
    head = ("| size / method | frames | detection | px median (p90) | cm median (p90) | "
            "heading median (p90), deg | goal found | goal wrong | ambiguous | ms/frame |")
    lines = [head, "|" + " --- |" * 10]
    for key, s in results.items():
        def pair(a: Any, b: Any) -> str:
            return "-" if a is None else f"{a} ({b})"

        lines.append(f"| {key} | {s['frames']} | {100 * s['detection']:.1f} % | "
                     f"{pair(s['px_median'], s['px_p90'])} | {pair(s['cm_median'], s['cm_p90'])}"
                     f" | {pair(s['heading_median_deg'], s['heading_p90_deg'])} | "
                     f"{100 * s['goal_found']:.1f} % | {s['goal_wrong']} | "
                     f"{s['goal_ambiguous']} | {s['ms_per_frame']} |")
    return "\n".join(lines)


def check(results: dict[str, dict[str, Any]]) -> list[str]:
    """The issue's must-holds on the calibrated rows; the failures as sentences."""
    bad = []
    for key, s in results.items():
        if not key.endswith("after, calibrated"):
            continue
        size = key.split("/")[0]
        if s["detection"] < MUST["detection"]:
            bad.append(f"{size}: detection {s['detection']:.3f} < {MUST['detection']}")
        if size == "640x480" and (s["px_median"] or 1e9) > MUST["px_640"]:
            bad.append(f"{size}: px median {s['px_median']} > {MUST['px_640']}")
        if (s["cm_median"] or 1e9) > MUST["cm"]:
            bad.append(f"{size}: cm median {s['cm_median']} > {MUST['cm']}")
        if (s["heading_median_deg"] or 1e9) > MUST["heading_deg"]:
            bad.append(f"{size}: heading median {s['heading_median_deg']} > "
                       f"{MUST['heading_deg']}")
        if s["goal_found"] < MUST["goal"] or s["goal_wrong"]:
            bad.append(f"{size}: goal found {s['goal_found']:.3f} (>= {MUST['goal']}), "
                       f"wrong {s['goal_wrong']} (0)")
    return bad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", type=frame_size, default=[(640, 480), (1920, 1080)])
    ap.add_argument("--seeds", nargs="+", type=int, help="seeds for every size (default: "
                    "0 1 2 at 640x480, 0 1 at larger sizes)")
    ap.add_argument("--frames", type=int, default=8, help="frames per room and camera")
    ap.add_argument("--rooms", type=int, default=2)
    ap.add_argument("--cameras", type=int, default=2)
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args()
    seeds = {s: (a.seeds if a.seeds else ([0, 1, 2] if s == (640, 480) else [0, 1]))
             for s in a.sizes}
    results = run(a.sizes, seeds, a.frames, a.rooms, a.cameras)
    print(table(results))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump({"args": {"sizes": a.sizes, "seeds": {f"{w}x{h}": v for (w, h), v in
                                                            seeds.items()},
                                "frames": a.frames, "rooms": a.rooms, "cameras": a.cameras},
                       "results": results}, f, indent=1)
    bad = check(results)
    for b in bad:
        print(f"MUST-HOLD FAILS: {b}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
