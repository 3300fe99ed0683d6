"""The TPV goal: a red circle on the floor (drawn on the frame, or found in it by colour)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from select2plan.perception._common import GoalNotFound, as_bgr_image, as_point, cv2_module

RED_BGR: tuple[int, int, int] = (0, 0, 255)
_SHIFT = 4  # sub-pixel bits for cv2.circle, so fractional centres are drawn where they are


def draw_goal(
    image: npt.NDArray[np.uint8],
    xy: Sequence[float],
    radius: float,
    color: tuple[int, int, int] = RED_BGR,
    *,
    thickness: int = -1,
    inplace: bool = False,
) -> npt.NDArray[np.uint8]:
    """Draw the goal circle at ``xy`` (pixels) with ``radius``; filled when ``thickness`` < 0.

    Returns a new image unless ``inplace`` (then ``image`` itself, modified).
    """
    cv2 = cv2_module()
    img = as_bgr_image(image, "image")
    if inplace and img is not image:
        raise ValueError("image: inplace drawing needs a C-contiguous uint8 (H, W, 3) array")
    out = img if inplace else img.copy()
    x, y = as_point(xy, "xy")
    r = float(radius)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius: expected a positive number, got {radius}")
    s = 1 << _SHIFT
    lim = float(2**31 - 1) / s  # cv2.circle takes C ints of the 4-bit fixed-point values
    if max(abs(x), abs(y)) > lim:
        raise ValueError(f"xy: ({x}, {y}) is too far from the image to draw")
    if r > lim:
        raise ValueError(f"radius: {radius} is too large to draw")
    cv2.circle(out, (int(round(x * s)), int(round(y * s))), int(round(r * s)),
               tuple(int(c) for c in color), int(thickness), cv2.LINE_AA, _SHIFT)
    return out


def red_mask(image_bgr: npt.NDArray[np.uint8], *, min_saturation: int = 100,
             min_value: int = 70, hue_tolerance: int = 10) -> npt.NDArray[np.bool_]:
    """Pixels whose HSV colour is red: hue within ``hue_tolerance`` of 0/180 (both ends)."""
    cv2 = cv2_module()
    img = as_bgr_image(image_bgr)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    hue, sat, val = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    tol = int(hue_tolerance)
    red_hue = (hue <= tol) | (hue >= 180 - tol)
    return red_hue & (sat >= int(min_saturation)) & (val >= int(min_value))


def detect_red_goal(
    image_bgr: npt.NDArray[np.uint8],
    *,
    min_area: float = 20.0,
    min_circularity: float = 0.6,
) -> tuple[float, float, float]:
    """Find the red goal: ``(x, y, radius)`` of the largest roughly circular red blob.

    Red is thresholded in HSV at both ends of the hue circle; holes are filled (a red ring
    counts as its disc); blobs smaller than ``min_area`` pixels or with circularity
    ``4 pi area / perimeter^2`` below ``min_circularity`` are ignored. The centre is the blob's
    centroid, the radius ``sqrt(area / pi)``. GoalNotFound when no blob qualifies.
    """
    cv2 = cv2_module()
    m = red_mask(image_bgr).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    best: tuple[float, float, float, float] | None = None
    for c in contours:
        area = float(cv2.contourArea(c))
        if area < float(min_area):
            continue
        perim = float(cv2.arcLength(c, True))
        circ = 4.0 * math.pi * area / (perim * perim) if perim > 0 else 0.0
        if circ < float(min_circularity):
            continue
        filled = np.zeros_like(m)
        cv2.drawContours(filled, [c], -1, 1, -1)
        mom = cv2.moments(filled, binaryImage=True)
        if mom["m00"] <= 0:
            continue
        n = mom["m00"]
        cand = (n, mom["m10"] / n, mom["m01"] / n, math.sqrt(n / math.pi))
        if best is None or cand[0] > best[0]:
            best = cand
    if best is None:
        raise GoalNotFound(f"image_bgr: no red, roughly circular blob (area >= {min_area}, "
                           f"circularity >= {min_circularity}) in the image")
    return (best[1], best[2], best[3])
