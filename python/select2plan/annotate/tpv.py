"""TPV annotator: "0" on the robot and numbered floor keypoints drawn on the CCTV frame.

The VLM answers with keypoint labels, so the labels must be legible and unambiguous: each is
outlined text (light fill on a dark outline) scaled to the image, shrunk where it would touch a
neighbour, and no two label boxes intersect. A small dot marks each keypoint's exact pixel;
the label sits just above it (``label_anchor="above"``) or on it (``"center"``, no dots). The
optional crop keeps only the labels and the goal (the paper's cost saver); the annotation keeps
the label -> pixel map in the returned image's coordinates and the crop offset to go back.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.keypoints import Keypoints
from select2plan.perception._common import as_bgr_image, as_point
from select2plan.perception.goal import RED_BGR, draw_goal

Color = tuple[int, int, int]
Box = tuple[int, int, int, int]  # x0, y0, x1, y1 in pixels, half-open ([x0, x1) x [y0, y1))

FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX

#: The keypoints' colour (BGR): yellow, as in the paper's Fig. 1 ("candidate keypoints -- in
#: yellow"); pass ``text_color`` to draw them otherwise.
KEYPOINT_BGR: tuple[int, int, int] = (0, 255, 255)
#: The robot's "0" (BGR): yellow too (it sits on the robot, which sets it apart).
ROBOT_BGR: tuple[int, int, int] = (0, 255, 255)
_GAP = 1  # pixels kept free between any two label boxes
#: The smallest font scale a label is shrunk to (``annotate_tpv(min_font_scale=...)``'s
#: default): labels are never smaller than :func:`label_height` of it.
MIN_FONT_SCALE = 0.3


@dataclass(frozen=True)
class LabelStyle:
    """How one label is drawn: font scale, fill and outline thickness, dot radius."""

    scale: float
    thickness: int
    outline: int
    dot_radius: int

    @staticmethod
    def for_scale(scale: float) -> LabelStyle:
        """Thicknesses and dot size that stay legible at ``scale`` (OpenCV Hershey units)."""
        t = max(1, int(round(2.4 * scale)))
        border = max(1, int(round(1.4 * scale)))
        return LabelStyle(scale=float(scale), thickness=t, outline=t + 2 * border,
                          dot_radius=max(2, int(round(3.0 * scale))))


@lru_cache(maxsize=4096)
def _ink_box(text: str, scale: float, outline: int) -> Box:
    """The exact ink extent of ``text`` drawn at origin (0, 0) with the outline thickness.

    Measured by rendering (the outline pass is the widest), so label boxes are what is drawn.
    """
    cv2 = cv2_module()
    (w, h), base = cv2.getTextSize(text, FONT, scale, outline)
    pad = outline + 4
    canvas = np.zeros((h + base + 2 * pad, w + 2 * pad), np.uint8)
    cv2.putText(canvas, text, (pad, pad + h), FONT, scale, 255, outline, cv2.LINE_AA)
    ys, xs = np.nonzero(canvas)
    return (int(xs.min()) - pad, int(ys.min()) - pad - h,
            int(xs.max()) + 1 - pad, int(ys.max()) + 1 - pad - h)


def label_height(scale: float = MIN_FONT_SCALE) -> int:
    """The height in pixels of a label's box at font ``scale`` (outline included): the
    least any digit label is drawn at that scale, so what the annotator promises at
    :data:`MIN_FONT_SCALE`."""
    st = LabelStyle.for_scale(scale)
    return min(b[3] - b[1] for b in (_ink_box(d, st.scale, st.outline) for d in "0123456789"))


def _place(text: str, x: float, y: float, style: LabelStyle, anchor: str,
           size: tuple[int, int]) -> tuple[tuple[int, int], Box]:
    """Text origin and box of a label for the keypoint (x, y), kept inside the image.

    ``"above"`` puts the box just above the dot, or just below it when there is no room above;
    the box is shifted sideways (and, for ``"center"``, vertically) into the image when it fits.
    """
    w, h = size
    ix0, iy0, ix1, iy1 = _ink_box(text, style.scale, style.outline)
    bw, bh = ix1 - ix0, iy1 - iy0
    cx = x - (ix0 + ix1) / 2.0
    if anchor == "center":
        cy = y - (iy0 + iy1) / 2.0
    else:  # bottom of the box just above the dot, or top just below it near the top edge
        cy = y - style.dot_radius - 2 - iy1
        if cy + iy0 < 0:
            cy = y + style.dot_radius + 2 - iy0
    ox, oy = math.floor(cx + 0.5), math.floor(cy + 0.5)  # translation-invariant rounding
    if bw <= w:
        ox = min(max(ox, -ix0), w - ix1)
    if bh <= h:
        oy = min(max(oy, -iy0), h - iy1)
    return (ox, oy), (ox + ix0, oy + iy0, ox + ix1, oy + iy1)


def _dot_box(x: float, y: float, r: int) -> Box:
    return (int(math.floor(x)) - r, int(math.floor(y)) - r,
            int(math.floor(x)) + r + 2, int(math.floor(y)) + r + 2)


def _overlaps(a: npt.NDArray[np.int64], b: npt.NDArray[np.int64],
              gap: int) -> npt.NDArray[np.bool_]:
    """[len(a), len(b)] matrix: box a_i and box b_j intersect (closer than ``gap``)."""
    return ((a[:, None, 0] < b[None, :, 2] + gap) & (b[None, :, 0] < a[:, None, 2] + gap)
            & (a[:, None, 1] < b[None, :, 3] + gap) & (b[None, :, 1] < a[:, None, 3] + gap))


def default_font_scale(shape: Sequence[int]) -> float:
    """Font scale for an image: 0.65 on a 640x480 frame, growing with the short side."""
    return float(min(3.0, max(0.35, 0.65 * min(int(shape[0]), int(shape[1])) / 480.0)))


@dataclass(frozen=True, eq=False)
class TPVAnnotation:
    """An annotated TPV frame and the maps that turn the VLM's labels back into pixels.

    ``image`` is the annotated frame (cropped when asked), ``label_to_xy`` maps every label (0 =
    the robot) to its keypoint pixel in ``image``'s coordinates, ``offset`` is the crop origin
    (x, y) in the original frame ((0, 0) without a crop), ``keypoints`` the original keypoints.
    ``label_boxes`` are the drawn text boxes (x0, y0, x1, y1, half-open) in ``image``'s
    coordinates, ``styles`` the font of each label, ``goal`` the goal circle (x, y, r) in
    ``image``'s coordinates, ``label_anchor`` where labels sit relative to their keypoint,
    ``label_origins`` the text origins (``cv2.putText``'s bottom-left) in ``image``'s
    coordinates. Labels are kept inside the frame.
    """

    image: npt.NDArray[np.uint8]
    label_to_xy: dict[int, tuple[float, float]]
    offset: tuple[int, int]
    keypoints: Keypoints
    original_shape: tuple[int, int]
    label_boxes: dict[int, Box] = field(default_factory=dict)
    styles: dict[int, LabelStyle] = field(default_factory=dict)
    goal: tuple[float, float, float] | None = None
    label_anchor: str = "above"
    label_origins: dict[int, tuple[int, int]] = field(default_factory=dict)

    @property
    def crop_box(self) -> Box:
        """The returned image's extent in the original frame: (x0, y0, x1, y1), half-open."""
        ox, oy = self.offset
        return (ox, oy, ox + self.image.shape[1], oy + self.image.shape[0])

    def to_original(self, xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Annotated-image pixel(s) ``[..., 2]`` -> the same pixel(s) in the original frame."""
        return np.asarray(xy, dtype=np.float64) + np.asarray(self.offset, dtype=np.float64)

    def from_original(self, xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Original-frame pixel(s) ``[..., 2]`` -> annotated-image pixel(s)."""
        return np.asarray(xy, dtype=np.float64) - np.asarray(self.offset, dtype=np.float64)

    def point(self, label: int) -> tuple[float, float]:
        """The pixel of ``label`` in the annotated image; ValueError naming an unknown label."""
        try:
            return self.label_to_xy[int(label)]
        except KeyError:
            raise ValueError(f"label {label} is not a keypoint of this annotation") from None

    def original_point(self, label: int) -> tuple[float, float]:
        """The pixel of ``label`` in the original frame."""
        return self.keypoints.point(int(label))

    def path(self, labels: Sequence[int], *, include_robot: bool = True,
             original: bool = True) -> npt.NDArray[np.float32]:
        """Polyline through ``labels`` (from the robot by default), in the original frame unless
        ``original=False``."""
        self.keypoints.validate_labels([int(v) for v in labels])
        p = self.keypoints.path(labels, include_robot=include_robot)
        return p if original else (p - np.asarray(self.offset, np.float32)).astype(np.float32)


def _parse_goal(goal: Any, shape: tuple[int, int]) -> tuple[float, float, float] | None:
    if goal is None:
        return None
    g = (list(goal) if isinstance(goal, Sequence | np.ndarray)
         and not isinstance(goal, str | bytes) else None)
    if g is None or len(g) not in (2, 3):
        raise ValueError(f"goal: expected (x, y) or (x, y, radius), got {goal!r}")
    x, y = as_point(g[:2], "goal")
    r = float(g[2]) if len(g) == 3 else max(4.0, 0.025 * min(shape))
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"goal: radius must be a positive number, got {g[2]!r}")
    return (x, y, r)


def annotate_tpv(
    image_bgr: npt.NDArray[np.uint8],
    keypoints: Keypoints,
    *,
    goal: Sequence[float] | None = None,
    font_scale: float | None = None,
    crop: bool = False,
    crop_margin: int | None = None,
    label_anchor: Literal["above", "center"] = "above",
    text_color: Color = KEYPOINT_BGR,
    robot_color: Color = ROBOT_BGR,
    outline_color: Color = (0, 0, 0),
    goal_color: Color = RED_BGR,
    min_font_scale: float = MIN_FONT_SCALE,
) -> TPVAnnotation:
    """Draw the TPV annotation: "0" on the robot, every keypoint label, the goal; maybe crop.

    ``keypoints`` come from :func:`select2plan.concentric_keypoints` (or are built by hand);
    every keypoint must lie inside the image. ``goal`` is ``(x, y)`` or ``(x, y, radius)``
    (a red circle, drawn under the labels). ``font_scale`` is the largest label size (default:
    :func:`default_font_scale` of the image); a label is shrunk (never below
    ``min_font_scale``) until its box keeps clear of every other label box and keypoint dot.
    Keypoint labels and dots are ``text_color`` (default yellow, as the paper's Fig. 1), the
    robot's 0 ``robot_color`` (default yellow), each outlined in ``outline_color``.
    ``crop`` cuts the image to the labels, dots and goal plus ``crop_margin`` pixels (default
    3% of the long side), clamped to the image. The input image is never modified; the output
    is a deterministic function of the arguments.
    """
    cv2 = cv2_module()
    src = as_bgr_image(image_bgr)
    if not isinstance(keypoints, Keypoints):
        raise ValueError(f"keypoints: expected a select2plan Keypoints, got "
                         f"{type(keypoints).__name__}")
    if label_anchor not in ("above", "center"):
        raise ValueError(f"label_anchor: expected 'above' or 'center', got {label_anchor!r}")
    h, w = src.shape[:2]
    base = default_font_scale(src.shape) if font_scale is None else float(font_scale)
    if not (math.isfinite(base) and 0 < base <= 100):  # a huge scale would allocate TiBs
        raise ValueError(f"font_scale: expected a positive number up to 100, got {font_scale}")
    min_scale = min(float(min_font_scale), base)
    if not min_scale > 0:
        raise ValueError(f"min_font_scale: expected a positive number, got {min_font_scale}")
    try:
        margin = (int(round(0.03 * max(h, w))) if crop_margin is None else int(crop_margin))
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"crop_margin: expected a number of pixels, got {crop_margin!r}") \
            from None
    if margin < 0:
        raise ValueError(f"crop_margin: expected >= 0 pixels, got {crop_margin}")
    g = _parse_goal(goal, (h, w))

    labels = [0] + [int(v) for v in keypoints.labels.tolist()]
    pts = [as_point(keypoints.center, "keypoints.center")]
    pts += [as_point(p, f"keypoints.xy[{i}]") for i, p in enumerate(keypoints.xy.tolist())]
    for lab, (x, y) in zip(labels, pts, strict=True):
        # the pixel convention of concentric_keypoints: round(x), round(y) inside the image
        if not (-0.5 <= x < w - 0.5 and -0.5 <= y < h - 0.5):
            what = "the robot (center)" if lab == 0 else f"label {lab}"
            raise ValueError(f"keypoints: {what} at ({x:.1f}, {y:.1f}) is outside the "
                             f"{w}x{h} image")
    n = len(labels)
    texts = [str(v) for v in labels]
    dots = label_anchor == "above"

    # Shrink colliding labels until no two label boxes (and no label and foreign dot) touch.
    scales = np.full(n, base)
    styles: list[LabelStyle] = []
    boxes = np.zeros((n, 4), np.int64)
    origins: list[tuple[int, int]] = []
    for _ in range(200):
        styles = [LabelStyle.for_scale(float(s)) for s in scales]
        placed = [_place(t, x, y, st, label_anchor, (w, h))
                  for t, (x, y), st in zip(texts, pts, styles, strict=True)]
        origins = [o for o, _ in placed]
        boxes = np.asarray([b for _, b in placed], np.int64).reshape(n, 4)
        clash = _overlaps(boxes, boxes, _GAP)
        np.fill_diagonal(clash, False)
        bad = clash.any(axis=1)
        if dots:
            dboxes = np.asarray([_dot_box(x, y, st.dot_radius)
                                 for (x, y), st in zip(pts, styles, strict=True)],
                                np.int64).reshape(n, 4)
            dclash = _overlaps(boxes, dboxes, 0)
            np.fill_diagonal(dclash, False)
            bad |= dclash.any(axis=1) | dclash.any(axis=0)
        shrinkable = bad & (scales > min_scale)
        if not bad.any() or not shrinkable.any():
            break
        scales = np.where(shrinkable, np.maximum(scales * 0.92, min_scale), scales)
    if bad.any():
        warnings.warn(f"annotate_tpv: labels {[labels[i] for i in np.flatnonzero(bad)][:10]} "
                      f"still touch at min_font_scale={min_scale}; keypoints are too dense",
                      stacklevel=2)

    out = src.copy()
    if g is not None:
        draw_goal(out, g[:2], g[2], goal_color, inplace=True)
    if dots:
        for (x, y), st in zip(pts, styles, strict=True):
            c = (int(round(x * 16)), int(round(y * 16)))
            cv2.circle(out, c, (st.dot_radius + 1) * 16, outline_color, -1, cv2.LINE_AA, 4)
            cv2.circle(out, c, st.dot_radius * 16, text_color, -1, cv2.LINE_AA, 4)
    for i in range(n):
        st = styles[i]
        fill = robot_color if labels[i] == 0 else text_color
        cv2.putText(out, texts[i], origins[i], FONT, st.scale, outline_color, st.outline,
                    cv2.LINE_AA)
        cv2.putText(out, texts[i], origins[i], FONT, st.scale, fill, st.thickness, cv2.LINE_AA)

    x0, y0, x1, y1 = 0, 0, w, h
    if crop:
        ext = boxes.copy()
        if dots:
            ext = np.vstack([ext, dboxes])
        if g is not None:
            gx, gy, gr = g
            ext = np.vstack([ext, [[math.floor(gx - gr) - 1, math.floor(gy - gr) - 1,
                                    math.ceil(gx + gr) + 2, math.ceil(gy + gr) + 2]]])
        x0 = max(0, int(ext[:, 0].min()) - margin)
        y0 = max(0, int(ext[:, 1].min()) - margin)
        x1 = min(w, int(ext[:, 2].max()) + margin)
        y1 = min(h, int(ext[:, 3].max()) + margin)
        out = np.ascontiguousarray(out[y0:y1, x0:x1])

    label_to_xy = {lab: (x - x0, y - y0) for lab, (x, y) in zip(labels, pts, strict=True)}
    label_boxes = {lab: (int(b[0]) - x0, int(b[1]) - y0, int(b[2]) - x0, int(b[3]) - y0)
                   for lab, b in zip(labels, boxes.tolist(), strict=True)}
    return TPVAnnotation(
        image=out, label_to_xy=label_to_xy, offset=(x0, y0), keypoints=keypoints,
        original_shape=(h, w), label_boxes=label_boxes,
        styles=dict(zip(labels, styles, strict=True)),
        goal=None if g is None else (g[0] - x0, g[1] - y0, g[2]), label_anchor=label_anchor,
        label_origins={lab: (o[0] - x0, o[1] - y0)
                       for lab, o in zip(labels, origins, strict=True)})


def draw_label(canvas: npt.NDArray[np.uint8], annotation: TPVAnnotation, label: int,
               color: Color = (255, 255, 255)) -> None:
    """Redraw one label of ``annotation`` alone onto ``canvas`` (same place, font, outline).

    For checks: the ink it leaves must lie inside ``annotation.label_boxes[label]``.
    """
    cv2 = cv2_module()
    st = annotation.styles[int(label)]
    cv2.putText(canvas, str(int(label)), annotation.label_origins[int(label)], FONT, st.scale,
                color, st.outline, cv2.LINE_AA)
