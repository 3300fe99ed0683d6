"""geodesic_distance against an exact any-angle reference written here: Dijkstra on the visibility
graph of the passable pixel centres (a segment is usable when every pixel whose closed square it
meets is passable), with lengths in pixels or between the floor points of an explicit mapping."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import select2plan
from select2plan import floor_clearance, geodesic_distance
from select2plan.errors import InputError

#: The bounds the docstring states, over the any-angle distance: open floor, and in general.
OPEN_FLOOR = 1.0 / math.cos(math.atan(0.5) / 2.0)  # 1.0275
GENERAL = 1.0612
#: float32 accumulation along a path.
REL = 2e-5


def segment_clear(p: np.ndarray, q: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """For pairs of pixel centres p[k], q[k] ((x, y) integers), whether no blocked pixel's closed
    square meets the segment: exact integer separating-axis test (x, y, and the normal)."""
    if len(blocked) == 0:
        return np.ones(len(p), bool)
    p, q = p[:, None, :], q[:, None, :]
    b = blocked[None, :, :]
    d = q - p
    in_x = (b[..., 0] >= np.minimum(p[..., 0], q[..., 0])) & \
        (b[..., 0] <= np.maximum(p[..., 0], q[..., 0]))
    in_y = (b[..., 1] >= np.minimum(p[..., 1], q[..., 1])) & \
        (b[..., 1] <= np.maximum(p[..., 1], q[..., 1]))
    off = 2 * (d[..., 0] * (b[..., 1] - p[..., 1]) - d[..., 1] * (b[..., 0] - p[..., 0]))
    near = np.abs(off) <= np.abs(d[..., 0]) + np.abs(d[..., 1])
    return ~(in_x & in_y & near).any(axis=1)


def any_angle(passable: np.ndarray, goal: tuple[int, int],
              floor_xy: np.ndarray | None = None) -> np.ndarray:
    """Shortest polyline through passable pixel centres whose segments meet only passable
    pixels, from the goal (x, y) to every pixel (inf elsewhere); lengths in pixels, or between
    the floor points floor_xy [H, W, 2]."""
    h, w = passable.shape
    ys, xs = np.nonzero(passable)
    nodes = np.column_stack([xs, ys]).astype(np.int64)
    by, bx = np.nonzero(~passable)
    blocked = np.column_stack([bx, by]).astype(np.int64)
    n = len(nodes)
    i, j = np.triu_indices(n, 1)
    ok = segment_clear(nodes[i], nodes[j], blocked)
    pts = nodes.astype(np.float64) if floor_xy is None else floor_xy[ys, xs]
    length = np.linalg.norm(pts[i] - pts[j], axis=1)
    adj = np.full((n, n), np.inf)
    adj[i[ok], j[ok]] = length[ok]
    adj[j[ok], i[ok]] = length[ok]
    src = int(np.flatnonzero((nodes[:, 0] == goal[0]) & (nodes[:, 1] == goal[1]))[0])
    dist = np.full(n, np.inf)
    dist[src] = 0.0
    done = np.zeros(n, bool)
    for _ in range(n):
        k = int(np.argmin(np.where(done, np.inf, dist)))
        if done[k] or not np.isfinite(dist[k]):
            break
        done[k] = True
        dist = np.minimum(dist, dist[k] + adj[k])
    out = np.full((h, w), np.inf)
    out[ys, xs] = dist
    return out


def border_clearance(mask: np.ndarray, floor_xy: np.ndarray | None = None) -> np.ndarray:
    """Distance from each pixel centre to the nearest non-floor pixel bordering the floor
    (8-adjacent to a floor pixel), in pixels or between floor points: the docstring's
    definition, computed by brute force."""
    floor = mask != 0
    grown = cv2.dilate(floor.astype(np.uint8), np.ones((3, 3), np.uint8)) != 0
    by, bx = np.nonzero(grown & ~floor)
    h, w = mask.shape
    if len(by) == 0:
        return np.full((h, w), np.inf)
    ys, xs = np.mgrid[0:h, 0:w]
    if floor_xy is None:
        pts = np.stack([xs, ys], -1).astype(np.float64)
        obst = np.column_stack([bx, by]).astype(np.float64)
    else:
        pts, obst = floor_xy, floor_xy[by, bx]
    diff = pts[:, :, None, :] - obst[None, None, :, :]
    return np.sqrt((diff ** 2).sum(-1)).min(-1)


def goal_component(passable: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """The 4-connected component of passable pixels holding the goal (OpenCV)."""
    _, labels = cv2.connectedComponents(passable.astype(np.uint8), connectivity=4)
    return labels == labels[goal[1], goal[0]]


def apply_h(hm: np.ndarray, h: int, w: int) -> np.ndarray:
    """Floor points [H, W, 2] of every pixel centre under the image -> floor homography."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    p = np.stack([xs, ys, np.ones_like(xs)], -1) @ hm.T
    return p[..., :2] / p[..., 2:3]


def camera_homography(rng: np.random.Generator, h: int, w: int, *, grazing_deg: float = 28.0,
                      roll_deg: float = 8.0) -> np.ndarray:
    """Image -> floor (metres) of a random pinhole camera 2-3.5 m up, pitched down so that every
    pixel's ray meets the floor at about ``grazing_deg`` or more (the default: anisotropy up to
    about 3, as the synthetic world's cameras on their floor); yawed, and rolled by up to
    ``roll_deg``."""
    half_diag = math.radians(rng.uniform(25, 40))  # half the diagonal field of view
    f = math.hypot(w, h) / 2 / math.tan(half_diag)
    pitch = rng.uniform(half_diag + math.radians(grazing_deg), math.radians(88))  # below horizontal
    yaw, roll = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-roll_deg, roll_deg))
    height = rng.uniform(2.0, 3.5)
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    # Camera axes in the world: x right, y down, z forward.
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw),
                    -math.sin(pitch)])
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    c, s = math.cos(roll), math.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    r = np.stack([right, down, fwd])
    t = -r @ np.array([0.0, 0.0, height])
    g = k @ np.column_stack([r[:, 0], r[:, 1], t])  # floor -> image
    hm = np.linalg.inv(g)
    return hm / hm[2, 2]


def random_mask(rng: np.random.Generator, h: int, w: int, blobs: int) -> np.ndarray:
    """Floor with rectangles, discs and single-pixel specks of non-floor."""
    m = np.ones((h, w), np.uint8)
    for _ in range(blobs):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        kind = rng.random()
        if kind < 0.4:
            cv2.rectangle(m, (x, y), (x + int(rng.integers(0, w // 2 + 1)),
                          y + int(rng.integers(0, h // 2 + 1))), 0, -1)
        elif kind < 0.7:
            cv2.circle(m, (x, y), int(rng.integers(1, max(2, min(h, w) // 3))), 0, -1)
        else:
            m[y, x] = 0
    return m


def pick_goal(rng: np.random.Generator, passable: np.ndarray) -> tuple[int, int] | None:
    ys, xs = np.nonzero(passable)
    if len(ys) == 0:
        return None
    k = int(rng.integers(len(ys)))
    return int(xs[k]), int(ys[k])


def check_against_reference(got: np.ndarray, ref: np.ndarray, bound: float) -> float:
    """Same reachable set; ref <= got <= bound * ref (float32 slack); the worst ratio."""
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(ref))
    fin = np.isfinite(ref) & (ref > 0)
    ratio = got[fin] / ref[fin]
    assert ratio.size == 0 or ratio.min() >= 1 - REL, ratio.min()
    assert ratio.size == 0 or ratio.max() <= bound + REL, ratio.max()
    return float(ratio.max()) if ratio.size else 1.0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(3, 15), w=st.integers(3, 15),
       blobs=st.integers(0, 6))
def test_pixels_match_the_any_angle_reference(seed, h, w, blobs):
    rng = np.random.default_rng(seed)
    mask = random_mask(rng, h, w, blobs)
    goal = pick_goal(rng, mask != 0)
    if goal is None:
        return
    got = geodesic_distance(mask, goal)
    assert got.dtype == np.float32 and got.shape == (h, w)
    ref = any_angle(mask != 0, goal)
    check_against_reference(got, ref, GENERAL)
    # Finite exactly on the goal's 4-connected component.
    np.testing.assert_array_equal(np.isfinite(got), goal_component(mask != 0, goal))
    assert got[goal[1], goal[0]] == 0


def test_open_floor_is_within_the_open_floor_bound():
    """No obstacle: the any-angle distance is the straight line, and the stencil stays within
    1 / cos(atan(1/2) / 2) of it, at every pixel of a 60 x 90 image."""
    h, w = 60, 90
    got = geodesic_distance(np.ones((h, w), bool), (37.0, 21.0))
    ys, xs = np.mgrid[0:h, 0:w]
    straight = np.hypot(xs - 37.0, ys - 21.0)
    fin = straight > 0
    ratio = got[fin] / straight[fin]
    assert ratio.min() >= 1 - REL and ratio.max() <= OPEN_FLOOR + REL
    # Along the stencil's directions it is exact.
    assert got[21, 89] == pytest.approx(52.0) and got[21 + 20, 37 + 40] == pytest.approx(
        math.hypot(20, 40), rel=1e-6)


def test_a_corridor_along_an_off_stencil_direction():
    """A one-pixel corridor exactly along the segment (0, 0) -> (5, 4), repeated: the worst
    direction for the stencil inside a corridor (4.77 % above the straight segment)."""
    cells = set()
    for k in range(6):
        for i in range(6):
            for j in range(5):
                s = 2 * (j * 5 - i * 4)
                if abs(s) <= 9:
                    cells.add((5 * k + i, 4 * k + j))
    m = np.zeros((26, 31), np.uint8)
    for x, y in cells:
        m[y, x] = 1
    got = geodesic_distance(m, (0, 0))
    straight = math.hypot(30, 24)
    assert straight * 1.04 < got[24, 30] <= straight * 1.0477
    check_against_reference(got, any_angle(m != 0, (0, 0)), GENERAL)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(4, 16), w=st.integers(4, 16),
       blobs=st.integers(0, 5), clearance=st.floats(0.0, 4.0))
def test_clearance_in_pixels_is_the_exact_edt(seed, h, w, blobs, clearance):
    """A pixel is passable exactly when its exact EDT is >= clearance; the rest as without it."""
    rng = np.random.default_rng(seed)
    mask = random_mask(rng, h, w, blobs)
    sq = np.rint(floor_clearance(mask).astype(np.float64) ** 2)  # exact integer squares
    passable = (mask != 0) & (sq >= clearance * clearance)
    # The docstring's definition (nearest non-floor pixel bordering the floor) is the EDT.
    floor = mask != 0
    np.testing.assert_array_equal(np.rint(border_clearance(mask)[floor] ** 2), sq[floor])
    goal = pick_goal(rng, passable)
    if goal is None:
        return
    got = geodesic_distance(mask, goal, clearance=clearance)
    assert not np.isfinite(got[~passable]).any()  # EDT < clearance: unreachable
    check_against_reference(got, any_angle(passable, goal), GENERAL)


def thick(mask: np.ndarray) -> np.ndarray:
    """The floor pixels that lie in a 2 x 2 block of floor (a morphological opening by 2 x 2):
    floor at least 2 pixels thick everywhere."""
    f = mask != 0
    block = f[:-1, :-1] & f[1:, :-1] & f[:-1, 1:] & f[1:, 1:]
    out = np.zeros_like(f)
    for dy in (0, 1):
        for dx in (0, 1):
            out[dy:dy + block.shape[0], dx:dx + block.shape[1]] |= block
    return out.astype(np.uint8)


#: Floor units, the bound the docstring states wherever the floor is thin (single-pixel corridors
#: and necks, anisotropy up to 3): the issue's 8 %.
FLOOR_UNITS = 1.08


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(4, 14), w=st.integers(4, 14),
       blobs=st.integers(0, 6))
def test_floor_units_match_an_explicit_mapping(seed, h, w, blobs):
    """With a camera homography, lengths are floor distances between the mapped pixel centres
    (mapped here with numpy); on floor at least 2 pixels thick within the stated bound."""
    rng = np.random.default_rng(seed)
    hm = camera_homography(rng, h, w)
    fxy = apply_h(hm, h, w)
    mask = thick(random_mask(rng, h, w, blobs))
    goal = pick_goal(rng, mask != 0)
    if goal is None:
        return
    got = geodesic_distance(mask, goal, floor_homography=hm)
    check_against_reference(got, any_angle(mask != 0, goal, fxy), GENERAL)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(4, 14), w=st.integers(4, 14),
       blobs=st.integers(0, 5), clearance_px=st.floats(0.0, 3.0))
def test_floor_clearance_is_the_floor_distance_to_the_border(seed, h, w, blobs, clearance_px):
    """Clearance in floor units: passable exactly where the floor distance from the pixel's
    floor point to the nearest non-floor pixel bordering the floor (brute force here) is at
    least the clearance; reachable exactly on the goal's component; within the floor-units bound
    of the reference (the passable floor has single-pixel corridors and necks)."""
    rng = np.random.default_rng(seed)
    hm = camera_homography(rng, h, w)
    fxy = apply_h(hm, h, w)
    mask = random_mask(rng, h, w, blobs)
    # About clearance_px pixels at the image centre, in metres.
    clearance = clearance_px * float(np.linalg.norm(fxy[h // 2, (w + 1) // 2] -
                                                    fxy[h // 2, (w - 1) // 2]) / ((w + 1) // 2
                                                                                - (w - 1) // 2))
    clear = border_clearance(mask, fxy)
    floor = mask != 0
    if (np.abs(clear - clearance)[floor] <= 1e-9 * max(1.0, clearance)).any():
        return  # a tie with the clearance is decided by rounding either way
    passable = floor & (clear >= clearance)
    goal = pick_goal(rng, passable)
    if goal is None:
        return
    got = geodesic_distance(mask, goal, clearance=clearance, floor_homography=hm)
    assert not np.isfinite(got[~passable]).any()
    np.testing.assert_array_equal(np.isfinite(got), goal_component(passable, goal))
    check_against_reference(got, any_angle(passable, goal, fxy), FLOOR_UNITS)


def test_a_single_pixel_corridor_under_anisotropy():
    """A one-pixel corridor along (5, 4), four periods long, under an affine map of anisotropy 2
    stretched along the diagonal is followed within the floor-units bound (the 32-move stencil
    alone was 17 % long: its short moves are all that fit), and a 2-pixel-thick one within the
    open-floor bound."""
    a, b = 20, 16
    m = corridor_mask(a, b)
    hm = stretch(2.0, math.pi / 4)
    straight = float(np.linalg.norm(hm[:2, :2] @ (a, b)))
    thin = geodesic_distance(m, (1, 1), floor_homography=hm)[b + 1, a + 1]
    assert straight * (1 - REL) <= thin <= straight * FLOOR_UNITS
    wide = cv2.dilate(m, np.ones((2, 2), np.uint8))
    got = geodesic_distance(wide, (1, 1), floor_homography=hm)[b + 1, a + 1]
    assert straight * (1 - REL) <= got <= straight * (OPEN_FLOOR + REL)


def corridor_mask(a: int, b: int) -> np.ndarray:
    """The pixels the segment (1, 1) -> (1 + a, 1 + b) meets (a, b >= 0), in a frame of one
    pixel of non-floor: a corridor a single pixel wide."""
    m = np.zeros((b + 3, a + 3), np.uint8)
    for i in range(a + 1):
        for j in range(b + 1):
            if abs(2 * (j * a - i * b)) <= a + b:
                m[j + 1, i + 1] = 1
    return m


def stretch(aniso: float, angle: float, scale: float = 0.01) -> np.ndarray:
    """Affine image -> floor map: scale * R(angle) diag(1, aniso) R(angle)^T, plus a shift."""
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    hm = np.eye(3)
    hm[:2, :2] = scale * r @ np.diag([1.0, aniso]) @ r.T
    hm[:2, 2] = (0.7, -0.4)
    return hm


@pytest.mark.parametrize("aniso", [1.5, 2.0, 3.0])
def test_single_pixel_corridors_in_every_direction_are_within_the_bound(aniso):
    """Every primitive corridor direction up to 40 pixels, the anisotropy along 4 directions and
    the corridor both ways round: the floor distance between the corridor's ends is within the
    floor-units bound of the straight segment (the any-angle distance: the corridor is exactly
    its pixels). The 32-move stencil alone was 10 / 17 / 34 % long here (direction (5, 4))."""
    worst = 0.0
    for k in range(4):
        hm = stretch(aniso, k * math.pi / 4)
        for a in range(1, 41):
            for b in range(a + 1):
                if math.gcd(a, b) != 1:
                    continue
                for m, end in ((corridor_mask(a, b), (a + 1, b + 1)),
                               (corridor_mask(a, b).T.copy(), (b + 1, a + 1))):
                    d = geodesic_distance(m, (1, 1), floor_homography=hm)
                    straight = float(np.linalg.norm(hm[:2, :2] @ (end[0] - 1, end[1] - 1)))
                    ratio = d[end[1], end[0]] / straight
                    assert ratio >= 1 - REL, (a, b, k)
                    worst = max(worst, ratio)
    assert worst <= FLOOR_UNITS
    # The any-angle reference is the straight segment (checked on one corridor).
    m = corridor_mask(9, 7)
    fxy = apply_h(stretch(aniso, 0.3), *m.shape)
    ref = any_angle(m != 0, (1, 1), fxy)
    assert ref[8, 10] == pytest.approx(np.linalg.norm(fxy[8, 10] - fxy[1, 1]), rel=1e-9)


def thin_floor_mask(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Random non-floor blobs on floor, then single-pixel 4-connected corridors of floor drawn
    across them and 1-pixel holes punched in single-pixel walls: thin floor everywhere."""
    m = random_mask(rng, h, w, int(rng.integers(1, 6)))
    for _ in range(int(rng.integers(0, 3))):
        p = (int(rng.integers(-2, w + 2)), int(rng.integers(-2, h + 2)))
        q = (int(rng.integers(-2, w + 2)), int(rng.integers(-2, h + 2)))
        cv2.line(m, p, q, 0, 1, cv2.LINE_8)  # a wall (8-connected: no corner to cut through)
        y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
        m[y, x] = 1  # a neck, wherever it falls
    for _ in range(int(rng.integers(1, 4))):
        p = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        q = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.line(m, p, q, 1, 1, cv2.LINE_4)
    return m


#: Stretch directions of the affine maps in the random-mask tests: the image axes, as a camera's
#: foreshortening (along the image's vertical, tilted by its roll). At oblique directions a short
#: path squeezed between obstacle corners at both ends can exceed the bound (module docs).
AXES = st.sampled_from([0.0, math.pi / 2])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(5, 16), w=st.integers(5, 16),
       camera=st.booleans(), aniso=st.floats(1.0, 3.0), angle=AXES)
def test_thin_floor_in_floor_units_is_within_the_bound(seed, h, w, camera, aniso, angle):
    """Masks full of single-pixel corridors and necks, under a random camera or an affine
    stretch up to anisotropy 3 along an image axis: within the floor-units bound of the
    any-angle reference, never below it, finite exactly on the goal's component."""
    rng = np.random.default_rng(seed)
    mask = thin_floor_mask(rng, h, w)
    hm = camera_homography(rng, h, w) if camera else stretch(aniso, angle)
    goal = pick_goal(rng, mask != 0)
    if goal is None:
        return
    got = geodesic_distance(mask, goal, floor_homography=hm)
    np.testing.assert_array_equal(np.isfinite(got), goal_component(mask != 0, goal))
    check_against_reference(got, any_angle(mask != 0, goal, apply_h(hm, h, w)), FLOOR_UNITS)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(5, 24), w=st.integers(5, 24),
       blobs=st.integers(0, 6), grazing=st.floats(4.0, 28.0), roll=st.floats(0.0, 35.0))
def test_steep_and_rolled_cameras_are_within_the_bound(seed, h, w, blobs, grazing, roll):
    """Cameras beyond the synthetic world's: rays as flat as 4 degrees over the floor
    (anisotropy up to about 7) and rolled up to 35 degrees (the stretch then runs along an
    oblique image direction), on random masks with thin parts: within the floor-units bound."""
    rng = np.random.default_rng(seed)
    hm = camera_homography(rng, h, w, grazing_deg=grazing, roll_deg=roll)
    mask = random_mask(rng, h, w, blobs)
    goal = pick_goal(rng, mask != 0)
    if goal is None:
        return
    got = geodesic_distance(mask, goal, floor_homography=hm)
    check_against_reference(got, any_angle(mask != 0, goal, apply_h(hm, h, w)), FLOOR_UNITS)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(6, 16), w=st.integers(6, 16),
       camera=st.booleans(), aniso=st.floats(1.0, 3.0), angle=AXES)
def test_a_single_pixel_neck_in_open_floor(seed, h, w, camera, aniso, angle):
    """Open floor cut in two by a straight wall one or two pixels thick with a single-pixel
    hole (a neck): the way through it is within the floor-units bound of the reference."""
    rng = np.random.default_rng(seed)
    m = np.ones((h, w), np.uint8)
    vertical = bool(rng.integers(2))
    n, length = (w, h) if vertical else (h, w)
    at, thick_ = int(rng.integers(2, n - 3)), int(rng.integers(1, 3))
    hole = int(rng.integers(0, length))
    for k in range(thick_):
        if vertical:
            m[:, at + k] = 0
            m[hole, at + k] = 1
        else:
            m[at + k, :] = 0
            m[at + k, hole] = 1
    hm = camera_homography(rng, h, w) if camera else stretch(aniso, angle)
    goal = (0, int(rng.integers(h))) if vertical else (int(rng.integers(w)), 0)
    got = geodesic_distance(m, goal, floor_homography=hm)
    np.testing.assert_array_equal(np.isfinite(got), m != 0)  # the far side, through the neck
    check_against_reference(got, any_angle(m != 0, goal, apply_h(hm, h, w)), FLOOR_UNITS)


def test_floor_units_scale_with_a_similarity():
    """A similarity (rotation, scale s, shift) changes no angle: floor distances are s times the
    pixel ones, within the pixel bound of the reference."""
    rng = np.random.default_rng(3)
    mask = random_mask(rng, 30, 40, 6)
    goal = pick_goal(rng, mask != 0)
    s, th = 0.004, 0.7
    hm = np.array([[s * math.cos(th), -s * math.sin(th), 2.0],
                   [s * math.sin(th), s * math.cos(th), -1.0], [0, 0, 1]])
    got = geodesic_distance(mask, goal, floor_homography=hm)
    px = geodesic_distance(mask, goal)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(px))
    fin = np.isfinite(px)
    assert (got[fin] <= px[fin] * s * (1 + REL) + 1e-9).all()
    check_against_reference(got / s, any_angle(mask != 0, goal), GENERAL)


def test_far_floor_is_foreshortened():
    """On a camera's floor, one pixel near the horizon is longer on the floor than one near the
    camera: equal pixel distances up and down from the goal are unequal in metres, and the
    floor distance along a column is the floor distance of its end points."""
    h, w = 48, 64
    hm = np.array([[0.01, 0.0, -0.3], [0.0, 0.0, 1.0], [0.0, 0.02, 0.1]])  # w = 0.02 y + 0.1
    fxy = apply_h(hm, h, w)
    got = geodesic_distance(np.ones((h, w), np.uint8), (32, 24), floor_homography=hm)
    up = np.linalg.norm(fxy[4, 32] - fxy[24, 32])
    down = np.linalg.norm(fxy[44, 32] - fxy[24, 32])
    assert up > 1.5 * down
    assert got[4, 32] == pytest.approx(up, rel=1e-5)
    assert got[44, 32] == pytest.approx(down, rel=1e-5)


def test_arrays_of_any_numeric_dtype_and_layout():
    m = np.ones((20, 30), np.uint8)
    m[5:15, 10] = 0
    want = geodesic_distance(m, (2, 2))
    for other in (m.astype(bool), m.astype(np.float64), m.astype(np.int32), np.asfortranarray(m),
                  np.ascontiguousarray(np.pad(m, 1)[1:-1, 1:-1]), m.tolist()):
        np.testing.assert_array_equal(geodesic_distance(other, np.array([2.0, 2.0])), want)
    assert select2plan.geodesic_distance is geodesic_distance


H_OK = np.eye(3)


@pytest.mark.parametrize(("kwargs", "arg", "words"), [
    ({"floor_mask": np.ones((0, 5), np.uint8)}, "floor_mask", "empty"),
    ({"floor_mask": np.zeros((4, 5), np.uint8)}, "floor_mask", "no floor"),
    ({"floor_mask": np.ones((4, 5, 1), np.uint8)}, "floor_mask", "2-D"),
    ({"floor_mask": np.ones((4, 5), complex)}, "floor_mask", "dtype"),
    ({"floor_mask": np.full((4, 5), np.nan)}, "floor_mask", "NaN"),
    ({"goal_xy": (5, 0)}, "goal_xy", "outside"),
    ({"goal_xy": (-0.6, 0)}, "goal_xy", "outside"),
    ({"goal_xy": (0, 4)}, "goal_xy", "outside"),
    ({"goal_xy": (float("nan"), 0)}, "goal_xy", "finite"),
    ({"goal_xy": (1, 2, 3)}, "goal_xy", "two numbers"),
    ({"goal_xy": "ab"}, "goal_xy", "two numbers"),
    ({"goal_xy": (2, 1)}, "goal_xy", "not on the floor"),
    ({"goal_xy": (0, 0), "clearance": 2.5}, "goal_xy", "not passable"),
    ({"clearance": -0.5}, "clearance", ">= 0"),
    ({"clearance": float("nan")}, "clearance", "finite"),
    ({"clearance": float("inf")}, "clearance", "finite"),
    ({"floor_homography": np.eye(2)}, "floor_homography", "shape"),
    ({"floor_homography": np.ones(9)}, "floor_homography", "shape"),
    ({"floor_homography": np.full((3, 3), np.nan)}, "floor_homography", "finite"),
    ({"floor_homography": np.zeros((3, 3))}, "floor_homography", "singular"),
    ({"floor_homography": [[1, 2, 3], [2, 4, 6], [0, 0, 1]]}, "floor_homography", "singular"),
    # w = y - 3: the goal's row 3 is the horizon; with the goal in row 0, rows 3.. are behind.
    ({"floor_homography": [[1, 0, 0], [0, 0, 1], [0, 1, -3]], "goal_xy": (0, 3)},
     "floor_homography", "horizon"),
    ({"floor_homography": [[1, 0, 0], [0, 0, 1], [0, 1, -3]]}, "floor_homography",
     "behind the camera"),
])
def test_bad_input_names_the_argument(kwargs, arg, words):
    mask = np.ones((4, 5), np.uint8)
    mask[1, 2] = 0
    call = {"floor_mask": mask, "goal_xy": (0, 0), **kwargs}
    with pytest.raises(InputError, match=rf"^{arg}: .*{words}") as e:
        geodesic_distance(call.pop("floor_mask"), call.pop("goal_xy"), **call)
    assert isinstance(e.value, ValueError)
