"""The synthetic TPV world: seeding, geometry, masks, ground truth, the robot's marker."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from conftest import corridor_scene
from select2plan.envs import tpv as ts
from select2plan.keypoints import KeypointParams, Keypoints


@pytest.fixture(scope="module")
def frames(synthetic_frames):
    """Frames from two seeds, 2 rooms x 1 camera each (one room of seed 1 is an L): seed 0's
    are the session's (frames 0-2 of each room), seed 1's generated here."""
    return [*synthetic_frames[:3], *synthetic_frames[4:7],
            *ts.generate_frames(2, 1, rooms=2, cameras=1)]


@pytest.fixture(scope="module")
def scenes():
    return {(s, r): ts.generate_scene(s, r, 0) for s in (0, 1) for r in (0, 1)}


def scene_of(frame, scenes):
    seed = int(frame.room.split("-")[0].removeprefix("synth"))
    return scenes[(seed, int(frame.room[-2:]))]


def dist_to_obstacles(scene, pts):
    """Independent clearance: OpenCV's signed polygon distance to footprints and walls."""
    room = scene.floor_polygon.astype(np.float32)
    out = []
    for x, y in np.asarray(pts, dtype=np.float64):
        d = cv2.pointPolygonTest(room, (float(x), float(y)), True)  # > 0 inside the room
        for o in scene.obstacles:
            d = min(d, -cv2.pointPolygonTest(o.footprint.astype(np.float32),
                                             (float(x), float(y)), True))
        out.append(d)
    return np.array(out)


def test_same_seed_gives_byte_identical_frames_and_truth():
    a = list(ts.generate_frames(2, 7, rooms=1, cameras=2, width=320, height=240))
    b = list(ts.generate_frames(2, 7, rooms=1, cameras=2, width=320, height=240))
    c = list(ts.generate_frames(1, 8, rooms=1, cameras=1, width=320, height=240))
    assert len(a) == 4
    for fa, fb in zip(a, b, strict=True):
        assert fa.image.tobytes() == fb.image.tobytes()
        assert fa.floor_mask.tobytes() == fb.floor_mask.tobytes()
        assert fa.ground_truth == fb.ground_truth
        assert fa.keypoints.to_json() == fb.keypoints.to_json()
        assert fa.frame_id == fb.frame_id
    assert a[0].image.tobytes() != c[0].image.tobytes()
    # asking for fewer frames gives a prefix: each frame depends only on its own indices
    first = next(ts.generate_frames(1, 7, rooms=1, cameras=1, width=320, height=240))
    assert first.image.tobytes() == a[0].image.tobytes()


def test_render_is_a_pure_function_of_pose_and_seed():
    s1, s2 = ts.generate_scene(3, 0, 1), ts.generate_scene(3, 0, 1)
    c = s1.floor_polygon.mean(axis=0)
    f1 = s1.render((c[0], c[1], 0.3), goal_floor=(c[0] + 1, c[1]), noise_seed=4)
    f2 = s2.render((c[0], c[1], 0.3), goal_floor=(c[0] + 1, c[1]), noise_seed=4)
    f3 = s1.render((c[0] + 0.5, c[1], 0.3), goal_floor=(c[0] + 1, c[1]), noise_seed=4)
    assert f1.image.tobytes() == f2.image.tobytes()
    assert f1.image.tobytes() != f3.image.tobytes()
    # the floor mask is the static scene's (the paper's once-per-setup mask): no robot in it
    assert f1.floor_mask.tobytes() == f3.floor_mask.tobytes()


def test_homographies_round_trip_and_match_the_camera(scenes):
    rng = np.random.default_rng(0)
    for sc in scenes.values():
        H, Hi = sc.floor_to_image, sc.image_to_floor
        assert np.allclose(H @ Hi / (H @ Hi)[2, 2], np.eye(3), atol=1e-9)
        pts = rng.uniform(sc.floor_polygon.min(0), sc.floor_polygon.max(0), (200, 2))
        uv, depth = sc.camera.project(np.column_stack([pts, np.zeros(200)]))
        front = depth > 0.1
        assert np.allclose(ts.apply_homography(H, pts)[front], uv[front], atol=1e-6)
        assert np.allclose(sc.to_floor(sc.to_image(pts[front])), pts[front], atol=1e-7)
        assert 2.5 <= sc.camera.position[2] <= 3.5  # CCTV height
        # looking down: the camera's forward axis points below the horizon
        assert sc.camera.R[2, 2] < -0.3


def _rays_blocked(scene, floor_pts):
    """Independent occlusion test of camera -> floor points: (by furniture, by walls).

    Furniture: slab test per cuboid in its own frame; walls: 2-D crossing of the wall edge
    below the wall's top.
    """
    cam = scene.camera.position
    tgt = np.column_stack([floor_pts, np.zeros(len(floor_pts))])
    d = tgt - cam
    furn = np.zeros(len(tgt), dtype=bool)
    for part in (p for o in scene.obstacles for p in o.parts):
        c, s = math.cos(-part.yaw), math.sin(-part.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        o = (cam - np.array([*part.center, 0.0])) @ rot.T
        dl = d @ rot.T
        lo = np.array([-part.size[0] / 2, -part.size[1] / 2, part.z0])
        hi = np.array([part.size[0] / 2, part.size[1] / 2, part.z1])
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - o) / dl, (hi - o) / dl
        t0 = np.nanmax(np.minimum(a, b), axis=1).clip(0.0)
        t1 = np.nanmin(np.maximum(a, b), axis=1).clip(None, 1.0)
        furn |= (t0 < t1) & (t0 < 1 - 1e-9)
    walls = np.zeros(len(tgt), dtype=bool)
    p, r = cam[:2], d[:, :2]
    for q, e in zip(scene.floor_polygon, np.roll(scene.floor_polygon, -1, 0) - scene.floor_polygon,
                    strict=True):
        den = r[:, 0] * e[1] - r[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den
            u = ((q[0] - p[0]) * r[:, 1] - (q[1] - p[1]) * r[:, 0]) / den
        walls |= (s > 1e-6) & (s < 1 - 1e-6) & (u >= 0) & (u <= 1) & (
            cam[2] * (1 - s) < scene.wall_height)
    return furn, walls


def test_masks_agree_with_the_geometry(scenes):
    rng = np.random.default_rng(1)
    shapes = {len(sc.floor_polygon) for sc in scenes.values()}
    assert shapes == {4, 6}  # a rectangle and an L are both covered
    checked = {"free": 0, "occluded": 0, "footprint": 0}
    for sc in scenes.values():
        fm, om = sc.floor_mask(), sc.obstacle_mask()
        assert fm.dtype == bool and fm.shape == (sc.height, sc.width)
        assert not (fm & om).any()
        near_edge = cv2.dilate(fm.astype(np.uint8), np.ones((5, 5), np.uint8)) != cv2.erode(
            fm.astype(np.uint8), np.ones((5, 5), np.uint8))
        pts = rng.uniform(sc.floor_polygon.min(0) - 0.5, sc.floor_polygon.max(0) + 0.5,
                          (1500, 2))
        uv, depth = sc.camera.project(np.column_stack([pts, np.zeros(len(pts))]))
        px = np.round(uv).astype(int)
        in_room = ts.points_in_polygon(pts, sc.floor_polygon)
        in_foot = np.any([ts.points_in_polygon(pts, o.footprint) for o in sc.obstacles], axis=0)
        by_furniture, by_wall = _rays_blocked(sc, pts)
        for k, ((x, y), (u, v), z) in enumerate(zip(pts, px, depth, strict=True)):
            if z <= 0 or not (0 <= u < sc.width and 0 <= v < sc.height) or near_edge[v, u]:
                continue
            if not in_room[k] or by_wall[k]:
                assert not fm[v, u]
            elif in_foot[k]:
                checked["footprint"] += 1
                assert not fm[v, u] and om[v, u], (x, y)
            elif by_furniture[k]:
                checked["occluded"] += 1
                assert not fm[v, u], (x, y)
            else:
                checked["free"] += 1
                assert fm[v, u] and not om[v, u], (x, y)
    assert min(checked.values()) >= 20, checked


def test_is_collision_free_and_clearance(scenes):
    sc = scenes[(0, 0)]
    o = sc.obstacles[0]
    centre = o.footprint.mean(axis=0)
    assert not sc.is_collision_free(centre, 0.0)
    assert not sc.is_collision_free(sc.floor_polygon.min(0) - 1.0, 0.0)
    rng = np.random.default_rng(2)
    pts = rng.uniform(sc.floor_polygon.min(0), sc.floor_polygon.max(0), (300, 2))
    ours = sc.clearance(pts)
    theirs = np.maximum(dist_to_obstacles(sc, pts), 0.0)
    assert np.allclose(ours, theirs, atol=1e-5)
    free = sc.is_collision_free(pts, 0.3)
    assert free.dtype == bool and (free == (theirs >= 0.3)).all()


def test_frame_outputs(frames, scenes):
    for fr in frames:
        sc = scene_of(fr, scenes)
        assert fr.image.dtype == np.uint8 and fr.image.shape == (480, 640, 3)
        assert fr.source == "robot" and fr.room == sc.room and fr.camera == sc.camera_id
        rp = sc.to_image([(fr.robot.floor.x, fr.robot.floor.y)])[0]
        assert np.allclose(rp, (fr.robot.x, fr.robot.y))
        assert fr.floor_mask[round(fr.robot.y), round(fr.robot.x)]
        g = fr.goal
        assert np.allclose(sc.to_image([(g.floor_x, g.floor_y)])[0], (g.x, g.y))
        assert g.radius > 1.0 and g.floor_radius == sc.goal_radius
        b, gr, r = fr.image[round(g.y), round(g.x)].astype(int)
        assert r > 150 and r > 2 * max(b, gr)  # the goal is painted red
        assert np.allclose(fr.floor_to_image, sc.floor_to_image)
        # the robot's image heading is the direction of its forward axis on the floor
        c, s = math.cos(fr.robot.floor.theta), math.sin(fr.robot.floor.theta)
        ahead = sc.to_image([(fr.robot.floor.x + 0.2 * c, fr.robot.floor.y + 0.2 * s)])[0]
        h = math.atan2(ahead[1] - fr.robot.y, ahead[0] - fr.robot.x)
        assert abs((h - fr.robot.heading + math.pi) % (2 * math.pi) - math.pi) < 1e-3


def test_ground_truth_path_is_collision_free_and_ends_nearest_the_goal(frames, scenes):
    for fr in frames:
        sc, gt, kp, p = scene_of(fr, scenes), fr.ground_truth, fr.keypoints, fr.keypoint_params
        assert len(gt.labels) >= 2 and gt.final_label == gt.labels[-1]
        assert not set(gt.labels) & set(gt.dangerous)
        floor = {int(lab): xy for lab, xy in zip(kp.labels, sc.to_floor(kp.xy), strict=True)}
        pts = [np.array([fr.robot.floor.x, fr.robot.floor.y])] + [floor[lab] for lab in
                                                                  gt.labels]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            t = np.linspace(0.0, 1.0, max(int(np.linalg.norm(b - a) / 0.01), 2))[:, None]
            assert dist_to_obstacles(sc, a + t * (b - a)).min() >= gt.clearance - 1e-4
        # starts next to the robot (ring 1 neighbourhood), hops between neighbours
        px = kp.path(gt.labels)
        hops = np.linalg.norm(np.diff(px, axis=0), axis=1)
        assert (hops <= ts.NEIGHBOUR_RINGS * p.ring_spacing + 1e-3).all()
        # ends at the reachable keypoint nearest the goal, close to it
        goal = np.array([fr.goal.floor_x, fr.goal.floor_y])
        d = {lab: np.linalg.norm(floor[lab] - goal) for lab in gt.reachable}
        assert gt.final_label == min(d, key=lambda lab: (round(d[lab], 9), lab))
        assert gt.goal_distance == pytest.approx(d[gt.final_label]) and gt.goal_distance <= 0.75
        assert gt.path_length >= np.linalg.norm(pts[-1] - pts[0]) - 1e-9
    assert sum(fr.ground_truth.blocked for fr in frames) >= 2
    assert sum(not fr.ground_truth.blocked for fr in frames) >= 1


def test_blocked_flag_matches_the_straight_line(frames, scenes):
    for fr in frames:
        sc, gt = scene_of(fr, scenes), fr.ground_truth
        a = np.array([fr.robot.floor.x, fr.robot.floor.y])
        b = np.array([fr.goal.floor_x, fr.goal.floor_y])
        t = np.linspace(0, 1, int(np.linalg.norm(b - a) / 0.005))[:, None]
        assert gt.blocked == bool(dist_to_obstacles(sc, a + t * (b - a)).min() < gt.clearance)
    only_blocked = list(ts.generate_frames(2, 4, blocked_fraction=1.0, width=320, height=240))
    assert all(fr.ground_truth.blocked for fr in only_blocked)


def test_dangerous_labels_are_exactly_those_near_obstacles(frames, scenes):
    n_danger = 0
    for fr in frames:
        sc, gt, kp = scene_of(fr, scenes), fr.ground_truth, fr.keypoints
        d = dist_to_obstacles(sc, sc.to_floor(kp.xy))
        dangerous = set(gt.dangerous)
        n_danger += len(dangerous)
        for lab, dist in zip(kp.labels.tolist(), d, strict=True):
            if abs(dist - gt.clearance) > 1e-4:
                assert (lab in dangerous) == (dist < gt.clearance), (fr.frame_id, lab, dist)
        assert gt.clearance == pytest.approx(sc.robot_radius + sc.margin)
    assert n_danger > 0


def test_planner_goes_around_an_obstacle_on_hand_made_keypoints():
    sc = corridor_scene()
    gx, gy = np.meshgrid(np.arange(0.2, 6.0, 0.4), np.arange(0.2, 4.0, 0.4))
    floor = np.column_stack([gx.ravel(), gy.ravel()])
    n = len(floor)
    kp = Keypoints(labels=np.arange(1, n + 1, dtype=np.int32),
                   xy=sc.to_image(floor).astype(np.float32), ring=np.ones(n, np.int32),
                   angle=np.zeros(n, np.float32), center=tuple(sc.to_image([(1.0, 1.0)])[0]),
                   floor_xy=floor.astype(np.float32))
    gt = ts.plan_keypoint_path(sc, kp, (1.0, 1.0), (5.0, 1.0), neighbour_radius=0.6,
                               on_floor=True)
    assert gt.blocked
    path = floor[np.asarray(gt.labels) - 1]
    assert path[:, 1].max() > 2.6 + gt.clearance  # over the top of the box
    assert np.linalg.norm(path[-1] - (5.0, 1.0)) < 0.3
    assert not set(gt.labels) & set(gt.dangerous)
    # keypoints next to the box or the walls are dangerous
    near_box = np.abs(floor[:, 0] - 3.0) < 0.15 + gt.clearance - 0.01
    assert {int(v) for v in np.flatnonzero(near_box & (floor[:, 1] < 2.6)) + 1} <= set(
        gt.dangerous)
    # a fully closed room: no path, no final label
    sealed = ts.Cuboid((3.0, 2.0), (0.3, 4.0), 0.0, 1.0, 0.0, (100, 100, 100))
    sc2 = ts.TPVScene(sc.floor_polygon, [ts.Obstacle("box", sealed.footprint(), 1.0,
                                                     (sealed,))], sc.camera)
    gt2 = ts.plan_keypoint_path(sc2, kp, (1.0, 1.0), (5.0, 1.0), neighbour_radius=0.6,
                                on_floor=True)
    assert gt2.final_label is not None and floor[gt2.final_label - 1][0] < 3.0


def test_ground_truth_with_real_keypoints_on_a_known_scene():
    sc = corridor_scene()
    frame = sc.render((1.0, 1.0, 0.0), goal_floor=(5.0, 1.0))
    out = sc.ground_truth(frame, KeypointParams(ring_spacing=40.0, clearance=4.0))
    gt = out.ground_truth
    assert out.keypoints is not None and len(out.keypoints) > 20
    path = sc.to_floor(out.keypoints.path(gt.labels, include_robot=False))
    assert gt.blocked and path[:, 1].max() > 2.6
    assert np.linalg.norm(path[-1] - (5.0, 1.0)) < 0.6
    with pytest.raises(ValueError, match="goal"):
        sc.ground_truth(sc.render((1.0, 1.0, 0.0)))


def test_robot_marker_is_aruco_id_0_and_points_forward():
    sc = corridor_scene()
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                  cv2.aruco.DetectorParameters())
    for theta in np.linspace(-math.pi, math.pi, 7, endpoint=False):
        fr = sc.render((1.5, 1.5, float(theta)))
        corners, ids, _ = det.detectMarkers(fr.image)
        assert ids is not None and ids.ravel().tolist() == [0], theta
        c = corners[0][0]
        up = (c[0] + c[1]) / 2 - (c[3] + c[2]) / 2  # bottom edge -> top edge
        top = c[1] - c[0]  # corners 0 -> 1: the top edge, from the robot's left to its right
        # the robot's forward and right axes as seen on its top plate
        h = sc.robot_height
        fwd = (math.cos(theta), math.sin(theta))
        (o, f, r), _ = sc.camera.project([[1.5, 1.5, h],
                                          [1.5 + 0.1 * fwd[0], 1.5 + 0.1 * fwd[1], h],
                                          [1.5 + 0.1 * fwd[1], 1.5 - 0.1 * fwd[0], h]])
        for got, want in ((up, f - o), (top, r - o)):
            cos = np.dot(got, want) / np.linalg.norm(got) / np.linalg.norm(want)
            assert cos > math.cos(math.radians(10)), (theta, got, want)
        ahead = (math.atan2(*(f - o)[::-1]) - fr.robot.heading + math.pi) % (2 * math.pi)
        assert abs(ahead - math.pi) < math.radians(20)  # image heading is the floor's
        assert np.linalg.norm(c.mean(axis=0) - fr.robot.marker_xy) < 3.0


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match="n"):
        next(ts.generate_frames(0, 1))
    with pytest.raises(ValueError, match="blocked_fraction"):
        next(ts.generate_frames(1, 1, blocked_fraction=1.5))
    with pytest.raises(ValueError, match="rooms"):
        ts.generate_scenes(1, 0, 1)
    with pytest.raises(ValueError, match="width"):
        ts.generate_scene(1, 0, 0, width=8, height=8)
    with pytest.raises(ValueError, match="floor_polygon"):
        ts.TPVScene([[0, 0], [1, 1]], [], corridor_scene().camera)


def test_old_module_paths_re_export_the_new_names():
    from select2plan import envs
    from select2plan.envs import tpv_closed_loop, tpv_synth
    from select2plan.envs.tpv import closed_loop, generate, scene, state

    assert tpv_synth.TPVScene is scene.TPVScene is envs.TPVScene is ts.TPVScene
    assert tpv_synth.generate_frames is generate.generate_frames is envs.generate_frames
    assert tpv_synth.RobotPose is state.FloorPose is envs.RobotPose is envs.FloorPose
    assert tpv_closed_loop.run_closed_loop is closed_loop.run_closed_loop
    for name in envs.__all__:
        assert getattr(envs, name) is not None


def test_synthetic_frame_converts_to_a_dataset_record(frames):
    from select2plan.datasets.tpv import DatasetFrame, SupportsDatasetFrame

    fr = frames[0]
    assert isinstance(fr, SupportsDatasetFrame)
    df = fr.as_dataset_frame()
    assert isinstance(df, DatasetFrame)
    assert df.id == fr.frame_id and df.ground_truth == fr.ground_truth.labels
    assert df.floor["robot"]["x"] == pytest.approx(fr.robot.floor.x, abs=1e-6)
    assert (df.robot.x, df.robot.y) == (fr.robot.x, fr.robot.y)
    bare = ts.generate_scene(0, 0, 0).render(fr.robot.floor)  # no goal, no ground truth
    with pytest.raises(ValueError, match="no ground truth"):
        bare.as_dataset_frame()


# ---- cost-to-go ground truth and a generator that never dies (issue "Reaching the goal") -------


def test_ground_truth_goes_around_by_cost_to_go_not_straight_line():
    """Behind the long box the reachable keypoint nearest the goal in a straight line sits in
    front of the box; the cost-to-go chain goes over the top and ends next to the goal."""
    sc = corridor_scene()
    field = sc.cost_to_go((5.0, 1.0), sc.clearance_radius)
    assert field is not None and field.shape == (sc.height, sc.width)
    robot_px = sc.to_image([(1.0, 1.0)])[0]
    c = field[int(round(robot_px[1])), int(round(robot_px[0]))]
    # over the top of the box: at least up to y = 2.6 + clearance and back down
    assert c > 2 * (2.6 + sc.clearance_radius - 1.0)
    # the true traversable floor: no pixel inside the box's footprint
    box_px = sc.to_image([(3.0, 1.0)])[0]
    assert not sc.traversable_mask()[int(round(box_px[1])), int(round(box_px[0]))]
    frame = sc.render((1.0, 1.0, 0.0), goal_floor=(5.0, 1.0))
    gt = sc.ground_truth(frame, KeypointParams(ring_spacing=40.0, clearance=4.0)).ground_truth
    assert gt.final_label is not None and gt.goal_distance < 0.6


def test_generator_redraws_instead_of_dying(monkeypatch):
    """Seed 11 (which used to die in room 1, camera 1): with a sampler that gives up after a
    few attempts, frames are re-drawn from derived seeds and recorded, deterministically; a scene
    that never yields a pair is replaced (ids ending in r<variant>) before the error."""
    from select2plan.envs.tpv import generate as gen

    base = gen._SampleConfig

    def attempts(n):
        monkeypatch.setattr(gen, "_SampleConfig", lambda: base(attempts=n))

    attempts(1)
    log_a: list = []
    a = list(ts.generate_frames(3, 11, rooms=2, cameras=2, width=160, height=120,
                                redraws=log_a))
    log_b: list = []
    b = list(ts.generate_frames(3, 11, rooms=2, cameras=2, width=160, height=120,
                                redraws=log_b))
    assert len(a) == 12 and log_a and log_a == log_b
    assert [f.frame_id for f in a] == [f.frame_id for f in b]
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))
    assert {"frame", "redraw", "reason"} <= set(next(r for r in log_a if "frame" in r))
    for f in a:
        assert f.ground_truth is not None and len(f.ground_truth.labels) >= 2
    attempts(0)
    log: list = []
    with pytest.raises(gen.NoValidPairError, match="re-draws") as e:
        list(ts.generate_frames(1, 11, rooms=1, cameras=1, width=64, height=48, redraws=log))
    assert isinstance(e.value, RuntimeError)
    assert [r["variant"] for r in log if "variant" in r] == list(range(1, gen.SCENE_REDRAWS + 1))
    assert log[-1]["replaced_by"].endswith(f"r{gen.SCENE_REDRAWS}-cam00")
    v1 = ts.generate_scene(11, 0, 0, variant=1)
    assert v1.camera_id == "synth11-room00r1-cam00"
    assert not np.array_equal(v1.floor_polygon, ts.generate_scene(11, 0, 0).floor_polygon)
    with pytest.raises(ValueError, match="variant"):
        ts.generate_scene(11, 0, 0, variant=-1)
