"""Concentric keypoints and the exact distance transform against independent numpy oracles."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import select2plan
from select2plan import Keypoints, concentric_keypoints, floor_clearance
from select2plan.keypoints import KeypointParams


def blob_mask(rng: np.random.Generator, h: int, w: int, blobs: int) -> np.ndarray:
    """A floor with round and rectangular obstacles and a non-floor band at the top (a wall)."""
    m = np.ones((h, w), np.uint8)
    m[: rng.integers(0, h // 4 + 1)] = 0
    for _ in range(blobs):
        cy, cx = rng.integers(0, h), rng.integers(0, w)
        if rng.random() < 0.5:
            cv2.circle(m, (int(cx), int(cy)), int(rng.integers(2, max(3, h // 6))), 0, -1)
        else:
            cv2.rectangle(m, (int(cx), int(cy)), (int(cx + rng.integers(2, w // 4 + 3)),
                          int(cy + rng.integers(2, h // 4 + 3))), 0, -1)
    return m


def exact_edt(mask: np.ndarray) -> np.ndarray:
    """OpenCV's exact Euclidean transform (DIST_MASK_PRECISE); inf when no non-floor pixel."""
    if mask.all():
        return np.full(mask.shape, np.inf, np.float32)
    return cv2.distanceTransform((mask != 0).astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE)


def exact_sq_edt(mask: np.ndarray) -> np.ndarray:
    """Squared distances as exact integers (OpenCV's float32 EDT is off by ~1e-7, which decides
    comparisons with a clearance just above an integer distance)."""
    return np.rint(exact_edt(mask).astype(np.float64) ** 2)


def clear_enough(sq: np.ndarray, clearance: float) -> np.ndarray:
    """distance >= clearance, decided on the exact squared distance."""
    return sq >= clearance * clearance


def ring_count(r: float, spacing: float) -> int:
    """Arc spacing closest to `spacing`, fewer points while neighbours are under 0.9 spacing."""
    x = 2 * math.pi * r / spacing
    n0 = max(1, math.floor(x))
    n = min((n0, n0 + 1), key=lambda n: (abs(2 * math.pi * r / n - spacing), n))
    while n >= 2 and 2 * r * math.sin(math.pi / n) < 0.9 * spacing:
        n -= 1
    return n


def oracle(mask, center, ring_spacing, point_spacing, clearance, start_angle, max_radius=None):
    """The specification, written independently: the grid, then the three filters."""
    h, w = mask.shape
    sq = exact_sq_edt(mask)
    cx, cy = center
    if max_radius is None:
        max_radius = max(math.hypot(x - cx, y - cy) for x in (0, w - 1) for y in (0, h - 1))
    out = []
    for j in range(1, int(max_radius / ring_spacing + 1e-9) + 1):
        r = j * ring_spacing
        n = ring_count(r, point_spacing)
        for k in range(n):
            a = start_angle % (2 * math.pi) + 2 * math.pi * k / n
            x, y = cx + r * math.cos(a), cy + r * math.sin(a)
            col, row = math.floor(x + 0.5), math.floor(y + 0.5)
            if not (0 <= col < w and 0 <= row < h) or not mask[row, col]:
                continue
            if clearance > 0 and not clear_enough(sq[row, col], clearance):
                continue
            out.append((x, y, j, a))
    return out


@settings(max_examples=60, deadline=None)
@example(seed=0, h=20, w=20, ring=3.0, ps_ratio=1.0, clearance=1.0000000000000004, start=0.0)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(20, 160), w=st.integers(20, 200),
       ring=st.floats(3.0, 40.0), ps_ratio=st.floats(0.4, 2.5), clearance=st.floats(0.0, 12.0),
       start=st.floats(-4.0, 4.0))
def test_keypoints_match_the_specification(seed, h, w, ring, ps_ratio, clearance, start):
    rng = np.random.default_rng(seed)
    mask = blob_mask(rng, h, w, int(rng.integers(0, 6)))
    floor = np.argwhere(mask)
    if len(floor) == 0:
        return
    row, col = floor[rng.integers(len(floor))]
    center = (float(col) + rng.uniform(-0.4, 0.4), float(row) + rng.uniform(-0.4, 0.4))
    ps = ring * ps_ratio
    kp = concentric_keypoints(mask, center, ring_spacing=ring, point_spacing=ps,
                              clearance=clearance, start_angle=start)
    want = oracle(mask, center, ring, ps, clearance, start)
    assert len(kp) == len(want)
    assert kp.labels.tolist() == list(range(1, len(want) + 1))
    if want:
        w_arr = np.array(want)
        np.testing.assert_allclose(kp.xy, w_arr[:, :2], atol=1e-3)
        assert kp.ring.tolist() == w_arr[:, 2].astype(int).tolist()
        np.testing.assert_allclose(kp.angle, w_arr[:, 3], atol=1e-5)
    check_invariants(kp, mask, ring, ps, clearance)


def check_invariants(kp: Keypoints, mask, ring, ps, clearance):
    """The issue's must-holds, checked directly on the output."""
    h, w = mask.shape
    cols = np.floor(kp.xy[:, 0] + 0.5).astype(int)
    rows = np.floor(kp.xy[:, 1] + 0.5).astype(int)
    assert ((cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)).all()
    assert mask[rows, cols].all()
    assert clear_enough(exact_sq_edt(mask)[rows, cols], clearance).all()
    radii = np.hypot(kp.xy[:, 0] - kp.center[0], kp.xy[:, 1] - kp.center[1])
    assert np.abs(radii - kp.ring * ring).max(initial=0) < 0.5
    for j in np.unique(kp.ring):
        pts = kp.xy[kp.ring == j].astype(np.float64)
        if len(pts) > 1:
            d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
            d[np.diag_indices(len(pts))] = np.inf
            assert d.min() >= 0.9 * ps - 1e-3
    # ring by ring, then by angle
    order = np.lexsort((kp.angle, kp.ring))
    assert (order == np.arange(len(kp))).all()


def test_each_ring_keeps_what_an_equal_grid_keeps():
    """Per ring, the kept count is at least 90% of the expected count of an equally spaced grid
    of that spacing at a random phase (n times the traversable fraction of the ring)."""
    h, w = 720, 1280
    mask = np.ones((h, w), np.uint8)
    mask[:, 900:] = 0
    cv2.circle(mask, (500, 300), 90, 0, -1)
    center, ring, clearance = (640.0, 520.0), 40.0, 8.0
    kp = concentric_keypoints(mask, center, ring_spacing=ring, clearance=clearance)
    sq = exact_sq_edt(mask)
    checked = 0
    for j in range(1, 30):
        r = j * ring
        a = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
        x, y = center[0] + r * np.cos(a), center[1] + r * np.sin(a)
        c, rr = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
        inside = (c >= 0) & (c < w) & (rr >= 0) & (rr < h)
        ok = np.zeros_like(inside)
        ok[inside] = clear_enough(sq[rr[inside], c[inside]], clearance)
        expected = ring_count(r, ring) * ok.mean()
        if expected >= 10:
            checked += 1
            assert (kp.ring == j).sum() >= 0.9 * expected, (j, (kp.ring == j).sum(), expected)
    assert checked >= 5


def test_full_hd_mask_with_clearance():
    """A 1080p mask: the grid, the filters and the labels stay exact at full size."""
    rng = np.random.default_rng(3)
    mask = blob_mask(rng, 1080, 1920, 12)
    floor = np.argwhere(mask)
    row, col = floor[len(floor) // 2]
    kp = concentric_keypoints(mask, (float(col), float(row)), ring_spacing=60, clearance=20)
    assert len(kp) > 50
    check_invariants(kp, mask, 60, 60, 20)
    assert len(kp) == len(oracle(mask, (float(col), float(row)), 60, 60, 20, 0.0))


def test_huge_start_angle_keeps_points_distinct():
    m = np.ones((200, 200), bool)
    big = concentric_keypoints(m, (100, 100), ring_spacing=20, start_angle=1e20)
    ref = concentric_keypoints(m, (100, 100), ring_spacing=20, start_angle=1e20 % (2 * math.pi))
    np.testing.assert_allclose(big.xy, ref.xy, atol=1e-3)
    check_invariants(big, m, 20, 20, 0.0)


def test_max_radius_and_default_point_spacing():
    mask = np.ones((300, 300), bool)
    kp = concentric_keypoints(mask, (150, 150), ring_spacing=25, max_radius=100)
    assert kp.ring.max() == 4
    assert [(kp.ring == j).sum() for j in range(1, 5)] == [ring_count(25 * j, 25)
                                                            for j in range(1, 5)]
    assert kp.floor_xy is None


def camera_homography(f=500.0, w=640, h=480, height=3.0, tilt_deg=35.0):
    """Image pixel -> floor metres for a pinhole camera `height` m up, tilted down."""
    t = math.radians(tilt_deg)
    # camera axes in world (x right, y forward, z up): looks along +y tilted down by t
    r_wc = np.array([[1, 0, 0],
                     [0, -math.sin(t), -math.cos(t)],
                     [0, math.cos(t), -math.sin(t)]], float).T  # columns: cam x, y, z
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    cam = np.array([0.0, 0.0, height])
    # floor point (X, Y, 0): p ~ K R_cw (P - C) = K [r1 r2 -R_cw C] [X Y 1]
    r_cw = r_wc.T
    floor_to_image = k @ np.column_stack([r_cw[:, 0], r_cw[:, 1], -r_cw @ cam])
    return np.linalg.inv(floor_to_image), floor_to_image


def test_floor_plane_rings_are_uniform_on_the_floor():
    """On the floor plane the rings are metric: radius j * spacing, neighbours >= 0.9 spacing
    in metres, and far rings are no denser on the floor than near ones (unlike image rings)."""
    img_to_floor, floor_to_img = camera_homography()
    mask = np.zeros((480, 640), np.uint8)
    corners = np.array([[-3, 1.5, 1], [3, 1.5, 1], [3, 9, 1], [-3, 9, 1]], float)
    px = (floor_to_img @ corners.T).T
    px = (px[:, :2] / px[:, 2:]).astype(np.int32)
    cv2.fillPoly(mask, [px], 1)
    c = floor_to_img @ np.array([0.0, 3.0, 1.0])
    center = (c[0] / c[2], c[1] / c[2])
    kp = concentric_keypoints(mask, center, ring_spacing=0.5, floor_homography=img_to_floor,
                              max_radius=4.0)
    assert kp.floor_xy is not None and len(kp) > 20
    fr = np.hypot(kp.floor_xy[:, 0] - 0.0, kp.floor_xy[:, 1] - 3.0)
    np.testing.assert_allclose(fr, kp.ring * 0.5, atol=1e-4)
    back = (img_to_floor @ np.column_stack([kp.xy, np.ones(len(kp))]).T).T
    np.testing.assert_allclose(back[:, :2] / back[:, 2:], kp.floor_xy, atol=1e-3)

    def nn_floor(floor_xy):
        d = np.hypot(*(floor_xy[:, None] - floor_xy[None]).transpose(2, 0, 1))
        d[np.diag_indices(len(d))] = np.inf
        return d.min(axis=1)

    nn = nn_floor(kp.floor_xy.astype(np.float64))
    assert nn.min() >= 0.45 - 1e-3  # rings 0.5 apart, neighbours >= 0.9 * 0.5
    far = fr > 2.5
    near_ratio = np.median(nn[far]) / np.median(nn[~far])
    assert 0.7 < near_ratio < 1.4

    # Image rings of a similar count: far points crowd on the floor.
    kpi = concentric_keypoints(mask, center, ring_spacing=40)
    fxy = img_to_floor @ np.column_stack([kpi.xy, np.ones(len(kpi))]).T
    fxy = (fxy[:2] / fxy[2]).T
    nni = nn_floor(fxy)
    dist = np.hypot(fxy[:, 0], fxy[:, 1] - 3.0)
    assert np.median(nni[dist > 2.5]) > 1.5 * np.median(nni[dist <= 2.5])


def test_floor_clearance_is_the_exact_edt():
    rng = np.random.default_rng(1)
    for _ in range(20):
        h, w = rng.integers(1, 40), rng.integers(1, 40)
        mask = rng.random((h, w)) > rng.uniform(0.02, 0.5)
        if not mask.any():
            continue
        got = floor_clearance(mask)
        obst = np.argwhere(~mask)
        if len(obst) == 0:
            assert np.isinf(got).all()
            continue
        grid = np.stack(np.mgrid[0:h, 0:w], -1).reshape(-1, 1, 2)
        brute = np.sqrt(((grid - obst[None]) ** 2).sum(-1).min(1)).reshape(h, w)
        np.testing.assert_allclose(got, brute, atol=1e-4)
    big = blob_mask(rng, 1080, 1920, 15)
    np.testing.assert_allclose(floor_clearance(big), exact_edt(big), atol=1e-3)


def test_mask_dtypes_are_equivalent():
    rng = np.random.default_rng(2)
    m = blob_mask(rng, 120, 160, 4)
    ref = concentric_keypoints(m, (80, 100), ring_spacing=12, clearance=3)
    for variant in (m.astype(bool), m * 255, m.astype(np.float32), m.astype(np.int64),
                    np.asfortranarray(m), m.T.copy().T, m.tolist()):
        got = concentric_keypoints(variant, (80, 100), ring_spacing=12, clearance=3)
        np.testing.assert_array_equal(got.xy, ref.xy)
    # a view into a bigger mask is read correctly
    big = np.zeros((200, 300), np.uint8)
    big[10:130, 20:180] = m
    got = concentric_keypoints(big[10:130, 20:180], (80, 100), ring_spacing=12, clearance=3)
    np.testing.assert_array_equal(got.xy, ref.xy)


def test_label_map_and_json_round_trip():
    m = np.ones((100, 100), bool)
    kp = concentric_keypoints(m, (50, 50), ring_spacing=15)
    lm = kp.label_map()
    assert lm[0] == (50.0, 50.0) and len(lm) == len(kp) + 1
    path = kp.path([1, 3])
    assert path.shape == (3, 2) and tuple(path[0]) == (50.0, 50.0)
    back = Keypoints.from_json(kp.to_json())
    np.testing.assert_allclose(back.xy, kp.xy, atol=1e-3)
    assert back.labels.tolist() == kp.labels.tolist()
    with pytest.raises(ValueError, match="label 999"):
        kp.point(999)
    with pytest.raises(ValueError, match="label 999"):
        kp.validate_labels([1, 999])
    with pytest.raises(ValueError, match="missing field 'xy'"):
        Keypoints.from_json({"center": [0, 0], "labels": [], "ring": [], "angle": []})


ONES = np.ones((50, 60), np.uint8)
BAD = [
    (dict(floor_mask=np.ones((0, 5), bool)), "floor_mask"),
    (dict(floor_mask=np.zeros((10, 10), bool)), "floor_mask"),
    (dict(floor_mask=np.ones(10, bool)), "floor_mask"),
    (dict(floor_mask=np.array([["a", "b"]])), "floor_mask"),
    (dict(floor_mask=np.full((5, 5), np.nan)), "floor_mask"),
    (dict(center=(60.0, 10.0)), "center"),
    (dict(center=(-3.0, 10.0)), "center"),
    (dict(center=(float("nan"), 10.0)), "center"),
    (dict(center=(1.0, 2.0, 3.0)), "center"),
    (dict(ring_spacing=-1.0), "ring_spacing"),
    (dict(ring_spacing=0.0), "ring_spacing"),
    (dict(ring_spacing=float("inf")), "ring_spacing"),
    (dict(ring_spacing=1e-5), "ring_spacing"),
    (dict(point_spacing=-2.0), "point_spacing"),
    (dict(max_radius=0.0), "max_radius"),
    (dict(clearance=-1.0), "clearance"),
    (dict(clearance=float("nan")), "clearance"),
    (dict(start_angle=float("inf")), "start_angle"),
    (dict(floor_homography=np.eye(2)), "floor_homography"),
    (dict(floor_homography=np.zeros((3, 3))), "floor_homography"),
    (dict(floor_homography=np.full((3, 3), np.nan)), "floor_homography"),
]


@pytest.mark.parametrize(("override", "arg"), BAD, ids=[f"{a}-{i}" for i, (_, a) in
                                                         enumerate(BAD)])
def test_bad_input_names_the_argument(override, arg):
    kw = dict(floor_mask=ONES, center=(30.0, 25.0), ring_spacing=5.0)
    kw.update(override)
    with pytest.raises(ValueError, match=rf"^{arg}:"):
        concentric_keypoints(kw.pop("floor_mask"), kw.pop("center"), **kw)


def test_floor_clearance_bad_input():
    with pytest.raises(ValueError, match="^floor_mask:"):
        floor_clearance(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="^floor_mask:"):
        floor_clearance(np.ones((3, 3, 3)))


def test_exported():
    assert select2plan.concentric_keypoints is concentric_keypoints


# -- one keypoint parameters type ------------------------------------------------------------


def test_keypoint_params_is_the_one_type_with_one_default_layout():
    from select2plan import keypoints as kpm
    from select2plan.datasets.tpv import KeypointParams as DatasetParams
    from select2plan.envs import KeypointParams as EnvsParams
    from select2plan.planners import KeypointSettings

    assert DatasetParams is EnvsParams is KeypointSettings is kpm.KeypointParams
    d = kpm.KeypointParams.default()
    assert (d.ring_spacing, d.point_spacing, d.clearance) == (
        kpm.DEFAULT_RING_SPACING, kpm.DEFAULT_RING_SPACING, kpm.DEFAULT_CLEARANCE) == (
        45.0, 45.0, 6.0)
    half = kpm.KeypointParams.default(320, 240)
    assert (half.ring_spacing, half.clearance) == (22.5, 3.0)
    assert kpm.KeypointParams.default_for(320, 240) == half
    # the field defaults are the dataset format's: a missing key means the same value
    assert kpm.KeypointParams.from_json({"ring_spacing": 30}) == kpm.KeypointParams(30)
    assert kpm.KeypointParams.from_json(d.to_json()) == d
    with pytest.raises(ValueError, match="^ring_spacing:"):
        kpm.KeypointParams(ring_spacing=0)
    with pytest.raises(ValueError, match="unknown key 'spacing'"):
        kpm.KeypointParams.from_json({"ring_spacing": 3, "spacing": 1})
    with pytest.raises(ValueError, match="^on_floor:"):
        kpm.KeypointParams(5.0, on_floor=True).compute(ONES, (30.0, 25.0))


def test_keypoint_params_compute_is_concentric_keypoints():
    p = KeypointParams(ring_spacing=7.0, clearance=1.5, start_angle=0.3)
    got = p.compute(ONES.astype(bool), (30.0, 25.0))
    want = concentric_keypoints(ONES, (30.0, 25.0), ring_spacing=7.0, clearance=1.5,
                                start_angle=0.3)
    assert np.array_equal(got.labels, want.labels) and np.array_equal(got.xy, want.xy)


def test_old_geometry_module_re_exports():
    from select2plan import _geometry, keypoints

    assert _geometry.Keypoints is keypoints.Keypoints
    assert _geometry.concentric_keypoints is keypoints.concentric_keypoints
    assert _geometry.shortest_paths is keypoints.shortest_paths
