"""Robot localisation from an ArUco (or AprilTag) marker on top of the robot (OpenCV, no
weights: the offline default).

Convention: the marker is stuck flat on the robot with its printed "up" side (the edge from
corner 0 to corner 1 in OpenCV's order, the top edge of ``cv2.aruco.generateImageMarker``'s
output) pointing to the robot's front. The robot's forward direction in the image is then the
direction from the marker's centre toward the midpoint of that edge.

Three passes, each only when the one before found nothing:

1. OpenCV's detector on the frame, with parameters for small markers (a CCTV camera sees a
   25 cm marker from 3-6 m as 10-40 pixels);
2. the detector again on upscaled regions of interest around the quadrilaterals pass 1 rejected
   (bits too small to read at the frame's resolution), or on the whole frame upscaled when it
   is small;
3. with a camera model and the marker's size and height: candidates are the quadrilaterals
   passes 1-2 rejected (bits too small to decode) that make a square of the marker's size on
   the marker's plane, and the peaks of the marker's pattern matched on the frame resampled
   onto that plane (where perspective is undone; this finds markers too small, oblique or
   partly hidden for any quadrilateral); the best-matching few are verified by comparing the
   marker's pattern as the camera would see it with the frame (normalised cross-correlation,
   whole marker and code bits alone); the best above ``min_score`` is the marker
   (``source="marker-verify"``).

With a camera model the marker centre's ray is intersected with the marker plane and dropped to
the floor: the point (pixels and metres) is the robot's floor contact point, and the heading is
the marker's "up" direction on that plane. Without one, the point is the marker centre pixel,
labelled ``method="marker_centre"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan.camera_model import CameraModel, RobotMarker
from select2plan.errors import InputError
from select2plan.perception._common import (
    RobotDetection,
    RobotNotFound,
    as_bgr_image,
    cv2_module,
)

#: AprilTag dictionaries OpenCV's aruco module reads natively (pass them as ``dictionary``).
APRILTAG_DICTIONARIES = ("DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10",
                         "DICT_APRILTAG_36h11")


@dataclass(frozen=True)
class _PlaneMatch:
    """Pass 3's match of the marker pattern on the marker plane: ``resp`` [ny, nx] the best
    correlation over ``headings`` (index ``best``), map pixel (i, j) at plane point
    (x0 + j res, y0 - i res)."""

    resp: npt.NDArray[np.float32]
    best: npt.NDArray[np.int64]
    headings: list[float]
    x0: float
    y0: float
    res: float

    def score_at(self, x: float, y: float, radius: float) -> float:
        """The best correlation within ``radius`` metres of plane point (x, y); -1 off the
        map."""
        r = max(int(math.ceil(radius / self.res)), 0)
        j, i = int(round((x - self.x0) / self.res)), int(round((self.y0 - y) / self.res))
        ny, nx = self.resp.shape
        win = self.resp[max(i - r, 0):min(i + r + 1, ny), max(j - r, 0):min(j + r + 1, nx)]
        return float(win.max()) if win.size else -1.0


def marker_pose(corners: npt.ArrayLike) -> tuple[float, float, float]:
    """Centre and heading of one marker from its 4 corners (OpenCV order, [4, 2] pixels).

    The centre is the intersection of the diagonals (the image of the square's centre, exact
    under perspective), the heading ``atan2(dy, dx)`` (y down) from the centre toward the
    midpoint of the top edge (corners 0 -> 1).
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.size != 8:
        raise ValueError(f"corners: expected 4 (x, y) corners, got shape {c.shape}")
    c = c.reshape(4, 2)
    if not np.isfinite(c).all():
        raise ValueError("corners: must be finite")
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) > 1e-9:
        t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
        centre = p + t * r
    else:  # degenerate quadrilateral: fall back to the corner mean
        centre = c.mean(axis=0)
    top = (c[0] + c[1]) / 2.0
    heading = math.atan2(top[1] - centre[1], top[0] - centre[0])
    return float(centre[0]), float(centre[1]), heading


def _area(c: npt.NDArray[Any]) -> float:
    x, y = c[:, 0].astype(np.float64), c[:, 1].astype(np.float64)
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def small_marker_parameters() -> Any:
    """``cv2.aruco.DetectorParameters`` for small, blurred markers (what pass 1 and 2 use):
    sub-pixel corners, smaller minimum perimeter and window sizes, more pixels per bit cell
    when the marker is rectified, a larger margin ignored at each cell's border."""
    cv2 = cv2_module()
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.minMarkerPerimeterRate = 0.01
    p.polygonalApproxAccuracyRate = 0.05
    p.perspectiveRemovePixelPerCell = 8
    p.perspectiveRemoveIgnoredMarginPerCell = 0.3
    p.adaptiveThreshWinSizeMin = 3
    p.adaptiveThreshWinSizeMax = 33
    p.adaptiveThreshWinSizeStep = 4
    p.minDistanceToBorder = 1
    return p


class ArucoLocator:
    """Find the robot as the ArUco (or AprilTag) marker it carries (module docstring: the three
    passes, "forward", the floor contact point).

    ``dictionary`` is an OpenCV predefined dictionary name such as ``"DICT_4X4_50"`` or
    ``"DICT_APRILTAG_36h11"``; ``marker_id`` restricts the search to one id (otherwise the
    largest marker in view wins). ``camera`` (a :class:`~select2plan.camera_model.CameraModel`)
    and ``marker`` (its :class:`~select2plan.camera_model.RobotMarker`: size and height) turn
    the marker into the floor contact point and enable pass 3; ``marker`` also sets the
    dictionary and id when given. ``floor_mask`` (bool [H, W], the camera's) restricts pass 3
    to robots standing on the floor (their floor contact pixel on the mask, dilated by 3 px).
    ``upscale`` enables pass 2; ``min_score`` is pass 3's correlation threshold over the whole
    marker, ``min_code_score`` over its code bits alone (a wall corner or an edge correlates
    with the black border, not with the code); ``verify_top`` is how many of pass 3's
    candidates (best plane-match score first) get the full verification.
    """

    def __init__(self, dictionary: str = "DICT_4X4_50", marker_id: int | None = None, *,
                 camera: CameraModel | None = None, marker: RobotMarker | None = None,
                 floor_mask: npt.ArrayLike | None = None, upscale: bool = True,
                 min_score: float = 0.75, min_code_score: float = 0.7,
                 verify_top: int = 8) -> None:
        cv2 = cv2_module()
        if marker is not None:
            if not isinstance(marker, RobotMarker):
                raise InputError(f"marker: expected a RobotMarker, got {type(marker).__name__}")
            dictionary, marker_id = marker.dictionary, marker.id
        if not isinstance(dictionary, str) or not dictionary.startswith("DICT_") or not hasattr(
                cv2.aruco, dictionary):
            known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
            raise InputError(f"dictionary: unknown ArUco dictionary {dictionary!r}; "
                             f"expected one of {', '.join(known)}")
        if marker_id is not None and (not isinstance(marker_id, int | np.integer)
                                      or isinstance(marker_id, bool) or marker_id < 0):
            raise InputError(f"marker_id: expected a non-negative int or None, got "
                             f"{marker_id!r}")
        if camera is not None and not isinstance(camera, CameraModel):
            raise InputError(f"camera: expected a CameraModel, got {type(camera).__name__}")
        if isinstance(verify_top, bool) or not isinstance(verify_top, int) or verify_top < 1:
            raise InputError(f"verify_top: expected an int >= 1, got {verify_top!r}")
        for nm, v in (("min_score", min_score), ("min_code_score", min_code_score)):
            if not 0.0 < float(v) < 1.0:
                raise InputError(f"{nm}: expected a number in (0, 1), got {v}")
        self.floor_mask = None
        if floor_mask is not None:
            from select2plan.perception.floor import check_floor_mask

            shape = None if camera is None else (camera.height, camera.width)
            m = check_floor_mask(floor_mask, shape, name="floor_mask").astype(np.uint8)
            self.floor_mask = cv2.dilate(m, np.ones((7, 7), np.uint8)).astype(bool)
        self.dictionary = dictionary
        self.marker_id = None if marker_id is None else int(marker_id)
        self.camera = camera
        self.marker = marker
        self.upscale = bool(upscale)
        self.min_score = float(min_score)
        self.min_code_score = float(min_code_score)
        self.verify_top = int(verify_top)
        self._dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        self._detector: Any = cv2.aruco.ArucoDetector(self._dict, small_marker_parameters())
        self._templates: dict[tuple[int, float], Any] = {}  # marker bits, plane templates

    # ---- passes 1 and 2 -------------------------------------------------------------------

    def _detect(self, img: npt.NDArray[np.uint8]) -> tuple[list[tuple[int, Any]], list[Any]]:
        corners, ids, rejected = self._detector.detectMarkers(img)
        found = [] if ids is None else [
            (int(i), np.asarray(c, np.float64).reshape(4, 2))
            for i, c in zip(np.asarray(ids).reshape(-1).tolist(), corners, strict=True)]
        return found, [np.asarray(r, np.float64).reshape(4, 2) for r in rejected]

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> list[tuple[int, npt.NDArray[np.float32]]]:
        """Every marker of the dictionary in view as ``(id, corners [4, 2])`` (passes 1-2)."""
        img = as_bgr_image(image_bgr)
        found, _, _ = self._detect_passes(img)
        return [(i, c.astype(np.float32)) for i, c in found]

    def _detect_passes(self, img: npt.NDArray[np.uint8]
                       ) -> tuple[list[tuple[int, Any]], str, list[Any]]:
        """Passes 1 and 2: (markers found, the pass that found them, rejected quads)."""
        cv2 = cv2_module()
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        found, rejected = self._detect(gray)
        if self._wanted(found) or not self.upscale:
            return found, "aruco", rejected
        h, w = gray.shape
        rois: list[tuple[int, int, int, int]] = []
        if h * w <= 1_400_000:
            rois.append((0, 0, w, h))
        for r in sorted(rejected, key=_area, reverse=True)[:12]:
            side = math.sqrt(max(_area(r), 1.0))
            c = r.mean(axis=0)
            half = max(2.0 * side, 16.0)
            x0, y0 = max(int(c[0] - half), 0), max(int(c[1] - half), 0)
            x1, y1 = min(int(c[0] + half) + 1, w), min(int(c[1] + half) + 1, h)
            if x1 - x0 >= 8 and y1 - y0 >= 8:
                rois.append((x0, y0, x1, y1))
        out: list[tuple[int, Any]] = []
        for x0, y0, x1, y1 in rois:
            crop = gray[y0:y1, x0:x1]
            for s in ((3.0,) if (x1 - x0) * (y1 - y0) > 400_000 else (4.0, 3.0)):
                big = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC)
                more, rej = self._detect(big)
                # pixel centres at integers: big pixel u is original (u + 0.5) / s - 0.5
                more = [(i, (c + 0.5) / s - 0.5 + [x0, y0]) for i, c in more]
                rejected += [(c + 0.5) / s - 0.5 + [x0, y0] for c in rej]
                if self._wanted(more):
                    out += more
                    break
            if self._wanted(out):
                break
        return found + out, "aruco-roi", rejected

    def _wanted(self, found: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
        return [m for m in found if self.marker_id is None or m[0] == self.marker_id]

    # ---- pass 3: candidates verified on the marker plane -----------------------------------

    def _marker_values(self, fwd: Any, left: Any) -> Any:
        """Brightness (0 black .. 1 white) of the marker and its white quiet zone at points
        given in the marker's frame (metres forward of and left of its centre)."""
        cv2 = cv2_module()
        assert self.marker is not None
        n_cells = int(self._dict.markerSize) + 2
        key = (-1, 0.0)
        if key not in self._templates:
            self._templates[key] = cv2.aruco.generateImageMarker(
                self._dict, int(self.marker_id or 0), n_cells, 1)
        bits = self._templates[key]
        side = float(self.marker.size)
        row = np.floor((side / 2 - fwd) / side * n_cells).astype(np.int64)  # top row: forward
        col = np.floor((side / 2 - left) / side * n_cells).astype(np.int64)
        inside = (row >= 0) & (row < n_cells) & (col >= 0) & (col < n_cells)
        v = np.ones(np.shape(fwd))
        v[inside] = bits[row[inside], col[inside]] / 255.0
        return v

    def _squares(self, rejected: list[Any]) -> list[tuple[float, float, float | None, float]]:
        """The rejected quadrilaterals that can be the marker (see :meth:`_square`), all
        corners put on the marker plane at once."""
        assert self.camera is not None and self.marker is not None
        if not rejected:
            return []
        quads = np.stack(rejected).reshape(-1, 4, 2)
        pts = self.camera.intersect_plane(quads.reshape(-1, 2), self.marker.height)[:, :2]
        pts = pts.reshape(-1, 4, 2)
        x, y = pts[..., 0], pts[..., 1]
        with np.errstate(invalid="ignore"):
            area = 0.5 * np.abs((x * np.roll(y, -1, axis=1) - y * np.roll(x, -1, axis=1))
                                .sum(axis=1))
            side = self.marker.size
            keep = np.isfinite(area) & (area >= (0.5 * side) ** 2) & (area <= (1.5 * side) ** 2)
        out = []
        for k in np.flatnonzero(keep):
            sq = self._square(pts[k])
            if sq is not None:
                out.append(sq)
        return out

    def _square(self, sq: npt.NDArray[np.float64]
                ) -> tuple[float, float, float | None, float] | None:
        """A rejected quadrilateral's corners on the marker plane ([4, 2] metres): (x, y,
        edge angle or None, size error) when its area there is that of the marker (+-50 %: a
        small marker's corners are rough) and its floor point is on the floor mask; else None.
        The edge angle is given only when the corners make a fair square (edges within 20 % of
        the marker's side)."""
        assert self.camera is not None and self.marker is not None
        cam, side = self.camera, self.marker.size
        if not np.isfinite(sq).all():
            return None
        est = math.sqrt(max(_area(sq), 0.0))
        if not 0.5 * side <= est <= 1.5 * side:
            return None
        cx, cy = (float(v) for v in sq.mean(axis=0))
        if self.floor_mask is not None:
            f, _ = cam.project([[cx, cy, 0.0]])
            u, v = int(round(f[0, 0])), int(round(f[0, 1]))
            h, w = self.floor_mask.shape
            if not (0 <= u < w and 0 <= v < h and self.floor_mask[v, u]):
                return None
        edges = np.linalg.norm(np.roll(sq, -1, axis=0) - sq, axis=1)
        e = sq[1] - sq[0]
        angle = (math.atan2(e[1], e[0]) if edges.min() >= 0.8 * side
                 and edges.max() <= 1.2 * side else None)
        return cx, cy, angle, abs(math.log(est / side))

    def _verify(self, gray: Any, cx: float, cy: float, edge_angle: float | None
                ) -> tuple[float, float, float, float] | None:
        """Score a candidate square on the marker plane as the robot's marker: the marker's
        pattern is predicted in the image (rays of 3x3 samples per pixel, blurred like a
        camera) and compared with the frame (normalised cross-correlation) at each of the
        square's 4 orientations, then heading and centre are refined by local search. The
        compared region is a disc around the scored centre (it moves with the search), so a
        pose scores the same whichever candidate the search started from.
        ``(x, y, theta, score)``, or None when the candidate leaves the frame."""
        cv2 = cv2_module()
        assert self.camera is not None and self.marker is not None
        cam, z, side = self.camera, self.marker.height, self.marker.size
        cell = side / (int(self._dict.markerSize) + 2)
        r_out = side / 2 * math.sqrt(2) + 0.5 * cell
        r_move = 2.0 * cell  # how far the local search may move the centre
        r_cmp = r_out - 0.3 * cell  # the compared disc's radius, around the scored centre

        def box(radius: float) -> tuple[int, int, int, int] | None:
            ring = np.column_stack([
                cx + radius * np.cos(np.linspace(0, 2 * math.pi, 16)),
                cy + radius * np.sin(np.linspace(0, 2 * math.pi, 16)), np.full(16, z)])
            uv, depth = cam.project(ring)
            if (depth <= 0).any():
                return None
            return (max(int(math.floor(uv[:, 0].min())) - 2, 0),
                    max(int(math.floor(uv[:, 1].min())) - 2, 0),
                    min(int(math.ceil(uv[:, 0].max())) + 3, gray.shape[1]),
                    min(int(math.ceil(uv[:, 1].max())) + 3, gray.shape[0]))

        disc, win = box(r_out), box(r_out + r_move)
        if disc is None or win is None:
            return None
        if (disc[2] - disc[0] < 4 or disc[3] - disc[1] < 4
                or (disc[2] - disc[0]) * (disc[3] - disc[1]) > 40_000):
            return None
        x0, y0, x1, y1 = win
        ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        sub = (np.arange(3) + 0.5) / 3 - 0.5
        offs = np.array([(ox, oy) for oy in sub for ox in sub])
        pix = np.column_stack([xs.ravel(), ys.ravel()])
        grid = (pix[None, :, :] + offs[:, None, :]).reshape(-1, 2)
        samples = (cam.intersect_plane(grid, z)[:, :2] - (cx, cy)).reshape(
            len(offs), xs.shape[0], xs.shape[1], 2)
        if not np.isfinite(samples).all():
            return None
        centre = samples.mean(axis=0)
        patch_all = gray[y0:y1, x0:x1].astype(np.float64)

        def score(theta: float, ox: float, oy: float, inner: bool = False) -> float:
            # the disc compared is centred on the scored centre (ox, oy), not on the candidate:
            # a pose's score must not depend on where its search started (furniture or floor
            # next to the marker would count for more or less of the disc)
            near = np.hypot(centre[..., 0] - ox, centre[..., 1] - oy) <= r_cmp
            rows, cols = np.nonzero(near.any(axis=1))[0], np.nonzero(near.any(axis=0))[0]
            if len(rows) < 2 or len(cols) < 2:
                return -1.0
            r0, r1 = max(rows[0] - 2, 0), min(rows[-1] + 3, near.shape[0])
            c0, c1 = max(cols[0] - 2, 0), min(cols[-1] + 3, near.shape[1])
            mask = near[r0:r1, c0:c1]
            if mask.sum() < 12:
                return -1.0
            smp = samples[:, r0:r1, c0:c1]
            c, s = math.cos(theta), math.sin(theta)
            dx, dy = smp[..., 0] - ox, smp[..., 1] - oy
            fwd, left = dx * c + dy * s, -dx * s + dy * c
            val = self._marker_values(fwd, left).mean(axis=0)
            pred = cv2.GaussianBlur(val, (0, 0), 0.7)
            patch = patch_all[r0:r1, c0:c1]
            sel = mask
            if inner:  # only the code: the bits inside the black border
                half = side / 2 * (1 - 2 / (int(self._dict.markerSize) + 2))
                sel = mask & ((np.abs(fwd.mean(axis=0)) < half)
                              & (np.abs(left.mean(axis=0)) < half))
                if sel.sum() < 6:
                    return -1.0
            o = patch[sel] - patch[sel].mean()
            on = float(np.linalg.norm(o))
            p = pred[sel] - pred[sel].mean()
            pn = float(np.linalg.norm(p))
            return float(p @ o / (pn * on)) if pn > 1e-9 and on > 1e-9 else -1.0

        if edge_angle is None:  # rough corners: every heading, 10 degrees apart
            starts = [math.radians(d) for d in range(0, 360, 10)]
        else:  # corner 0 -> 1 is an edge: 4 possible fronts
            base = edge_angle + math.pi / 2
            starts = [base + k * math.pi / 2 + math.radians(d) for k in range(4)
                      for d in (-8, -4, 0, 4, 8)]
        # a candidate's centre can be most of a bit cell off: every start at 5 centres
        shifts = [(0.0, 0.0), (0.7 * cell, 0.0), (-0.7 * cell, 0.0), (0.0, 0.7 * cell),
                  (0.0, -0.7 * cell)]
        coarse = sorted(((score(t, sx, sy), t, sx, sy) for t in starts for sx, sy in shifts),
                        reverse=True)
        seeds = [coarse[0]]  # the local search from the best start and the 2 best others
        for c in coarse[1:]:
            if len(seeds) >= 3:
                break
            if all(abs(math.remainder(c[1] - q[1], 2 * math.pi)) > math.radians(6)
                   or math.hypot(c[2] - q[2], c[3] - q[3]) > 0.5 * cell for q in seeds):
                seeds.append(c)

        def refine(best_s: float, th: float, ox: float, oy: float
                   ) -> tuple[float, float, float, float]:
            for step_pos, step_deg in ((0.5 * cell, 2.0), (0.25 * cell, 1.0),
                                       (0.12 * cell, 0.5)):
                moved = True
                while moved:
                    moved = False
                    for dx, dy, dt in ((step_pos, 0, 0), (-step_pos, 0, 0), (0, step_pos, 0),
                                       (0, -step_pos, 0), (0, 0, step_deg), (0, 0, -step_deg)):
                        if math.hypot(ox + dx, oy + dy) > r_move:
                            continue
                        sc = score(th + math.radians(dt), ox + dx, oy + dy)
                        if sc > best_s + 1e-9:
                            best_s, ox, oy, th = sc, ox + dx, oy + dy, th + math.radians(dt)
                            moved = True
            return best_s, th, ox, oy

        best_s, th, ox, oy = max(refine(*q) for q in seeds)
        # the code itself must match too: a corner or an edge correlates with the border alone
        if score(th, ox, oy, inner=True) < self.min_code_score:
            return None
        return cx + ox, cy + oy, math.atan2(math.sin(th), math.cos(th)), best_s

    def _plane_templates(self, res: float) -> list[tuple[float, Any]]:
        """The marker and a half-cell white margin as seen on the marker plane sampled every
        ``res`` metres (3x3 samples per map pixel), every 15 degrees of heading:
        ``[(heading, template)]``, cached per resolution."""
        assert self.marker is not None
        key = (int(self.marker_id or 0), round(res, 9))
        if key not in self._templates:
            side = float(self.marker.size)
            cell = side / (int(self._dict.markerSize) + 2)
            n = int(math.ceil((side + cell) / res)) | 1
            sub = (np.arange(3) + 0.5) / 3 - 0.5
            j = (np.arange(n) - (n - 1) / 2)[None, :, None, None] + sub[None, None, None, :]
            i = (np.arange(n) - (n - 1) / 2)[:, None, None, None] + sub[None, None, :, None]
            dx, dy = j * res + 0 * i, -i * res + 0 * j  # map rows go toward -y
            out = []
            for deg in range(0, 360, 15):
                t = math.radians(deg)
                c, s = math.cos(t), math.sin(t)
                v = self._marker_values(dx * c + dy * s, -dx * s + dy * c)
                out.append((t, v.mean(axis=(2, 3)).astype(np.float32)))
            self._templates[key] = out
        return self._templates[key]

    def _plane_warp(self, gray: Any, x0: float, y0: float, res: float, nx: int, ny: int
                    ) -> tuple[Any, Any]:
        """The frame on the marker plane's map (pixel (i, j) at plane point (x0 + j res,
        y0 - i res)) and where that map is valid (in view, in front of the camera, above the
        floor mask): without lens distortion each plane is a homography of the image, so
        ``cv2.warpPerspective`` does it (what :meth:`_plane_remap` does point by point)."""
        cv2 = cv2_module()
        assert self.camera is not None and self.marker is not None
        cam, z = self.camera, self.marker.height
        grid = np.array([[res, 0.0, x0], [0.0, -res, y0], [0.0, 0.0, 1.0]])

        def to_image(height: float) -> Any:
            return cam.K @ np.column_stack([cam.R[:, 0], cam.R[:, 1],
                                            height * cam.R[:, 2] + cam.t]) @ grid

        M = to_image(z)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        pm = cv2.warpPerspective(gray.astype(np.float32), M, (nx, ny), flags=flags,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        jj, ii = np.meshgrid(np.arange(nx, dtype=np.float32), np.arange(ny, dtype=np.float32))
        valid = (pm >= 0) & (M[2, 0] * jj + M[2, 1] * ii + M[2, 2] > 0)  # camera depth > 0
        if self.floor_mask is not None:
            F = to_image(0.0)
            on = cv2.warpPerspective(self.floor_mask.astype(np.uint8), F, (nx, ny),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            valid &= (on > 0) & (F[2, 0] * jj + F[2, 1] * ii + F[2, 2] > 0)
        return pm, valid

    def _plane_remap(self, gray: Any, x0: float, y0: float, res: float, nx: int, ny: int
                     ) -> tuple[Any, Any]:
        """:meth:`_plane_warp` for a camera with lens distortion: every map point projected."""
        cv2 = cv2_module()
        assert self.camera is not None and self.marker is not None
        cam, z = self.camera, self.marker.height
        jj, ii = np.meshgrid(np.arange(nx, dtype=np.float64), np.arange(ny, dtype=np.float64))
        wx, wy = x0 + jj.ravel() * res, y0 - ii.ravel() * res
        uv, depth = cam.project(np.column_stack([wx, wy, np.full(nx * ny, z)]))
        uv[depth <= 0] = -10.0
        pm = cv2.remap(gray.astype(np.float32), uv[:, 0].reshape(ny, nx).astype(np.float32),
                       uv[:, 1].reshape(ny, nx).astype(np.float32), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        valid = pm >= 0
        if self.floor_mask is not None:
            fuv, fd = cam.project(np.column_stack([wx, wy, np.zeros(nx * ny)]))
            px = np.round(fuv).astype(np.int64)
            h, w = self.floor_mask.shape
            inside = (fd > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (
                px[:, 1] < h)
            on = np.zeros(nx * ny, bool)
            on[inside] = self.floor_mask[px[inside, 1], px[inside, 0]]
            valid &= on.reshape(ny, nx)
        return pm, valid

    def _plane_match(self, gray: Any) -> _PlaneMatch | None:
        """The frame resampled onto the marker plane (1.5 map pixels per bit cell, within 12 m
        of the camera, on the floor mask), where the marker is a square again whatever the
        camera's perspective, matched with the marker's own pattern at 24 headings
        (normalised cross-correlation, :meth:`_plane_templates`); None when the plane is not
        in view."""
        cv2 = cv2_module()
        assert self.camera is not None and self.marker is not None
        cam, z = self.camera, self.marker.height
        cell = self.marker.size / (int(self._dict.markerSize) + 2)
        res = cell / 1.5
        ys, xs = np.mgrid[0:cam.height:8, 0:cam.width:8]
        pts = cam.intersect_plane(np.column_stack([xs.ravel(), ys.ravel()]), z)
        ok = np.isfinite(pts[:, 0])
        ok[ok] &= np.linalg.norm(pts[ok, :2] - cam.position[:2], axis=1) < 12.0
        if not ok.any():
            return None
        lo, hi = pts[ok, :2].min(axis=0) - 0.3, pts[ok, :2].max(axis=0) + 0.3
        nx, ny = int((hi[0] - lo[0]) / res) + 1, int((hi[1] - lo[1]) / res) + 1
        if nx * ny > 4_000_000 or nx < 16 or ny < 16:
            return None
        if cam.distortion is None or not np.any(cam.distortion):
            pm, valid = self._plane_warp(gray, float(lo[0]), float(hi[1]), res, nx, ny)
        else:
            pm, valid = self._plane_remap(gray, float(lo[0]), float(hi[1]), res, nx, ny)
        pm = np.where(pm >= 0, pm, 0.0).astype(np.float32)
        tpls = self._plane_templates(res)
        n = tpls[0][1].shape[0]
        if nx < n or ny < n:
            return None
        resp = np.full((ny, nx), -1.0, np.float32)
        best_t = np.zeros((ny, nx), np.int64)
        r0 = n // 2
        for k, (_, tpl) in enumerate(tpls):
            m = cv2.matchTemplate(pm, tpl, cv2.TM_CCOEFF_NORMED)
            view = resp[r0:r0 + m.shape[0], r0:r0 + m.shape[1]]
            better = m > view
            view[better] = m[better]
            best_t[r0:r0 + m.shape[0], r0:r0 + m.shape[1]][better] = k
        resp[~valid | ~np.isfinite(resp)] = -1.0
        return _PlaneMatch(resp, best_t, [t for t, _ in tpls], float(lo[0]), float(hi[1]), res)

    def _plane_blobs(self, match: _PlaneMatch, count: int = 8
                     ) -> list[tuple[float, float, float, float]]:
        """Candidates for markers whose square passes 1-2 did not even find: the ``count``
        strongest local maxima (half a marker apart) of :meth:`_plane_match`, as ``(x, y,
        heading, match score)`` on the marker plane."""
        cv2 = cv2_module()
        assert self.marker is not None
        resp, res = match.resp, match.res
        m_win = 2 * int(math.ceil(0.5 * self.marker.size / res)) + 1
        peaks = (resp == cv2.dilate(resp, np.ones((m_win, m_win), np.uint8))) & (resp > 0)
        iy, ix = np.nonzero(peaks)
        order = np.argsort(-resp[iy, ix])[:count]
        return [(match.x0 + ix[o] * res, match.y0 - iy[o] * res,
                 match.headings[int(match.best[iy[o], ix[o]])], float(resp[iy[o], ix[o]]))
                for o in order]

    def _verify_candidates(self, img: npt.NDArray[np.uint8], rejected: list[Any]
                           ) -> tuple[float, float, float, float] | None:
        """Pass 3: the best verified candidate above ``min_score`` (see :meth:`_verify`).
        Candidates are the rejected quadrilaterals that make a marker-sized square on the
        plane (squares within half a marker of a better-shaped one are tried once) and the
        peaks of the plane match (:meth:`_plane_blobs`, tried even near a quadrilateral: a
        rough quad's centre can be a few cm off); the full verification, the slow part, runs
        on the ``verify_top`` candidates of best plane-match score."""
        cv2 = cv2_module()
        assert self.marker is not None
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        cands = self._squares(rejected)
        squares: list[tuple[float, float, float | None, float]] = []
        for sq in sorted(cands, key=lambda q: (q[2] is None, q[3])):  # best-shaped first
            if any(math.hypot(sq[0] - q[0], sq[1] - q[1]) < 0.5 * self.marker.size
                   for q in squares):
                continue
            squares.append(sq)
            if len(squares) >= 24:
                break
        cell = self.marker.size / (int(self._dict.markerSize) + 2)
        match = self._plane_match(gray)
        ranked: list[tuple[float, float, float, float | None]] = []
        if match is None:  # no plane map: every square, in shape order
            ranked = [(0.0, x, y, a) for x, y, a, _ in squares]
        else:
            ranked = [(match.score_at(x, y, cell), x, y, a) for x, y, a, _ in squares]
            # a peak's heading is the front; _verify takes the edge from corner 0 to 1
            ranked += [(sc, x, y, t - math.pi / 2) for x, y, t, sc in self._plane_blobs(
                match, self.verify_top)]
            ranked.sort(key=lambda c: -c[0])
        best: tuple[float, float, float, float] | None = None
        tried: list[tuple[float, float]] = []
        for _, cx, cy, ang in ranked:
            if len(tried) >= self.verify_top:
                break
            if any(math.hypot(cx - x, cy - y) < cell for x, y in tried):
                continue  # a quad and a peak on the same spot: the better-matching one
            tried.append((cx, cy))
            hit = self._verify(gray, cx, cy, ang)
            if hit is not None and hit[3] >= self.min_score and (best is None
                                                                 or hit[3] > best[3]):
                best = hit
        return best

    # ---- the robot ------------------------------------------------------------------------

    def locate(self, image_bgr: npt.NDArray[np.uint8]) -> RobotDetection:
        """The robot: floor contact point and heading with a camera model, else the marker
        centre (``method`` says which); RobotNotFound when no pass finds the marker."""
        img = as_bgr_image(image_bgr)
        if self.camera is not None:
            self.camera.check_size(img.shape[1], img.shape[0], "image_bgr")
        found, source, rejected = self._detect_passes(img)
        wanted = self._wanted(found)
        if wanted:
            _, corners = max(wanted, key=lambda m: _area(m[1]))
            return self._from_corners(corners, source)
        if self.camera is not None and self.marker is not None:
            hit = self._verify_candidates(img, rejected)
            if hit is not None:
                x, y, theta, score = hit
                return self._from_plane(x, y, theta, score)
        if self.marker_id is not None:
            seen = sorted({m[0] for m in found})
            raise RobotNotFound(
                f"no ArUco marker with marker_id={self.marker_id} ({self.dictionary}) in the "
                f"image; ids seen: {seen if seen else 'none'}")
        raise RobotNotFound(f"no ArUco marker of dictionary {self.dictionary} in the image")

    def _from_corners(self, corners: npt.NDArray[np.float64], source: str) -> RobotDetection:
        mx, my, heading = marker_pose(corners)
        if self.camera is None or self.marker is None:
            return RobotDetection(x=mx, y=my, heading=heading, confidence=1.0, source=source,
                                  method="marker_centre", marker_xy=(mx, my))
        pts = self.camera.intersect_plane(corners, self.marker.height)
        if not np.isfinite(pts).all():
            return RobotDetection(x=mx, y=my, heading=heading, confidence=1.0, source=source,
                                  method="marker_centre", marker_xy=(mx, my))
        centre = pts[:, :2].mean(axis=0)  # a square's centre: the mean of its corners
        front = (pts[0, :2] + pts[1, :2]) / 2
        theta = math.atan2(front[1] - centre[1], front[0] - centre[0])
        det = self._from_plane(float(centre[0]), float(centre[1]), theta, 1.0, source=source)
        return RobotDetection(x=det.x, y=det.y, heading=det.heading, confidence=1.0,
                              source=source, method="floor_contact", marker_xy=(mx, my),
                              floor_xy=det.floor_xy, floor_heading=det.floor_heading)

    def _from_plane(self, x: float, y: float, theta: float, score: float, *,
                    source: str = "marker-verify") -> RobotDetection:
        assert self.camera is not None and self.marker is not None
        uv, _ = self.camera.project([[x, y, 0.0], [x, y, self.marker.height]])
        heading = self.camera.floor_heading_to_image((x, y), theta)
        return RobotDetection(x=float(uv[0, 0]), y=float(uv[0, 1]), heading=heading,
                              confidence=float(np.clip(score, 0.0, 1.0)), source=source,
                              method="floor_contact",
                              marker_xy=(float(uv[1, 0]), float(uv[1, 1])), floor_xy=(x, y),
                              floor_heading=theta)

    def __repr__(self) -> str:
        return (f"ArucoLocator(dictionary={self.dictionary!r}, marker_id={self.marker_id!r}, "
                f"camera={'yes' if self.camera is not None else None}, marker={self.marker!r})")
