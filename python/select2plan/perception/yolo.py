"""Robot localisation with a YOLO detector (ultralytics), weights loaded from a local path only.

The paper finds the robot with a YOLO model and writes "0" there. A detector gives a box, not a
heading: :class:`YoloLocator` takes it from the box track (the direction the box moved over the
last frames, ``source="yolo-track"``) and leaves it ``None`` until the robot has moved. For a
robot on the floor the bottom-centre of its box is the floor contact point
(``anchor="bottom"``, the default); ``"center"`` gives the box centre.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from select2plan.errors import InputError
from select2plan.perception._common import (
    RobotDetection,
    RobotNotFound,
    as_bgr_image,
    require,
)
from select2plan.perception.track import heading_from_track

Anchor = Literal["bottom", "center"]


def _check_anchor(anchor: str) -> None:
    if anchor not in ("bottom", "center"):
        raise ValueError(f"anchor: expected 'bottom' or 'center', got {anchor!r}")


def pose_from_boxes(
    boxes_xyxy: npt.ArrayLike,
    confidences: npt.ArrayLike,
    classes: npt.ArrayLike | None = None,
    *,
    class_id: int | None = None,
    conf: float = 0.0,
    anchor: Anchor = "bottom",
    source: str = "yolo",
) -> RobotDetection:
    """The robot pose from detector output: the highest-confidence box of ``class_id``.

    ``boxes_xyxy`` is [N, 4] (x0, y0, x1, y1 pixels), ``confidences`` [N], ``classes`` [N]
    (ignored when ``class_id`` is None). Boxes below ``conf`` are dropped; ties go to the first
    box. The point is the box's bottom-centre (``anchor="bottom"``) or centre. RobotNotFound
    when no box is left.
    """
    _check_anchor(anchor)
    b = np.asarray(boxes_xyxy, dtype=np.float64)
    if b.size == 0:
        b = np.zeros((0, 4))
    elif b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes_xyxy: expected shape (N, 4), got {b.shape}")
    c = np.asarray(confidences, dtype=np.float64).reshape(-1)
    if len(c) != len(b):
        raise ValueError(f"confidences: {len(c)} values for {len(b)} boxes")
    if not np.all(np.isfinite(c)):
        raise ValueError("confidences: must be finite")
    if not math.isfinite(float(conf)):
        raise ValueError(f"conf: must be a finite number, got {conf}")
    keep = c >= conf
    if class_id is not None:
        if classes is None:
            raise ValueError("classes: needed when class_id is given")
        k = np.asarray(classes).reshape(-1)
        if len(k) != len(b):
            raise ValueError(f"classes: {len(k)} values for {len(b)} boxes")
        keep &= k.astype(np.int64) == int(class_id)
    if not np.all(np.isfinite(b)):
        raise ValueError("boxes_xyxy: boxes must be finite")
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        what = "" if class_id is None else f" of class_id={class_id}"
        raise RobotNotFound(f"no detection{what} with confidence >= {conf} "
                            f"({len(b)} boxes in total)")
    best = int(idx[np.argmax(c[idx])])  # argmax returns the first of equal maxima
    x0, y0, x1, y1 = b[best]
    x = (x0 + x1) / 2.0
    y = max(y0, y1) if anchor == "bottom" else (y0 + y1) / 2.0
    return RobotDetection(x=float(x), y=float(y), heading=None, confidence=float(c[best]),
                          source=source, method=f"box_{anchor}")


def _import_ultralytics() -> Any:
    """ultralytics with its network features off unless the user said otherwise."""
    os.environ.setdefault("YOLO_OFFLINE", "true")
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    return require("ultralytics", "the YOLO robot locator")


def local_weights(weights: str | Path, option: str) -> Path:
    """``weights`` as a path to an existing local file, else an InputError naming ``option``
    (the parameter or flag the user set): YOLO weights are never fetched from a hub."""
    path = Path(weights)
    if not path.is_file():
        raise InputError(f"{option}: {str(weights)!r} is not an existing file (local weights "
                         "only, never a hub name or a download)")
    return path


class YoloLocator:
    """Find the robot with a YOLO detector loaded from ``weights`` (a local ``.pt`` path).

    ``class_id`` is the robot's class (an index, or a name of ``model.names``; None = any class),
    ``conf`` the minimum confidence, ``device`` a torch device string (None = ultralytics'
    default), ``anchor`` which point of the box is the robot (see the module docstring),
    ``imgsz`` the inference size; ``track_length`` / ``min_step`` the box track that gives the
    heading (the last points, the pixels the robot must have moved). Hub names are refused:
    weights are never downloaded.
    """

    def __init__(
        self,
        weights: str | Path,
        *,
        class_id: int | str | None = None,
        conf: float = 0.25,
        device: str | None = None,
        anchor: Anchor = "bottom",
        imgsz: int = 640,
        track_length: int = 5,
        min_step: float = 4.0,
    ) -> None:
        path = local_weights(weights, "weights")
        if not 0.0 <= float(conf) <= 1.0:
            raise ValueError(f"conf: expected a value in [0, 1], got {conf}")
        _check_anchor(anchor)
        if int(imgsz) <= 0:
            raise ValueError(f"imgsz: expected a positive int, got {imgsz}")
        ultralytics = _import_ultralytics()
        self.weights = path
        self.model: Any = ultralytics.YOLO(str(path))
        self.conf = float(conf)
        self.device = device
        self.anchor: Anchor = anchor
        self.imgsz = int(imgsz)
        self.class_id = self._resolve_class(class_id)
        if isinstance(track_length, bool) or not isinstance(track_length, int) or \
                track_length < 2:
            raise ValueError(f"track_length: expected an integer >= 2, got {track_length!r}")
        if not (math.isfinite(float(min_step)) and float(min_step) > 0):
            raise ValueError(f"min_step: expected a positive number of pixels, got {min_step!r}")
        self.track_length = int(track_length)
        self.min_step = float(min_step)
        self._track: list[tuple[float, float]] = []

    def _resolve_class(self, class_id: int | str | None) -> int | None:
        names: dict[int, str] = dict(getattr(self.model, "names", {}) or {})
        if class_id is None:
            return None
        if isinstance(class_id, str):
            for k, v in names.items():
                if v == class_id:
                    return int(k)
            raise ValueError(f"class_id: {class_id!r} is not a class of {self.weights.name} "
                             f"(classes: {sorted(names.values())[:20]})")
        if isinstance(class_id, bool) or not isinstance(class_id, int | np.integer):
            raise ValueError(f"class_id: expected an int, a class name or None, got {class_id!r}")
        if names and int(class_id) not in names:
            raise ValueError(f"class_id: {class_id} is not a class index of {self.weights.name} "
                             f"(0..{max(names)})")
        return int(class_id)

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> tuple[
            npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """Run the detector: ``(boxes_xyxy [N, 4], confidences [N], classes [N])`` in pixels."""
        img = as_bgr_image(image_bgr)
        kwargs: dict[str, Any] = {"conf": self.conf, "verbose": False, "imgsz": self.imgsz}
        if self.device is not None:
            kwargs["device"] = self.device
        if self.class_id is not None:
            kwargs["classes"] = [self.class_id]
        results = self.model.predict(img, **kwargs)  # numpy input is taken as BGR
        boxes = results[0].boxes
        if boxes is None or len(boxes) == 0:
            return (np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                    np.zeros(0, np.int64))
        return (boxes.xyxy.cpu().numpy().astype(np.float32),
                boxes.conf.cpu().numpy().astype(np.float32),
                boxes.cls.cpu().numpy().astype(np.int64))

    def locate(self, image_bgr: npt.NDArray[np.uint8]) -> RobotDetection:
        """The best robot box as a pose; RobotNotFound when nothing is detected. A box has no
        heading: it comes from the box track (:meth:`track_heading`) once the robot moved."""
        xyxy, conf, cls = self.detect(image_bgr)
        det = pose_from_boxes(xyxy, conf, cls, class_id=self.class_id, conf=self.conf,
                              anchor=self.anchor, source="yolo")
        return self.track_heading(det)

    def track_heading(self, det: RobotDetection) -> RobotDetection:
        """``det`` with the heading of the last ``track_length`` box points (oldest first, the
        direction from the latest point ``min_step`` pixels behind; source ``"yolo-track"``)
        when it has none; the point joins the track."""
        self._track.append(det.xy)
        del self._track[:-self.track_length]
        if det.heading is not None:
            return det
        h = heading_from_track(self._track, self.min_step)
        if h is None:
            return det
        return dataclasses.replace(det, heading=h, source=f"{det.source}-track")

    def reset_track(self) -> None:
        """Forget the box track (a new episode, or the robot was lost)."""
        self._track = []

    def __repr__(self) -> str:
        return (f"YoloLocator({str(self.weights)!r}, class_id={self.class_id!r}, "
                f"conf={self.conf}, anchor={self.anchor!r})")
