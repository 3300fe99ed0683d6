"""Closed loop in the synthetic TPV world: plan, track, re-plan, detect collisions.

Each cycle renders the CCTV frame at the robot's pose, lays the keypoints around it, asks a
planner (any :class:`~select2plan.planners.base.TPVPlannerProtocol`; by default the world's
ground truth, :class:`~select2plan.planners.oracles.OracleTPVPlanner`) for a label sequence,
maps the labels to floor metres and drives a unicycle (or a differential drive) along them with
the Rust :class:`select2plan.PathTracker`. As in the paper, the robot re-plans once
``replan_after`` (1-2) points are tracked. A collision is the robot's disc touching a wall or an
obstacle footprint.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan import DifferentialDrive, PathTracker, Unicycle
from select2plan._deps import cv2_module
from select2plan.envs.tpv.frame import TPVFrame
from select2plan.envs.tpv.scene import TPVScene
from select2plan.envs.tpv.state import FloorPose
from select2plan.keypoints import KeypointParams
from select2plan.planners.base import TPVInput, TPVPlannerProtocol
from select2plan.planners.oracles.tpv import OracleTPVPlanner


def oracle_planner(horizon: int = 4) -> Callable[[TPVFrame], Sequence[int]]:
    """Deprecated: a frame -> labels callable over a frame's own ground truth. The closed loop
    now takes a planner: use :class:`~select2plan.planners.oracles.OracleTPVPlanner`."""
    warnings.warn("oracle_planner is deprecated: run_closed_loop takes a planner; use "
                  "select2plan.planners.oracles.OracleTPVPlanner(scene, horizon=...)",
                  DeprecationWarning, stacklevel=2)
    if horizon < 1:
        raise ValueError(f"horizon: must be at least 1, got {horizon}")

    def plan(frame: TPVFrame) -> Sequence[int]:
        gt = frame.ground_truth
        if gt is None or frame.goal is None or not gt.labels:
            return ()
        robot_to_goal = math.hypot(frame.robot.floor.x - frame.goal.floor_x,
                                   frame.robot.floor.y - frame.goal.floor_y)
        if gt.goal_distance >= robot_to_goal:
            return ()
        return tuple(gt.labels[:horizon])

    return plan


def frame_input(frame: TPVFrame) -> TPVInput:
    """What a planner sees of a synthetic frame: image, robot and goal pixels, floor mask,
    homography and camera model."""
    if frame.goal is None:
        raise ValueError("frame: has no goal to plan for")
    return TPVInput(image=frame.image, robot_xy=(frame.robot.x, frame.robot.y),
                    goal=(frame.goal.x, frame.goal.y, frame.goal.radius),
                    floor_mask=frame.floor_mask, room=frame.room, episode=frame.episode,
                    uid=frame.frame_id, floor_homography=frame.image_to_floor,
                    camera_model=frame.camera_model)


@dataclass(frozen=True)
class Localise:
    """Opt-in for :func:`run_closed_loop`: drive on the robot as the camera sees it, not on
    the simulator's pose. Every ``every`` control steps a frame is rendered at the robot's true
    pose and ``locator`` (default: :class:`~select2plan.perception.ArucoLocator` with the
    scene's camera model, marker and floor mask) finds the robot in it; a
    :class:`~select2plan.perception.track.RobotTrack` (floor metres) filters the detections
    and, between frames and through missed detections, predicts with the commanded twist. The
    path tracker steers on the track's pose; after more than ``max_missed_frames`` frames in a
    row without the robot the track is lost and the run stops. Planning and the judge (goal,
    collisions) still use the world."""

    every: int = 5
    max_missed_frames: int = 4
    locator: Any = None  # locate(image) -> RobotDetection, raising RobotNotFound

    def __post_init__(self) -> None:
        for name in ("every", "max_missed_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "every"
                                                                     else 0):
                raise ValueError(f"localise.{name}: expected an integer >= "
                                 f"{1 if name == 'every' else 0}, got {v!r}")
        if self.locator is not None and not callable(getattr(self.locator, "locate", None)):
            raise ValueError("localise.locator: expected an object with locate(image)")


@dataclass(frozen=True)
class Sighting:
    """One camera frame of a localised run: the control step, whether the robot was found,
    and the floor distance (m) from the track's pose to the true one after the frame."""

    step: int
    found: bool
    error: float


@dataclass
class PlanStep:
    """One planning cycle: where it started, the labels chosen and their floor waypoints (plus
    the goal itself when the plan ends within one ring spacing of it, with a clear segment)."""

    step: int
    pose: tuple[float, float, float]
    labels: tuple[int, ...]
    waypoints_floor: npt.NDArray[np.float64]
    waypoints_image: npt.NDArray[np.float64]
    frame: TPVFrame | None = None
    goal_appended: bool = False  # the goal was added after the labels (the finish)

    def to_json(self) -> dict[str, Any]:
        return {"step": self.step, "pose": [round(v, 5) for v in self.pose],
                "labels": list(self.labels), "goal_appended": self.goal_appended,
                "waypoints_floor": np.round(self.waypoints_floor, 4).tolist(),
                "waypoints_image": np.round(self.waypoints_image, 2).tolist()}


@dataclass
class ClosedLoopRun:
    """The outcome of :func:`run_closed_loop`. ``poses`` are floor (x, y, theta) per step."""

    poses: npt.NDArray[np.float64]
    plans: list[PlanStep] = field(default_factory=list)
    dt: float = 0.05
    collided: bool = False
    collision_step: int | None = None
    reached: bool = False
    stop_reason: str = ""
    goal_floor: tuple[float, float] = (0.0, 0.0)
    goal_distance: float = math.inf
    #: the frame of the last planning call when it returned no labels (kept with keep_frames):
    #: what the planner saw where the run stopped
    final_frame: TPVFrame | None = None
    #: the planner's reason for its last empty plan (``Plan.error``), if it gave one
    planner_error: str | None = None
    #: with ``localise``: every camera frame (found or not, the track's error)
    sightings: list[Sighting] = field(default_factory=list)

    @property
    def time_s(self) -> float:
        """Simulated seconds driven."""
        return (len(self.poses) - 1) * self.dt

    @property
    def path_length(self) -> float:
        """Floor metres driven."""
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())

    def to_json(self) -> dict[str, Any]:
        return {"reached": self.reached, "collided": self.collided,
                "collision_step": self.collision_step, "stop_reason": self.stop_reason,
                "planner_error": self.planner_error, "goal_floor": list(self.goal_floor),
                "goal_distance": round(self.goal_distance, 4),
                "time_s": round(self.time_s, 3), "path_length": round(self.path_length, 4),
                "dt": self.dt, "steps": len(self.poses) - 1,
                "plans": [p.to_json() for p in self.plans],
                "poses": np.round(self.poses, 4).tolist(),
                **({"sightings": [[s.step, s.found, round(s.error, 4)] for s in
                                  self.sightings]} if self.sightings else {})}


def run_closed_loop(
    scene: TPVScene,
    start: FloorPose | Sequence[float],
    goal_floor: Sequence[float],
    planner: TPVPlannerProtocol | None = None,
    *,
    replan_after: int = 2,
    dt: float = 0.05,
    max_time: float = 120.0,
    max_plans: int = 60,
    goal_tolerance: float | None = None,
    params: KeypointParams | None = None,
    wheel_base: float | None = None,
    max_wheel_speed: float | None = None,
    keep_frames: bool = True,
    tracker: dict[str, float] | None = None,
    localise: Localise | None = None,
) -> ClosedLoopRun:
    """Drive the robot from ``start`` toward ``goal_floor`` (metres), re-planning with
    ``planner`` every ``replan_after`` tracked points.

    ``planner`` is any TPV planner (``plan(inp, keypoints)``), given each rendered frame with
    its keypoints (laid with ``params``); by default the world's ground truth
    (:class:`~select2plan.planners.oracles.OracleTPVPlanner`). Stops at the goal (within
    ``goal_tolerance``, default the goal circle's radius plus the robot's), on a collision,
    when the planner returns no labels (and the robot is not near the goal), or after
    ``max_time`` / ``max_plans``. Every planner finishes on the goal: a plan whose last point is
    within one ring spacing of the goal, with a clear straight segment to it (robot radius +
    margin), gets the goal appended as its last waypoint. ``tracker``
    overrides PathTracker gains (floor metres and seconds). ``localise`` (:class:`Localise`)
    steers on the robot found in the camera's frames instead of the simulator's pose; the run
    stops with "lost the robot" when the track is lost.
    """
    if replan_after < 1:
        raise ValueError(f"replan_after: must be at least 1, got {replan_after}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be > 0, got {dt}")
    if not (math.isfinite(max_time) and max_time > 0):
        raise ValueError(f"max_time: must be > 0, got {max_time}")
    goal = (float(goal_floor[0]), float(goal_floor[1]))
    if not all(math.isfinite(v) for v in goal):
        raise ValueError(f"goal_floor: must be finite, got {goal_floor}")
    pose = start if isinstance(start, FloorPose) else FloorPose(*(float(v) for v in start))
    if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta)):
        raise ValueError(f"start: must be finite, got {pose}")
    if not scene.is_collision_free((pose.x, pose.y)):
        raise ValueError(f"start: the robot at ({pose.x:.3f}, {pose.y:.3f}) already touches "
                         "an obstacle or a wall")
    if planner is None:
        planner = OracleTPVPlanner(scene, params=params)
    elif not isinstance(planner, TPVPlannerProtocol):
        raise TypeError(f"planner: expected a TPV planner (name, plan(inp, keypoints)), got "
                        f"{type(planner).__name__}; wrap a label function in a class, or use "
                        "select2plan.planners.oracles.OracleTPVPlanner")
    tol = scene.goal_radius + scene.robot_radius if goal_tolerance is None else goal_tolerance
    if wheel_base is not None or max_wheel_speed is not None:
        if wheel_base is None or max_wheel_speed is None:
            raise ValueError("wheel_base: give both wheel_base and max_wheel_speed, or neither")
        body: Unicycle | DifferentialDrive = DifferentialDrive(
            pose.x, pose.y, pose.theta, wheel_base=wheel_base, max_wheel_speed=max_wheel_speed)
    else:
        body = Unicycle(pose.x, pose.y, pose.theta)

    poses = [body.pose]
    run = ClosedLoopRun(poses=np.zeros((0, 3)), dt=dt, goal_floor=goal)
    max_steps = int(math.ceil(max_time / dt))
    step = 0

    def at_goal() -> bool:
        return math.hypot(body.x - goal[0], body.y - goal[1]) <= tol

    eye = _Eye(scene, goal, localise, dt) if localise is not None else None
    if eye is not None and not eye.see(0, body.pose, None, run):
        run.stop_reason = "lost the robot: not found in the first frame"

    while eye is None or not eye.track.lost:
        if at_goal():
            run.reached, run.stop_reason = True, "reached the goal"
            break
        if len(run.plans) >= max_plans:
            run.stop_reason = f"gave up after {max_plans} plans"
            break
        if step >= max_steps:
            run.stop_reason = f"gave up after {max_time:g} s"
            break
        x, y, th = body.pose
        frame = scene.ground_truth(scene.render(FloorPose(x, y, th), goal_floor=goal,
                                                noise_seed=len(run.plans)), params)
        assert frame.keypoints is not None
        plan = planner.plan(frame_input(frame), keypoints=frame.keypoints)
        labels = tuple(int(v) for v in plan.labels)
        frame.keypoints.validate_labels(labels)
        wp_img = plan.waypoints_px()
        wp_floor = scene.to_floor(wp_img)
        finish = _finish_on_goal(scene, frame, labels, wp_img, wp_floor, goal)
        if finish:
            wp_floor = np.vstack([wp_floor, np.asarray(goal)[None]])
            wp_img = np.vstack([wp_img, scene.to_image(np.asarray(goal)[None])])
        if not len(wp_floor):
            run.stop_reason = "the planner returned no labels"
            run.planner_error = plan.error
            run.final_frame = frame if keep_frames else None
            break
        run.plans.append(PlanStep(step=step, pose=(x, y, th), labels=labels,
                                  waypoints_floor=wp_floor, waypoints_image=wp_img,
                                  frame=frame if keep_frames else None, goal_appended=finish))
        tr = PathTracker(wp_floor, **(tracker or {}))
        need = plan.points_before_replan(replan_after, len(wp_floor))
        while step < max_steps:
            v, w = tr.step(*(body.pose if eye is None else eye.pose), dt)
            if tr.done or tr.waypoints_reached >= need or at_goal():
                break
            body.step(v, w, dt)
            poses.append(body.pose)
            step += 1
            if not scene.is_collision_free((body.x, body.y)):
                run.collided, run.collision_step = True, step
                break
            if eye is not None and not eye.see(step, body.pose, (v, w), run):
                break
        if run.collided:
            run.stop_reason = "collision"
            break
    if eye is not None and eye.track.lost and not run.stop_reason:
        run.stop_reason = (f"lost the robot: not seen in {eye.opt.max_missed_frames + 1} "
                           "frames in a row")
    run.poses = np.asarray(poses, dtype=np.float64)
    run.goal_distance = math.hypot(body.x - goal[0], body.y - goal[1])
    return run


class _Eye:
    """The camera and the track of a localised run (:class:`Localise`)."""

    def __init__(self, scene: TPVScene, goal: tuple[float, float], opt: Localise,
                 dt: float) -> None:
        from select2plan.perception import ArucoLocator
        from select2plan.perception.track import RobotTrack

        self.scene, self.goal, self.opt, self.dt = scene, goal, opt, dt
        self.locator = opt.locator if opt.locator is not None else ArucoLocator(
            camera=scene.camera.model(), marker=scene.marker(), floor_mask=scene.floor_mask())
        # missed counts control steps: the steps between frames, then the frames missed
        self.track = RobotTrack(max_missed=opt.every * (opt.max_missed_frames + 1) - 1)
        self.pose = (0.0, 0.0, 0.0)

    def see(self, step: int, true_pose: tuple[float, float, float],
            twist: tuple[float, float] | None, run: ClosedLoopRun) -> bool:
        """Advance the track by one control step (a frame every ``every`` steps); False once
        the robot is lost."""
        from select2plan.perception import RobotNotFound

        det = None
        framed = step % self.opt.every == 0
        if framed:
            img = self.scene.render(FloorPose(*true_pose), goal_floor=self.goal,
                                    noise_seed=step).image
            try:
                det = self.locator.locate(img)
            except RobotNotFound:
                det = None
        if det is not None and (det.floor_xy is None or det.floor_heading is None):
            raise ValueError("localise.locator: a detection must carry floor_xy and "
                             "floor_heading (a locator with the scene's camera model)")
        st = self.track.update(det, self.dt, twist=twist)
        if st.lost or st.xy is None or st.heading is None:
            return False
        self.pose = (st.xy[0], st.xy[1], st.heading)
        if framed:
            run.sightings.append(Sighting(step, det is not None, math.hypot(
                st.xy[0] - true_pose[0], st.xy[1] - true_pose[1])))
        return True


def _finish_on_goal(scene: TPVScene, frame: TPVFrame, labels: Sequence[int],
                    wp_img: npt.NDArray[np.float64], wp_floor: npt.NDArray[np.float64],
                    goal: tuple[float, float]) -> bool:
    """Whether to append the goal to a plan: its last point (the robot for an empty plan) is
    within one ring spacing of the goal (pixels, or floor units for rings on the floor) and the
    straight floor segment to the goal keeps robot radius + margin from walls and furniture."""
    assert frame.keypoints is not None and frame.goal is not None
    p = frame.keypoint_params or KeypointParams.default(scene.width, scene.height)
    robot = np.array([frame.robot.floor.x, frame.robot.floor.y])
    last_floor = wp_floor[-1] if len(labels) else robot
    if p.on_floor:
        near = math.hypot(last_floor[0] - goal[0], last_floor[1] - goal[1])
    else:
        last_img = wp_img[-1] if len(labels) else np.array([frame.robot.x, frame.robot.y])
        near = math.hypot(last_img[0] - frame.goal.x, last_img[1] - frame.goal.y)
    if near > p.ring_spacing:
        return False
    need = scene.clearance_radius
    if not len(labels):  # a robot inside the inflation may still leave it straight to the goal
        need = min(need, float(scene.clearance(robot)[0]) - 1e-9)
    return bool(scene.segment_clearance(last_floor, np.asarray(goal))[0] >= need)


def draw_closed_loop(scene: TPVScene, run: ClosedLoopRun) -> npt.NDArray[np.uint8]:
    """A picture of the run: left, the first frame with its keypoints, the first chosen path
    (green) and the driven trajectory (blue); right, the last frame with every plan (light
    green) and the trajectory; a red cross marks a collision."""
    from select2plan.annotate import annotate_tpv

    cv2 = cv2_module()

    kept = [p for p in run.plans if p.frame is not None]
    if not kept and run.final_frame is None:
        raise ValueError("run: has no kept frames (run with keep_frames=True)")
    traj = scene.to_image(run.poses[:, :2])

    def panel(plan: PlanStep, plans: Sequence[PlanStep], title: str) -> npt.NDArray[np.uint8]:
        frame = plan.frame
        assert frame is not None and frame.keypoints is not None and frame.goal is not None
        ann = annotate_tpv(frame.image, frame.keypoints,
                           goal=(frame.goal.x, frame.goal.y, frame.goal.radius))
        img = ann.image.copy()
        thick = max(2, img.shape[1] // 320)
        for p in plans:
            pts = np.vstack([scene.to_image(np.array(p.pose[:2])[None]), p.waypoints_image])
            color = (60, 200, 60) if p is plan else (150, 230, 150)
            cv2.polylines(img, [np.round(pts).astype(np.int32)], False, color, thick,
                          cv2.LINE_AA)
        cv2.polylines(img, [np.round(traj).astype(np.int32)], False, (230, 120, 20), thick,
                      cv2.LINE_AA)
        if run.collided and run.collision_step is not None:
            cx, cy = np.round(traj[run.collision_step]).astype(int)
            s = 4 * thick
            cv2.line(img, (cx - s, cy - s), (cx + s, cy + s), (0, 0, 255), thick + 1)
            cv2.line(img, (cx - s, cy + s), (cx + s, cy - s), (0, 0, 255), thick + 1)
        cv2.rectangle(img, (0, 0), (img.shape[1], 26), (0, 0, 0), -1)
        cv2.putText(img, title, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1,
                    cv2.LINE_AA)
        return img

    status = ("reached" if run.reached else "collision" if run.collided else run.stop_reason)
    if run.final_frame is not None:  # where the planner gave up: what it saw there
        x, y, th = (float(v) for v in run.poses[-1])
        stop = PlanStep(step=len(run.poses) - 1, pose=(x, y, th), labels=(),
                        waypoints_floor=np.zeros((0, 2)), waypoints_image=np.zeros((0, 2)),
                        frame=run.final_frame)
        kept.append(stop)
    first = kept[0]
    title = (f"first plan {list(first.labels)}  (green) / driven (blue)" if first.labels
             else f"no plan: {run.planner_error or 'the planner returned no labels'}")
    left = panel(first, [first], title[:90])
    right = panel(kept[-1], run.plans, f"{len(run.plans)} plans, {run.time_s:.1f} s, "
                  f"{run.path_length:.2f} m: {status}")
    return np.hstack([left, np.full((left.shape[0], 6, 3), 255, np.uint8), right])


__all__ = ["ClosedLoopRun", "Localise", "PlanStep", "Sighting", "draw_closed_loop",
           "frame_input", "oracle_planner", "run_closed_loop"]
