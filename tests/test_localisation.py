"""Localisation that holds up (issue "Finding the robot and the goal"): the camera model, the
ArUco passes and the floor contact point, the goal as a disc on the floor, masks that are masks,
the TPV dataset's camera model (format 3), the calibration folder, `locate tpv` and `calibrate
tpv`. The synthetic frames are the session's (seed 0, 2 rooms x 4 frames)."""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from select2plan.camera_model import CameraModel, RobotMarker, homography_from_json
from select2plan.datasets.tpv import TPVDatasetError, load_tpv_dataset
from select2plan.errors import InputError
from select2plan.perception import (
    ArucoLocator,
    FloorMaskError,
    GoalAmbiguous,
    GoalNotFound,
    RobotNotFound,
    check_floor_mask,
    detect_red_goal,
    floor_mask_from_file,
    goal_candidates,
)
from select2plan.perception.calibration import (
    Calibration,
    calibrate_from_dataset,
    calibrate_from_points,
    load_calibration,
)


def _err(d, f) -> float:
    return math.hypot(d.x - f.robot.x, d.y - f.robot.y)


def _angle(a: float, b: float) -> float:
    return abs(math.degrees(math.atan2(math.sin(a - b), math.cos(a - b))))


# ---- the camera model ------------------------------------------------------------------------


def test_camera_model_geometry_and_json(synthetic_frames):
    f = synthetic_frames[0]
    cam = f.camera_model
    assert isinstance(cam, CameraModel) and (cam.width, cam.height) == (640, 480)
    again = CameraModel.from_json(json.loads(json.dumps(cam.to_json())))
    np.testing.assert_allclose(again.K, cam.K, atol=1e-6)
    np.testing.assert_allclose(again.R, cam.R, atol=1e-8)
    pts = np.array([[1.0, 2.0, 0.0], [2.5, 1.5, 0.2], [3.0, 3.0, 0.7]])
    uv, depth = cam.project(pts)
    assert (depth > 0).all()
    for p, q in zip(pts, uv, strict=True):
        np.testing.assert_allclose(cam.intersect_plane(q[None], p[2])[0], p, atol=1e-9)
    H = cam.image_to_floor()
    np.testing.assert_allclose(H / H[2, 2], f.image_to_floor / f.image_to_floor[2, 2],
                               rtol=1e-6, atol=1e-9)
    # a ray that meets the plane behind the camera is NaN, not a point
    above = cam.intersect_plane([[320.0, 0.0]], cam.position[2] + 1.0)
    assert np.isnan(above).all()


@pytest.mark.parametrize("change,match", [
    ({"K": [[-300, 0, 320], [0, 300, 240], [0, 0, 1]]}, "K"),
    ({"R": np.eye(3).tolist()[:2]}, "R: expected shape"),
    ({"R": (2 * np.eye(3)).tolist()}, "R: must be a rotation"),
    ({"t": [0, 0]}, "t: expected shape"),
    ({"distortion": [0.1, 0.2, 0.3]}, "distortion"),
    ({"width": 0}, "width"),
    ({"fov": 3}, "unknown key 'fov'"),
])
def test_camera_model_rejects_bad_input(synthetic_frames, change, match):
    d = synthetic_frames[0].camera_model.to_json() | change
    with pytest.raises(InputError, match=match):
        CameraModel.from_json(d)


def test_singular_homography_and_bad_marker():
    with pytest.raises(InputError, match="singular"):
        homography_from_json([[1, 2, 3], [2, 4, 6], [0, 0, 1]])
    with pytest.raises(InputError, match="marker.size"):
        RobotMarker(size=-0.1)
    with pytest.raises(InputError, match="missing key 'height'"):
        RobotMarker.from_json({"size": 0.2})


# ---- the robot -------------------------------------------------------------------------------


def test_floor_contact_point_and_heading_with_the_camera_model(synthetic_frames):
    """Every session frame: the floor contact point within 1 px / 1 cm, the heading within
    5 degrees; all three passes occur (frame 0 of room 0 needs the plane verification)."""
    sources = set()
    for f in synthetic_frames:
        loc = ArucoLocator(camera=f.camera_model, marker=f.marker, floor_mask=f.floor_mask)
        d = loc.locate(f.image)
        sources.add(d.source)
        assert d.method == "floor_contact" and d.floor_xy is not None
        assert _err(d, f) < 1.0
        assert math.hypot(d.floor_xy[0] - f.robot.floor.x,
                          d.floor_xy[1] - f.robot.floor.y) < 0.01
        assert d.floor_heading is not None and _angle(d.floor_heading, f.robot.floor.theta) < 5
        assert d.heading is not None and _angle(d.heading, f.robot.heading) < 5
        assert d.marker_xy is not None and math.dist(d.marker_xy, f.robot.marker_xy) < 1.0
    assert sources == {"aruco", "aruco-roi", "marker-verify"}


def test_without_a_camera_model_the_point_is_the_marker_centre(synthetic_frames):
    f = synthetic_frames[1]
    d = ArucoLocator().locate(f.image)
    assert d.method == "marker_centre" and d.floor_xy is None
    assert d.xy == d.marker_xy and math.dist(d.xy, f.robot.marker_xy) < 1.0
    assert _err(d, f) > 5.0  # the marker sits above the floor contact point
    # the frame the detector alone cannot read: pass 3 needs the camera model
    with pytest.raises(RobotNotFound):
        ArucoLocator().locate(synthetic_frames[0].image)


def test_no_robot_is_not_found_not_a_false_match(synthetic_frames):
    """The empty room (static render, no robot) with the camera model: RobotNotFound."""
    from select2plan.envs import generate_scene

    f = synthetic_frames[0]
    scene = generate_scene(0, 0, 0)
    empty = np.clip(scene._render_static().image, 0, 255).astype(np.uint8)
    loc = ArucoLocator(camera=f.camera_model, marker=f.marker, floor_mask=f.floor_mask)
    with pytest.raises(RobotNotFound):
        loc.locate(empty)


def test_locator_checks_the_image_size(synthetic_frames):
    f = synthetic_frames[0]
    loc = ArucoLocator(camera=f.camera_model, marker=f.marker)
    with pytest.raises(InputError, match="640x480"):
        loc.locate(np.zeros((100, 120, 3), np.uint8))
    with pytest.raises(InputError, match="empty"):
        loc.locate(np.zeros((0, 0, 3), np.uint8))
    with pytest.raises(InputError, match="camera"):
        ArucoLocator(camera="cam")  # type: ignore[arg-type]


# Frames of the benchmark that the previous pass 3 missed (seed, room, camera, robot pose): a
# 10-12 px marker seen obliquely, a 5-10 px marker at a grazing angle. No quadrilateral reaches
# pass 3 near either, and the old "dark square in a white ring" filter ranked the marker below
# its top 10 (the robot's dark body, seen below the marker plane, darkens the ring); the
# marker's pattern matched on the marker plane ranks it first or second.
_HARD_MARKERS = [
    (1, 0, 1, (2.052, 4.927, 2.894)),
    (2, 0, 0, (0.586, 1.356, -3.091)),
]


@pytest.mark.parametrize("seed,room,cam,pose", _HARD_MARKERS)
def test_pass3_finds_small_oblique_markers(seed, room, cam, pose):
    from select2plan.envs import generate_scene

    f = generate_scene(seed, room, cam).render(pose)
    d = ArucoLocator(camera=f.camera_model, marker=f.marker,
                     floor_mask=f.floor_mask).locate(f.image)
    assert d.source == "marker-verify"
    assert d.floor_xy is not None and math.hypot(d.floor_xy[0] - pose[0],
                                                 d.floor_xy[1] - pose[1]) < 0.03
    assert d.floor_heading is not None and _angle(d.floor_heading, pose[2]) < 5


def test_pass3_score_does_not_depend_on_where_the_search_started():
    """The verification's score of a pose is computed on a disc centred on that pose, not on
    the candidate it started from: started 1 cm around a 5-11 px marker at a grazing angle
    (seed 4's benchmark miss, re-rendered), the scores agree (the old disc, fixed on the
    candidate, gave 0.75-0.94 and the benchmark frame stayed below ``min_score``)."""
    from select2plan.envs import generate_scene

    pose = (6.3016, 1.9956, -2.7592)
    f = generate_scene(4, 0, 0).render(pose)
    loc = ArucoLocator(camera=f.camera_model, marker=f.marker, floor_mask=f.floor_mask)
    gray = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
    hits = [loc._verify(gray, pose[0] + dx, pose[1] + dy, pose[2] - math.pi / 2)
            for dx, dy in ((0.0, 0.0), (0.01, 0.0), (-0.01, 0.0), (0.0, 0.01), (0.0, -0.01))]
    assert all(h is not None for h in hits)
    scores = [h[3] for h in hits if h is not None]
    assert min(scores) >= loc.min_score and max(scores) - min(scores) < 0.03
    for h in hits:
        assert h is not None and math.hypot(h[0] - pose[0], h[1] - pose[1]) < 0.02
        assert _angle(h[2], pose[2]) < 4


def test_verify_top_is_checked():
    with pytest.raises(InputError, match="verify_top"):
        ArucoLocator(verify_top=0)


def test_apriltag_dictionary():
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag = cv2.aruco.generateImageMarker(d, 3, 80)
    img = np.full((300, 400, 3), 120, np.uint8)
    img[100:200, 150:250] = 255
    img[110:190, 160:240] = tag[..., None]
    det = ArucoLocator("DICT_APRILTAG_36h11", marker_id=3).locate(img)
    assert math.hypot(det.x - 199.5, det.y - 149.5) < 1.5
    assert _angle(det.heading, -math.pi / 2) < 3  # printed "up" = up in the picture


# ---- the goal --------------------------------------------------------------------------------


def test_goal_is_a_disc_on_the_floor_not_red_furniture(synthetic_frames):
    f = synthetic_frames[2]
    g = f.goal
    img = f.image.copy()
    # red "furniture": a round red blob of the goal's size where the mask says not floor
    ys, xs = np.nonzero(~f.floor_mask)
    far = np.hypot(xs - g.x, ys - g.y) > 6 * g.radius
    k = int(np.flatnonzero(far & (ys > g.radius + 2) & (xs > g.radius + 2)
                           & (xs < 640 - g.radius - 2))[len(np.flatnonzero(far)) // 2])
    cv2.circle(img, (int(xs[k]), int(ys[k])), int(round(g.radius * 1.3)), (30, 30, 210), -1)
    n = len(goal_candidates(img))  # the goal, our blob (and the frame's own red chair)
    assert n >= 2
    with pytest.raises(GoalAmbiguous, match=f"{n} red blobs") as e:
        detect_red_goal(img)  # never a silent pick
    assert len(e.value.candidates) == n
    x, y, r = detect_red_goal(img, floor_mask=f.floor_mask, homography=f.image_to_floor,
                              radius=g.floor_radius)
    assert math.hypot(x - g.x, y - g.y) < 0.25 * g.radius and abs(r - g.radius) < 0.2 * g.radius
    with pytest.raises(GoalNotFound, match="radius 0.6"):  # a disc of another size is not it
        detect_red_goal(f.image, floor_mask=f.floor_mask, homography=f.image_to_floor,
                        radius=0.6)


def test_goal_found_in_every_session_frame(synthetic_frames):
    for f in synthetic_frames:
        x, y, r = detect_red_goal(f.image, floor_mask=f.floor_mask, homography=f.image_to_floor,
                                  radius=f.goal.floor_radius)
        assert math.hypot(x - f.goal.x, y - f.goal.y) < 0.6 * f.goal.radius
        assert abs(r - f.goal.radius) < 0.1 * f.goal.radius


def test_goal_partly_hidden_by_furniture_is_circle_fitted():
    """A goal disc more than half hidden by furniture (seed 1, room 1, camera 0): what is seen
    is a segment, neither round nor of the disc's area; the circle fitted on the floor to its
    visible rim finds the disc's centre. Red furniture is still refused (test above)."""
    from select2plan.envs import generate_scene

    f = generate_scene(1, 1, 0).render((3.974, 0.739, -2.704), goal_floor=(6.538, 1.498))
    g = f.goal
    assert g is not None
    for radius in (g.floor_radius, None):  # known radius, or fitted
        x, y, r = detect_red_goal(f.image, floor_mask=f.floor_mask,
                                  homography=f.image_to_floor, radius=radius)
        assert math.hypot(x - g.x, y - g.y) < 0.2 * g.radius
        assert abs(r - g.radius) < 0.1 * g.radius
    # without the floor mask nothing says what hides the disc: not taken for a goal
    with pytest.raises(GoalNotFound):
        detect_red_goal(f.image, homography=f.image_to_floor, radius=g.floor_radius)


def test_goal_bad_input(synthetic_frames):
    f = synthetic_frames[0]
    with pytest.raises(InputError, match="singular"):
        detect_red_goal(f.image, homography=np.zeros((3, 3)))
    with pytest.raises(InputError, match="needs a homography"):
        detect_red_goal(f.image, radius=0.2)
    with pytest.raises(FloorMaskError, match="floor_mask"):
        detect_red_goal(f.image, floor_mask=np.ones((10, 10), bool))


# ---- masks are masks -------------------------------------------------------------------------


def test_a_colour_frame_is_not_a_floor_mask(tmp_path, synthetic_frames):
    f = synthetic_frames[0]
    p = tmp_path / "frame.png"
    cv2.imwrite(str(p), f.image)
    with pytest.raises(FloorMaskError, match="--floor-mask.*colour image"):
        floor_mask_from_file(p, option="--floor-mask")
    with pytest.raises(FloorMaskError, match="colour"):
        check_floor_mask(f.image)
    binary = np.repeat((f.floor_mask.astype(np.uint8) * 255)[..., None], 3, axis=2)
    np.testing.assert_array_equal(check_floor_mask(binary), f.floor_mask)
    grey = f.floor_mask.astype(np.uint8) * 7  # single channel: non-zero is floor
    np.testing.assert_array_equal(check_floor_mask(grey), f.floor_mask)


# ---- the dataset (format 3) ------------------------------------------------------------------


def test_dataset_stores_the_camera_model(tpv_dataset_dir, synthetic_frames):
    ds = load_tpv_dataset(tpv_dataset_dir)
    assert ds.version == 3
    rec = ds[0]
    assert rec.camera_model is not None and rec.marker == synthetic_frames[0].marker
    np.testing.assert_allclose(rec.camera_model.K, synthetic_frames[0].camera_model.K, atol=1e-5)


def _rewrite(root, fn) -> None:
    recs = [json.loads(x) for x in (root / "records.jsonl").read_text().splitlines()]
    (root / "records.jsonl").write_text("".join(json.dumps(fn(r)) + "\n" for r in recs))


def test_version_2_datasets_still_load(tpv_dataset_dir, tmp_path):
    root = tmp_path / "v2"
    shutil.copytree(tpv_dataset_dir, root)
    meta = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps(meta | {"version": 2}))
    _rewrite(root, lambda r: {k: v for k, v in r.items() if k not in ("camera_model", "marker")})
    ds = load_tpv_dataset(root)
    assert ds.version == 2 and ds[0].camera_model is None and ds[0].marker is None


@pytest.mark.parametrize("change,field,match", [
    (lambda r: r | {"camera_model": r["camera_model"] | {"width": 1280, "height": 960}},
     "camera_model", "1280x960"),
    (lambda r: r | {"camera_model": r["camera_model"] | {"R": [[1, 0, 0], [0, 1, 0],
                                                               [0, 0, 2]]}},
     "camera_model", "rotation"),
    (lambda r: r | {"marker": r["marker"] | {"size": 0}}, "marker", "size"),
])
def test_dataset_camera_model_errors(tpv_dataset_dir, tmp_path, change, field, match):
    root = tmp_path / "bad"
    shutil.copytree(tpv_dataset_dir, root)
    _rewrite(root, change)
    with pytest.raises(TPVDatasetError, match=match) as e:
        load_tpv_dataset(root)
    assert e.value.field is not None and e.value.field.startswith(field)


# ---- the calibration folder ------------------------------------------------------------------


def test_calibrate_from_points_recovers_the_camera(synthetic_frames):
    f = synthetic_frames[0]
    cam = f.camera_model
    fl = np.array([[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0], [3.0, 3.0]])
    uv, _ = cam.project(np.column_stack([fl, np.zeros(len(fl))]))
    ok = (uv[:, 0] > 0) & (uv[:, 0] < 639) & (uv[:, 1] > 0) & (uv[:, 1] < 479)
    assert ok.all()
    cal = calibrate_from_points(640, 480, uv, fl)  # intrinsics estimated from the points
    assert cal.camera is not None and cal.reprojection_error is not None
    assert cal.reprojection_error < 0.01
    np.testing.assert_allclose(cal.camera.position, cam.position, atol=1e-3)
    assert abs(cal.camera.K[0, 0] - cam.K[0, 0]) < 0.5
    cal_k = calibrate_from_points(640, 480, uv, fl, K=cam.K)
    np.testing.assert_allclose(cal_k.camera.R, cam.R, atol=1e-6)


@pytest.mark.parametrize("pixels,floor,match", [
    ([[1, 1], [2, 2], [3, 3]], [[0, 0], [1, 0], [0, 1]], "at least 4"),
    ([[10, 10], [20, 20], [30, 30], [40, 40]], [[0, 0], [1, 0], [0, 1], [1, 1]], "one line"),
    ([[10, 10], [900, 20], [30, 300], [40, 40]], [[0, 0], [1, 0], [0, 1], [1, 1]], "outside"),
])
def test_calibrate_from_points_errors(pixels, floor, match):
    with pytest.raises(InputError, match=match):
        calibrate_from_points(640, 480, pixels, floor)


def test_calibration_folder_round_trip_and_errors(tpv_dataset_dir, tmp_path, synthetic_frames):
    cal = calibrate_from_dataset(tpv_dataset_dir, synthetic_frames[0].camera)
    assert cal.marker == synthetic_frames[0].marker and cal.goal_radius == 0.2
    out = cal.save(tmp_path / "cal")
    back = load_calibration(out)
    assert isinstance(back, Calibration) and back.camera is not None
    np.testing.assert_array_equal(back.floor_mask, synthetic_frames[0].floor_mask)
    with pytest.raises(InputError, match="640x480"):
        back.check_image(np.zeros((10, 20, 3), np.uint8))
    with pytest.raises(InputError, match="cameras: synth0"):
        calibrate_from_dataset(tpv_dataset_dir, "nope")
    meta = json.loads((out / "calibration.json").read_text())
    (out / "calibration.json").write_text(json.dumps(meta | {"homography": [[0] * 3] * 3}))
    with pytest.raises(InputError, match="singular"):
        load_calibration(out)
    (out / "calibration.json").write_text(json.dumps(meta | {"width": 320}))
    with pytest.raises(InputError, match="320"):
        load_calibration(out)
    with pytest.raises(InputError, match="does not exist"):
        load_calibration(tmp_path / "none")


# ---- the CLI ---------------------------------------------------------------------------------


def test_cli_calibrate_and_locate(run_cli, tpv_dataset_dir, tmp_path, synthetic_frames):
    ds = load_tpv_dataset(tpv_dataset_dir)
    cal = tmp_path / "cal"
    r = run_cli("calibrate", "tpv", "--from-dataset", tpv_dataset_dir, "--camera",
                synthetic_frames[0].camera, "--out", cal)
    assert r.code == 0, r.err
    assert json.loads(r.out)["camera_model"]["width"] == 640
    frames = [ds.path(rec.frame) for rec in ds.records[:4]]
    r = run_cli("locate", "tpv", *frames, "--calibration", cal)
    assert r.code == 0, r.err
    rows = [json.loads(line) for line in r.out.splitlines()]
    assert len(rows) == 4
    for row, f in zip(rows, synthetic_frames[:4], strict=True):
        assert row["found"] and row["method"] == "floor_contact"
        assert math.dist(row["xy"], (f.robot.x, f.robot.y)) < 1.0
        assert math.dist(row["floor_xy"], (f.robot.floor.x, f.robot.floor.y)) < 0.01
        assert row["goal"]["found"]
        assert math.dist(row["goal"]["xy"], (f.goal.x, f.goal.y)) < 0.6 * f.goal.radius
    # without a calibration: the marker centre, and frame 0 is "not found" (a result: exit 1)
    r = run_cli("locate", "tpv", frames[0], frames[1])
    rows = [json.loads(line) for line in r.out.splitlines()]
    assert r.code == 1 and rows[0]["found"] is False and rows[1]["method"] == "marker_centre"
    # bad input: a non-image, a calibration of another size
    bad = tmp_path / "x.png"
    bad.write_text("not an image")
    assert run_cli("locate", "tpv", bad).code == 3
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((100, 100, 3), np.uint8))
    r = run_cli("locate", "tpv", small, "--calibration", cal)
    assert r.code == 3 and "640x480" in r.err


def test_cli_calibrate_from_points(run_cli, tpv_dataset_dir, tmp_path, synthetic_frames):
    f = synthetic_frames[0]
    fl = np.array([[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]])
    uv, _ = f.camera_model.project(np.column_stack([fl, np.zeros(4)]))
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), f.image)
    pts = [f"--point={u:.4f},{v:.4f},{x},{y}" for (u, v), (x, y) in zip(uv, fl, strict=True)]
    r = run_cli("calibrate", "tpv", frame, *pts, "--marker-size", "0.2489", "--marker-height",
                "0.2", "--out", tmp_path / "cal")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["reprojection_error"] < 0.05 and doc["marker"]["height"] == 0.2
    r = run_cli("calibrate", "tpv", frame, *pts[:3], "--out", tmp_path / "cal2")
    assert r.code == 2 and "at least 4" in r.err


def test_cli_plan_refuses_a_colour_mask_and_hints_robot(run_cli, tpv_dataset_dir, tmp_path):
    ds = load_tpv_dataset(tpv_dataset_dir)
    frame = ds.path(ds[1].frame)
    r = run_cli("plan", "tpv", frame, "--floor-mask", frame, "--out", tmp_path / "p")
    assert r.code == 3 and "--floor-mask" in r.err and "colour" in r.err
    mask = ds.path(ds[1].floor_mask)
    r = run_cli("plan", "tpv", frame, "--floor-mask", mask, "--out", tmp_path / "p")
    doc = json.loads(r.out)
    assert doc["robot"]["method"] == "marker_centre" and doc["goal"]["method"] == "detected"
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    r = run_cli("plan", "tpv", blank, "--floor-mask", mask, "--out", tmp_path / "p")
    assert r.code == 3 and "--robot x,y" in r.err


# ---- tracking across frames, the YOLO heading ------------------------------------------------


def _det(x: float, y: float, heading: float | None = None, floor: bool = True):
    from select2plan.perception import RobotDetection

    return RobotDetection(x=x * 100, y=y * 100, heading=heading, confidence=1.0, source="aruco",
                          method="floor_contact" if floor else "marker_centre",
                          floor_xy=(x, y) if floor else None,
                          floor_heading=heading if floor else None)


def test_track_carries_the_pose_through_misses_then_says_lost():
    from select2plan.perception import RobotTrack

    tr = RobotTrack(max_missed=3)
    assert tr.lost
    dt, v = 0.1, 0.5  # 0.5 m/s along +x
    for k in range(10):
        st = tr.update(_det(1.0 + v * dt * k, 2.0), dt)
    assert not st.lost and st.units == "m"
    assert abs(st.velocity[0] - v) < 0.05 and abs(st.velocity[1]) < 0.05
    assert st.heading is not None and abs(st.heading) < 0.1  # from the velocity: no heading
    x_last = st.xy[0]
    for k in range(1, 4):  # three misses: predicted, flagged
        st = tr.update(None, dt)
        assert not st.lost and st.missed == k
        assert abs(st.xy[0] - (x_last + v * dt * k)) < 0.02
    st = tr.update(None, dt)  # the fourth: lost, no position to trust
    assert st.lost and st.xy is None
    st = tr.update(_det(5.0, 5.0, 1.0), dt)  # a new detection restarts the track there
    assert not st.lost and st.xy == (5.0, 5.0) and st.heading == 1.0


def test_track_follows_the_commanded_twist():
    from select2plan.perception import RobotTrack

    tr = RobotTrack(max_missed=20)
    tr.update(_det(0.0, 0.0, 0.0), 0.1)
    for _ in range(10):  # a quarter turn: v = 0.5 m/s, omega = pi/2 rad/s, 1 s, no detection
        st = tr.update(None, 0.1, twist=(0.5, math.pi / 2))
    r = 0.5 / (math.pi / 2)
    assert math.dist(st.xy, (r, r)) < 0.03
    assert abs(st.heading - math.pi / 2) < 1e-6


def test_track_bad_input():
    from select2plan.perception import RobotTrack

    with pytest.raises(InputError, match="max_missed"):
        RobotTrack(max_missed=-1)
    with pytest.raises(InputError, match="dt"):
        RobotTrack().update(None, 0.0)
    with pytest.raises(InputError, match="twist"):
        RobotTrack().update(None, 0.1, twist=(1.0, float("nan")))


def test_heading_from_a_box_track():
    from select2plan.perception import heading_from_track

    assert heading_from_track([(10, 10)]) is None
    assert heading_from_track([(10, 10), (11, 10)], min_step=4) is None  # not moved enough
    h = heading_from_track([(10, 10), (13, 14), (16, 18)], min_step=4)
    assert h is not None and abs(h - math.atan2(4, 3)) < 1e-9


def test_a_robot_showing_only_its_top_is_rendered():
    """Seed 3, room 0: a robot behind a box shows a sliver of its top plate and no side; the
    renderer raised a shape error there (found by the localised closed loop)."""
    from select2plan.envs import generate_scene

    sc = generate_scene(3, 0, 0)
    f = sc.render((4.572, 4.135, -3.118))
    static = np.clip(sc._render_static().image, 0, 255)
    assert f.image.shape == (480, 640, 3)
    changed = np.abs(f.image.astype(float) - static).max(axis=2) > 40
    assert changed.sum() > 0  # the visible top was painted
    with pytest.raises(RobotNotFound):  # too little of the marker for any pass
        ArucoLocator(camera=f.camera_model, marker=f.marker,
                     floor_mask=f.floor_mask).locate(f.image)


def test_plane_warp_is_the_point_by_point_resampling(synthetic_frames):
    """Pass 3's map of the marker plane: the homography warp (no lens distortion) gives the
    same pixels and validity as projecting every map point (the path for distortion)."""
    f = synthetic_frames[0]
    loc = ArucoLocator(camera=f.camera_model, marker=f.marker, floor_mask=f.floor_mask)
    gray = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
    res = f.marker.size / 6 / 1.5
    a, va = loc._plane_warp(gray, -1.0, 8.0, res, 300, 320)
    b, vb = loc._plane_remap(gray, -1.0, 8.0, res, 300, 320)
    assert va.mean() > 0.2 and (va == vb).mean() > 0.999
    assert np.abs(a - b)[va & vb].max() < 0.5


def test_track_turning_in_place_keeps_the_twist_heading_not_the_noise():
    """Turning in place (v = 0) with jittering detections: the heading follows the commanded
    omega; the velocity the noise gives the filter is not taken for the direction of motion."""
    from select2plan.perception import RobotDetection, RobotTrack

    rng = np.random.default_rng(0)
    tr = RobotTrack(meas_std=0.02)
    det = lambda x, y: RobotDetection(x=0.0, y=0.0, heading=None, confidence=1.0,  # noqa: E731
                                      source="yolo", floor_xy=(x, y))
    tr.update(det(1.0, 1.0), 0.5)
    tr.set_heading(0.0)
    for _ in range(8):  # 8 x 0.5 s at 0.25 rad/s: 1 rad, while the box jitters by 3 cm
        st = tr.update(det(1.0 + rng.normal(0, 0.03), 1.0 + rng.normal(0, 0.03)), 0.5,
                       twist=(0.0, 0.25))
    assert st.heading == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(InputError, match="heading"):
        tr.set_heading(float("nan"))
    with pytest.raises(InputError, match="no track"):
        RobotTrack().set_heading(0.0)


def _drive(track, slip: float, seed: int, segments) -> list[float]:
    """Drive a unicycle through ``segments`` of (v, omega, seconds) commanded twists, the base
    turning ``slip`` x the commanded omega (wheel slip, latency); box-like detections (no
    heading, 2 cm noise) at 2 Hz into ``track`` with the commanded twist. The heading errors
    (deg) after each frame while driving forward."""
    from select2plan.perception import RobotDetection

    rng = np.random.default_rng(seed)
    x, y, th = 1.0, 1.0, 0.0
    track.update(RobotDetection(x=0.0, y=0.0, heading=None, confidence=1.0, source="yolo",
                                floor_xy=(x, y)), 0.5)
    track.set_heading(th)
    errs: list[float] = []
    for v, w, secs in segments:
        for _ in range(int(round(secs / 0.5))):
            for _ in range(50):  # the base, at 100 Hz
                th += slip * w * 0.01
                x, y = x + v * math.cos(th) * 0.01, y + v * math.sin(th) * 0.01
            d = RobotDetection(x=0.0, y=0.0, heading=None, confidence=1.0, source="yolo",
                               floor_xy=(x + rng.normal(0, 0.02), y + rng.normal(0, 0.02)))
            st = track.update(d, 0.5, twist=(v, w))
            if v > 0:
                e = st.heading - th
                errs.append(abs(math.degrees(math.atan2(math.sin(e), math.cos(e)))))
    return errs


def test_track_heading_is_corrected_by_the_motion_when_the_base_turns_less_than_told():
    """Box detections (no heading), the base turning 0.7 x the commanded omega: the twist
    alone would carry the heading off by 30% of every turn; while the robot drives forward the
    chord of its recent fixes pulls the heading back (within 15 deg after each turn settles,
    on several noise seeds; the old velocity heading was off by up to 68 deg here)."""
    from select2plan.perception import RobotTrack

    # turn in place 90 deg (commanded), drive 3 s, turn 90 deg back, drive 3 s, arc, drive
    segments = [(0.0, 0.5, 3.0), (0.2, 0.0, 3.0), (0.0, -0.5, 3.0), (0.2, 0.0, 3.0),
                (0.15, 0.3, 3.0), (0.2, 0.0, 3.0)]
    for seed in range(5):
        errs = _drive(RobotTrack(meas_std=0.02), 0.7, seed, segments)
        # the last two frames of each straight segment (after the first second of driving)
        settled = [errs[5], errs[11], errs[22], errs[23]]
        assert max(settled) < 15.0, (seed, [round(e, 1) for e in errs])


def test_track_chord_keeps_a_bounded_window_on_a_long_straight_drive():
    """Driving straight for a long time: the chord's fixes stay bounded (the node runs for
    hours), and the heading stays right."""
    from select2plan.perception import RobotTrack

    tr = RobotTrack(meas_std=0.02)
    errs = _drive(tr, 1.0, 0, [(0.2, 0.0, 200.0)])
    assert len(tr._fixes) <= RobotTrack.CHORD_FIXES
    assert max(errs[10:]) < 5.0
