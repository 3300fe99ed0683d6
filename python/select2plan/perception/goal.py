"""The TPV goal: a red circle on the floor (drawn on the frame, or found in it by colour)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from select2plan.errors import InputError
from select2plan.perception._common import (
    GoalAmbiguous,
    GoalNotFound,
    as_bgr_image,
    as_point,
    cv2_module,
)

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


@dataclass(frozen=True)
class GoalCandidate:
    """A red blob that passed the goal tests: pixel centre and radius; on the floor (when a
    homography was given) its centre and radius in floor units."""

    x: float
    y: float
    radius: float
    floor_xy: tuple[float, float] | None = None
    floor_radius: float | None = None


def _floor_polygon(H: npt.NDArray[np.float64], pts: npt.NDArray[np.float64]
                   ) -> npt.NDArray[np.float64] | None:
    """Contour pixels [n, 2] on the floor through ``H``; None when a point falls behind the
    camera (the projective sign changes) or to infinity."""
    h = np.column_stack([pts, np.ones(len(pts))]) @ H.T
    w = h[:, 2]
    if not ((w > 1e-12).all() or (w < -1e-12).all()):
        return None
    return h[:, :2] / w[:, None]


def _polygon_stats(p: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Area, perimeter and centroid (x, y) of a simple polygon [n, 2]."""
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * float(cross.sum())
    per = float(np.hypot(xn - x, yn - y).sum())
    if abs(a) < 1e-15:
        return 0.0, per, float(x.mean()), float(y.mean())
    cx = float(((x + xn) * cross).sum()) / (6 * a)
    cy = float(((y + yn) * cross).sum()) / (6 * a)
    return abs(a), per, cx, cy


def _fit_circle(p: npt.NDArray[np.float64], radius: float | None
                ) -> tuple[float, float, float, float] | None:
    """Circle through floor points [n, 2]: (cx, cy, r, rms residual); the algebraic (Kasa) fit,
    then Gauss-Newton on the geometric distance with ``r`` held at ``radius`` when given.
    None when the points do not fix a circle."""
    if len(p) < 3:
        return None
    A = np.column_stack([2 * p, np.ones(len(p))])
    b = (p * p).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    r2 = float(sol[2] + c @ c)
    if not np.isfinite(sol).all() or r2 <= 0:
        return None
    r = math.sqrt(r2) if radius is None else float(radius)
    for _ in range(20):
        d = p - c
        dist = np.linalg.norm(d, axis=1)
        if (dist < 1e-12).any():
            return None
        J = -d / dist[:, None]
        res = dist - r
        if radius is None:
            J = np.column_stack([J, -np.ones(len(p))])
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c = c + step[:2]
        if radius is None:
            r = float(r + step[2])
        if float(np.abs(step).max()) < 1e-9 * max(r, 1e-9):
            break
    res = np.linalg.norm(p - c, axis=1) - r
    if not (np.isfinite(c).all() and r > 0):
        return None
    return float(c[0]), float(c[1]), float(r), float(np.sqrt(np.mean(res * res)))


def _hidden_outline(pts: npt.NDArray[np.float64], floor_dist: npt.NDArray[np.float32] | None,
                    shape: tuple[int, int], margin: float = 2.5) -> npt.NDArray[np.bool_]:
    """Which outline pixels [n, 2] are an edge of what hides the disc rather than the disc's
    own rim: within ``margin`` px of the image border or of a pixel off the floor mask
    (furniture in front of the disc is not floor)."""
    h, w = shape
    x, y = pts[:, 0], pts[:, 1]
    hidden = (x < margin) | (y < margin) | (x > w - 1 - margin) | (y > h - 1 - margin)
    if floor_dist is not None:
        xi = np.clip(np.round(x).astype(np.int64), 0, w - 1)
        yi = np.clip(np.round(y).astype(np.int64), 0, h - 1)
        hidden |= floor_dist[yi, xi] <= margin
    return np.asarray(hidden, dtype=bool)


def goal_candidates(
    image_bgr: npt.NDArray[np.uint8],
    *,
    floor_mask: npt.ArrayLike | None = None,
    homography: npt.ArrayLike | None = None,
    radius: float | None = None,
    min_area: float = 20.0,
    min_circularity: float = 0.6,
    floor_fraction: float = 0.8,
    radius_tolerance: float = 0.4,
    hidden_fraction: float = 0.1,
) -> list[GoalCandidate]:
    """Every red blob that can be the goal, a flat red disc on the floor.

    A blob (red in HSV at both ends of the hue circle, holes filled, at least ``min_area``
    pixels) is kept when: with ``floor_mask``, at least ``floor_fraction`` of it lies on the
    floor (dilated 2 px; red furniture does not); with ``homography`` (image pixels -> floor),
    its outline put on the floor is a disc (circularity ``4 pi A / P^2`` >= ``min_circularity``
    there, where a disc seen in perspective is round again) of ``radius`` floor units
    (+- ``radius_tolerance``) when ``radius`` is given, and its centre is the disc's centre on
    the floor (the pixel centroid of an ellipse in perspective is not); without one, its
    circularity in pixels. A disc partly hidden (by furniture, off the floor mask, or by the
    image border) is not round: with a homography and a floor mask, when more than
    ``hidden_fraction`` of its outline is such an edge, a circle is fitted on the floor to the
    rest of the outline (its own rim) instead, and the blob is kept when the rim lies on that
    circle (rms within 8 % of the radius), the circle's radius passes the test above, and the
    whole blob lies inside it. Pieces of one disc (centres on the floor within half a radius)
    are one candidate, the largest piece's. Largest first.
    """
    cv2 = cv2_module()
    img = as_bgr_image(image_bgr)
    h, w = img.shape[:2]
    fm = None
    floor_dist = None
    if floor_mask is not None:
        from select2plan.perception.floor import check_floor_mask

        raw = check_floor_mask(floor_mask, (h, w), name="floor_mask").astype(np.uint8)
        fm = cv2.dilate(raw, np.ones((5, 5), np.uint8)).astype(bool)
        floor_dist = cv2.distanceTransform(raw, cv2.DIST_L2, 3)
    H = None
    if homography is not None:
        from select2plan.camera_model import homography_from_json

        H = homography_from_json(homography, "homography")
    if radius is not None:
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise InputError(f"radius: expected a positive number of floor units, got {radius}")
        if H is None:
            raise InputError("radius: a goal radius in floor units needs a homography")
    m = red_mask(img).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out: list[tuple[float, GoalCandidate]] = []
    for c in contours:
        area = float(cv2.contourArea(c))
        if area < float(min_area):
            continue
        filled = np.zeros_like(m)
        cv2.drawContours(filled, [c], -1, 1, -1)
        sel = filled.astype(bool)
        n = float(sel.sum())
        if fm is not None and float(fm[sel].sum()) < float(floor_fraction) * n:
            continue
        pts = np.asarray(c, dtype=np.float64).reshape(-1, 2)
        if H is not None:
            poly = _floor_polygon(H, pts)
            if poly is None:
                continue
            fa, fp, fx, fy = _polygon_stats(poly)
            hidden = _hidden_outline(pts, floor_dist, (h, w)) if fm is not None else None
            if hidden is not None and hidden.mean() > float(hidden_fraction):
                fit = _fit_circle(poly[~hidden], radius)
                if fit is None:
                    continue
                fx, fy, fr, rms = fit
                if rms > 0.08 * fr or (np.linalg.norm(poly - (fx, fy), axis=1)
                                       > 1.08 * fr).any():
                    continue
            else:
                if fp <= 0 or 4.0 * math.pi * fa / (fp * fp) < float(min_circularity):
                    continue
                fr = math.sqrt(fa / math.pi)
            if radius is not None and abs(fr / radius - 1.0) > float(radius_tolerance):
                continue
            Hi = np.asarray(np.linalg.inv(H), dtype=np.float64)
            r_use = radius if radius is not None else fr
            ang = np.linspace(0, 2 * math.pi, 24, endpoint=False)
            ring = np.column_stack([fx + r_use * np.cos(ang), fy + r_use * np.sin(ang)])
            back = _floor_polygon(Hi, np.vstack([[fx, fy], ring]))
            if back is None:
                continue
            rad = float(np.linalg.norm(back[1:] - back[0], axis=1).mean())
            out.append((n, GoalCandidate(float(back[0, 0]), float(back[0, 1]), rad,
                                         (fx, fy), r_use)))
            continue
        perim = float(cv2.arcLength(c, True))
        circ = 4.0 * math.pi * area / (perim * perim) if perim > 0 else 0.0
        if circ < float(min_circularity):
            continue
        mom = cv2.moments(filled, binaryImage=True)
        if mom["m00"] <= 0:
            continue
        out.append((n, GoalCandidate(mom["m10"] / mom["m00"], mom["m01"] / mom["m00"],
                                     math.sqrt(mom["m00"] / math.pi))))
    out.sort(key=lambda t: -t[0])
    kept: list[GoalCandidate] = []
    for _, g in out:  # pieces of one disc cut by something thin in front: one disc
        if g.floor_xy is not None and any(
                k.floor_xy is not None and k.floor_radius is not None
                and math.dist(k.floor_xy, g.floor_xy) < 0.5 * k.floor_radius for k in kept):
            continue
        kept.append(g)
    return kept


def detect_red_goal(
    image_bgr: npt.NDArray[np.uint8],
    *,
    floor_mask: npt.ArrayLike | None = None,
    homography: npt.ArrayLike | None = None,
    radius: float | None = None,
    min_area: float = 20.0,
    min_circularity: float = 0.6,
) -> tuple[float, float, float]:
    """The red goal disc: ``(x, y, radius)`` in pixels (tests: :func:`goal_candidates`; give
    the camera's ``floor_mask`` and ``homography`` so red furniture is never taken for it).

    GoalNotFound when no blob passes; GoalAmbiguous (listing every candidate) when several do:
    never a silent pick.
    """
    found = goal_candidates(image_bgr, floor_mask=floor_mask, homography=homography,
                            radius=radius, min_area=min_area, min_circularity=min_circularity)
    if not found:
        tests = ["red", f"area >= {min_area} px"]
        if floor_mask is not None:
            tests.append("on the floor mask")
        if homography is not None:
            tests.append("a disc on the floor" + (f" of radius {radius}" if radius else ""))
        else:
            tests.append(f"circularity >= {min_circularity}")
        raise GoalNotFound(f"image_bgr: no red, roughly circular blob ({', '.join(tests)}) in "
                           "the image")
    if len(found) > 1:
        listed = "; ".join(f"({g.x:.1f}, {g.y:.1f}) radius {g.radius:.1f} px" for g in found)
        raise GoalAmbiguous(f"image_bgr: {len(found)} red blobs could be the goal: {listed}; "
                            "give the goal (plan tpv --goal x,y[,r])",
                            [(g.x, g.y, g.radius) for g in found])
    g = found[0]
    return (g.x, g.y, g.radius)
