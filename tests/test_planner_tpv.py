"""Prompts (history injection), the geometric fallback planner, the demo without a VLM."""

from __future__ import annotations

import json

import numpy as np
import pytest

from select2plan import floor_clearance
from select2plan.keypoints import cost_to_go, sample_field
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
def frames(synthetic_frames):
    """Four frames of one room (the session's synthetic room 0)."""
    return synthetic_frames[:4]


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
        # progress by the geodesic cost-to-go (pixels here: no homography), not straight line
        ctg = cost_to_go(f.floor_mask, (f.goal.x, f.goal.y), clearance=14)
        end_c, robot_c = sample_field(ctg, [path[-1], path[0]])
        assert np.isfinite(end_c) and (end_c < robot_c or not np.isfinite(robot_c))
    assert planned >= 2


def test_geometric_fallback_in_floor_units(frames):
    """With the frame's homography the danger and edge tests use metres (0.25 m), so the far
    side of the picture, where 14 px is half a metre, keeps its keypoints."""
    f = frames[0]
    H = np.asarray(f.image_to_floor)
    inp = TPVInput(image=f.image, robot_xy=(f.robot.x, f.robot.y),
                   goal=(f.goal.x, f.goal.y, f.goal.radius), floor_mask=f.floor_mask,
                   floor_homography=H)
    metric = GeometricPlanner().plan(inp, keypoints=f.keypoints)
    pixels = GeometricPlanner().plan(inp_of(f), keypoints=f.keypoints)
    assert metric.ok and " m from non-floor" in metric.explanation
    assert " px from non-floor" in pixels.explanation
    far = f.keypoints.xy[:, 1] < np.percentile(f.keypoints.xy[:, 1], 25)  # far rows
    far_labels = {int(v) for v in f.keypoints.labels[far]}
    assert len(far_labels & set(metric.dangerous)) < len(far_labels & set(pixels.dangerous))
    with pytest.raises(ValueError, match="fallback_ratios"):
        GeometricPlanner(fallback_ratios=(0.0,))


# ---- the CLI, in process ------------------------------------------------------------------------


def test_demo_with_the_geometric_fallback(tmp_path, run_cli):
    out = tmp_path / "demo"
    code, stdout, stderr = run_cli("demo", "--out", str(out))
    assert code == 0, stderr
    assert "GEOMETRIC FALLBACK" in stderr.splitlines()[0] and "no VLM" in stderr
    summary = json.loads(stdout)  # the one JSON document on stdout
    plan = summary["first_plan"]
    assert plan["planner"] == "geometric-fallback" and plan["labels"]
    assert summary == json.loads((out / "run.json").read_text())
    assert summary["closed_loop"]["plans"] and not summary["closed_loop"]["collided"]
    assert summary["reached"] and summary["closed_loop"]["reached"]  # the demo arrives
    assert "closed loop: reached the goal" in stderr
    assert "The robot reached the goal." in (out / "index.html").read_text()
    assert summary["memory"]["records"] == 12
    assert "offline-fallback" in summary["memory"]["embedder"]
    assert "offline fallback" in stderr and "--embedder swin" in stderr
    for name in ("live_annotated.png", "retrieved.png", "run.png", "index.html",
                 "transcript.json"):
        assert (out / name).stat().st_size > 0, name
    assert "geometric fallback" in (out / "index.html").read_text()
    assert "[4/5] closed loop" in stderr  # the stage lines


# ---- the demo with a VLM: real SDK clients against a loopback stub (conftest's vlm_stub) ------


@pytest.fixture(scope="module")
def demo_memory(tmp_path_factory):
    """The memory the demo builds of its experiences (one geometric run per module), for the
    VLM demos' ``--memory``; the geometric and the Swin demo tests build their own."""
    from select2plan.cli import main

    out = tmp_path_factory.mktemp("demo-memory") / "demo"
    assert main(["demo", "--out", str(out), "--max-plans", "1"]) == 0
    return out / "memory"


@pytest.fixture
def run_demo(run_cli, monkeypatch, demo_memory):
    """``select2plan demo --out OUT --max-plans 3 [--memory DEMO_MEMORY] ...`` in process, with
    a Gemini key set; ``build=True`` lets the demo build its own memory."""
    monkeypatch.setenv("GEMINI_API_KEY", "dummy-key")

    def run(out, *args: str, build: bool = False) -> tuple[int, dict, str]:
        memory = [] if build else ["--memory", str(demo_memory)]
        code, stdout, stderr = run_cli("demo", "--out", str(out), "--max-plans", "3", *memory,
                                       *args)
        summary = json.loads(stdout) if stdout else {}
        if code in (0, 1) and not build:
            assert summary["memory"]["records"] == 12  # the demo's own experiences
            assert "experiences: none generated" in stderr
        return code, summary, stderr

    return run


def test_demo_with_gemini_against_a_stub(tmp_path, vlm_stub, run_demo):
    s = vlm_stub()
    code, summary, stderr = run_demo(tmp_path / "g", "--vlm", "gemini", "--base-url", s.url)
    assert code == 0, stderr
    assert "Select2Plan with the gemini model gemini-2.5-flash" in stderr.splitlines()[0]
    plan = summary["first_plan"]
    assert plan["labels"] == [1] and plan["explanation"] == "stub: toward 1"  # the stub's answer
    assert plan["usage"]["input_tokens"] == 100 and len(plan["retrieved"]) >= 1
    assert s.requests
    for req in s.requests:
        body = req.body
        assert req.path == "/v1beta/models/gemini-2.5-flash:generateContent"
        roles = [c["role"] for c in body["contents"]]
        assert roles[0] == roles[-1] == "user" and len(roles) % 2 == 1
        assert all(a != b for a, b in zip(roles, roles[1:], strict=False))
        for c in body["contents"]:
            images = [p for p in c["parts"] if "inlineData" in p]
            assert len(images) == (1 if c["role"] == "user" else 0)
        last = body["contents"][-1]["parts"]
        assert any("LIVE FRAME" in p.get("text", "") for p in last)
        gc = body["generationConfig"]
        assert gc["responseMimeType"] == "application/json"
        assert gc["responseJsonSchema"]["required"] == ["labels", "dangerous", "explanation"]
        assert "CCTV" in body["systemInstruction"]["parts"][0]["text"]
    first = s.requests[0].body["contents"]
    assert len(first) == 2 * len(plan["retrieved"]) + 1  # k examples, then the live frame
    assert len(plan["retrieved"]) == 10  # k = 10 (the paper), as in every command
    tr = json.loads((tmp_path / "g" / "transcript.json").read_text())
    assert tr[0]["reply_json"]["labels"] == [1]


def test_demo_with_openai_compatible_against_a_stub(tmp_path, vlm_stub, run_demo):
    s = vlm_stub()
    code, summary, stderr = run_demo(tmp_path / "o", "--vlm", "openai", "--model", "local-vlm",
                                     "--base-url", s.url + "/v1")
    assert code == 0, stderr
    plan = summary["first_plan"]
    assert plan["labels"] == [1] and plan["planner"] == "select2plan:local-vlm"
    for req in s.requests:
        body = req.body
        assert req.path == "/v1/chat/completions" and body["model"] == "local-vlm"
        roles = [m["role"] for m in body["messages"]]
        assert roles[0] == "system" and roles[1] == roles[-1] == "user"
        assert all(a != b for a, b in zip(roles[1:], roles[2:], strict=False))
        for m in body["messages"][1:]:
            imgs = [p for p in m["content"] if isinstance(p, dict) and p["type"] == "image_url"] \
                if isinstance(m["content"], list) else []
            assert len(imgs) == (1 if m["role"] == "user" else 0)
            assert all(p["image_url"]["url"].startswith("data:image/jpeg;base64,") for p in imgs)
        assert body["response_format"]["type"] == "json_schema"


def test_malformed_answers_are_repaired_or_reported(tmp_path, vlm_stub, run_demo):
    s = vlm_stub(malformed=1)  # the first answer is prose: repaired by the next turn
    code, summary, stderr = run_demo(tmp_path / "rep", "--vlm", "gemini", "--base-url", s.url)
    assert code == 0, stderr
    plan = summary["first_plan"]
    assert plan["labels"] == [1] and plan["error"] is None
    repair = s.requests[1].body["contents"]
    assert repair[-2]["role"] == "model" and "labels are one" in repair[-2]["parts"][0]["text"]
    assert "not valid" in repair[-1]["parts"][0]["text"]

    s2 = vlm_stub(malformed=-1)  # never valid: the plan fails, the run does not crash: exit 1
    code, summary, stderr = run_demo(tmp_path / "bad", "--vlm", "gemini", "--base-url", s2.url)
    assert code == 1, stderr
    plan = summary["first_plan"]
    assert plan["labels"] == [] and plan["error"].startswith("VLMBadAnswer")
    assert summary["closed_loop"]["stop_reason"] == "the planner returned no labels"
    assert "VLMBadAnswer" in (tmp_path / "bad" / "index.html").read_text()


def test_cli_plan_tpv(tmp_path, frames, vlm_stub, run_cli):
    import cv2

    f = next(fr for fr in frames if GeometricPlanner().plan(inp_of(fr)).labels)
    cv2.imwrite(str(tmp_path / "frame.png"), f.image)
    cv2.imwrite(str(tmp_path / "floor.png"), f.floor_mask.astype(np.uint8) * 255)
    base = ["plan", "tpv", str(tmp_path / "frame.png"), "--floor-mask",
            str(tmp_path / "floor.png"), "--robot", f"{f.robot.x},{f.robot.y}",
            "--goal", f"{f.goal.x},{f.goal.y},{f.goal.radius}"]
    code, out, err = run_cli(*base, "--out", str(tmp_path / "geo"))
    assert code == 0, err
    plan = json.loads(out)
    assert plan["planner"] == "geometric-fallback" and plan["labels"]
    assert "geometric fallback" in err
    assert cv2.imread(str(tmp_path / "geo" / "annotated.png")).shape == f.image.shape
    s = vlm_stub()
    code, out, err = run_cli(*base, "--vlm", "openai", "--model", "m", "--base-url",
                             s.url + "/v1", "--out", str(tmp_path / "vlm"))
    assert code == 0, err
    assert json.loads(out)["labels"] == [1] and len(s.requests) == 1
    assert json.loads((tmp_path / "vlm" / "transcript.json").read_text())["reply"]
    code, out, err = run_cli(*base[:-2], "--goal", "1,2,3,4")  # argparse: a usage error
    assert code == 2 and "--goal" in err and out == ""
    code, out, err = run_cli(*base, "--vlm", "openai", "--model", "m")
    assert code == 2 and "--base-url" in err and out == ""
    code, out, err = run_cli(*base, "--vlm", "openai", "--base-url", s.url + "/v1")
    assert code == 2 and "--model" in err and "gemini" not in err  # never the Gemini id


def test_demo_replays_from_the_cache_offline(tmp_path, vlm_stub, run_demo):
    s = vlm_stub()
    cache = tmp_path / "cache"
    code, s1, err = run_demo(tmp_path / "a", "--vlm", "gemini", "--base-url", s.url,
                             "--cache", str(cache))
    assert code == 0, err
    n = len(s.requests)
    s.close()  # the server is gone: the replay must not need it
    code, s2, err = run_demo(tmp_path / "b", "--vlm", "gemini", "--base-url",
                             "http://127.0.0.1:9", "--cache", str(cache), "--cache-mode", "read")
    assert code == 0, err
    p1, p2 = s1["first_plan"], s2["first_plan"]
    for p in (p1, p2):  # wall-clock figures differ between runs
        p.pop("latency_s"), p.pop("timings")
    assert p1 == p2 and p1["labels"] == [1]
    a, b = s1["closed_loop"], s2["closed_loop"]
    assert a["plans"] == b["plans"] and a["stop_reason"] == b["stop_reason"] and n > 0


def test_demo_with_a_swin_memory(tmp_path, run_demo, monkeypatch):
    """The demo's memory through the Swin path a user's local model takes (tiny random weights
    saved to a folder, loaded by get_embedder("swin:<dir>"))."""
    import torch
    from transformers import SwinConfig, SwinModel, ViTImageProcessor

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.manual_seed(0)
    model_dir = tmp_path / "tiny-swin"
    SwinModel(SwinConfig(image_size=32, patch_size=2, embed_dim=16, depths=[1, 2, 1],
                         num_heads=[2, 2, 4], window_size=2)).save_pretrained(model_dir)
    ViTImageProcessor(size={"height": 32, "width": 32}).save_pretrained(model_dir)
    code, summary, err = run_demo(tmp_path / "s", "--embedder", f"swin:{model_dir}", build=True)
    assert code == 0, err
    assert "offline fallback" not in err
    assert summary["memory"]["embedder"].startswith("swin:tiny-swin@")
    assert summary["memory"]["records"] == 12
