"""Prompts (history injection), the geometric fallback planner, the demo without a VLM."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from select2plan import floor_clearance
from select2plan.envs import generate_frames
from select2plan.planners import GeometricPlanner, TPVInput
from select2plan.prompts import (
    TPV_ANSWER_SCHEMA,
    Example,
    PromptTemplates,
    build_tpv_conversation,
    encode_png,
    tpv_answer_validator,
)
from select2plan.vlm.base import Conversation, ImagePart, Turn


@pytest.fixture(scope="module")
def frames():
    return list(generate_frames(4, 3, rooms=1, cameras=1))


def inp_of(f) -> TPVInput:
    return TPVInput(image=f.image, robot_xy=(f.robot.x, f.robot.y),
                    goal=(f.goal.x, f.goal.y, f.goal.radius), floor_mask=f.floor_mask,
                    room=f.room)


def test_history_injection_structure(frames):
    live = encode_png(frames[0].image)
    exs = [Example(image=ImagePart(bytes([i]) * 10), answer={"labels": [i + 1], "dangerous": [],
                                                                "explanation": f"e{i}"},
                   room=f"room{i}") for i in range(3)]
    conv = build_tpv_conversation(live, [1, 2, 3, 7], exs, horizon=3)
    assert [t.role for t in conv.turns] == ["user", "model"] * 3 + ["user"]
    assert all(len(t.images) == 1 for t in conv.turns if t.role == "user")
    assert all(not t.images for t in conv.turns if t.role == "model")
    assert [json.loads(t.text)["labels"] for t in conv.turns[1::2]] == [[1], [2], [3]]
    assert conv.turns[0].text.startswith("EXPERIENCE 1 of 3") and "room0" in conv.turns[0].text
    assert conv.turns[-1].text.startswith("LIVE FRAME") and "1 to 7 (4 keypoints)" in \
        conv.turns[-1].text
    assert conv.turns[-1].images[0] == live
    assert "at most 3 numbers" in conv.system and conv.response_schema == TPV_ANSWER_SCHEMA
    zero = build_tpv_conversation(live, [1], [])
    assert len(zero.turns) == 1
    with pytest.raises(ValueError, match="turns"):
        Conversation(system="", turns=(Turn("model", "x"),))
    with pytest.raises(ValueError, match="last turn"):
        Conversation(system="", turns=(Turn("user", "x"), Turn("model", "y")))


def test_templates_are_overridable(tmp_path):
    (tmp_path / "tpv_live_user.txt").write_text("CUSTOM live $goal_description / $label_range")
    t = PromptTemplates.load(tmp_path)
    assert t.sources["tpv_live_user"] == str(tmp_path / "tpv_live_user.txt")
    assert t.sources["tpv_system"].startswith("select2plan/prompts/templates/")
    conv = build_tpv_conversation(ImagePart(b"x"), [1, 2], [], templates=t)
    assert conv.turns[-1].text == "CUSTOM live the red circle on the floor / 1 to 2 (2 keypoints)"
    assert t.digest() != PromptTemplates.load().digest()
    (tmp_path / "tpv_system.txt").write_text("uses $nothing_known")
    with pytest.raises(ValueError, match=r"no value for \$nothing_known"):
        build_tpv_conversation(ImagePart(b"x"), [1], [], templates=PromptTemplates.load(tmp_path))
    with pytest.raises(ValueError, match="not a folder"):
        PromptTemplates.load(tmp_path / "missing")


def test_answer_validator():
    v = tpv_answer_validator([1, 2, 3], horizon=2)
    v({"labels": [1, 3], "dangerous": [2], "explanation": "ok"})
    for bad, match in [({"labels": []}, "non-empty"), ({"labels": [1, 9]}, r"\[9\] are not"),
                       ({"labels": ["1"]}, "integers"), ({"labels": [True]}, "integers"),
                       ({"labels": [1, 2, 3]}, "at most 2"),
                       ({"labels": [1], "dangerous": "2"}, "dangerous"),
                       ({"labels": [1], "explanation": 3}, "explanation")]:
        with pytest.raises(ValueError, match=match):
            v(bad)


def test_geometric_fallback_plans_a_safe_path(frames):
    g = GeometricPlanner(danger_px=14)
    planned = 0
    for f in frames:
        plan = g.plan(inp_of(f), keypoints=f.keypoints)
        assert plan.planner == "geometric-fallback" and "no VLM" in plan.explanation
        edt = floor_clearance(f.floor_mask)
        kp = f.keypoints
        danger = {int(lab) for lab, (x, y) in zip(kp.labels, kp.xy, strict=True)
                  if edt[int(round(y)), int(round(x))] < 14}
        assert set(plan.dangerous) == danger
        if not plan.labels:
            assert plan.error
            continue
        planned += 1
        assert not set(plan.labels) & danger and len(plan.labels) <= 4
        path = plan.pixel_path
        assert tuple(path[0]) == (np.float32(f.robot.x), np.float32(f.robot.y))
        for a, b in zip(path[1:-1], path[2:], strict=True):  # every segment keeps 14 px
            line = a + np.linspace(0, 1, 50)[:, None] * (b - a)
            assert (edt[np.round(line[:, 1]).astype(int), np.round(line[:, 0]).astype(int)]
                    >= 14).all()
        end = path[-1]
        assert math.hypot(end[0] - f.goal.x, end[1] - f.goal.y) < math.hypot(
            f.robot.x - f.goal.x, f.robot.y - f.goal.y)
    assert planned >= 2


def test_demo_with_the_geometric_fallback(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "select2plan.cli", "demo", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    first = r.stdout.splitlines()[0]
    assert "GEOMETRIC FALLBACK" in first and "no VLM" in first
    plan = json.loads(r.stdout.splitlines()[1])
    assert plan["planner"] == "geometric-fallback" and plan["labels"]
    summary = json.loads((out / "run.json").read_text())
    assert summary["closed_loop"]["plans"] and not summary["closed_loop"]["collided"]
    assert summary["memory"]["records"] == 12
    assert "offline-fallback" in summary["memory"]["embedder"]
    for name in ("live_annotated.png", "retrieved.png", "run.png", "index.html",
                 "transcript.json"):
        assert (out / name).stat().st_size > 0, name
    assert "geometric fallback" in (out / "index.html").read_text()
    assert "4/5 closed loop" in r.stderr  # the progress lines
