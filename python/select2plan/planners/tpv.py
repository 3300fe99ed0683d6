"""TPV planners: the Select2Plan pipeline (``TPVPlanner``) and a geometric, non-VLM baseline
(``GeometricPlanner``) with the same input and output.

Pipeline (paper, Methodology): frame + robot + goal + floor mask -> concentric keypoints ->
annotated frame -> retrieval of k experiences (MMR) -> history-injection prompt -> VLM ->
validated :class:`Plan` (labels, pixel path, dangerous labels, explanation, usage).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.errors import InputError
from select2plan.keypoints import (
    ChainChoice,
    KeypointParams,
    Keypoints,
    best_chain,
    cost_to_go,
    sample_field,
    shortest_paths,
)
from select2plan.planners.base import Plan, TPVInput, transcript_json
from select2plan.prompts.tpv import PromptTemplates
from select2plan.vlm.base import VLMClient, VLMError
from select2plan.vlm.images import (
    EncodedImages,
    ImageBudget,
    client_image_budget,
    client_request_limit,
    encode_image,
    fit_request,
    pixel_digest,
    request_record,
    resize_to_budget,
)

if TYPE_CHECKING:
    from select2plan.camera_model import CameraModel
    from select2plan.memory.retriever import Retriever

KeypointSettings = KeypointParams
"""Deprecated alias: the planners' keypoint layout is :class:`select2plan.keypoints.KeypointParams`
(default :meth:`~select2plan.keypoints.KeypointParams.default`: rings 45 px apart, 6 px
clearance). Note ``ring_spacing`` has no default there (it had one here)."""

__all__ = ["GeometricPlanner", "KeypointSettings", "Plan", "TPVInput", "TPVPlanner",
           "transcript_json", "unoccluded_floor"]

#: The geometric fallback's assumption about furniture (metres): above every point of a
#: footprint there is solid matter somewhere between these heights (a box from the floor up, a
#: table top, a chair seat), at least ``2 * FURNITURE_STEP`` thick.
FURNITURE_BAND = (0.3, 0.8)
#: The height step the band is tested at (metres).
FURNITURE_STEP = 0.02


def unoccluded_floor(floor_mask: npt.ArrayLike, camera: CameraModel, *,
                     band: tuple[float, float] = FURNITURE_BAND,
                     step: float = FURNITURE_STEP) -> npt.NDArray[np.bool_]:
    """The floor mask plus the floor hidden behind furniture that can be no footprint
    (bool [H, W]).

    A non-floor pixel shows either a footprint or floor hidden by something nearer (an
    occlusion shadow). If its floor point X were a footprint, the solid matter above X, at some
    height z in ``band``, would be seen at the pixel of (X, z) or hidden there by something
    nearer: that pixel would not be floor. So where the pixels of (X, z) are visible floor for
    every z in ``band`` (every ``step``), X is floor hidden by an occluder, not furniture. The
    floor is eroded by one pixel for the look-up (rounding is taken against the robot), and a
    point whose pixel leaves the frame stays non-floor. Exact in the synthetic world; elsewhere
    as good as the band assumption and the mask.
    """
    cv2 = cv2_module()
    mask = np.asarray(floor_mask) != 0
    lo, hi = (float(v) for v in band)
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise InputError(f"band: expected 0 < low <= high (metres), got {band}")
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step: must be > 0 metres, got {step}")
    h, w = mask.shape
    camera.check_size(w, h, "floor_mask")
    look = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    rr, cc = np.nonzero(~mask)
    X = camera.intersect_plane(np.column_stack([cc, rr]).astype(np.float64), 0.0)
    idx = np.flatnonzero(np.isfinite(X[:, 0]))  # rays that meet the floor in front
    n_z = int(np.floor((hi - lo) / step + 1e-9)) + 1
    for z in np.append(lo + step * np.arange(n_z), hi):
        if not len(idx):
            break
        P = X[idx].copy()
        P[:, 2] = z
        uv, depth = camera.project(P)
        c = np.floor(uv[:, 0] + 0.5)
        r = np.floor(uv[:, 1] + 0.5)
        inside = (depth > 0) & (c >= 0) & (c < w) & (r >= 0) & (r < h)
        seen_floor = np.zeros(len(idx), bool)
        seen_floor[inside] = look[r[inside].astype(int), c[inside].astype(int)]
        idx = idx[seen_floor]
    out = mask.copy()
    out[rr[idx], cc[idx]] = True
    return out


def _keypoints_of(settings: KeypointParams, inp: TPVInput) -> Keypoints:
    """The keypoints a planner lays on a frame that came without them."""
    return settings.compute(inp.floor_mask, inp.robot_xy)


class GeometricPlanner:
    """The geometric fallback: the safe keypoint chain that minimises path length + geodesic
    cost-to-go to the goal from its end, from the floor mask (and, when the frame has one, its
    camera model). A non-VLM baseline (and the zero-model reference), not Select2Plan:
    obstacles the mask misses are invisible to it.

    With the frame's image -> floor homography (``TPVInput.floor_homography``) clearance is in
    floor units: a keypoint is dangerous when its floor distance to non-floor is below
    ``clearance_m`` (robot radius + margin), edges join keypoints (and the robot) closer than
    ``neighbour`` ring spacings whose straight segment keeps ``clearance_m`` at every pixel
    along it, and the cost-to-go (``select2plan.geodesic_distance``, computed once per frame)
    keeps it too. Without one the same tests use ``danger_px`` pixels. Where no chain gets
    nearer the goal, the search is tried again at each of ``fallback_ratios`` of that clearance
    (0.8 of 0.25 m is the synthetic robot's radius). Where none does at any of them, the search
    is tried again with edges up to ``far_neighbour`` ring spacings (straight shots past a
    passage the ring-by-ring edges cannot follow where the keypoints are sparse: the far side
    of a perspective image; same clearance tests; None: no second radius). Where still none
    does, with ``bent_start`` the robot's first edge may bend: to a keypoint its straight edge
    cannot reach, along the shortest way over the shown floor that keeps the larger of its
    straight edges' clearance and the body + :data:`BENT_MARGIN_M`, pulled straight between
    corners (the plan's ``via_px``; a way out of a gap between furniture that the keypoints do
    not sample). The chain search is the one the
    synthetic ground truth uses (:func:`select2plan.keypoints.best_chain`).

    The mask counts floor hidden behind furniture (occlusion shadows) as obstacle. With the
    frame's camera model (``TPVInput.camera_model``) and ``furniture_band`` (default
    :data:`FURNITURE_BAND`, 0.3-0.8 m) the tests see that hidden floor as floor wherever it
    cannot be a footprint (:func:`unoccluded_floor`). What this assumes: above every point of a
    footprint there is solid matter (at least 4 cm thick) somewhere between the band's heights,
    and the mask's floor is floor. ``furniture_band=None``, or a frame without a camera model,
    keeps the mask-only behaviour.
    """

    name = "geometric-fallback"

    def __init__(self, *, keypoints: KeypointParams | None = None, danger_px: float = 14.0,
                 clearance_m: float = 0.25, fallback_ratios: tuple[float, ...] = (0.8,),
                 neighbour: float = 2.5, horizon: int = 4,
                 far_neighbour: float | None = 4.0,
                 furniture_band: tuple[float, float] | None = FURNITURE_BAND,
                 bent_start: bool = True) -> None:
        if not (danger_px >= 0 and clearance_m >= 0 and all(0 < r <= 1 for r in fallback_ratios)
                and neighbour > 0 and horizon >= 1):
            raise ValueError("danger_px >= 0, clearance_m >= 0, fallback_ratios in (0, 1], "
                             "neighbour > 0 and horizon >= 1 are required")
        if far_neighbour is not None and not (math.isfinite(far_neighbour)
                                              and far_neighbour > neighbour):
            raise InputError(f"far_neighbour: expected None or a number of ring spacings above "
                             f"neighbour ({neighbour}), got {far_neighbour}")
        if furniture_band is not None and not (0 < furniture_band[0] <= furniture_band[1]):
            raise InputError(f"furniture_band: expected 0 < low <= high (metres) or None, got "
                             f"{furniture_band}")
        self.settings = keypoints or KeypointParams.default()
        self.danger_px = danger_px
        self.clearance_m = clearance_m
        self.fallback_ratios = tuple(float(r) for r in fallback_ratios)
        self.neighbour = neighbour
        self.far_neighbour = far_neighbour
        self.horizon = horizon
        self.furniture_band = furniture_band
        self.bent_start = bool(bent_start)

    def obstacle_view(self, inp: TPVInput) -> npt.NDArray[np.bool_]:
        """The floor the clearance tests see: with the frame's camera model (and a
        ``furniture_band``), the mask plus the floor hidden behind furniture that cannot be a
        footprint (:func:`unoccluded_floor`); the mask alone otherwise."""
        if inp.camera_model is None or self.furniture_band is None:
            return np.asarray(inp.floor_mask) != 0
        return unoccluded_floor(inp.floor_mask, inp.camera_model, band=self.furniture_band)

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """The safe keypoint chain toward the goal by cost-to-go (an error when none gets
        nearer)."""
        t0 = time.perf_counter()
        kp = keypoints if keypoints is not None else _keypoints_of(self.settings, inp)
        H = inp.floor_homography
        seen = self.obstacle_view(inp)
        clear_at = _clearance_probe(seen, H)
        full = self.clearance_m if H is not None else self.danger_px
        unit = "m" if H is not None else "px"
        pts = np.vstack([np.asarray(inp.robot_xy, np.float64)[None],
                         kp.xy.astype(np.float64)])
        kp_clear = clear_at(pts[1:])
        dangerous = [int(v) for v in kp.labels[kp_clear < full]]
        floor_pts = _to_floor(H, pts) if H is not None else pts
        layout = pts
        if kp.floor_xy is not None and H is not None:  # rings laid on the floor plane
            layout = np.vstack([floor_pts[:1], kp.floor_xy.astype(np.float64)])
        # the neighbour radius in the keypoints' own ring spacing (they may come from another
        # layout than this planner's settings: a dataset's, the synthetic world's)
        spacing = _ring_spacing_of(layout, kp.ring, self.settings.ring_spacing)
        goal = (float(inp.goal[0]), float(inp.goal[1]))
        goal_floor = _to_floor(H, np.asarray([goal]))[0] if H is not None else np.asarray(goal)
        labels: list[int] = []
        error: str | None = ("no keypoint is reachable from the robot without passing near "
                             "an obstacle")
        used = full
        # the mask over-states obstacles (occlusion makes furniture look bigger): where nothing
        # gets nearer at the full clearance, try the smaller ones
        # ... and where no ring-by-ring chain does at any of them, longer straight edges
        clears = tuple(dict.fromkeys((full, *(full * r for r in self.fallback_ratios))))
        tries = [(n, c, False) for n in (self.neighbour, self.far_neighbour) if n is not None
                 for c in clears]
        # ... and where no straight chain does, the robot's first edge may bend along the
        # shown floor (a way out of a gap the keypoints do not sample)
        if self.bent_start:
            tries += [(self.far_neighbour or self.neighbour, c, True) for c in clears]
        via_px: list[npt.NDArray[np.float64]] = []
        fields: dict[float, npt.NDArray[np.float32] | None] = {}
        for neighbour, clear, bent in tries:
            choice, reached, via = self._search(seen, pts, layout, floor_pts, clear_at,
                                                kp_clear, clear, goal, goal_floor, H,
                                                neighbour * spacing, fields, bent=bent)
            used = clear
            if choice.end is not None:
                nodes = choice.nodes[: self.horizon]
                labels = [int(kp.labels[v - 1]) for v in nodes]
                if nodes[0] in via:
                    via_px = [via[nodes[0]]] + [np.zeros((0, 2))] * (len(nodes) - 1)
                error = None
                break
            if reached:
                error = "no reachable keypoint is nearer the goal than the robot"
        expl = ("Geometric fallback (no VLM): the keypoint chain that keeps "
                f"{used:g} {unit} from non-floor and minimises its length plus the "
                "geodesic cost-to-go to the goal"
                + (" (its first edge bent along the shown floor)." if via_px else "."))
        pixel_path = kp.path(labels)
        if via_px:
            pixel_path = np.vstack([pixel_path[:1], via_px[0].astype(np.float32),
                                    pixel_path[1:]])
        return Plan(labels=labels, pixel_path=pixel_path, dangerous=dangerous,
                    explanation=expl, planner=self.name, keypoints=kp,
                    latency_s=time.perf_counter() - t0, error=error, via_px=via_px)

    def _search(self, seen: npt.NDArray[np.bool_], pts: npt.NDArray[np.float64],
                layout: npt.NDArray[np.float64], floor_pts: npt.NDArray[np.float64],
                clear_at: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]],
                kp_clear: npt.NDArray[np.float64], clear: float, goal: tuple[float, float],
                goal_floor: npt.NDArray[np.float64], H: npt.NDArray[np.float64] | None,
                radius: float, fields: dict[float, npt.NDArray[np.float32] | None],
                bent: bool = False
                ) -> tuple[ChainChoice, bool, dict[int, npt.NDArray[np.float64]]]:
        """The keypoint graph at one clearance (edges up to ``radius`` in the layout's units)
        and its best chain; whether any keypoint is reachable; with ``bent``, the via points of
        the robot's bent edges (node -> pixel points between the robot and the node).
        ``fields`` caches the frame's cost-to-go per clearance across the tries."""
        n = len(pts)
        node_ok = np.concatenate([[True], kp_clear >= clear])
        robot_clear = float(clear_at(pts[:1])[0])
        body = (self.clearance_m if H is not None else self.danger_px) * min(
            (1.0, *self.fallback_ratios))
        adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for i in range(n):
            if not node_ok[i]:
                continue
            d = np.hypot(*(layout[i + 1:] - layout[i]).T)
            for j in (np.flatnonzero((d <= radius) & node_ok[i + 1:]) + i + 1).tolist():
                seg_px = float(np.hypot(*(pts[j] - pts[i])))
                steps = max(2, int(seg_px) + 1)
                line = pts[i] + np.linspace(0, 1, steps)[:, None] * (pts[j] - pts[i])
                c = clear_at(line)
                if i == 0:
                    # the robot stands on free floor: what looks like non-floor right next to it
                    # is the shadow of furniture it is behind, so the first ``clear`` of its
                    # edges is exempt, and the rest keeps what the robot has (up to ``clear``),
                    # never less than the smallest clearance tried (the robot's body): a robot
                    # the mask puts beside furniture must not be sent along it
                    fl = _to_floor(H, line) if H is not None else line
                    away = np.hypot(*(fl - floor_pts[0]).T) >= clear
                    need = min(clear, max(robot_clear, body))
                    ok = bool((c[away] >= need).all())
                else:
                    ok = bool((c >= clear).all())
                if ok:
                    w = float(np.hypot(*(floor_pts[j] - floor_pts[i])))
                    adj[i].append((j, w))
                    adj[j].append((i, w))
        via: dict[int, npt.NDArray[np.float64]] = {}
        if bent and node_ok[0]:
            straight = {j for j, _ in adj[0]}
            far = [j for j in range(1, n) if node_ok[j] and j not in straight
                   and float(np.hypot(*(layout[j] - layout[0]))) <= radius]
            # a bent way turns at its corners, where tracking cuts inside: it keeps a margin
            # over the robot's body that a straight edge (tracked within millimetres) may not
            need = max(min(clear, max(robot_clear, body)),
                       body + (BENT_MARGIN_M if H is not None else BENT_MARGIN_PX))
            for j, (poly, w) in _bent_edges(seen, pts, far, need, clear, H).items():
                adj[0].append((j, w))
                adj[j].append((0, w))
                via[j] = poly
        reach = np.flatnonzero(np.isfinite(shortest_paths(adj)[0][1:])) + 1
        if not len(reach):
            return best_chain(adj, np.zeros(n)), False, via
        cost = np.full(n, np.inf)

        def field_at(c: float) -> npt.NDArray[np.float32] | None:
            if c not in fields:  # one field per clearance and frame, whatever the try
                fields[c] = cost_to_go(seen, goal, clearance=c, floor_homography=H)
            return fields[c]

        # the mask may pinch a passage the robot fits through: when no reachable keypoint sees
        # the goal at this clearance, the cost-to-go asks with less
        for ctg_clear in (clear, clear / 2, 0.0):
            field = field_at(ctg_clear)
            if field is None:
                break
            cost = sample_field(field, pts)
            if np.isfinite(cost[reach]).any():
                break
        if not np.isfinite(cost[reach]).any():  # the goal is cut off: get as near as possible
            cost = np.hypot(*(floor_pts - goal_floor).T)
        elif ctg_clear == clear and clear > body:
            # progress must hold for the body too: where a passage is open at the body's
            # clearance only, the wider detour's field would send the robot back the way the
            # body's field brought it (plans alternating between two places); an end no nearer
            # the goal at the body's clearance is no end
            thin = field_at(body)
            if thin is not None:
                c_body = sample_field(thin, pts)
                if np.isfinite(c_body[0]):
                    own = cost[0]
                    cost = np.where(c_body < c_body[0], cost, np.inf)
                    cost[0] = own
        return best_chain(adj, cost), True, via


#: The clearance a bent first edge keeps over the robot's body (floor metres; pixels without a
#: homography): about a pixel of the far floor, plus what tracking cuts at a corner.
BENT_MARGIN_M = 0.03
BENT_MARGIN_PX = 1.5
#: Descent pixels between two candidate corners of a bent edge (the pull tries every third).
_BEND_STEP = 3
#: The moves a descent of the geodesic distance tries: the 8 neighbours and the knight moves.
_DESCENT_MOVES = [(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)
                  if (dy, dx) != (0, 0) and abs(dy) + abs(dx) <= 3]


def _bent_edges(seen: npt.NDArray[np.bool_], pts: npt.NDArray[np.float64], targets: list[int],
                need: float, exempt: float, H: npt.NDArray[np.float64] | None
                ) -> dict[int, tuple[npt.NDArray[np.float64], float]]:
    """Bent edges from the robot (``pts[0]``) to the keypoints ``targets`` (rows of ``pts``).

    The shortest way over the shown floor that keeps ``need`` (floor units with ``H``, pixels
    otherwise) from non-floor, the robot's own disc of radius ``exempt`` counted free (it stands
    there: non-floor within it is the shadow of what it is behind, as for its straight edges):
    a descent of ``geodesic_distance`` from the robot, pulled straight wherever the straight
    segment keeps ``need`` at every pixel (the test of the straight edges). node -> (the corners
    strictly between the robot and the node, pixels [m, 2]; the floor length of the polyline).
    """
    from select2plan import geodesic_distance

    if not targets:
        return {}
    robot = pts[0]
    free = seen | _disc(seen.shape, robot, exempt, H)
    try:
        field = geodesic_distance(free, (float(robot[0]), float(robot[1])), clearance=need,
                                  floor_homography=H)
    except ValueError:  # the robot's own pixel lacks the clearance even so
        return {}
    clear_at = _clearance_probe(free, H)
    robot_floor = _to_floor(H, robot[None])[0] if H is not None else robot
    h, w = field.shape
    home = (int(np.floor(robot[1] + 0.5)), int(np.floor(robot[0] + 0.5)))

    def clear(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> bool:
        line = a + np.linspace(0, 1, max(2, int(np.hypot(*(b - a))) + 1))[:, None] * (b - a)
        fl = _to_floor(H, line) if H is not None else line
        away = np.hypot(*(fl - robot_floor).T) >= exempt
        return bool((clear_at(line)[away] >= need).all())

    out: dict[int, tuple[npt.NDArray[np.float64], float]] = {}
    for j in targets:
        r, c = int(np.floor(pts[j, 1] + 0.5)), int(np.floor(pts[j, 0] + 0.5))
        if not (0 <= r < h and 0 <= c < w and np.isfinite(field[r, c])):
            continue
        way = _descend(field, (r, c), home)
        if way is None:
            continue
        # robot, the descent's pixels (every _BEND_STEP-th), the keypoint
        cand = [robot, *way[::-1][1:-1][::_BEND_STEP], pts[j]]
        corners = [robot]
        i = 0
        while i < len(cand) - 1:
            k = i + 1
            if not clear(cand[i], cand[k]):
                break
            while k + 1 < len(cand) and clear(cand[i], cand[k + 1]):
                k += 1
            corners.append(cand[k])
            i = k
        if i != len(cand) - 1 or len(corners) < 3:  # blocked, or straight after all
            continue
        poly = np.asarray(corners, dtype=np.float64)
        fl = _to_floor(H, poly) if H is not None else poly
        out[j] = (poly[1:-1], float(np.hypot(*np.diff(fl, axis=0).T).sum()))
    return out


def _descend(field: npt.NDArray[np.float32], start: tuple[int, int], home: tuple[int, int]
             ) -> list[npt.NDArray[np.float64]] | None:
    """Pixels (x, y) from ``start`` down the distance ``field`` to its source ``home`` (row,
    col), each step to the least of the 16 nearest pixels; None when it stalls short of it."""
    h, w = field.shape
    r, c = start
    way = [np.array([c, r], dtype=np.float64)]
    for _ in range(4 * (h + w)):
        if abs(r - home[0]) <= 2 and abs(c - home[1]) <= 2:
            way.append(np.array([home[1], home[0]], dtype=np.float64))
            return way
        best, nxt = field[r, c], None
        for dy, dx in _DESCENT_MOVES:
            rr, cc = r + dy, c + dx
            if 0 <= rr < h and 0 <= cc < w and field[rr, cc] < best:
                best, nxt = field[rr, cc], (rr, cc)
        if nxt is None:
            return None
        r, c = nxt
        way.append(np.array([c, r], dtype=np.float64))
    return None


def _disc(shape: tuple[int, ...], center: npt.NDArray[np.float64], radius: float,
          H: npt.NDArray[np.float64] | None) -> npt.NDArray[np.bool_]:
    """The pixels within ``radius`` of ``center`` (bool [H, W]): on the floor with ``H``
    (image -> floor), in pixels otherwise."""
    h, w = shape[:2]
    out = np.zeros((h, w), dtype=bool)
    if H is None:
        bx = by = np.array([-radius, radius])
        x0, x1 = center[0] + bx
        y0, y1 = center[1] + by
    else:
        cf = _to_floor(H, center[None])[0]
        a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        ring = cf + radius * np.column_stack([np.cos(a), np.sin(a)])
        img = _to_floor(np.linalg.inv(np.asarray(H, np.float64)), ring)
        if not np.isfinite(img).all():
            return out
        x0, y0 = img.min(axis=0)
        x1, y1 = img.max(axis=0)
    c0, c1 = max(0, int(np.floor(x0)) - 2), min(w, int(np.ceil(x1)) + 3)
    r0, r1 = max(0, int(np.floor(y0)) - 2), min(h, int(np.ceil(y1)) + 3)
    if c0 >= c1 or r0 >= r1:
        return out
    ys, xs = np.mgrid[r0:r1, c0:c1]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    if H is None:
        d = np.hypot(*(xy - center).T)
    else:
        d = np.hypot(*(_to_floor(H, xy) - cf).T)
    out[r0:r1, c0:c1] = (d <= radius).reshape(r1 - r0, c1 - c0)
    return out


def _ring_spacing_of(layout: npt.NDArray[np.float64], ring: npt.NDArray[np.int32],
                     fallback: float) -> float:
    """The ring spacing of keypoints laid as ``layout`` (row 0 the robot, then one row per
    keypoint, ring ``ring``): ring j lies at j spacings from the robot, so the median of
    distance / ring; ``fallback`` without keypoints."""
    if len(ring) == 0:
        return float(fallback)
    d = np.hypot(*(layout[1:] - layout[0]).T) / np.maximum(ring.astype(np.float64), 1.0)
    return float(np.median(d)) if np.isfinite(d).all() and np.median(d) > 0 else float(fallback)


def _same_pixels(a: npt.NDArray[np.uint8], b: npt.NDArray[np.uint8]) -> bool:
    """Whether two frames are the same picture (shape and every pixel)."""
    return a.shape == b.shape and bool(np.array_equal(a, b))


def _to_floor(H: npt.NDArray[np.float64] | None, xy: npt.NDArray[np.float64]
              ) -> npt.NDArray[np.float64]:
    """Image points -> floor points through ``H`` (image -> floor)."""
    assert H is not None
    p = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(H, np.float64).T
    return p[:, :2] / p[:, 2:3]


def _clearance_probe(floor_mask: npt.NDArray[np.bool_], H: npt.NDArray[np.float64] | None
                     ) -> Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]:
    """points (x, y) -> clearance at their pixel: the exact distance transform in pixels, or,
    with ``H``, the floor distance to the nearest non-floor pixel (nearest in the image)."""
    from select2plan import floor_clearance

    mask = np.asarray(floor_mask) != 0
    edt = floor_clearance(mask)
    h, w = edt.shape
    if H is not None:
        cv2 = cv2_module()
        m8 = mask.astype(np.uint8)
        _, lab = cv2.distanceTransformWithLabels(m8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
        zeros = np.argwhere(~mask)  # raster order: label k is zeros[k - 1]
        if len(zeros):
            zero_floor = _to_floor(H, zeros[:, ::-1].astype(np.float64))

    def clear_at(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        c = np.clip(np.floor(xy[:, 0] + 0.5).astype(int), 0, w - 1)
        r = np.clip(np.floor(xy[:, 1] + 0.5).astype(int), 0, h - 1)
        if H is None:
            return edt[r, c].astype(np.float64)
        if not len(zeros):
            return np.full(len(xy), np.inf)
        on = mask[r, c]
        near = zero_floor[np.maximum(lab[r, c], 1) - 1]
        d = np.hypot(*(_to_floor(H, xy) - near).T)
        return np.where(on, d, 0.0)

    return clear_at


class TPVPlanner:
    """Select2Plan in the third-person setting: retrieve, inject history, ask the VLM.

    ``sampler`` (a :class:`~select2plan.memory.retriever.Retriever`: the store's
    :class:`~select2plan.memory.Sampler` or a Qdrant one; None for zero-shot) supplies the
    in-context examples; each needs an annotated image and a recorded answer. A VLM failure
    (bad answers after the repair turns, HTTP errors after the retries, timeouts, a request
    that cannot fit the provider's limit) is returned as a failed :class:`Plan` with ``error``
    set and no labels, never as a silent default.

    Images are sized for the model: the frame is resized to ``image_budget`` (default: the
    client's, :mod:`select2plan.vlm.images`) before it is annotated, so labels are drawn at the
    size the model sees; examples are resized and encoded once per budget and reused. A
    request over the provider's limit is fitted (lower quality, then smaller images, then
    fewer examples); ``Plan.request`` records its size, the budget, what was dropped and the
    token estimate, ``Plan.timings`` the time of each stage.
    """

    name = "select2plan"

    def __init__(self, vlm: VLMClient, sampler: Retriever | None = None, *,
                 templates: PromptTemplates | None = None,
                 keypoints: KeypointParams | None = None, horizon: int = 4,
                 scenario: str = "all", crop: bool = False,
                 goal_description: str = "the red circle on the floor",
                 leave_episode_out: bool = False,
                 image_budget: ImageBudget | None = None) -> None:
        if horizon < 1:
            raise ValueError(f"horizon: must be at least 1, got {horizon}")
        if image_budget is not None and not isinstance(image_budget, ImageBudget):
            raise ValueError(f"image_budget: expected an ImageBudget, got "
                             f"{type(image_budget).__name__}")
        self.vlm = vlm
        self.sampler = sampler
        self.templates = templates or PromptTemplates.load()
        self.settings = keypoints or KeypointParams.default()
        self.horizon = horizon
        self.scenario = scenario
        self.crop = crop
        self.goal_description = goal_description
        self.leave_episode_out = leave_episode_out
        self.image_budget = image_budget or client_image_budget(vlm)
        self.encoded = EncodedImages()  # stored examples, encoded once per budget
        self._digests: dict[str, str] = {}  # stored image ref -> pixel digest (decoded once)

    def _stored_digest(self, ref: str) -> str:
        d = self._digests.get(ref)
        if d is None:
            assert self.sampler is not None
            d = self._digests[ref] = pixel_digest(self.sampler.image(ref))
        return d

    def retrieve(self, inp: TPVInput) -> list[Any]:
        """The retrieved picks for a frame (most relevant first), answered records only.

        Only records with an answer are candidates (an unlabelled one would take an MMR slot
        and then be dropped). The query frame is left out by its uid, and a pick whose stored
        frame has the query's pixels (the same frame stored under another name or encoding)
        is refused and retrieval is run again without it, so a frame never gets its own
        answer back as an example. Each stored frame is decoded once per planner for that
        check (its pixel digest is kept)."""
        from select2plan.memory import Filter, QueryContext

        if self.sampler is None or self.scenario == "zero-shot":
            return []
        q = QueryContext(uid=inp.uid, room=inp.room, episode=inp.episode, setting="tpv",
                         leave_episode_out=self.leave_episode_out)
        live = pixel_digest(inp.image)
        refused: list[int] = []
        while True:
            picks = self.sampler.sample(inp.image, scenario=self.scenario, query=q,
                                        filter=Filter(answered=True,
                                                      exclude_rows=tuple(refused)))
            same = [p.row for p in picks if self._stored_digest(p.record.image) == live]
            if not same:
                break
            refused += same
        # a backend that ignored the filter: an unlabelled record is no example
        return [p for p in picks if p.record.answer is not None]

    def _example(self, pick: Any, budget: ImageBudget) -> Any:
        from select2plan.prompts import Example
        from select2plan.prompts.tpv import example_goal_description

        assert self.sampler is not None
        r = pick.record
        ref = r.annotated_image or r.image
        sampler = self.sampler
        return Example(image=self.encoded.get(ref, budget, lambda: sampler.image(ref)),
                       answer=r.answer, room=r.room, source=r.source,
                       goal_description=example_goal_description(r.goal))

    @staticmethod
    def _info(pick: Any) -> dict[str, Any]:
        r = pick.record
        return {"uid": r.uid, "row": pick.row, "score": round(pick.score, 6), "room": r.room,
                "source": r.source, "image": r.annotated_image or r.image}

    def examples(self, inp: TPVInput, budget: ImageBudget | None = None
                 ) -> tuple[list[Any], list[dict[str, Any]]]:
        """The in-context examples for a frame (images at ``budget``, default the planner's),
        and their summaries; see :meth:`retrieve` for what is left out."""
        b = budget or self.image_budget
        picks = self.retrieve(inp)
        return [self._example(p, b) for p in picks], [self._info(p) for p in picks]

    def _annotate(self, inp: TPVInput, kp: Keypoints, budget: ImageBudget) -> Any:
        """The live frame resized to ``budget`` and annotated at that size."""
        from select2plan.annotate import annotate_tpv
        from select2plan.keypoints import scale_pixels

        small, sx, sy = resize_to_budget(inp.image, budget)
        goal = np.asarray(inp.goal, np.float64)
        g = scale_pixels(goal[:2], sx, sy).tolist()
        if len(goal) > 2:
            g.append(float(goal[2]) * sx)
        return annotate_tpv(small, kp.scaled(sx, sy) if (sx, sy) != (1.0, 1.0) else kp,
                            goal=g, crop=self.crop)

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """Annotate, retrieve, ask the VLM; a failed plan (``error`` set) on a VLM failure."""
        from select2plan.prompts import build_tpv_conversation, tpv_answer_validator

        t0 = time.perf_counter()
        timings: dict[str, float] = {}

        def lap(stage: str, since: float) -> float:
            now = time.perf_counter()
            timings[stage] = timings.get(stage, 0.0) + now - since
            return now

        kp = keypoints if keypoints is not None else _keypoints_of(self.settings, inp)
        t = lap("keypoints", t0)
        picks = self.retrieve(inp)
        t = lap("retrieval", t)
        annotations: dict[str, Any] = {}

        def build(budget: ImageBudget, n: int) -> tuple[Any, Any]:
            t1 = time.perf_counter()
            key = budget.key()
            if key not in annotations:
                annotations[key] = self._annotate(inp, kp, budget)
            ann = annotations[key]
            t2 = lap("annotation", t1)
            live = encode_image(ann.image, budget)
            examples = [self._example(p, budget) for p in picks[:n]]
            t3 = lap("encoding", t2)
            conv = build_tpv_conversation(live, kp.labels.tolist(), examples,
                                          templates=self.templates, horizon=self.horizon,
                                          goal_description=self.goal_description)
            lap("request", t3)
            return conv, ann

        h, w = inp.image.shape[:2]
        base = Plan(labels=[], pixel_path=kp.path([]), dangerous=[], explanation="",
                    planner=f"{self.name}:{self.vlm.model}", keypoints=kp, timings=timings)
        try:
            conv, ann, fit = fit_request(build, self.image_budget, len(picks),
                                         client_request_limit(self.vlm), frame_size=(w, h),
                                         what=f"{self.name}:{self.vlm.model}")
        except VLMError as e:  # the request cannot fit the provider's limit
            base.error = f"{type(e).__name__}: {e}"
            base.retrieved = [self._info(p) for p in picks]
            base.latency_s = time.perf_counter() - t0
            return base
        base.retrieved = [self._info(p) for p in picks[:fit.examples]]
        base.annotated = ann.image
        t = time.perf_counter()
        base.request = request_record(fit, conv, self.vlm,
                                      image_size=list(ann.image.shape[1::-1]),
                                      frame_size=[w, h])
        t = lap("request", t)
        try:
            reply = self.vlm.complete(conv, validate=tpv_answer_validator(
                kp.labels.tolist(), horizon=self.horizon))
        except VLMError as e:
            lap("vlm", t)
            base.error = f"{type(e).__name__}: {e}"
            base.transcript = transcript_json(conv, getattr(e, "text", None),
                                              getattr(e, "exchanges", ()))
            base.latency_s = time.perf_counter() - t0
            return base
        t = lap("vlm", t)
        data = reply.data
        base.labels = [int(v) for v in data["labels"]]
        base.dangerous = [int(v) for v in data.get("dangerous", [])]
        base.explanation = str(data.get("explanation", ""))
        base.pixel_path = kp.path(base.labels)
        base.usage = reply.usage
        base.transcript = transcript_json(conv, reply.text, reply.exchanges)
        base.transcript["reply_json"] = json.loads(json.dumps(data))
        lap("parsing", t)
        base.latency_s = time.perf_counter() - t0
        return base

