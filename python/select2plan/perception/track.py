"""Tracking the robot across frames: a small constant-velocity Kalman filter that carries the
pose through missed detections for a bounded number of frames and says when the robot is lost.

:class:`RobotTrack` filters the position (floor metres when the detections carry ``floor_xy``,
i.e. a camera model placed them, else pixels) with a constant-velocity model, or, when the
caller gives the commanded twist ``(v, omega)`` (metres/s, rad/s, floor frame), moves the
prediction with it. The heading is taken from the detection when it has one. A YOLO box gives
none: without a twist it is the track's velocity once the robot has moved; with a twist, the
twist carries it and, while the robot drives forward at ``min_speed`` or more, the chord of its
recent fixes corrects it (a base never turns exactly as told: slip, latency). Missed frames are
predicted and returned with ``source="tracked"``; after ``max_missed`` of them in a row the
track is lost (:attr:`TrackState.lost`) and restarts at the next detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from select2plan.errors import InputError
from select2plan.perception._common import RobotDetection


@dataclass(frozen=True)
class TrackState:
    """The filtered robot after one frame: ``xy`` (the track's units: ``units`` is "m" or
    "px"), ``heading`` (rad, in those units' frame; None until known), ``velocity`` (units/s),
    ``missed`` (frames in a row without a detection), ``lost`` (too many: nothing to trust),
    ``detection`` (this frame's, or None)."""

    xy: tuple[float, float] | None
    heading: float | None
    velocity: tuple[float, float]
    units: str
    missed: int
    lost: bool
    detection: RobotDetection | None


class RobotTrack:
    """Constant-velocity Kalman filter on the robot's position (see the module docstring).

    ``max_missed``: frames predicted through before the track is lost; ``accel_std``: the
    process noise (units/s^2: the robot's unmodelled acceleration); ``meas_std``: the
    detection noise (units); ``min_speed``: the speed above which the velocity gives the
    heading. The defaults are for floor metres; for pixels scale them (x 100 or so).
    With a twist and no detected heading: ``chord_min`` (m) is the shortest chord of the fixes
    since the robot began to drive forward that corrects the heading, ``chord_gain`` the share
    of the difference taken per frame, ``chord_turn`` (rad) the most the twist may have turned
    along the chord (older fixes are dropped).
    """

    CHORD_FIXES = 16  # the most fixes a chord spans (8 s at 2 Hz)

    def __init__(self, *, max_missed: int = 10, accel_std: float = 0.5, meas_std: float = 0.02,
                 min_speed: float = 0.03, chord_min: float = 0.12, chord_gain: float = 0.5,
                 chord_turn: float = 0.6) -> None:
        if isinstance(max_missed, bool) or not isinstance(max_missed, int) or max_missed < 0:
            raise InputError(f"max_missed: expected an integer >= 0, got {max_missed!r}")
        for name, v in (("accel_std", accel_std), ("meas_std", meas_std),
                        ("min_speed", min_speed), ("chord_min", chord_min),
                        ("chord_gain", chord_gain), ("chord_turn", chord_turn)):
            if not (math.isfinite(float(v)) and float(v) > 0):
                raise InputError(f"{name}: expected a positive number, got {v!r}")
        self.max_missed = max_missed
        self.accel_std = float(accel_std)
        self.meas_std = float(meas_std)
        self.min_speed = float(min_speed)
        if float(chord_gain) > 1:
            raise InputError(f"chord_gain: expected a share in (0, 1], got {chord_gain!r}")
        self.chord_min, self.chord_gain = float(chord_min), float(chord_gain)
        self.chord_turn = float(chord_turn)
        self.reset()

    def reset(self) -> None:
        """Forget the track (the next detection starts a new one)."""
        self._x: npt.NDArray[np.float64] | None = None  # [x, y, vx, vy]
        self._P = np.eye(4)
        self._heading: float | None = None
        self._units = ""
        self.missed = 0
        self._turned = 0.0  # the rotation the twist has given since the track began (rad)
        # (x, y, turned) of the fixes since the robot began to drive forward (the chord)
        self._fixes: list[tuple[float, float, float]] = []

    def set_heading(self, heading: float) -> None:
        """Give the track its heading from outside (the ROS node's heading bootstrap, for a
        detector that gives none); from then on the commanded twist and the motion keep it."""
        if self._x is None or self.lost:
            raise InputError("set_heading: there is no track (no detection yet, or lost)")
        if not math.isfinite(float(heading)):
            raise InputError(f"heading: expected a finite angle, got {heading!r}")
        self._heading = math.atan2(math.sin(float(heading)), math.cos(float(heading)))
        self._fixes = []

    @property
    def lost(self) -> bool:
        """Whether there is no track to trust (never started, or too many frames missed)."""
        return self._x is None or self.missed > self.max_missed

    def _predict(self, dt: float, twist: tuple[float, float] | None) -> None:
        assert self._x is not None
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        if twist is not None and self._units == "m" and self._heading is not None:
            v, w = (float(t) for t in twist)
            th = self._heading + w * dt / 2  # midpoint heading of the arc
            self._x[2:] = v * math.cos(th), v * math.sin(th)
            self._turned += w * dt
            self._heading = math.atan2(math.sin(self._heading + w * dt),
                                       math.cos(self._heading + w * dt))
        self._x = F @ self._x
        q = self.accel_std ** 2
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        self._P = F @ self._P @ F.T + q * (G @ G.T)

    def _chord_correct(self, x: float, y: float, v: float) -> None:
        """Pull the twist-carried heading toward the direction of the chord from the oldest fix
        since the robot began to drive forward (at most ``chord_turn`` of twist rotation ago)
        to this one. The chord of an arc points along the heading at its middle, so half the
        rotation since is added. Turning in place (v < min_speed) restarts the chord: the fixes
        then differ by detection noise only."""
        if v < self.min_speed:
            self._fixes = [(x, y, self._turned)]
            return
        self._fixes.append((x, y, self._turned))
        del self._fixes[:-self.CHORD_FIXES]  # bounded on a long straight drive
        while abs(self._turned - self._fixes[0][2]) > self.chord_turn:
            self._fixes.pop(0)
        x0, y0, t0 = self._fixes[0]
        if math.hypot(x - x0, y - y0) < self.chord_min:
            return
        assert self._heading is not None
        seen = math.atan2(y - y0, x - x0) + (self._turned - t0) / 2
        d = math.atan2(math.sin(seen - self._heading), math.cos(seen - self._heading))
        h = self._heading + self.chord_gain * d
        self._heading = math.atan2(math.sin(h), math.cos(h))

    def update(self, detection: RobotDetection | None, dt: float, *,
               twist: tuple[float, float] | None = None) -> TrackState:
        """Advance one frame of ``dt`` seconds with this frame's detection (None: missed) and
        optionally the commanded twist ``(v, omega)`` (used with floor units only)."""
        if not (math.isfinite(float(dt)) and float(dt) > 0):
            raise InputError(f"dt: expected a positive number of seconds, got {dt!r}")
        dt = float(dt)
        if detection is not None and not isinstance(detection, RobotDetection):
            raise InputError(f"detection: expected a RobotDetection or None, got "
                             f"{type(detection).__name__}")
        if twist is not None:
            tw = tuple(float(t) for t in twist)
            if len(tw) != 2 or not all(math.isfinite(t) for t in tw):
                raise InputError(f"twist: expected (v, omega), got {twist!r}")
            twist = (tw[0], tw[1])
        if detection is not None:
            units = "m" if detection.floor_xy is not None else "px"
            z = np.array(detection.floor_xy if units == "m" else detection.xy, dtype=np.float64)
            heading = detection.floor_heading if units == "m" else detection.heading
            if self._x is None or self.lost or units != self._units:
                self._x = np.array([z[0], z[1], 0.0, 0.0])
                self._P = np.diag([self.meas_std ** 2] * 2 + [1.0, 1.0])
                self._units = units
                self._heading = heading
            else:
                self._predict(dt, twist)
                H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
                S = H @ self._P @ H.T + np.eye(2) * self.meas_std ** 2
                K = self._P @ H.T @ np.linalg.inv(S)
                self._x = self._x + K @ (z - H @ self._x)
                self._P = (np.eye(4) - K @ H) @ self._P
                if heading is not None:
                    self._heading = heading
                elif twist is not None and self._heading is not None and units == "m":
                    self._chord_correct(float(z[0]), float(z[1]), twist[0])
                elif math.hypot(self._x[2], self._x[3]) >= self.min_speed:
                    self._heading = math.atan2(self._x[3], self._x[2])
            self.missed = 0
        elif self._x is not None and not self.lost:
            self._predict(dt, twist)
            self.missed += 1
        elif self._x is not None:
            self.missed += 1
        if self.lost:
            return TrackState(None, None, (0.0, 0.0), self._units, self.missed, True, detection)
        assert self._x is not None
        return TrackState((float(self._x[0]), float(self._x[1])), self._heading,
                          (float(self._x[2]), float(self._x[3])), self._units, self.missed,
                          False, detection)


def heading_from_track(points: npt.ArrayLike, min_step: float = 2.0) -> float | None:
    """The direction of motion (``atan2(dy, dx)``) of a short track of positions [n, 2] (oldest
    first): from the oldest point at least ``min_step`` away from the newest one; None when the
    robot has not moved that far (a robot turning in place has no track heading)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return None
    d = np.linalg.norm(p - p[-1], axis=1)
    far = np.flatnonzero(d >= float(min_step))
    if not len(far):
        return None
    a = p[far[-1]]
    return float(math.atan2(p[-1, 1] - a[1], p[-1, 0] - a[0]))


__all__ = ["RobotTrack", "TrackState", "heading_from_track"]
