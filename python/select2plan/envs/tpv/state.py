"""The robot and the goal in the synthetic world: on the floor (metres) and in the image
(pixels). :class:`FloorPose` is metric; the pixel pose a perception back-end finds is
:class:`select2plan.perception.RobotDetection`."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FloorPose:
    """Robot pose on the floor: centre (x, y) in metres, heading theta (rad, CCW from +x)."""

    x: float
    y: float
    theta: float


RobotPose = FloorPose
"""Deprecated alias of :class:`FloorPose` (the old name, shared with the pixel pose of
perception; use ``FloorPose``)."""


@dataclass(frozen=True)
class RobotState:
    """The robot as seen in one frame.

    ``x, y``: pixel of its floor contact point (the disc centre on the floor), ``heading``: the
    image direction of its forward axis, ``atan2(d_row, d_col)`` in radians (0 = towards +x of
    the image, pi/2 = down the image); ``marker_xy``: the pixel of the marker centre (on top);
    ``floor``: the floor pose.
    """

    x: float
    y: float
    heading: float
    marker_xy: tuple[float, float]
    floor: FloorPose


@dataclass(frozen=True)
class GoalState:
    """The red goal circle: pixel centre and mean pixel radius, floor centre and radius (m)."""

    x: float
    y: float
    radius: float
    floor_x: float
    floor_y: float
    floor_radius: float


__all__ = ["FloorPose", "GoalState", "RobotPose", "RobotState"]
