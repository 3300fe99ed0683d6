"""The ``select2plan_tpv`` node's logic without rclpy: perception of a frame, the plan worker and
the control step.

Three paths, so the control step never waits: :meth:`TPVController.perceive` (the perception
worker: robot and goal from the latest frame), the plan worker (one thread: the planner, which may
be a VLM taking seconds) and :meth:`TPVController.command` (the control timer: the Rust
:class:`select2plan.PathTracker` on the current plan, from the last seen pose propagated by the
commands sent since that frame was taken). As in the in-process closed loop
(``envs/tpv/closed_loop.py``), the next plan is asked for once ``replan_after`` points of the
current one are tracked, and a plan that ends near the goal gets the goal appended.

Safety: the command is zero (and ``state`` says why) when no frame came for ``image_timeout``
seconds, the last located pose is older than ``pose_timeout``, the frame was bad (encoding,
size), the robot or the goal was not found or the goal is off the floor, a plan failed, or the
robot is at the goal. A zero command is also what :meth:`stop` returns (on shutdown).

A locator that gives a position and no heading (a YOLO box) starts the heading bootstrap
(:class:`HeadingBootstrap`): the tracker never runs while the heading is unknown; the robot
creeps straight ahead, slowly and a bounded distance, only when the floor around it is free
in every direction, and the heading is the direction it moved. After that the robot track
(:class:`RobotTrack`, moved by the commanded twist and corrected by the detections) keeps it.
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan import PathTracker
from select2plan.envs.tpv.camera import apply_homography
from select2plan.errors import InputError
from select2plan.keypoints import KeypointParams
from select2plan.perception.calibration import Calibration
from select2plan.perception.track import RobotTrack
from select2plan.planners.base import Plan, TPVInput, TPVPlannerProtocol

STATES = ("idle", "bootstrapping", "planning", "tracking", "reached", "failed")


@dataclass(frozen=True)
class ControlSettings:
    """The node's control parameters (ROS parameters of the same names)."""

    control_rate: float = 10.0      # Hz of the control timer (and of cmd_vel)
    replan_after: int = 2           # tracked points of a plan before the next one is asked for
    image_timeout: float = 2.0      # s without a frame -> stop
    pose_timeout: float = 5.0       # s since the frame the pose was located in -> stop
    goal_tolerance: float = 0.25    # m from the goal -> reached
    retry_after: float = 1.0        # s after a failed plan before the next try
    max_missed_frames: int = 3      # frames the robot track bridges when the robot is not found
    robot_radius: float = 0.2       # m: the robot's footprint (bootstrap clearance, box anchor)
    safety_margin: float = 0.05     # m beyond robot_radius the geometric planner keeps
    creep_distance: float = 0.2     # m: the most the heading bootstrap drives the robot
    creep_speed: float = 0.05       # m/s: the heading bootstrap's straight creep
    gains: dict[str, float] = field(default_factory=dict)  # PathTracker overrides

    def __post_init__(self) -> None:
        for name in ("control_rate", "image_timeout", "pose_timeout", "goal_tolerance",
                     "retry_after", "creep_distance", "creep_speed"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be a positive number, got {v!r}")
        for name in ("robot_radius", "safety_margin"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name}: must be a number >= 0 (m), got {v!r}")
        if self.creep_speed > 0.2:
            raise InputError(f"creep_speed: the heading bootstrap creeps; at most 0.2 m/s, "
                             f"got {self.creep_speed!r}")
        if not HeadingBootstrap.MIN_CREEP <= self.creep_distance <= 1.0:
            raise InputError(f"creep_distance: the heading bootstrap creeps; between "
                             f"{HeadingBootstrap.MIN_CREEP:g} and 1 m, got "
                             f"{self.creep_distance!r}")
        if not isinstance(self.replan_after, int) or self.replan_after < 1:
            raise InputError(f"replan_after: must be an integer >= 1, got {self.replan_after!r}")
        if isinstance(self.max_missed_frames, bool) or not isinstance(
                self.max_missed_frames, int) or self.max_missed_frames < 0:
            raise InputError(f"max_missed_frames: must be an integer >= 0, got "
                             f"{self.max_missed_frames!r}")


@dataclass(frozen=True)
class Observation:
    """What one frame showed: its time ``stamp`` (s), the image, the robot (pixel, floor pose)
    and the goal (pixel x, y, r and floor x, y); ``error`` when it could not be read."""

    stamp: float
    image: npt.NDArray[np.uint8] | None = None
    robot_px: tuple[float, float] | None = None
    robot_floor: tuple[float, float, float] | None = None
    goal_px: tuple[float, float, float] | None = None
    goal_floor: tuple[float, float] | None = None
    error: str | None = None
    robot_fix: tuple[float, float] | None = None  # floor x, y when the heading is not known


@dataclass(frozen=True)
class Command:
    """One control step's output: (v m/s, omega rad/s), the state and why."""

    v: float
    omega: float
    state: str
    error: str | None = None


def floor_heading(cal: Calibration, xy: tuple[float, float], image_heading: float) -> float:
    """A heading in the image (rad, y down) at pixel ``xy`` as a floor heading (CCW from +x),
    through the calibration's homography."""
    p = np.array([[xy[0], xy[1]], [xy[0] + 5.0 * math.cos(image_heading),
                                   xy[1] + 5.0 * math.sin(image_heading)]])
    f = apply_homography(cal.homography, p)
    return math.atan2(f[1, 1] - f[0, 1], f[1, 0] - f[0, 0])


def goal_from_point(cal: Calibration, x: float, y: float, frame_id: str
                    ) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """A goal given as a point (the ``goal`` topic's ``PointStamped``): in pixels when
    ``frame_id`` is ``"pixel"``, else floor coordinates. Returns ((x, y, r) pixels, (x, y)
    floor), the radius being the calibration's goal radius (0.2 m without one) as seen at that
    point; InputError for a point that is not finite or off the floor (outside the frame or
    the calibration's floor mask)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"goal: ({x}, {y}) is not a finite point")
    H = np.asarray(cal.homography, np.float64)
    r = float(cal.goal_radius or 0.2)
    if frame_id == "pixel":
        fx, fy = apply_homography(H, [[x, y]])[0]
        px, py = x, y
    else:
        fx, fy = x, y
        px, py = apply_homography(np.linalg.inv(H), [[x, y]])[0]
    if not (math.isfinite(float(px)) and math.isfinite(float(py))
            and math.isfinite(float(fx)) and math.isfinite(float(fy))):
        raise InputError(f"goal: ({x}, {y}) in frame {frame_id!r} is beyond the horizon")
    ring = apply_homography(np.linalg.inv(H), [[fx + r, fy]])[0]
    goal_px = (float(px), float(py), float(np.hypot(ring[0] - px, ring[1] - py)))
    mask = cal.floor_mask
    xi, yi = int(round(goal_px[0])), int(round(goal_px[1]))
    if mask is not None:
        h, w = mask.shape
        if not (0 <= xi < w and 0 <= yi < h) or not mask[yi, xi]:
            raise InputError(f"goal: ({x:g}, {y:g}) in frame {frame_id!r} is at pixel "
                             f"({goal_px[0]:.1f}, {goal_px[1]:.1f}), off the floor (outside the "
                             "frame or the calibration's floor mask)")
    return goal_px, (float(fx), float(fy))


def floor_disc_blocked(cal: Calibration, xy: tuple[float, float], radius: float,
                       step: float = 0.02) -> str | None:
    """Whether the floor disc of ``radius`` metres around ``xy`` (floor) is free per the
    calibration's floor mask: None when every sample (rings ``step`` m apart, points ``step``
    m apart on each ring) is on the floor mask inside the frame, else where it is not (the
    nearest blocked sample: distance and direction, CCW from the floor's +x)."""
    near = nearest_blocked(cal, xy, radius, step)
    if near is None:
        return None
    return (f"not floor (calibration's floor mask) {near[0]:.2f} m from the robot toward "
            f"{math.degrees(near[1]):.0f} deg")


def nearest_blocked(cal: Calibration, xy: tuple[float, float], radius: float,
                    step: float = 0.02) -> tuple[float, float] | None:
    """The nearest sample of the floor disc of ``radius`` m around ``xy`` (as in
    :func:`floor_disc_blocked`) that is not floor or outside the frame: (distance m,
    direction rad CCW from the floor's +x); None when the whole disc is free."""
    mask = cal.floor_mask
    assert mask is not None
    n_r = max(1, int(math.ceil(radius / step)))
    rs = np.linspace(0.0, radius, n_r + 1)
    pts, where = [], []
    for r in rs:
        n_a = max(8, int(math.ceil(2 * math.pi * r / step)))
        a = np.linspace(0.0, 2 * math.pi, n_a, endpoint=False)
        pts.append(np.stack([xy[0] + r * np.cos(a), xy[1] + r * np.sin(a)], axis=1))
        where.append(np.stack([np.full(n_a, r), a], axis=1))
    floor, polar = np.vstack(pts), np.vstack(where)
    px = apply_homography(np.linalg.inv(np.asarray(cal.homography, np.float64)), floor)
    h, w = mask.shape
    ok = np.all(np.isfinite(px), axis=1)
    xi = np.where(ok, np.round(px[:, 0]), -1).astype(np.int64)
    yi = np.where(ok, np.round(px[:, 1]), -1).astype(np.int64)
    ok &= (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    ok[ok] = mask[yi[ok], xi[ok]]
    if ok.all():
        return None
    i = int(np.flatnonzero(~ok)[0])  # samples go outwards: the first is the nearest
    return float(polar[i][0]), float(polar[i][1])


class HeadingBootstrap:
    """The heading of a robot that a locator finds without one (a YOLO box), learned by
    driving it: the rclpy-free state machine of the node (phases ``rest`` -> ``creep`` ->
    ``settle`` -> ``done``, or ``failed``).

    - ``rest``: the robot stands (zero command); the last ``REST_FIXES`` position fixes taken
      after it stopped give its position and the detection noise (their RMS spread; it waits,
      stopped, while that is over ``creep_distance / NOISE_FACTOR``). It creeps only as far
      as the floor around it is free in EVERY direction per the calibration's floor mask (the
      heading is unknown, so any direction may be the one it drives): this creep's distance
      is ``creep_distance``, shortened to the free radius minus ``robot_radius`` and one
      sample step when an obstacle is nearer. A creep shorter than ``MIN_CREEP`` m is not
      tried: it stays stopped, the error names where the floor is not free, and each new fix
      checks again (someone may move the robot).
    - ``creep``: straight ahead at ``creep_speed`` (linear only), stopped once the commanded
      distance (speed x time, what the base drives) reaches this creep's distance, or earlier
      when a fix shows the robot that far from where it stood.
    - ``settle``: stopped; ``REST_FIXES`` fixes from frames taken ``SETTLE`` s after the stop
      give the end position. The displacement is accepted when it is at least half this
      creep's distance and ``NOISE_FACTOR`` times the detection noise: then the heading is its
      direction (``done``). Otherwise ``failed`` (final: the robot did not move as commanded,
      or the detector is too noisy; the robot stays stopped until the node is restarted).

    An interruption (stale image, robot not found, old pose: the controller stops the robot)
    sends a creep or settle back to ``rest``; a new creep checks the floor again from where
    the robot then stands.
    """

    REST_FIXES = 3
    NOISE_FACTOR = 5.0
    MIN_CREEP = 0.05  # m: a shorter creep is not tried (its heading would be too coarse)
    STEP = 0.02  # m between the floor disc's samples
    SETTLE = 0.3  # s after the stop before a frame counts as showing the robot at rest

    def __init__(self, cal: Calibration, *, creep_distance: float, creep_speed: float,
                 robot_radius: float, since: float = -math.inf) -> None:
        self.cal = cal
        self.creep_distance = float(creep_distance)
        self.creep_speed = float(creep_speed)
        self.robot_radius = float(robot_radius)
        self.phase = "rest"
        self.error: str | None = None
        self.heading: float | None = None
        self.position: tuple[float, float] | None = None
        self.creeps = 0
        self._since = float(since)  # fixes from frames taken before are not counted
        self._fixes: list[tuple[float, float, float]] = []
        self._start: tuple[float, float] | None = None
        self._noise = 0.0
        self.creep = self.creep_distance  # this creep's distance (shortened near obstacles)
        self._t_creep = 0.0
        self._t_stop = 0.0

    @staticmethod
    def _mean(fixes: list[tuple[float, float, float]]) -> tuple[tuple[float, float], float]:
        p = np.asarray([f[1:] for f in fixes], dtype=np.float64)
        m = p.mean(axis=0)
        return (float(m[0]), float(m[1])), float(np.sqrt(((p - m) ** 2).sum(axis=1).mean()))

    def interrupt(self, now: float) -> None:
        """The controller stopped the robot for another reason: a creep or settle starts over
        (from ``rest``, counting only frames taken after ``now`` + SETTLE)."""
        if self.phase in ("creep", "settle") or (self.phase == "rest" and self._fixes):
            self.phase, self._fixes, self._since = "rest", [], now + self.SETTLE
            self.error = None

    def add_fix(self, stamp: float, xy: tuple[float, float]) -> None:
        """A located position (floor metres) in the frame taken at ``stamp``."""
        if self.phase in ("rest", "settle") and stamp >= self._since:
            self._fixes.append((float(stamp), float(xy[0]), float(xy[1])))
            del self._fixes[:-self.REST_FIXES]
        elif self.phase == "creep" and stamp > self._t_creep and self._start is not None:
            if math.hypot(xy[0] - self._start[0], xy[1] - self._start[1]) >= self.creep:
                self._t_creep = -math.inf  # far enough: stop at the next step

    def step(self, now: float) -> float:
        """The linear speed to command now (m/s; the angular one is always 0); ``phase`` and
        ``error`` say what it is doing or why it is stopped."""
        if self.phase == "rest":
            if len(self._fixes) < self.REST_FIXES:
                return 0.0
            start, self._noise = self._mean(self._fixes)
            if self.NOISE_FACTOR * self._noise > self.creep_distance:
                # not standing still, or a detector too noisy for the creep to tell anything
                self.error = (f"heading bootstrap: the robot's position fixes at rest spread "
                              f"{self._noise:.3f} m (more than creep_distance / "
                              f"{self.NOISE_FACTOR:g}): waiting for steady fixes; stopped")
                return 0.0
            reach = self.creep_distance + self.robot_radius
            near = nearest_blocked(self.cal, start, reach, self.STEP)
            creep = self.creep_distance if near is None else \
                min(self.creep_distance, near[0] - self.robot_radius - self.STEP)
            if creep < self.MIN_CREEP:
                assert near is not None
                self.error = (f"heading bootstrap: the robot's heading is unknown (the locator "
                              f"gives a position only) and the floor around it is not free in "
                              f"every direction far enough for a creep of {self.MIN_CREEP:g} m "
                              f"(+ robot_radius {self.robot_radius:g} m): not floor "
                              f"(calibration's floor mask) {near[0]:.2f} m from the robot "
                              f"toward {math.degrees(near[1]):.0f} deg; stopped (move the "
                              "robot into the open, or use ArUco / robot_source:=topic)")
                return 0.0
            self.error, self._start, self.creep = None, start, creep
            self.phase, self._t_creep, self._fixes = "creep", now, []
            self.creeps += 1
        if self.phase == "creep":
            if self._t_creep != -math.inf and \
                    (now - self._t_creep) * self.creep_speed < self.creep:
                return self.creep_speed
            self.phase, self._t_stop = "settle", now
            self._since, self._fixes = now + self.SETTLE, []
            return 0.0
        if self.phase == "settle":
            if len(self._fixes) < self.REST_FIXES:
                return 0.0
            assert self._start is not None
            end, noise = self._mean(self._fixes)
            noise = max(noise, self._noise)
            dx, dy = end[0] - self._start[0], end[1] - self._start[1]
            moved = math.hypot(dx, dy)
            need = max(0.5 * self.creep, self.NOISE_FACTOR * noise)
            if moved < need:
                self.phase = "failed"
                self.error = (f"heading bootstrap: after a straight creep of "
                              f"{self.creep:.3g} m commanded the robot was located "
                              f"only {moved:.3f} m from where it stood (detection noise "
                              f"{noise:.3f} m; {need:.3f} m needed): heading not accepted; "
                              "stopped (does the base move? is the detector stable? restart "
                              "the node to try again)")
                return 0.0
            self.heading, self.position, self.phase = math.atan2(dy, dx), end, "done"
        return 0.0

    @property
    def done(self) -> bool:
        """Whether the heading is known."""
        return self.phase == "done"


class LastSeenGoal:
    """The goal from each frame through ``detect(image)``, and, as the fallback when a frame
    shows none (the robot standing on or next to the disc hides it), the last one seen: the
    goal of a fixed camera does not move. An ambiguous goal (several discs) stays an error."""

    def __init__(self, detect: Callable[[npt.NDArray[np.uint8]], Any]) -> None:
        self.detect = detect
        self.last: Any = None
        self.fallbacks = 0

    def __call__(self, image: npt.NDArray[np.uint8]) -> Any:
        from select2plan.perception import GoalAmbiguous, GoalNotFound

        try:
            self.last = self.detect(image)
        except GoalAmbiguous:
            raise
        except GoalNotFound:
            if self.last is None:
                raise
            self.fallbacks += 1
        return self.last


class TPVController:
    """Plans with ``planner`` on a worker thread and tracks the plans on the floor of ``cal``.

    ``clock()`` gives the time in seconds (the node's ROS clock); ``on_plan(plan, waypoints
    floor [n, 2], waypoints image [n, 2], observation)`` is called on the worker after each
    plan (to publish ``plan`` and ``annotated_image``); ``log(message)`` receives each
    distinct error once, until the error clears; ``info(message)`` (default: ``log``) the
    normal events worth a line (the heading bootstrap's result).
    """

    def __init__(self, cal: Calibration, planner: TPVPlannerProtocol, settings: ControlSettings,
                 *, clock: Callable[[], float], log: Callable[[str], None] = print,
                 info: Callable[[str], None] | None = None,
                 on_plan: Callable[..., None] | None = None,
                 keypoints: KeypointParams | None = None) -> None:
        if cal.floor_mask is None:
            raise InputError("--calibration: has no floor mask (floor_mask.png); the planner "
                             "needs one (select2plan calibrate tpv --floor-mask ...)")
        self.cal = cal
        self.planner = planner
        self.settings = settings
        self.keypoints = keypoints or KeypointParams.default(cal.width, cal.height)
        self._clock = clock
        self._log = log
        self._info = info or log
        self._on_plan = on_plan
        self._lock = threading.Lock()
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="planner")
        self._pending: concurrent.futures.Future[Any] | None = None
        self._last_image: float | None = None
        self._obs: Observation | None = None
        self._tracker: PathTracker | None = None
        self._need = 1
        self._labels: tuple[int, ...] = ()
        self._plan_error: str | None = None
        self._failed_at: float | None = None
        self._sent: deque[tuple[float, float, float]] = deque(maxlen=4096)
        self.track = RobotTrack(max_missed=settings.max_missed_frames)
        self._track_stamp: float | None = None
        self.bootstrap = self._new_bootstrap()
        self._heading_known = False  # for a locator without heading: the bootstrap's or track's
        self._boot_seen: float | None = None
        self._heading_state: str | None = None
        self._handover: tuple[float, tuple[float, float, float]] | None = None
        self._logged: str | None = None
        self.plans = 0
        self.state = "idle"
        self.error: str | None = None
        self.pose: tuple[float, float, float] | None = None

    # ---- inputs ---------------------------------------------------------------------------

    def frame_received(self, stamp: float) -> None:
        """A frame taken at ``stamp`` arrived (even one that turns out bad): the image is as
        fresh as that (never less fresh than an earlier frame)."""
        with self._lock:
            if self._last_image is None or stamp > self._last_image:
                self._last_image = stamp

    def observe(self, obs: Observation) -> None:
        """The perception of the latest frame (or its error)."""
        with self._lock:
            if self._obs is None or obs.stamp >= self._obs.stamp or obs.error is not None:
                self._obs = obs

    def _new_bootstrap(self, since: float = -math.inf) -> HeadingBootstrap:
        s = self.settings
        return HeadingBootstrap(self.cal, creep_distance=s.creep_distance,
                                creep_speed=s.creep_speed, robot_radius=s.robot_radius,
                                since=since)

    def perceive(self, image: npt.NDArray[np.uint8], stamp: float, locate: Callable[..., Any],
                 goal: Callable[..., Any]) -> Observation:
        """Locate the robot (``locate(image)`` -> RobotDetection) and the goal (``goal(image)``
        -> (x, y, r) pixels, or a floor (x, y) tuple marked by ``goal_floor``) in ``image``;
        the Observation (with ``error`` for a bad frame, robot not found, goal off the floor).
        A robot located without a heading (a YOLO box) whose heading is not known yet gives
        ``robot_fix`` (floor x, y) instead of ``robot_floor``: the heading bootstrap's input."""
        from select2plan.perception import GoalNotFound, RobotNotFound

        try:
            self.cal.check_image(image, "image")
            det, heading = self._tracked(locate, image, stamp)
            assert det.floor_xy is not None
            fx, fy = float(det.floor_xy[0]), float(det.floor_xy[1])
            gpx, gfl = goal(image)
            self.check_goal(gpx)
        except (RobotNotFound, GoalNotFound, InputError) as e:
            return Observation(stamp=stamp, error=str(e))
        if heading is None:
            return Observation(stamp=stamp, image=image, robot_px=(float(det.x), float(det.y)),
                               robot_fix=(fx, fy), goal_px=gpx, goal_floor=gfl)
        return Observation(stamp=stamp, image=image, robot_px=(float(det.x), float(det.y)),
                           robot_floor=(fx, fy, float(heading)), goal_px=gpx, goal_floor=gfl)

    def _on_floor(self, det: Any) -> Any:
        """``det`` with its floor position (and heading, when it has one) through the
        calibration's homography when the locator gave pixels only. A box's bottom-centre is
        the near edge of a round robot's footprint as the camera sees it: its centre is put
        ``robot_radius`` beyond, away from the camera (the floor direction of the image's up
        at that pixel)."""
        import dataclasses

        from select2plan.perception import RobotDetection

        if det.floor_xy is not None and (det.floor_heading is not None or det.heading is None):
            return det
        if not isinstance(det, RobotDetection):
            raise InputError(f"robot: the locator returned {type(det).__name__} without a "
                             "floor position, not a RobotDetection")
        H = self.cal.homography
        f = apply_homography(H, [[det.x, det.y], [det.x, det.y - 5.0]])
        fx, fy = float(f[0, 0]), float(f[0, 1])
        d = f[1] - f[0]
        n = float(np.hypot(d[0], d[1]))
        if det.method == "box_bottom" and det.heading is None and det.floor_xy is None and \
                self.settings.robot_radius > 0 and n > 0 and math.isfinite(n):
            fx += self.settings.robot_radius * float(d[0]) / n
            fy += self.settings.robot_radius * float(d[1]) / n
            # the detection is now the footprint's centre: its pixel is the planner's robot
            px, py = apply_homography(np.linalg.inv(H), [[fx, fy]])[0]
            return dataclasses.replace(det, x=float(px), y=float(py), method="floor_contact",
                                       floor_xy=(fx, fy), floor_heading=None)
        fh = None if det.heading is None else floor_heading(self.cal, (det.x, det.y),
                                                           det.heading)
        if det.floor_xy is not None:
            fx, fy = float(det.floor_xy[0]), float(det.floor_xy[1])
        return dataclasses.replace(det, floor_xy=(fx, fy), floor_heading=fh)

    def _twist_between(self, t0: float, t1: float) -> tuple[float, float] | None:
        """The mean commanded (v, omega) over [t0, t1] (each command held until the next)."""
        sent = [c for c in self._sent if c[0] <= t1]
        if not sent:
            return None
        tot = v = w = 0.0
        for i, (t, cv, cw) in enumerate(sent):
            a = max(t, t0)
            b = min(sent[i + 1][0] if i + 1 < len(sent) else t1, t1)
            if b > a:
                tot, v, w = tot + (b - a), v + cv * (b - a), w + cw * (b - a)
        if tot <= 0:
            return sent[-1][1], sent[-1][2]
        return v / tot, w / tot

    def _tracked(self, locate: Callable[..., Any], image: npt.NDArray[np.uint8],
                 stamp: float) -> tuple[Any, float | None]:
        """``locate(image)`` on the floor (:meth:`_on_floor`) through the robot track
        (:class:`RobotTrack`, moved by the twist commanded since the last frame) and the
        floor heading to use (None: not known, the bootstrap's case). A frame where the robot
        is not found is bridged by the track's prediction (``source="tracked"``) for up to
        ``max_missed_frames`` frames in a row, once the heading is known; after that, or
        before the robot was ever found, the locator's RobotNotFound."""
        from select2plan.perception import RobotDetection, RobotNotFound

        try:
            det = locate(image)
        except RobotNotFound as e:
            with self._lock:
                st = self._track_update(None, stamp)
            if st.lost or st.xy is None or st.units != "m" or st.heading is None:
                raise RobotNotFound(f"{e} (the track does not bridge it: "
                                    f"{st.missed} frame(s) missed)") from None
            fx, fy = st.xy
            px, py = apply_homography(np.linalg.inv(self.cal.homography), [[fx, fy]])[0]
            return RobotDetection(x=float(px), y=float(py), heading=None, confidence=0.0,
                                  source="tracked", method="floor_contact",
                                  floor_xy=(fx, fy), floor_heading=st.heading), st.heading
        det = self._on_floor(det)
        with self._lock:
            if det.floor_heading is not None:
                if isinstance(det, RobotDetection):
                    self._track_update(det, stamp)
                return det, det.floor_heading  # a detection is used as it is
            if self.track.lost:  # a new track: a heading-less locator must learn it again
                self._heading_known = False
            st = self._track_update(det, stamp)
            return det, (st.heading if self._heading_known else None)

    def _track_update(self, det: Any, stamp: float) -> Any:
        """One frame into the robot track, with the twist commanded since the last frame."""
        dt = (stamp - self._track_stamp) if self._track_stamp is not None else 0.0
        if not dt > 0:
            dt = 1.0 / self.settings.control_rate
        twist = self._twist_between(stamp - dt, stamp)
        self._track_stamp = stamp
        return self.track.update(det, dt, twist=twist)

    def check_goal(self, goal_px: tuple[float, float, float]) -> None:
        """InputError unless the goal pixel is inside the frame and on the floor mask."""
        assert self.cal.floor_mask is not None
        x, y = int(round(goal_px[0])), int(round(goal_px[1]))
        h, w = self.cal.floor_mask.shape
        if not (0 <= x < w and 0 <= y < h) or not self.cal.floor_mask[y, x]:
            raise InputError(f"goal: ({goal_px[0]:.1f}, {goal_px[1]:.1f}) px is off the floor "
                             "(outside the frame or the calibration's floor mask)")

    # ---- the control step -----------------------------------------------------------------

    def command(self) -> Command:
        """One control step (the control timer): never waits for the planner."""
        now = self._clock()
        with self._lock:
            cmd = self._step(now)
            self.state, self.error = cmd.state, cmd.error
            self._sent.append((now, cmd.v, cmd.omega))
        if cmd.error is not None and cmd.error != self._logged:
            self._log(cmd.error)
        self._logged = cmd.error
        return cmd

    def stop(self) -> Command:
        """The zero command (shutdown); the plan worker stops after its current plan."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        return Command(0.0, 0.0, "idle", None)

    def _stop(self, state: str, error: str | None = None) -> Command:
        return Command(0.0, 0.0, state, error)

    def _step(self, now: float) -> Command:
        s = self.settings
        if self._last_image is None:
            return self._stop("idle", None)
        if now - self._last_image > s.image_timeout:
            self._tracker = None
            self.bootstrap.interrupt(now)
            return self._stop("idle", f"image: none for more than image_timeout "
                              f"({s.image_timeout:g} s): stopped")
        obs = self._obs
        if obs is None:
            return self._stop("idle", None)
        if obs.error is not None:
            self._tracker = None
            self.bootstrap.interrupt(now)
            return self._stop("failed", obs.error)
        assert obs.goal_floor is not None
        if now - obs.stamp > s.pose_timeout:
            self._tracker = None
            self.bootstrap.interrupt(now)
            return self._stop("idle", f"robot_pose: not located for more than pose_timeout "
                              f"({s.pose_timeout:g} s): stopped")
        gx, gy = obs.goal_floor
        robot_floor = obs.robot_floor
        if robot_floor is None and self._handover is not None and self._heading_known \
                and obs.stamp <= self._handover[0]:
            robot_floor = self._handover[1]  # the frame the bootstrap ended on
        if robot_floor is None:  # no heading yet: the bootstrap drives, never the tracker
            assert obs.robot_fix is not None
            self._tracker = None
            fix = obs.robot_fix
            if math.hypot(fix[0] - gx, fix[1] - gy) <= s.goal_tolerance:
                self.bootstrap.interrupt(now)
                return self._stop("reached")
            if self.bootstrap.done:  # the heading was lost since: learn it again
                self.bootstrap = self._new_bootstrap(since=obs.stamp)
            boot = self.bootstrap
            if obs.stamp != self._boot_seen:
                self._boot_seen = obs.stamp
                boot.add_fix(obs.stamp, fix)
            self.pose = None
            v = boot.step(now)
            self._heading_state = boot.phase
            if not boot.done:
                if boot.error is not None:
                    return self._stop("failed", boot.error)
                return Command(v, 0.0, "bootstrapping", None)
            assert boot.heading is not None and boot.position is not None
            if not self.track.lost:
                self.track.set_heading(boot.heading)
            self._heading_known = True
            self._info(f"heading bootstrap: heading {math.degrees(boot.heading):.1f} deg "
                      f"from a creep of {boot.creep:.3g} m; tracking")
            robot_floor = (boot.position[0], boot.position[1], boot.heading)
            self._handover = (obs.stamp, robot_floor)
        self._heading_state = "known"
        pose = self._propagate(robot_floor, obs.stamp, now)
        self.pose = pose
        if math.hypot(pose[0] - gx, pose[1] - gy) <= s.goal_tolerance:
            self._tracker = None
            return self._stop("reached")
        self._collect()
        if self._plan_error is not None:
            if self._failed_at is not None and now - self._failed_at < s.retry_after:
                return self._stop("failed", self._plan_error)
        tr = self._tracker
        if self._pending is None and (tr is None or tr.done or tr.waypoints_reached >= self._need):
            if self._plan_error is None or self._failed_at is None or \
                    now - self._failed_at >= s.retry_after:
                self._request(obs)
        if self._plan_error is not None and self._tracker is None:
            return self._stop("failed", self._plan_error)
        tr = self._tracker
        if tr is None or tr.done:
            return self._stop("planning")
        v, w = tr.step(pose[0], pose[1], pose[2], 1.0 / s.control_rate)
        return Command(float(v), float(w), "tracking")

    def _propagate(self, pose: tuple[float, float, float], since: float, now: float
                   ) -> tuple[float, float, float]:
        """The pose at ``now``: ``pose`` (located in the frame taken at ``since``) moved by the
        commands sent since (each held until the next), as the base drives them."""
        x, y, th = pose
        sent = [c for c in self._sent if c[0] >= since - 1.0]
        for i, (t, v, w) in enumerate(sent):
            t_end = sent[i + 1][0] if i + 1 < len(sent) else now
            a, b = max(t, since), min(t_end, now)
            if b <= a:
                continue
            dt = b - a
            if abs(w) < 1e-9:
                x, y = x + v * dt * math.cos(th), y + v * dt * math.sin(th)
            else:
                x += v / w * (math.sin(th + w * dt) - math.sin(th))
                y -= v / w * (math.cos(th + w * dt) - math.cos(th))
            th = math.atan2(math.sin(th + w * dt), math.cos(th + w * dt))
        return x, y, th

    # ---- planning -------------------------------------------------------------------------

    def _request(self, obs: Observation) -> None:
        assert obs.image is not None and obs.robot_px is not None and obs.goal_px is not None
        inp = TPVInput(image=obs.image, robot_xy=obs.robot_px, goal=obs.goal_px,
                       floor_mask=self.cal.floor_mask,  # type: ignore[arg-type]
                       floor_homography=self.cal.homography)
        self._pending = self._pool.submit(self._plan, inp, obs)

    def _plan(self, inp: TPVInput, obs: Observation) -> tuple[Plan | None, Any, Any, str | None]:
        """On the worker: plan, turn the labels into floor waypoints, tell ``on_plan``."""
        try:
            plan = self.planner.plan(inp)
        except Exception as e:  # a service failure: the robot stops, the node goes on
            return None, None, None, f"plan: {type(e).__name__}: {e}"
        if plan.labels and not plan.ok:
            return plan, None, None, f"plan: {plan.error}"
        # No labels (with or without an error such as "no keypoint nearer the goal"): the robot
        # itself is the plan's end, and may still finish straight on the goal, as in the
        # simulated closed loop (`run_closed_loop`).
        wp_img = plan.waypoints_px() if plan.labels else np.zeros((0, 2))
        last = wp_img[-1] if len(wp_img) else np.asarray(inp.robot_xy, dtype=np.float64)
        if self._near_goal(last, inp.goal):
            wp_img = np.vstack([wp_img, np.asarray(inp.goal[:2], dtype=np.float64)[None]])
        if not len(wp_img):
            return plan, None, None, (f"plan: {plan.error}" if plan.error else
                                      "plan: no labels and the goal is not within reach")
        wp_floor = apply_homography(self.cal.homography, wp_img)
        if self._on_plan is not None:
            try:
                self._on_plan(plan, wp_floor, wp_img, obs)
            except Exception as e:  # publishing is not planning: log, keep the plan
                self._log(f"plan: could not be published ({e})")
        return plan, wp_floor, wp_img, None

    def _near_goal(self, last: npt.NDArray[np.float64], goal: tuple[float, float, float]
                   ) -> bool:
        """Whether to append the goal: the plan's end is within one ring spacing of it and the
        straight pixel segment to it stays on the floor mask (the fallback of the closed loop's
        clearance test, which needs the scene)."""
        if math.hypot(last[0] - goal[0], last[1] - goal[1]) > self.keypoints.ring_spacing:
            return False
        mask = self.cal.floor_mask
        assert mask is not None
        n = max(2, int(math.hypot(last[0] - goal[0], last[1] - goal[1])) + 1)
        xs = np.clip(np.round(np.linspace(last[0], goal[0], n)).astype(int), 0,
                     mask.shape[1] - 1)
        ys = np.clip(np.round(np.linspace(last[1], goal[1], n)).astype(int), 0,
                     mask.shape[0] - 1)
        return bool(mask[ys, xs].all())

    def _collect(self) -> None:
        """Take the worker's finished plan, if any: a new tracker, or the plan's error."""
        f = self._pending
        if f is None or not f.done():
            return
        self._pending = None
        try:
            plan, wp_floor, _, err = f.result()
        except concurrent.futures.CancelledError:
            return
        self.plans += 1
        if err is not None:
            self._plan_error, self._failed_at = err, self._clock()
            self._tracker, self._labels = None, ()
            return
        self._plan_error = self._failed_at = None
        self._labels = tuple(plan.labels) if plan is not None else ()
        self._tracker = PathTracker(wp_floor, **self.settings.gains)
        self._need = (plan.points_before_replan(self.settings.replan_after, len(wp_floor))
                      if plan is not None else len(wp_floor))

    @property
    def planning(self) -> bool:
        """Whether a plan is being computed now."""
        return self._pending is not None and not self._pending.done()

    def status_json(self) -> str:
        """The ``status`` message: state, labels, error, pose, plans so far, and the heading
        heading: "known", or the bootstrap's phase (rest | creep | settle | failed), or None
        before the robot was located."""
        pose = None if self.pose is None else [round(v, 4) for v in self.pose]
        return json.dumps({"state": self.state, "labels": list(self._labels),
                           "error": self.error, "pose": pose, "plans": self.plans,
                           "planning": self.planning,
                           "heading": self._heading_state})


__all__ = ["STATES", "Command", "ControlSettings", "HeadingBootstrap", "LastSeenGoal",
           "Observation", "TPVController", "floor_disc_blocked", "floor_heading"]
