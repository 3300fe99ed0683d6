"""Seeded random scenes and frames of the synthetic world, with ground truth.

A room on the floor plane (metres, z up): a rectangular or L-shaped floor, walls, furniture
(boxes, chairs, tables) as obstacles, a disc robot carrying an ArUco marker (DICT_4X4_50, id 0,
marker "up" = robot forward) and a red goal circle on the floor. A pinhole camera mounted
2.5-3.5 m high looks down at the room like a security camera. Same seed, same machine ->
byte-identical images and identical ground truth.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from select2plan.envs.tpv.camera import PinholeCamera
from select2plan.envs.tpv.frame import TPVFrame
from select2plan.envs.tpv.geometry import (
    FloatArray,
    edges,
    points_in_polygon,
    polygon_area,
    polygon_centroid,
    rect,
    segment_distances,
)
from select2plan.envs.tpv.groundtruth import NEIGHBOUR_RINGS, plan_keypoint_path
from select2plan.envs.tpv.raster import Materials
from select2plan.envs.tpv.scene import Cuboid, Obstacle, TPVScene
from select2plan.envs.tpv.state import FloorPose
from select2plan.errors import Select2PlanError
from select2plan.keypoints import KeypointParams

_BOX_COLORS = [(70, 125, 170), (60, 110, 150), (85, 140, 185), (150, 150, 150), (40, 40, 45),
               (180, 120, 60), (60, 150, 90)]
_CHAIR_COLORS = [(160, 80, 30), (40, 40, 170), (45, 45, 50), (60, 130, 60), (120, 120, 120),
                 (30, 120, 200)]
_TABLE_COLORS = [(90, 140, 190), (200, 205, 210), (60, 90, 120), (230, 230, 230)]
_FLOORS = [("tiles", (170.0, 176.0, 182.0)), ("tiles", (150.0, 165.0, 175.0)),
           ("wood", (95.0, 140.0, 180.0)), ("wood", (80.0, 115.0, 150.0)),
           ("carpet", (120.0, 105.0, 95.0)), ("carpet", (110.0, 115.0, 120.0))]
_WALLS = [(205.0, 215.0, 222.0), (190.0, 210.0, 225.0), (215.0, 215.0, 210.0),
          (200.0, 205.0, 195.0)]


def _jitter(rng: np.random.Generator, color: tuple[int, int, int], amount: float = 15.0
            ) -> tuple[int, int, int]:
    c = np.clip(np.asarray(color, dtype=np.float64) + rng.uniform(-amount, amount, 3), 0, 255)
    return (int(c[0]), int(c[1]), int(c[2]))


def _make_obstacle(kind: str, rng: np.random.Generator, cx: float, cy: float,
                   yaw: float) -> Obstacle:
    c, s = math.cos(yaw), math.sin(yaw)

    def at(u: float, v: float) -> tuple[float, float]:
        return (cx + u * c - v * s, cy + u * s + v * c)

    if kind == "box":
        lx, ly = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8)
        h = rng.uniform(0.3, 0.9)
        col = _jitter(rng, _BOX_COLORS[int(rng.integers(len(_BOX_COLORS)))])
        parts: tuple[Cuboid, ...] = (Cuboid((cx, cy), (lx, ly), 0.0, h, yaw, col),)
        if rng.random() < 0.3:  # a second, smaller box stacked on top
            top = _jitter(rng, col, 25)
            parts += (Cuboid(at(rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)),
                             (lx * 0.7, ly * 0.7), h, h + rng.uniform(0.15, 0.35),
                             yaw + rng.uniform(-0.3, 0.3), top),)
        fp = rect(cx, cy, lx, ly, yaw)
        return Obstacle("box", fp, max(p.z1 for p in parts), parts)
    if kind == "chair":
        w = rng.uniform(0.42, 0.52)
        sh = rng.uniform(0.42, 0.48)
        col = _jitter(rng, _CHAIR_COLORS[int(rng.integers(len(_CHAIR_COLORS)))])
        leg = (45, 45, 50)
        lw = 0.04
        parts = tuple(Cuboid(at(u * (w / 2 - lw), v * (w / 2 - lw)), (lw, lw), 0.0, sh, yaw, leg)
                      for u in (-1, 1) for v in (-1, 1))
        parts += (Cuboid((cx, cy), (w, w), sh, sh + 0.05, yaw, col),
                  Cuboid(at(-w / 2 + 0.03, 0.0), (0.05, w), sh + 0.05,
                         sh + 0.05 + rng.uniform(0.35, 0.5), yaw, col))
        return Obstacle("chair", rect(cx, cy, w, w, yaw), max(p.z1 for p in parts), parts)
    lx, ly = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9)
    h = rng.uniform(0.72, 0.77)
    col = _jitter(rng, _TABLE_COLORS[int(rng.integers(len(_TABLE_COLORS)))], 10)
    legc = (70, 70, 75)
    lw = 0.05
    parts = tuple(Cuboid(at(u * (lx / 2 - lw), v * (ly / 2 - lw)), (lw, lw), 0.0, h - 0.04,
                         yaw, legc) for u in (-1, 1) for v in (-1, 1))
    parts += (Cuboid((cx, cy), (lx, ly), h - 0.04, h, yaw, col),)
    return Obstacle("table", rect(cx, cy, lx, ly, yaw), h, parts)


def _room_polygon(rng: np.random.Generator) -> FloatArray:
    w, d = rng.uniform(4.5, 8.0), rng.uniform(4.0, 7.0)
    if rng.random() < 0.35:
        a, b = rng.uniform(0.3, 0.45) * w, rng.uniform(0.3, 0.45) * d
        corner = int(rng.integers(4))
        # L-shape: the rectangle minus one corner rectangle, counter-clockwise
        pts = [(0, 0), (w, 0), (w, d - b), (w - a, d - b), (w - a, d), (0, d)]
        poly = np.array(pts, dtype=np.float64)
        if corner in (1, 2):
            poly[:, 0] = w - poly[:, 0]
        if corner in (2, 3):
            poly[:, 1] = d - poly[:, 1]
        if polygon_area(poly) < 0:
            poly = poly[::-1].copy()
        return poly
    return np.array([(0, 0), (w, 0), (w, d), (0, d)], dtype=np.float64)


def _place_obstacles(poly: FloatArray, rng: np.random.Generator) -> list[Obstacle]:
    area = polygon_area(poly)
    count = min(int(area / 6.0) + int(rng.integers(2, 4)), 9)
    out: list[Obstacle] = []
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    a_wall, b_wall = edges(poly)
    for _ in range(count):
        kind = str(rng.choice(["box", "chair", "table"], p=[0.45, 0.35, 0.2]))
        for _attempt in range(60):
            cx, cy = rng.uniform(lo[0] + 0.3, hi[0] - 0.3), rng.uniform(lo[1] + 0.3, hi[1] - 0.3)
            yaw = float(rng.uniform(-math.pi, math.pi))
            if rng.random() < 0.5:
                yaw = float(rng.integers(4)) * math.pi / 2 + rng.uniform(-0.15, 0.15)
            obs = _make_obstacle(kind, rng, cx, cy, yaw)
            fp = obs.footprint
            if not points_in_polygon(fp, poly).all():
                continue
            fa, fb = edges(fp)
            if segment_distances(fa, fb, a_wall, b_wall).min() < 0.08:
                continue
            if any(segment_distances(fa, fb, *edges(o.footprint)).min() < 0.35
                   or points_in_polygon(fp[:1], o.footprint)[0]
                   or points_in_polygon(o.footprint[:1], fp)[0] for o in out):
                continue
            out.append(obs)
            break
    return out


def _camera_spots(poly: FloatArray) -> list[tuple[FloatArray, str]]:
    """Candidate mounting points: convex corners and middles of long walls, inset 0.2 m."""
    spots: list[tuple[FloatArray, str]] = []
    n = len(poly)
    for i in range(n):
        p, a, b = poly[i], poly[i - 1], poly[(i + 1) % n]
        e1, e2 = (p - a) / np.linalg.norm(p - a), (b - p) / np.linalg.norm(b - p)
        if e1[0] * e2[1] - e1[1] * e2[0] <= 0:
            continue  # reflex corner of an L
        n1, n2 = np.array([-e1[1], e1[0]]), np.array([-e2[1], e2[0]])
        bis = (n1 + n2) / np.linalg.norm(n1 + n2)
        spots.append((p + bis * 0.25, "corner"))
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        if np.linalg.norm(e) >= 4.0:
            nrm = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            spots.append(((a + b) / 2 + nrm * 0.2, "wall"))
    return [s for s in spots if points_in_polygon(s[0], poly)[0]]


def generate_scene(seed: int, room: int, camera: int, *, width: int = 640,
                   height: int = 480, variant: int = 0) -> TPVScene:
    """Room ``room`` of ``seed`` seen by its camera ``camera`` (all seeded, independent of the
    number of rooms or cameras asked for). ``variant`` > 0 re-draws room and camera from a
    derived seed (what :func:`generate_frames` does where a scene has no valid robot/goal
    pair); its ids then end in ``r<variant>``."""
    if width < 32 or height < 32:
        raise ValueError(f"width, height: must be at least 32 pixels, got {width}x{height}")
    if variant < 0:
        raise ValueError(f"variant: must be >= 0, got {variant}")
    extra = [int(variant)] if variant else []
    rr = np.random.default_rng([int(seed) & 0xFFFFFFFF, 1, int(room), *extra])
    poly = _room_polygon(rr)
    obstacles = _place_obstacles(poly, rr)
    floor, fcol = _FLOORS[int(rr.integers(len(_FLOORS)))]
    n_walls = len(poly)
    lengths = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    long_walls = np.flatnonzero(lengths > 2.5)
    door_wall = int(rr.choice(long_walls)) if len(long_walls) else -1
    board_wall = int(rr.choice(long_walls)) if len(long_walls) else -1
    mats = Materials(floor=floor, floor_color=fcol,
                     wall_color=_WALLS[int(rr.integers(len(_WALLS)))],
                     door_wall=door_wall,
                     door_at=float(rr.uniform(0.3, max(lengths[door_wall] - 1.2, 0.31)))
                     if door_wall >= 0 else 0.0,
                     board_wall=board_wall if board_wall != door_wall else (board_wall + 1)
                     % n_walls,
                     board_at=float(rr.uniform(0.3, 1.0)), texture_salt=int(rr.integers(1 << 16)))
    spots = _camera_spots(poly)
    order = rr.permutation(len(spots))
    rc = np.random.default_rng([int(seed) & 0xFFFFFFFF, 2, int(room), int(camera), *extra])
    pos2, _kind = spots[int(order[camera % len(order)])]
    if camera >= len(order):  # more cameras than spots: move along the same spot
        pos2 = pos2 + rc.uniform(-0.4, 0.4, 2)
        if not points_in_polygon(pos2, poly)[0]:
            pos2 = spots[int(order[camera % len(order)])][0]
    cam_h = float(rc.uniform(2.5, 3.5))
    centroid = poly.mean(axis=0) if len(poly) == 4 else polygon_centroid(poly)
    target = centroid + rc.uniform(-0.6, 0.6, 2)
    if not points_in_polygon(target, poly)[0]:
        target = centroid
    # aim a little beyond the centre so the far floor, not the near wall, fills the picture
    target = pos2 + (target - pos2) * rc.uniform(0.9, 1.15)
    cam = PinholeCamera.look_at([pos2[0], pos2[1], cam_h], [target[0], target[1], 0.0],
                                hfov_deg=float(rc.uniform(80.0, 95.0)), width=width,
                                height=height)
    room_id = f"synth{seed}-room{room:02d}" + (f"r{variant}" if variant else "")
    return TPVScene(poly, obstacles, cam, room=room_id, camera_id=f"{room_id}-cam{camera:02d}",
                    wall_height=max(3.8, cam_h + 0.4), materials=mats,
                    seed=(int(seed) * 1_000_003 + room * 1009 + camera + 7919 * variant)
                    & 0xFFFFFFFF)


def generate_scenes(seed: int, rooms: int = 1, cameras: int = 1, *, width: int = 640,
                    height: int = 480) -> list[TPVScene]:
    """``rooms`` x ``cameras`` scenes, room-major."""
    if rooms < 1 or cameras < 1:
        raise ValueError(f"rooms, cameras: must be at least 1, got {rooms}, {cameras}")
    return [generate_scene(seed, r, c, width=width, height=height)
            for r in range(rooms) for c in range(cameras)]


class NoValidPairError(Select2PlanError, RuntimeError):
    """:func:`sample_frame` found no valid robot/goal pair in a scene (also a RuntimeError, as
    before); :func:`generate_frames` re-draws instead of raising it."""


#: How often :func:`generate_frames` re-draws one frame (derived seed) before the scene.
FRAME_REDRAWS = 3
#: How often it re-draws a scene (room and camera, derived seed) that yields no first frame.
SCENE_REDRAWS = 6


@dataclass
class _SampleConfig:
    """How :func:`sample_frame` draws a robot and a goal."""

    min_goal_distance: float = 1.5
    goal_tolerance: float = 0.75
    border: float = 0.05  # share of the image size kept free at the border
    attempts: int = 400


def sample_frame(scene: TPVScene, rng: np.random.Generator, *, blocked: bool,
                 params: KeypointParams | None = None, noise_seed: int = 0,
                 frame_id: str | None = None) -> TPVFrame:
    """A random robot pose and goal in ``scene`` with ground truth.

    Robot and goal stand in free space (clearance > robot radius + margin), both visible on the
    floor mask, at least 1.5 m apart; with ``blocked`` the straight line between them crosses
    an inflated obstacle; the reachable keypoint nearest the goal is within 0.75 m of it.
    """
    cfg = _SampleConfig()
    p = params or KeypointParams.default(scene.width, scene.height)
    lo, hi = scene.floor_polygon.min(axis=0), scene.floor_polygon.max(axis=0)
    need = scene.clearance_radius + 0.05
    w, h = scene.width, scene.height
    bx, by = cfg.border * w, cfg.border * h

    def candidates(k: int) -> FloatArray:
        pts = rng.uniform(lo, hi, size=(k, 2))
        ok = scene.clearance(pts) >= need
        px = scene.to_image(pts)
        ok &= ((px[:, 0] > bx) & (px[:, 0] < w - 1 - bx) & (px[:, 1] > by)
               & (px[:, 1] < h - 1 - by))
        ok &= scene.floor_point_visible(pts)
        return pts[ok]

    for _ in range(cfg.attempts):
        robots = candidates(16)
        if not len(robots):
            continue
        robot = robots[0]
        goals = candidates(32)
        if not len(goals):
            continue
        far = np.linalg.norm(goals - robot, axis=1) >= cfg.min_goal_distance
        goals = goals[far]
        if not len(goals):
            continue
        cut = scene.segment_clearance(np.repeat(robot[None], len(goals), 0), goals)
        goals = goals[(cut < scene.clearance_radius) == blocked]
        if not len(goals):
            continue
        goal = goals[0]
        theta = float(rng.uniform(-math.pi, math.pi))
        pose = FloorPose(float(robot[0]), float(robot[1]), theta)
        state = scene.robot_state(pose)
        kps = p.compute(scene.floor_mask(), (state.x, state.y), homography=scene.image_to_floor)
        gt = plan_keypoint_path(scene, kps, robot, goal,
                                neighbour_radius=NEIGHBOUR_RINGS * p.ring_spacing,
                                on_floor=p.on_floor)
        if gt.final_label is None or gt.goal_distance > cfg.goal_tolerance or len(gt.labels) < 2:
            continue
        frame = scene.render(pose, goal_floor=(float(goal[0]), float(goal[1])),
                             noise_seed=noise_seed)
        return dataclasses.replace(frame, keypoints=kps, keypoint_params=p, ground_truth=gt,
                                   frame_id=frame_id)
    raise NoValidPairError(f"scene {scene.camera_id}: no valid robot/goal pair found "
                           f"in {cfg.attempts} attempts")


def generate_frames(n: int, seed: int, *, rooms: int = 1, cameras: int = 1, width: int = 640,
                    height: int = 480, blocked_fraction: float = 0.5,
                    params: KeypointParams | None = None,
                    redraws: list[dict[str, Any]] | None = None) -> Iterator[TPVFrame]:
    """``n`` frames per (room, camera), room-major then camera then frame, with ground truth.

    A fraction ``blocked_fraction`` of frames (chosen per frame by the seeded draw) has an
    inflated obstacle across the straight line from robot to goal. Each frame depends only on
    (seed, room, camera, frame index), so asking for more frames or rooms extends, never
    changes, what was generated before. Never dies on a seed: a frame whose draw finds no
    valid robot/goal pair is drawn again from a derived seed (up to :data:`FRAME_REDRAWS`
    times), and a room/camera that yields no first frame is replaced by
    ``generate_scene(..., variant=v)`` (v = 1.. :data:`SCENE_REDRAWS`); each replacement is
    appended to ``redraws`` (what ``select2plan synth tpv`` records in ``dataset.json``).
    """
    if n < 1:
        raise ValueError(f"n: must be at least 1, got {n}")
    if not 0.0 <= blocked_fraction <= 1.0:
        raise ValueError(f"blocked_fraction: must be in [0, 1], got {blocked_fraction}")
    if rooms < 1 or cameras < 1:
        raise ValueError(f"rooms, cameras: must be at least 1, got {rooms}, {cameras}")
    log = redraws if redraws is not None else []
    for r in range(rooms):
        for c in range(cameras):
            yield from _scene_frames(n, seed, r, c, blocked_fraction, params, width, height,
                                     log)


def _draw_frame(scene: TPVScene, seed: int, r: int, c: int, i: int, blocked_fraction: float,
                params: KeypointParams | None, log: list[dict[str, Any]], *,
                flip: bool) -> TPVFrame | None:
    """Frame ``i`` of a scene, re-drawn from derived seeds (then, with ``flip``, with the
    blocked/unblocked draw flipped) when its draw fails; None when every draw fails."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 3, r, c, i])
    blocked = bool(rng.random() < blocked_fraction)
    frame_id = f"{scene.camera_id}-{i:05d}"
    reason = ""
    tries = 2 * FRAME_REDRAWS + 2 if flip else FRAME_REDRAWS + 1
    for k in range(tries):
        if k:
            rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 3, r, c, i, k])
        want = blocked if k <= FRAME_REDRAWS else not blocked
        try:
            frame = sample_frame(scene, rng, blocked=want, params=params, noise_seed=i,
                                 frame_id=frame_id)
        except NoValidPairError as e:
            reason = str(e)
            continue
        if k:
            log.append({"frame": frame_id, "redraw": k, "blocked": want, "reason": reason})
        return frame
    return None


def _scene_frames(n: int, seed: int, r: int, c: int, blocked_fraction: float,
                  params: KeypointParams | None, width: int, height: int,
                  log: list[dict[str, Any]]) -> Iterator[TPVFrame]:
    scene = generate_scene(seed, r, c, width=width, height=height)
    first = _draw_frame(scene, seed, r, c, 0, blocked_fraction, params, log, flip=False)
    variant = 0
    while first is None:
        if variant >= SCENE_REDRAWS:
            raise NoValidPairError(f"scene {scene.camera_id}: no valid robot/goal pair after "
                                   f"{SCENE_REDRAWS} re-draws of the room and camera")
        old = scene.camera_id
        variant += 1
        scene = generate_scene(seed, r, c, width=width, height=height, variant=variant)
        log.append({"scene": old, "replaced_by": scene.camera_id, "variant": variant,
                    "reason": "no valid robot/goal pair", "description": scene.describe()})
        first = _draw_frame(scene, seed, r, c, 0, blocked_fraction, params, log, flip=False)
    yield first
    for i in range(1, n):
        # the scene has valid pairs (frame 0 is one), so a later frame keeps drawing
        frame = _draw_frame(scene, seed, r, c, i, blocked_fraction, params, log, flip=True)
        if frame is None:
            raise NoValidPairError(f"scene {scene.camera_id}: frame {i} found no valid "
                                   f"robot/goal pair in {2 * FRAME_REDRAWS + 2} draws")
        yield frame


__all__ = ["FRAME_REDRAWS", "SCENE_REDRAWS", "NoValidPairError", "generate_frames",
           "generate_scene", "generate_scenes", "sample_frame"]
