"""`select2plan demo`: the whole third-person pipeline on a synthetic CCTV room.

A small experiential memory is built from synthetic episodes in other rooms (their ground truth
as the recorded answers; embedded with the classical descriptor, the offline fallback), a new
room is rendered, the planner plans on the live frame, and the robot tracks the plan in closed
loop, re-planning after a couple of points. With no VLM configured the planner is the geometric
fallback (a non-VLM baseline), and the first line says so.
"""

from __future__ import annotations

import html
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _stage(i: int, n: int, text: str) -> None:
    width = 20
    fill = width * i // n
    sys.stderr.write(f"[{'#' * fill}{'.' * (width - fill)}] {i}/{n} {text}\n")
    sys.stderr.flush()


def make_planner(vlm: str, *, model: str | None, base_url: str | None, sampler: Any,
                 horizon: int, cache: str | None = None, cache_mode: str = "readwrite") -> Any:
    """The planner the demo and `plan tpv` use: geometric fallback, or Select2Plan + a VLM."""
    from select2plan.planners import GeometricPlanner, TPVPlanner

    if vlm == "geometric":
        return GeometricPlanner(horizon=horizon)
    from select2plan.vlm import make_client

    if vlm == "openai" and not model:
        raise ValueError("--model: the OpenAI-compatible server's model name is required")
    if vlm == "openai" and not base_url:
        raise ValueError("--base-url: the OpenAI-compatible server's URL is required "
                         "(e.g. http://localhost:8000/v1)")
    kw: dict[str, Any] = {}
    if cache:
        from select2plan.vlm import ResponseCache

        kw["cache"] = ResponseCache(cache, mode=cache_mode)
    client = make_client(vlm, model or "gemini-2.5-flash", base_url=base_url, **kw)
    return TPVPlanner(client, sampler, horizon=horizon)


def run(out: Path, *, vlm: str = "geometric", model: str | None = None,
        base_url: str | None = None, seed: int = 0, k: int = 6, lambda_: float = 0.5,
        replan_after: int = 2, max_plans: int = 12, horizon: int = 4, cache: str | None = None,
        cache_mode: str = "readwrite", embedder: str = "classical") -> dict[str, Any]:
    """Runs the demo and writes its outputs to ``out``; returns the summary it prints."""
    import cv2

    from select2plan.embedders import get_embedder
    from select2plan.envs import (
        draw_closed_loop,
        generate_frames,
        generate_scene,
        run_closed_loop,
        write_tpv_dataset,
    )
    from select2plan.memory import ExperientialMemory, Sampler, contact_sheet, importers
    from select2plan.planners import Plan, TPVInput

    if vlm == "geometric":
        print("select2plan demo: no VLM configured, so the planner is the GEOMETRIC FALLBACK "
              "(a non-VLM baseline: shortest safe path over the keypoints); pass --vlm gemini "
              "or --vlm openai to plan with a VLM.")
    else:
        print(f"select2plan demo: Select2Plan with the {vlm} model "
              f"{model or 'gemini-2.5-flash'}" + (f" at {base_url}" if base_url else ""))
    out.mkdir(parents=True, exist_ok=True)
    n_stages = 5

    # 1. experiences: synthetic episodes in two other rooms, ground truth as answers
    _stage(1, n_stages, "experiences: synthetic episodes in other rooms")
    exp_dir = out / "experiences"
    if exp_dir.exists():
        shutil.rmtree(exp_dir)
    write_tpv_dataset(exp_dir, generate_frames(6, seed + 1000, rooms=2, cameras=1))

    # 2. the memory (classical descriptor: the offline fallback embedder, no weights needed)
    what = ("classical descriptor, the offline fallback embedder" if embedder == "classical"
            else embedder)
    _stage(2, n_stages, f"memory: embedding experiences ({what})")
    spec = embedder
    embedder_obj = get_embedder(spec)
    mem_dir = out / "memory"
    if mem_dir.exists():
        shutil.rmtree(mem_dir)
    with ExperientialMemory.create(mem_dir, embedder_obj, spec=spec) as mem:
        importers.build_memory(mem, importers.records_from_tpv_dataset(exp_dir), embedder_obj)
    memory = ExperientialMemory.open(mem_dir)
    sampler = Sampler(memory, embedder_obj, k=k, lambda_=lambda_)
    planner = make_planner(vlm, model=model, base_url=base_url, sampler=sampler,
                           horizon=horizon, cache=cache, cache_mode=cache_mode)

    # 3. the live room and frame, and the first plan
    _stage(3, n_stages, "live frame: a new room; planning")
    # the sampled start/goal (of the first four) with the longest ground-truth path
    frame = max(generate_frames(4, seed, rooms=1, cameras=1),
                key=lambda f: f.ground_truth.path_length if f.ground_truth else 0.0)
    scene = generate_scene(seed, 0, 0)
    assert frame.goal is not None and frame.keypoints is not None
    inp = TPVInput(image=frame.image, robot_xy=(frame.robot.x, frame.robot.y),
                   goal=(frame.goal.x, frame.goal.y, frame.goal.radius),
                   floor_mask=frame.floor_mask, room=frame.room)
    first: Plan = planner.plan(inp, keypoints=frame.keypoints)
    from select2plan.annotate import annotate_tpv

    ann = annotate_tpv(frame.image, frame.keypoints,
                       goal=(frame.goal.x, frame.goal.y, frame.goal.radius)).image.copy()
    if first.labels:
        cv2.polylines(ann, [np.round(first.pixel_path).astype(np.int32)], False, (60, 200, 60),
                      2, cv2.LINE_AA)
    cv2.imwrite(str(out / "live_annotated.png"), ann)
    picks = sampler.sample(frame.image, query=None)
    cv2.imwrite(str(out / "retrieved.png"), contact_sheet(frame.image, memory, picks))

    # 4. closed loop with re-planning
    _stage(4, n_stages, f"closed loop: tracking, re-planning after {replan_after} points")
    plans: list[Plan] = []

    def closed_loop_planner(fr: Any) -> list[int]:
        i = TPVInput(image=fr.image, robot_xy=(fr.robot.x, fr.robot.y),
                     goal=(fr.goal.x, fr.goal.y, fr.goal.radius), floor_mask=fr.floor_mask,
                     room=fr.room)
        p = planner.plan(i, keypoints=fr.keypoints)
        plans.append(p)
        sys.stderr.write(f"  plan {len(plans)}: {p.labels or p.error}\n")
        return p.labels

    run_ = run_closed_loop(scene, frame.robot.floor, (frame.goal.floor_x, frame.goal.floor_y),
                           closed_loop_planner, replan_after=replan_after, max_plans=max_plans)
    if run_.plans:
        cv2.imwrite(str(out / "run.png"), draw_closed_loop(scene, run_))

    # 5. the record: transcripts, JSON, HTML
    _stage(5, n_stages, "writing the transcript, run.json and index.html")
    transcripts = [p.transcript for p in [first, *plans] if p.transcript is not None]
    (out / "transcript.json").write_text(json.dumps(transcripts, indent=1))
    summary = {"planner": first.planner, "first_plan": first.to_json(),
               "closed_loop": {k_: v for k_, v in run_.to_json().items() if k_ != "poses"},
               "usage": sum((p.usage for p in [first, *plans]), first.usage.__class__()
                            ).to_json(),
               "memory": {"records": len(memory), "embedder": memory.embedder.id},
               "outputs": ["live_annotated.png", "retrieved.png", "run.png", "transcript.json",
                           "run.json", "index.html"]}
    (out / "run.json").write_text(json.dumps(summary, indent=1))
    _write_html(out / "index.html", summary, vlm)
    memory.close()
    status = ("reached the goal" if run_.reached else
              "collided" if run_.collided else run_.stop_reason)
    print(json.dumps(first.to_json()))
    print(f"closed loop: {status} after {len(run_.plans)} plans, {run_.time_s:.1f} s, "
          f"{run_.path_length:.2f} m; outputs in {out}/ (open index.html)")
    return summary


def _write_html(path: Path, summary: dict[str, Any], vlm: str) -> None:
    plan = summary["first_plan"]
    loop = summary["closed_loop"]
    note = ("The planner is the geometric fallback (no VLM)." if vlm == "geometric" else
            f"The planner is Select2Plan with {html.escape(plan['planner'])}.")
    rows = "".join(f"<tr><td>{i + 1}</td><td>{html.escape(str(p['labels']))}</td></tr>"
                   for i, p in enumerate(loop["plans"]))
    path.write_text(f"""<!doctype html><html><head><meta charset="utf-8">
<title>select2plan demo</title>
<style>body{{font-family:sans-serif;max-width:1300px;margin:2em auto}}img{{max-width:100%}}
td{{padding:2px 8px;border-bottom:1px solid #ddd}}</style></head><body>
<h1>select2plan demo</h1><p>{note} Memory: {summary['memory']['records']} synthetic
experiences, embedded with {html.escape(summary['memory']['embedder'])}.</p>
<h2>Live frame and first plan</h2><img src="live_annotated.png">
<p>Labels {html.escape(str(plan['labels']))}; dangerous {html.escape(str(plan['dangerous']))};
{html.escape(plan['explanation'])} {html.escape(plan['error'] or '')}</p>
<h2>Retrieved experiences (MMR)</h2><img src="retrieved.png">
<h2>Closed loop</h2><p>{html.escape(loop['stop_reason'])}: {len(loop['plans'])} plans,
{loop['time_s']} s, {loop['path_length']} m.</p><img src="run.png">
<table><tr><th>plan</th><th>labels</th></tr>{rows}</table>
<p>Prompts and answers: <a href="transcript.json">transcript.json</a>; everything:
<a href="run.json">run.json</a>.</p></body></html>""")
