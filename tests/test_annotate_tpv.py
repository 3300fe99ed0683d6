"""TPV annotator: legible, non-overlapping labels, exact label <-> pixel maps, crop and offset."""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np
import pytest

from select2plan.annotate import TPVAnnotation, annotate_tpv, default_font_scale, draw_label
from select2plan.keypoints import Keypoints, concentric_keypoints
from select2plan.perception import detect_red_goal


def rings(center, spacing, nrings, shape, *, squash=1.0, start=0.0) -> Keypoints:
    """Hand-made concentric rings (``squash`` < 1 flattens them like a floor seen obliquely)."""
    h, w = shape
    labels, xy, ring, ang = [], [], [], []
    for j in range(1, nrings + 1):
        r = j * spacing
        m = max(1, int(math.floor(2 * math.pi * r / spacing)))
        for k in range(m):
            a = start + 2 * math.pi * k / m
            x, y = center[0] + r * math.cos(a), center[1] + squash * r * math.sin(a)
            if 0 <= x < w and 0 <= y < h:
                labels.append(len(labels) + 1)
                xy.append((x, y))
                ring.append(j)
                ang.append(a)
    return Keypoints(labels=np.array(labels, np.int32),
                     xy=np.array(xy, np.float32).reshape(-1, 2),
                     ring=np.array(ring, np.int32), angle=np.array(ang, np.float32),
                     center=(float(center[0]), float(center[1])))


def frame(h: int, w: int) -> np.ndarray:
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (90, 110, 130)
    img[: h // 3] = (170, 190, 200)
    return img


def boxes_disjoint(boxes: dict[int, tuple[int, int, int, int]]) -> list[tuple[int, int]]:
    """Pairs of labels whose half-open boxes intersect."""
    items = list(boxes.items())
    bad = []
    for i, (la, a) in enumerate(items):
        for lb, b in items[i + 1:]:
            if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                bad.append((la, lb))
    return bad


def assert_ink_inside_boxes(ann: TPVAnnotation) -> None:
    """Each label drawn alone leaves ink only inside its recorded box (the boxes are honest)."""
    h, w = ann.image.shape[:2]
    canvas = np.zeros((h, w), np.uint8)
    for lab, (x0, y0, x1, y1) in ann.label_boxes.items():
        canvas.fill(0)
        draw_label(canvas, ann, lab)
        inside = np.count_nonzero(canvas[max(y0, 0):y1, max(x0, 0):x1])
        assert inside > 0 and inside == np.count_nonzero(canvas), lab


CASES = [
    ((480, 640), (300.0, 300.0), 40.0, 4, 1.0, "above"),
    ((480, 640), (320.0, 280.0), 55.0, 4, 1.0, "center"),
    ((480, 640), (320.0, 330.0), 50.0, 5, 0.55, "above"),  # flattened: denser vertically
    ((1080, 1920), (900.0, 600.0), 80.0, 5, 1.0, "above"),
    ((1080, 1920), (960.0, 700.0), 110.0, 4, 0.6, "center"),
]


@pytest.mark.parametrize("shape,center,spacing,nrings,squash,anchor", CASES)
def test_labels_never_overlap(shape, center, spacing, nrings, squash, anchor):
    img = frame(*shape)
    kp = rings(center, spacing, nrings, shape, squash=squash)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "labels still touch" warning on typical rings
        ann = annotate_tpv(img, kp, goal=(shape[1] * 0.85, shape[0] * 0.2), label_anchor=anchor)
    assert set(ann.label_boxes) == {0, *kp.labels.tolist()}
    assert boxes_disjoint(ann.label_boxes) == []
    assert_ink_inside_boxes(ann)
    for x0, y0, x1, y1 in ann.label_boxes.values():  # every label fully inside the frame
        assert 0 <= x0 and 0 <= y0 and x1 <= shape[1] and y1 <= shape[0]
    # every label was actually drawn: its box differs from the input there
    for x0, y0, x1, y1 in ann.label_boxes.values():
        assert not np.array_equal(ann.image[y0:y1, x0:x1], img[y0:y1, x0:x1])


def test_rust_keypoints_annotated_without_overlap():
    for (h, w), spacing in (((480, 640), 45.0), ((1080, 1920), 90.0)):
        mask = np.ones((h, w), bool)
        mask[: h // 4] = False
        mask[h // 2: h // 2 + h // 10, w // 5: w // 3] = False  # an obstacle
        kp = concentric_keypoints(mask, (w * 0.45, h * 0.6), ring_spacing=spacing,
                                  max_radius=5 * spacing, clearance=5.0)
        assert len(kp) > 20
        ann = annotate_tpv(frame(h, w), kp, goal=(w * 0.8, h * 0.4, 12.0))
        assert boxes_disjoint(ann.label_boxes) == []
        assert ann.label_to_xy == kp.label_map()


def test_labels_at_the_edges_stay_inside():
    h, w = 480, 640
    xy = np.array([[2, 1], [320, 0.5], [638.5, 2], [1, 240], [639, 300], [5, 478], [600, 479]],
                  np.float32)
    kp = Keypoints(labels=np.arange(1, 8, dtype=np.int32) * 11, xy=xy,
                   ring=np.ones(7, np.int32), angle=np.zeros(7, np.float32),
                   center=(320.0, 240.0))
    for anchor in ("above", "center"):
        ann = annotate_tpv(frame(h, w), kp, label_anchor=anchor)
        assert boxes_disjoint(ann.label_boxes) == []
        assert_ink_inside_boxes(ann)
        for x0, y0, x1, y1 in ann.label_boxes.values():
            assert 0 <= x0 and 0 <= y0 and x1 <= w and y1 <= h
        assert ann.label_to_xy == kp.label_map()  # the map stays on the keypoint itself


def test_font_scales_with_image_and_spacing():
    small = annotate_tpv(frame(480, 640), rings((320.0, 240.0), 60.0, 2, (480, 640)))
    big = annotate_tpv(frame(1080, 1920), rings((960.0, 540.0), 180.0, 2, (1080, 1920)))
    assert small.styles[1].scale == pytest.approx(default_font_scale((480, 640)))
    assert big.styles[1].scale > 2 * small.styles[1].scale
    # dense rings on the same image: smaller labels, still no overlap
    dense = annotate_tpv(frame(480, 640), rings((320.0, 240.0), 22.0, 5, (480, 640)))
    assert np.median([s.scale for s in dense.styles.values()]) < small.styles[1].scale
    assert boxes_disjoint(dense.label_boxes) == []
    # an explicit font_scale is the upper bound
    capped = annotate_tpv(frame(480, 640), rings((320.0, 240.0), 60.0, 2, (480, 640)),
                          font_scale=0.4)
    assert max(s.scale for s in capped.styles.values()) == pytest.approx(0.4)


def test_too_dense_warns():
    xy = np.array([[100, 100], [102, 100], [104, 101]], np.float32)
    kp = Keypoints(labels=np.array([1, 2, 3], np.int32), xy=xy, ring=np.ones(3, np.int32),
                   angle=np.zeros(3, np.float32), center=(101.0, 102.0))
    with pytest.warns(UserWarning, match="too dense"):
        ann = annotate_tpv(frame(200, 200), kp)
    assert min(s.scale for s in ann.styles.values()) == pytest.approx(0.3)


def test_label_map_consistent_with_keypoints():
    kp = rings((300.0, 260.0), 50.0, 3, (480, 640), start=0.3)
    ann = annotate_tpv(frame(480, 640), kp)
    assert ann.offset == (0, 0) and ann.image.shape == (480, 640, 3)
    assert ann.label_to_xy == kp.label_map()
    assert ann.label_to_xy[0] == (300.0, 260.0)
    for lab in kp.labels.tolist():
        assert ann.point(lab) == kp.point(lab) == ann.original_point(lab)
    with pytest.raises(ValueError, match="label 999"):
        ann.point(999)


def test_crop_bounds_and_offset_mapping():
    h, w = 480, 640
    kp = rings((250.0, 300.0), 40.0, 2, (h, w))
    goal = (420.0, 150.0, 14.0)
    full = annotate_tpv(frame(h, w), kp, goal=goal)
    ann = annotate_tpv(frame(h, w), kp, goal=goal, crop=True, crop_margin=10)
    ox, oy = ann.offset
    x0, y0, x1, y1 = ann.crop_box
    assert (x0, y0) == (ox, oy) and 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
    assert ann.image.shape[:2] == (y1 - y0, x1 - x0) and ann.image.shape[:2] < (h, w)
    # the crop is the uncropped annotation's pixels, so labels are drawn identically
    assert np.array_equal(ann.image, full.image[y0:y1, x0:x1])
    # the crop holds every label box and the goal, with the margin
    bx0 = min(b[0] for b in full.label_boxes.values())
    by1 = max(b[3] for b in full.label_boxes.values())
    by0 = min(b[1] for b in full.label_boxes.values())
    assert bx0 - 10 - 8 <= x0 <= bx0 - 10 and by1 + 10 <= y1 <= by1 + 10 + 8  # (+ dots)
    assert y0 <= by0 - 10
    assert y0 <= math.floor(goal[1] - goal[2]) - 10 and x1 >= math.ceil(goal[0] + goal[2]) + 10
    for lab, b in ann.label_boxes.items():
        fb = full.label_boxes[lab]
        assert b == (fb[0] - ox, fb[1] - oy, fb[2] - ox, fb[3] - oy)
        assert 0 <= b[0] and 0 <= b[1] and b[2] <= ann.image.shape[1] and b[3] <= ann.image.shape[0]
    # label_to_xy is in cropped coordinates; to_original / from_original go back and forth
    for lab, (x, y) in ann.label_to_xy.items():
        assert tuple(ann.to_original((x, y))) == pytest.approx(kp.label_map()[lab])
        assert tuple(ann.from_original(kp.label_map()[lab])) == pytest.approx((x, y))
    pts = np.array(list(ann.label_to_xy.values()))
    assert ann.to_original(pts).shape == pts.shape
    # the goal is where the annotation says, in the cropped image
    gx, gy, gr = detect_red_goal(ann.image)
    assert ann.goal is not None
    assert math.hypot(gx - ann.goal[0], gy - ann.goal[1]) < 2.0 and abs(gr - goal[2]) < 2.0
    # paths: original frame by default, annotated frame on request
    p = ann.path([1, 2])
    assert p.tolist() == kp.path([1, 2]).tolist()
    np.testing.assert_allclose(ann.path([1, 2], original=False), p - [ox, oy], atol=1e-4)
    with pytest.raises(ValueError, match="label 77"):
        ann.path([1, 77])


def test_crop_is_clamped_to_the_image():
    h, w = 480, 640
    kp = rings((20.0, 460.0), 45.0, 3, (h, w))  # robot in the bottom-left corner
    ann = annotate_tpv(frame(h, w), kp, goal=(630.0, 5.0, 10.0), crop=True, crop_margin=50)
    assert ann.offset == (0, 0) and ann.crop_box == (0, 0, w, h)
    ann = annotate_tpv(frame(h, w), kp, crop=True, crop_margin=50)
    x0, y0, x1, y1 = ann.crop_box
    assert x0 == 0 and y1 == h and y0 > 0 and x1 < w


def test_input_untouched_and_deterministic():
    img = frame(480, 640)
    before = img.copy()
    kp = rings((320.0, 300.0), 45.0, 3, (480, 640))
    a = annotate_tpv(img, kp, goal=(500.0, 120.0), crop=True)
    b = annotate_tpv(img, kp, goal=(500.0, 120.0), crop=True)
    assert np.array_equal(img, before)
    assert np.array_equal(a.image, b.image) and a.label_to_xy == b.label_to_xy
    assert a.offset == b.offset and a.keypoints is kp
    assert not np.shares_memory(a.image, img)


def test_robot_label_drawn_on_robot():
    h, w = 480, 640
    img = frame(h, w)
    cv2.circle(img, (300, 300), 25, (40, 40, 40), -1)  # the robot
    ann = annotate_tpv(img, rings((300.0, 300.0), 60.0, 2, (h, w)))
    x0, y0, x1, y1 = ann.label_boxes[0]
    # "0" sits on the robot (box within the robot disc's bounding square) in yellow
    assert 275 <= x0 and x1 <= 326 and 275 <= y0 and y1 <= 326
    patch = ann.image[y0:y1, x0:x1].reshape(-1, 3)
    assert ((patch[:, 1] > 200) & (patch[:, 2] > 200) & (patch[:, 0] < 60)).any()


def test_bad_arguments():
    img = frame(100, 100)
    kp = rings((50.0, 50.0), 20.0, 1, (100, 100))
    with pytest.raises(ValueError, match="keypoints"):
        annotate_tpv(img, {"labels": [1]})
    outside = Keypoints(labels=np.array([1], np.int32), xy=np.array([[150, 20]], np.float32),
                        ring=np.array([1], np.int32), angle=np.zeros(1, np.float32),
                        center=(50.0, 50.0))
    with pytest.raises(ValueError, match="label 1 .* outside"):
        annotate_tpv(img, outside)
    with pytest.raises(ValueError, match="goal"):
        annotate_tpv(img, kp, goal=(1, 2, 3, 4))
    with pytest.raises(ValueError, match="goal"):
        annotate_tpv(img, kp, goal=(10, 10, -1))
    with pytest.raises(ValueError, match="font_scale"):
        annotate_tpv(img, kp, font_scale=0)
    with pytest.raises(ValueError, match="crop_margin"):
        annotate_tpv(img, kp, crop=True, crop_margin=-1)
    with pytest.raises(ValueError, match="label_anchor"):
        annotate_tpv(img, kp, label_anchor="left")
    with pytest.raises(ValueError, match="image_bgr"):
        annotate_tpv(np.zeros((10, 10)), kp)


def test_absurd_sizes_are_value_errors():
    img = frame(120, 160)
    kp = concentric_keypoints(np.ones((120, 160), np.uint8), (80, 60), ring_spacing=25)
    with pytest.raises(ValueError, match="font_scale"):
        annotate_tpv(img, kp, font_scale=1e6)  # was a MemoryError (a TiB canvas)
    with pytest.raises(ValueError, match="crop_margin"):
        annotate_tpv(img, kp, crop=True, crop_margin=float("nan"))
    with pytest.raises(ValueError, match="goal"):
        annotate_tpv(img, kp, goal="12")  # a string is not an (x, y) pair
    with pytest.raises(ValueError, match="xy"):
        annotate_tpv(img, kp, goal=(1e12, 3.0))  # was a cv2.error
