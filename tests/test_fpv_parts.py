"""FPV parts: command set, overlay annotator, episodic compass, FPV prompts and validator."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from select2plan.annotate.fpv import annotate_fpv
from select2plan.envs.fpv.commands import CommandSet
from select2plan.errors import InputError, Select2PlanError
from select2plan.memory.episodic import Compass, EpisodicMemory, wrap_degrees
from select2plan.prompts.fpv import (
    FPV_ANSWER_SCHEMA,
    FPVExample,
    FPVPromptTemplates,
    build_fpv_conversation,
    fpv_answer_validator,
)
from select2plan.vlm.base import ImagePart


def _ang_diff(a: float, b: float) -> float:
    """Smallest absolute angle between a and b in degrees."""
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


# ---------------------------------------------------------------- compass


def test_wrap_edges() -> None:
    assert wrap_degrees(180) == 180
    assert wrap_degrees(-180) == 180
    assert wrap_degrees(540) == 180
    assert wrap_degrees(-540) == 180
    assert wrap_degrees(360) == 0
    assert wrap_degrees(181) == -179
    assert wrap_degrees(-181) == 179
    assert wrap_degrees(-179.5) == -179.5
    with pytest.raises(ValueError):
        wrap_degrees(float("nan"))


def test_paper_example_and_text() -> None:
    c = Compass({"Fridge": 60.0})
    c.rotate(30)  # right turn
    assert c.bearing("Fridge") == pytest.approx(30.0)
    c.observe({"Sink": -180.0})
    assert c.bearing("Sink") == 180.0
    c.forward()
    assert c.bearing("Fridge") == pytest.approx(30.0)
    text = c.text()
    assert "Fridge at 30 degrees to your right" in text
    assert "Sink behind you (180)" in text
    c.rotate(-90)  # left turn: the fridge is now further right
    assert c.bearing("Fridge") == pytest.approx(120.0)
    assert c.bearing("Sink") == pytest.approx(-90.0)
    assert "Sink at 90 degrees to your left" in c.text()
    assert Compass().text() == "no objects remembered yet"


def test_compass_draw() -> None:
    c = Compass({"Fridge": 30.0, "Sink": -120.0, "Bed": 180.0})
    img = c.draw(160)
    assert img.shape == (160, 160, 3) and img.dtype == np.uint8
    assert not np.array_equal(img, Compass().draw(160))
    with pytest.raises(ValueError):
        c.draw(8)


_turn = st.one_of(st.sampled_from([-90.0, -60.0, -30.0, 30.0, 60.0, 90.0, 180.0, -180.0]),
                  st.floats(-720.0, 720.0, allow_nan=False))
_bearing = st.floats(-180.0, 180.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(
    st.tuples(st.just("turn"), _turn),
    st.tuples(st.just("see"), st.tuples(st.sampled_from(["Fridge", "Sink", "Bed", "Lamp"]),
                                        _bearing)),
    st.tuples(st.just("forward"), st.none())), max_size=40))
def test_compass_property(ops: list) -> None:
    """Against absolute headings: azimuth = yaw + bearing at observation; later the bearing is
    wrap(azimuth - yaw)."""
    c = Compass()
    yaw = 0.0
    azimuth: dict[str, float] = {}
    for kind, arg in ops:
        if kind == "turn":
            c.rotate(arg)
            yaw += arg
        elif kind == "see":
            name, b = arg
            c.observe({name: b})
            azimuth[name] = yaw + b
        else:
            c.forward()
    assert set(c.bearings) == set(azimuth)
    for name, az in azimuth.items():
        got = c.bearing(name)
        assert -180.0 < got <= 180.0
        expected = ((az - yaw + 180.0) % 360.0) - 180.0
        assert _ang_diff(got, expected) < 1e-6


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 9]), max_size=25), _bearing)
def test_episodic_property(cmds: list[int], b0: float) -> None:
    cs = CommandSet.default()
    mem = EpisodicMemory(cs)
    mem.update(4, seen_objects={"Chair": b0})
    yaw, horizon = 0.0, 0.0
    for c in cmds:
        mem.update(c)
        yaw += {1: -90, 2: -60, 3: -30, 5: 30, 6: 60, 7: 90}.get(c, 0)
        horizon += {8: -30, 9: 30}.get(c, 0)
    assert _ang_diff(mem.compass.bearing("Chair"), b0 - yaw) < 1e-6
    assert mem.horizon == pytest.approx(horizon)
    assert mem.history == [4, *cmds]


# ---------------------------------------------------------------- command set


def test_default_commands() -> None:
    cs = CommandSet.default()
    assert cs.actions(4) == [("MoveAhead", {})]
    assert cs.actions(3) == [("RotateLeft", {"degrees": 30.0}), ("MoveAhead", {})]
    assert cs.actions(5) == [("RotateRight", {"degrees": 30.0}), ("MoveAhead", {})]
    assert cs.actions(2) == [("RotateLeft", {"degrees": 60.0}), ("MoveAhead", {})]
    assert cs.actions(6) == [("RotateRight", {"degrees": 60.0}), ("MoveAhead", {})]
    assert cs.actions(1) == [("RotateLeft", {"degrees": 90.0}), ("MoveAhead", {})]
    assert cs.actions(7) == [("RotateRight", {"degrees": 90.0}), ("MoveAhead", {})]
    assert cs.actions(8) == [("LookUp", {"degrees": 30.0})]
    assert cs.actions(9) == [("LookDown", {"degrees": 30.0})]
    assert cs.actions(0) == [("Done", {})]
    assert [cs.turn(c) for c in cs.drawn] == [-90, -60, -30, 0, 30, 60, 90]
    assert cs.names[0] == "DONE" and cs.names[8] == "LOOK_UP" and cs.names[9] == "LOOK_DOWN"
    assert cs.is_done(0) and not cs.is_done(4)
    cs.actions(4)[0][1]["x"] = 1  # copies: the configuration is not mutated
    assert cs.actions(4) == [("MoveAhead", {})]
    for bad in (10, -1, True, "4"):
        with pytest.raises(ValueError):
            cs.actions(bad)  # type: ignore[arg-type]


def test_configurable_and_json(tmp_path) -> None:
    cs = CommandSet.default((15, 45, 75), look_degrees=20, forward_after_turn=False)
    assert cs.actions(7) == [("RotateRight", {"degrees": 75.0})]
    assert cs.actions(9) == [("LookDown", {"degrees": 20.0})]
    data = json.loads(json.dumps(cs.to_json()))
    back = CommandSet.from_json(data)
    assert back == cs and back.to_json() == cs.to_json()
    assert CommandSet.from_json(json.dumps(data)) == cs
    p = tmp_path / "cmds.json"
    p.write_text(json.dumps(CommandSet.default().to_json()))
    assert CommandSet.from_json(p) == CommandSet.default()
    with pytest.raises(ValueError):
        CommandSet({1: (("Fly", {}),)}, {}, (1,))
    with pytest.raises(ValueError):
        CommandSet({1: (("RotateLeft", {}),)}, {}, (1,))
    with pytest.raises(ValueError):
        CommandSet({1: (("MoveAhead", {}),)}, {}, (1, 2))


@pytest.mark.parametrize(("text", "match"), [
    ('{"commands": {"4": {"actions": [["MoveAhead", {}]]}', "not valid JSON"),
    ('{"commands": []}', "expected"),
    ('{"commands": {"x": {"actions": [["MoveAhead", {}]]}}}', "not a command number"),
    ('{"commands": {"4": {"actions": "MoveAhead"}}}', "must be a list"),
    ('{"commands": {"4": {"actions": [["MoveAhead", 3]]}}, "drawn": [4]}', "mapping"),
    ('{"commands": {"4": {"actions": [["MoveAhead", {}]]}}, "drawn": 4}', "drawn"),
    ('{"commands": {"4": {"actions": [["MoveAhead", {}]]}}, "drawn": ["a"]}', "drawn"),
    ('{"commands": {"8": {"actions": [["LookUp", {"degrees": -5}]]}}, "drawn": []}',
     "degrees >= 0"),
])
def test_malformed_command_json_is_an_input_error(text: str, match: str, tmp_path) -> None:
    with pytest.raises(InputError, match=match) as bad:
        CommandSet.from_json(text)
    assert isinstance(bad.value, ValueError) and isinstance(bad.value, Select2PlanError)
    path = tmp_path / "cmds.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        CommandSet.from_json(path)
    with pytest.raises(FileNotFoundError):  # an unreadable file stays an OSError
        CommandSet.from_json(tmp_path / "missing.json")


def test_vocabulary_lives_below_the_annotator() -> None:
    """The old import paths name the same objects, and importing the vocabulary loads no
    drawing code, no OpenCV and none of the higher layers."""
    import select2plan.annotate as annotate
    import select2plan.annotate.fpv as annotate_fpv_module
    import select2plan.envs as envs
    from select2plan.envs.fpv import commands

    assert annotate_fpv_module.CommandSet is commands.CommandSet is annotate.CommandSet
    assert envs.CommandSet is CommandSet is commands.CommandSet
    assert annotate_fpv_module.turn_of is commands.turn_of
    assert annotate_fpv_module.Action == commands.Action
    assert commands.turn_of([("RotateLeft", {"degrees": 30.0}), ("MoveAhead", {}),
                             ("RotateRight", {"degrees": 90.0})]) == 60.0
    code = ("import sys\n"
            "from select2plan.envs.fpv.commands import CommandSet\n"
            "CommandSet.from_json(CommandSet.default().to_json())\n"
            "bad = ('cv2', 'select2plan.annotate', 'select2plan.memory', 'select2plan.prompts',\n"
            "       'select2plan.planners', 'select2plan.eval', 'select2plan.cli')\n"
            "print(sorted(m for m in sys.modules if m.startswith(bad)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


# ---------------------------------------------------------------- annotator


@pytest.mark.parametrize("shape", [(300, 300), (480, 640), (224, 224), (720, 1280)])
def test_annotate_fpv(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
    before = img.copy()
    inset = Compass({"Fridge": 40.0}).draw(160)
    ann = annotate_fpv(img, compass_inset=inset)
    assert np.array_equal(img, before)
    assert ann.image.shape == img.shape and not np.array_equal(ann.image, img)
    h, w = shape
    assert sorted(ann.label_boxes) == [1, 2, 3, 4, 5, 6, 7]
    boxes = list(ann.label_boxes.values())
    for x0, y0, x1, y1 in boxes:
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
        assert y0 >= h / 3  # on the bottom part of the frame
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i], boxes[j]
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])
    # 4 at the centre, left commands left of it, right commands right of it
    xs = {c: ann.point(c)[0] for c in range(1, 8)}
    assert xs[4] == pytest.approx(w / 2)
    assert xs[1] < xs[2] < xs[3] < xs[4] < xs[5] < xs[6] < xs[7]
    assert ann.point(4)[1] < ann.point(1)[1]
    assert ann.inset_box is not None
    x0, y0, x1, y1 = ann.inset_box
    assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
    assert x1 - x0 <= 0.35 * min(h, w) + 1
    with pytest.raises(ValueError):
        ann.point(8)


def test_annotate_fpv_no_inset_deterministic() -> None:
    img = np.zeros((240, 320, 3), np.uint8)
    a, b = annotate_fpv(img), annotate_fpv(img)
    assert a.inset_box is None and np.array_equal(a.image, b.image)
    assert np.count_nonzero(a.image[: 240 // 3]) == 0  # nothing drawn at the top
    with pytest.raises(ValueError):
        annotate_fpv(img, compass_inset=np.zeros((10, 10, 3), np.uint8), inset_corner="middle")


# ---------------------------------------------------------------- prompts


def _examples(n: int) -> list[FPVExample]:
    return [FPVExample(ImagePart(f"img{i}".encode()),
                       {"current_command": 4, "next_command": 5, "objects": [],
                        "explanation": f"e{i}"}, target="Sink", episodic_text=f"past {i}")
            for i in range(n)]


@pytest.mark.parametrize("k", [0, 1, 3])
def test_fpv_conversation(k: int) -> None:
    live = ImagePart(b"live")
    conv = build_fpv_conversation(live, "Fridge", "Compass: Bed behind you (180)", _examples(k))
    assert len(conv.turns) == 2 * k + 1
    for i, t in enumerate(conv.turns):
        assert t.role == ("user" if i % 2 == 0 else "model")
        assert len(t.images) == (1 if t.role == "user" else 0)
    for i in range(k):
        assert conv.turns[2 * i].images[0].data == f"img{i}".encode()
        assert f"past {i}" in conv.turns[2 * i].text
        assert json.loads(conv.turns[2 * i + 1].text)["explanation"] == f"e{i}"
    last = conv.turns[-1]
    assert last.images == (live,)
    assert "Fridge" in last.text and "Compass: Bed behind you (180)" in last.text
    for s in ("0 = DONE", "8 = LOOK_UP", "9 = LOOK_DOWN", "4 = MOVE_FORWARD"):
        assert s in conv.system
    assert conv.response_schema == FPV_ANSWER_SCHEMA
    with pytest.raises(ValueError):
        build_fpv_conversation(live, "", "", [])


def test_fpv_templates_override(tmp_path) -> None:
    (tmp_path / "fpv_live_user.txt").write_text("GO FIND $target\n$episodic")
    t = FPVPromptTemplates.load(tmp_path)
    assert t.sources["fpv_live_user"] == str(tmp_path / "fpv_live_user.txt")
    assert t.sources["fpv_system"].endswith("fpv_system.txt")
    conv = build_fpv_conversation(ImagePart(b"x"), "Bed", "mem", [], templates=t)
    assert conv.turns[-1].text == "GO FIND Bed\nmem"
    assert t.digest() != FPVPromptTemplates.load().digest()
    (tmp_path / "fpv_live_user.txt").write_text("$nope")
    with pytest.raises(ValueError, match="nope"):
        build_fpv_conversation(ImagePart(b"x"), "Bed", "", [],
                               templates=FPVPromptTemplates.load(tmp_path))
    with pytest.raises(ValueError):
        FPVPromptTemplates.load(tmp_path / "missing")


def test_fpv_validator() -> None:
    check = fpv_answer_validator(CommandSet.default())
    good = {"current_command": 3, "next_command": 4,
            "objects": [{"name": "Fridge", "bearing": -20.5}, {"name": "Sink", "bearing": 180}],
            "explanation": "fridge on the left"}
    check(good)
    check({**good, "current_command": 0})
    check({"current_command": 8, "explanation": ""})  # next_command / objects optional
    bad = [
        {**good, "current_command": 11},
        {**good, "current_command": "3"},
        {**good, "current_command": True},
        {k: v for k, v in good.items() if k != "current_command"},
        {**good, "next_command": -1},
        {**good, "objects": "Fridge"},
        {**good, "objects": [{"name": "", "bearing": 0}]},
        {**good, "objects": [{"name": "Fridge"}]},
        {**good, "objects": [{"name": "Fridge", "bearing": 270}]},
        {**good, "objects": [{"name": "Fridge", "bearing": math.nan}]},
        {**good, "objects": ["Fridge"]},
        {**good, "explanation": 3},
    ]
    for b in bad:
        with pytest.raises(ValueError):
            check(b)
    with pytest.raises(ValueError, match="not a command"):
        check({**good, "current_command": 11})
