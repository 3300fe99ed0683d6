"""FPV annotator: the command overlay (paper, "Adaptations to the FPV Setting").

The numbers 1-7 sit on a semicircle at the bottom of the first-person frame, like a video-game
control overlay: 4 (``MOVE_FORWARD``) at the centre, the others rotations (default -90/-60/-30
on the left, +30/+60/+90 on the right) followed by a step forward. 8 / 9 (``LOOK_UP`` /
``LOOK_DOWN``) and 0 (``DONE``) are not drawn; the prompt explains them. Which number does what
is configuration (:class:`~select2plan.envs.fpv.commands.CommandSet`, JSON-serialisable), not
code: the overlay positions follow each drawn command's net rotation. This module only draws;
the vocabulary lives in :mod:`select2plan.envs.fpv.commands` (``CommandSet``, ``Action`` and
``turn_of`` are re-exported here for old imports).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.annotate.tpv import FONT, LabelStyle, _ink_box, default_font_scale
from select2plan.envs.fpv.commands import ACTION_NAMES, Action, CommandSet, turn_of
from select2plan.errors import InputError
from select2plan.perception._common import as_bgr_image

Color = tuple[int, int, int]
Box = tuple[int, int, int, int]  # x0, y0, x1, y1, half-open


@dataclass(frozen=True, eq=False)
class FPVAnnotation:
    """An annotated FPV frame: ``image``; ``command_to_xy`` the centre of each drawn number;
    ``label_boxes`` their drawn text boxes (x0, y0, x1, y1, half-open); ``label_origins`` the
    ``cv2.putText`` origins; ``center`` / ``radius`` the semicircle; ``inset_box`` where the
    compass inset was pasted (None without one); ``commands`` the configuration drawn."""

    image: npt.NDArray[np.uint8]
    command_to_xy: dict[int, tuple[float, float]]
    label_boxes: dict[int, Box]
    label_origins: dict[int, tuple[int, int]]
    style: LabelStyle
    center: tuple[float, float]
    radius: float
    commands: CommandSet
    inset_box: Box | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def point(self, command: int) -> tuple[float, float]:
        """Pixel of a drawn command; InputError for one that is not drawn."""
        try:
            return self.command_to_xy[int(command)]
        except KeyError:
            raise InputError(f"command {command} is not drawn on this frame") from None


def _overlap(a: Box, b: Box, gap: int = 1) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _outlined_line(cv2: Any, img: npt.NDArray[np.uint8], p0: tuple[float, float],
                   p1: tuple[float, float], color: Color, outline: Color, t: int,
                   tip: float) -> None:
    a = (int(round(p0[0])), int(round(p0[1])))
    b = (int(round(p1[0])), int(round(p1[1])))
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    draw = cv2.arrowedLine if tip > 0 and length > 0 else cv2.line
    kw = {"tipLength": min(0.5, tip / length)} if draw is cv2.arrowedLine else {}
    draw(img, a, b, outline, t + 2, cv2.LINE_AA, **kw)
    draw(img, a, b, color, t, cv2.LINE_AA, **kw)


def annotate_fpv(
    image_bgr: npt.NDArray[np.uint8],
    commands: CommandSet | None = None,
    *,
    compass_inset: npt.NDArray[np.uint8] | None = None,
    inset_corner: str = "top-right",
    font_scale: float | None = None,
    text_color: Color = (255, 255, 255),
    forward_color: Color = (0, 255, 255),
    outline_color: Color = (0, 0, 0),
    arrows: bool = True,
) -> FPVAnnotation:
    """Draw the command overlay (and optionally paste a compass inset) on a copy of the frame.

    Each drawn command sits on a semicircle centred at the bottom middle at the angle of its net
    rotation (0 = up, +90 = right; clamped to [-90, 90]); a short arrow from the centre points
    the same way. The font is :func:`~select2plan.annotate.tpv.default_font_scale` scaled
    (outlined text, like TPV) and the radius shrinks to keep every number inside the frame.
    ``compass_inset`` (a BGR image, e.g. :meth:`Compass.draw`) is pasted in ``inset_corner``
    ("top-right", "top-left", "bottom-right", "bottom-left"), shrunk to at most 35% of the
    short side. The input is never modified.
    """
    cv2 = cv2_module()
    cs = commands if commands is not None else CommandSet.default()
    if not isinstance(cs, CommandSet):
        raise InputError(f"commands: expected a CommandSet, got {type(cs).__name__}")
    src = as_bgr_image(image_bgr)
    h, w = src.shape[:2]
    out = src.copy()
    base = default_font_scale(src.shape) * 1.25 if font_scale is None else float(font_scale)
    if not (math.isfinite(base) and 0 < base <= 100):
        raise InputError(f"font_scale: expected a positive number up to 100, got {font_scale}")

    angles = {c: max(-90.0, min(90.0, cs.turn(c))) for c in cs.drawn}
    style = LabelStyle.for_scale(base)
    inks = {c: _ink_box(str(c), style.scale, style.outline) for c in cs.drawn}
    bw = max((b[2] - b[0] for b in inks.values()), default=0)
    bh = max((b[3] - b[1] for b in inks.values()), default=0)
    margin = max(2, int(round(0.02 * min(h, w))))
    cx = w / 2.0
    cy = h - margin - bh / 2.0
    radius = min(0.32 * min(h, w), cx - margin - bw / 2.0, cy - margin - bh / 2.0)
    radius = max(radius, 0.0)

    xy: dict[int, tuple[float, float]] = {}
    boxes: dict[int, Box] = {}
    origins: dict[int, tuple[int, int]] = {}
    for c in cs.drawn:
        a = math.radians(angles[c])
        x, y = cx + radius * math.sin(a), cy - radius * math.cos(a)
        ix0, iy0, ix1, iy1 = inks[c]
        ox = math.floor(x - (ix0 + ix1) / 2.0 + 0.5)
        oy = math.floor(y - (iy0 + iy1) / 2.0 + 0.5)
        ox = min(max(ox, -ix0), w - ix1)
        oy = min(max(oy, -iy0), h - iy1)
        xy[c] = (float(x), float(y))
        origins[c] = (ox, oy)
        boxes[c] = (ox + ix0, oy + iy0, ox + ix1, oy + iy1)

    if arrows and radius > 0:
        t = max(1, int(round(1.2 * base)))
        for c in cs.drawn:
            a = math.radians(angles[c])
            r0, r1 = 0.4 * radius, radius - 0.6 * max(bw, bh) - 2 * style.outline
            if r1 > r0:
                p0 = (cx + r0 * math.sin(a), cy - r0 * math.cos(a))
                p1 = (cx + r1 * math.sin(a), cy - r1 * math.cos(a))
                _outlined_line(cv2, out, p0, p1, text_color, outline_color, t, 0.45 * bh)

    for c in cs.drawn:
        fill = forward_color if abs(angles[c]) < 1e-9 else text_color
        cv2.putText(out, str(c), origins[c], FONT, style.scale, outline_color, style.outline,
                    cv2.LINE_AA)
        cv2.putText(out, str(c), origins[c], FONT, style.scale, fill, style.thickness,
                    cv2.LINE_AA)

    inset_box: Box | None = None
    if compass_inset is not None:
        ins = as_bgr_image(compass_inset, "compass_inset")
        limit = max(1, int(0.35 * min(h, w)))
        ih, iw = ins.shape[:2]
        if max(ih, iw) > limit:
            f = limit / max(ih, iw)
            ins = cv2.resize(ins, (max(1, int(iw * f)), max(1, int(ih * f))),
                             interpolation=cv2.INTER_AREA)
            ih, iw = ins.shape[:2]
        pad = margin
        corners = {"top-right": (w - iw - pad, pad), "top-left": (pad, pad),
                   "bottom-right": (w - iw - pad, h - ih - pad),
                   "bottom-left": (pad, h - ih - pad)}
        if inset_corner not in corners:
            raise InputError(f"inset_corner: expected one of {sorted(corners)}, "
                             f"got {inset_corner!r}")
        x0, y0 = corners[inset_corner]
        x0, y0 = max(0, x0), max(0, y0)
        out[y0:y0 + ih, x0:x0 + iw] = ins[:h - y0, :w - x0]
        inset_box = (x0, y0, min(w, x0 + iw), min(h, y0 + ih))

    return FPVAnnotation(image=out, command_to_xy=xy, label_boxes=boxes, label_origins=origins,
                         style=style, center=(cx, cy), radius=float(radius), commands=cs,
                         inset_box=inset_box)


__all__ = ["ACTION_NAMES", "Action", "CommandSet", "FPVAnnotation", "annotate_fpv", "turn_of"]
