"""Shared pieces of the perception component: the detection result, its errors, lazy imports."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module, require  # noqa: F401  (re-exported for the back-ends)
from select2plan.errors import InputError


class PerceptionError(InputError):
    """Base class of the perception errors: an :class:`~select2plan.errors.InputError` (so a
    ``ValueError``): the image or mask given does not show what was looked for."""


class RobotNotFound(PerceptionError):
    """No robot (marker, box) was found in the image."""


class FloorMaskError(PerceptionError):
    """A floor mask is missing, unreadable, of the wrong shape or empty."""


class MaskFileNotFound(FloorMaskError, FileNotFoundError):
    """A mask file does not exist (also a FileNotFoundError, so either ``except`` catches it)."""


class GoalNotFound(PerceptionError):
    """No red, roughly circular goal blob was found in the image."""


@dataclass(frozen=True)
class RobotDetection:
    """Where the robot is in one image, in pixels (x = column, y = row).

    ``heading`` is in radians in the image frame, ``atan2(dy, dx)`` with y pointing down (so
    -pi/2 is "up" in the picture); ``None`` when the locator cannot tell (e.g. a YOLO box).
    ``confidence`` is in [0, 1]; ``source`` names the locator ("aruco", "yolo", ...).
    """

    x: float
    y: float
    heading: float | None
    confidence: float
    source: str

    @property
    def xy(self) -> tuple[float, float]:
        """The position as an ``(x, y)`` tuple (the ``center`` argument of the keypoints)."""
        return (self.x, self.y)


RobotPose = RobotDetection
"""Deprecated alias of :class:`RobotDetection` (a pixel detection; the synthetic world's metric
pose is :class:`select2plan.envs.FloorPose`)."""


@runtime_checkable
class RobotLocator(Protocol):
    """Anything that finds the robot in a BGR frame (ArUco, YOLO, a user's own tracker)."""

    def locate(self, image_bgr: npt.NDArray[np.uint8]) -> RobotDetection: ...


def as_bgr_image(image: Any, name: str = "image_bgr") -> npt.NDArray[np.uint8]:
    """Check ``image`` is a uint8 HxWx3 (or HxW grey, converted) array; ValueError naming it."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {arr.dtype}")
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (H, W, 3), got {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name}: empty image of shape {arr.shape}")
    return np.ascontiguousarray(arr)


def as_point(xy: Any, name: str) -> tuple[float, float]:
    """Check ``xy`` is a finite (x, y) pair; ValueError naming it."""
    if isinstance(xy, str | bytes):  # "12" would otherwise iterate into (1.0, 2.0)
        raise ValueError(f"{name}: expected an (x, y) pair of numbers, got {xy!r}")
    try:
        x, y = (float(v) for v in xy)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected an (x, y) pair of numbers, got {xy!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{name}: coordinates must be finite, got ({x}, {y})")
    return (x, y)
