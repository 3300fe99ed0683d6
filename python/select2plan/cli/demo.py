"""`select2plan demo` and `select2plan retrieval-demo`.

``demo``: the whole third-person pipeline on a synthetic CCTV room. A small experiential memory
is built from synthetic episodes in other rooms (their ground truth as the recorded answers;
embedded with the classical descriptor, the offline fallback, unless ``--embedder`` says
otherwise), or ``--memory`` names an existing one (a folder or a Qdrant collection); a new room
is rendered, the planner plans on the live frame, and the robot tracks the plan in closed loop,
re-planning after a couple of points. With no VLM configured the planner is the geometric
fallback (a non-VLM baseline), and the first line on stderr says so. The summary is the one
JSON document on stdout.

``retrieval-demo``: retrieval only, plain top-k vs exact MMR on a synthetic memory of
embeddings (:mod:`select2plan.cli._retrieval_demo`).
"""

from __future__ import annotations

import argparse
import html
import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from select2plan.cli._common import (
    add_cache_options,
    add_closed_loop_options,
    add_embedder_option,
    add_memory_option,
    add_output_option,
    add_retrieval_options,
    add_seed_option,
    add_vlm_options,
    emit,
    note_embedder,
    positive_int,
    progress,
    retrieval_config,
    say,
    vlm_config,
)
from select2plan.config import (
    DEMO_MAX_PLANS,
    OFFLINE_EMBEDDER,
    ClosedLoopConfig,
    RetrievalConfig,
    VLMConfig,
)

if TYPE_CHECKING:
    from select2plan.keypoints import Keypoints
    from select2plan.planners.base import Plan, TPVInput, TPVPlannerProtocol

N_STAGES = 5


def _stage(i: int, text: str) -> None:
    """One line per stage of the demo, on stderr."""
    say(f"[{i}/{N_STAGES}] {text}")


class _Recording:
    """A TPV planner that keeps every plan of the wrapped one and reports each on stderr."""

    def __init__(self, inner: TPVPlannerProtocol) -> None:
        self.inner = inner
        self.name = inner.name
        self.plans: list[Plan] = []

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        p = self.inner.plan(inp, keypoints=keypoints)
        self.plans.append(p)
        say(f"  plan {len(self.plans)}: {p.labels or p.error}")
        return p


#: The demo's default seed: a room where the geometric fallback reaches the goal (it does on 7 of
#: seeds 0-9; on seed 0 it stops short).
DEMO_SEED = 1


def run(out: Path, *, vlm: VLMConfig | None = None, retrieval: RetrievalConfig | None = None,
        loop: ClosedLoopConfig | None = None, seed: int = DEMO_SEED) -> dict[str, Any]:
    """Runs the demo and writes its outputs to ``out``; returns the summary (also written to
    ``out/run.json``)."""
    from select2plan._deps import cv2_module
    from select2plan.annotate import annotate_tpv
    from select2plan.datasets.tpv import write_tpv_dataset
    from select2plan.embedders import get_embedder
    from select2plan.envs import draw_closed_loop, generate_frames, generate_scene, run_closed_loop
    from select2plan.factory import make_retriever, make_tpv_planner
    from select2plan.memory import ExperientialMemory, contact_sheet, importers
    from select2plan.planners.base import TPVInput

    cv2 = cv2_module()
    vlm = vlm or VLMConfig()
    retrieval = retrieval or RetrievalConfig()
    loop = loop or ClosedLoopConfig(max_plans=DEMO_MAX_PLANS)
    if vlm.kind == "geometric":
        say("select2plan demo: no VLM configured, so the planner is the GEOMETRIC FALLBACK "
            "(a non-VLM baseline: the safe keypoint chain of least length + geodesic "
            "cost-to-go to the goal); pass --vlm gemini or --vlm openai to plan with a VLM.")
    else:
        say(f"select2plan demo: Select2Plan with the {vlm.kind} model {vlm.model_id}"
            + (f" at {vlm.base_url}" if vlm.base_url else ""))
    out.mkdir(parents=True, exist_ok=True)

    if retrieval.memory:
        _stage(1, "experiences: none generated (--memory names an existing memory)")
        _stage(2, f"memory: {retrieval.memory}")
    else:
        # 1. experiences: synthetic episodes in two other rooms, ground truth as answers
        _stage(1, "experiences: synthetic episodes in other rooms")
        exp_dir = out / "experiences"
        if exp_dir.exists():
            shutil.rmtree(exp_dir)
        write_tpv_dataset(exp_dir, generate_frames(6, seed + 1000, rooms=2, cameras=1))
        # 2. the memory, embedded with --embedder (default: the offline fallback: the demo
        # runs without downloads; note_embedder below says so)
        spec = retrieval.embedder or OFFLINE_EMBEDDER
        _stage(2, f"memory: embedding experiences ({spec})")
        embedder = get_embedder(spec)
        mem_dir = out / "memory"
        if mem_dir.exists():
            shutil.rmtree(mem_dir)
        with ExperientialMemory.create(mem_dir, embedder, spec=spec) as mem:
            importers.build_memory(mem, importers.records_from_tpv_dataset(exp_dir), embedder,
                                   progress=progress("demo memory"))
        retrieval = RetrievalConfig(memory=str(mem_dir), embedder=spec, k=retrieval.k,
                                    lambda_=retrieval.lambda_, scenario=retrieval.scenario,
                                    leave_episode_out=retrieval.leave_episode_out,
                                    allow_empty=retrieval.allow_empty)
    retriever = make_retriever(retrieval)
    assert retriever is not None
    try:
        note_embedder(retriever.embedder)
        planner = make_tpv_planner(vlm, retriever, horizon=loop.horizon,
                                   scenario=retrieval.scenario, fail_fast=True,
                                   leave_episode_out=retrieval.leave_episode_out,
                                   allow_empty=retrieval.allow_empty)

        # 3. the live room and frame, and the first plan
        _stage(3, "live frame: a new room; planning")
        # the sampled start/goal (of the first four) with the longest ground-truth path
        redraws: list[dict[str, Any]] = []
        frame = max(generate_frames(4, seed, rooms=1, cameras=1, redraws=redraws),
                    key=lambda f: f.ground_truth.path_length if f.ground_truth else 0.0)
        scene = generate_scene(seed, 0, 0, variant=max(
            (int(r["variant"]) for r in redraws if "variant" in r), default=0))
        assert frame.goal is not None and frame.keypoints is not None
        goal = (frame.goal.x, frame.goal.y, frame.goal.radius)
        inp = TPVInput(image=frame.image, robot_xy=(frame.robot.x, frame.robot.y), goal=goal,
                       floor_mask=frame.floor_mask, room=frame.room,
                       floor_homography=frame.image_to_floor,
                       camera_model=frame.camera_model)
        first: Plan = planner.plan(inp, keypoints=frame.keypoints)
        ann = annotate_tpv(frame.image, frame.keypoints, goal=goal).image.copy()
        if first.labels:
            cv2.polylines(ann, [np.round(first.pixel_path).astype(np.int32)], False,
                          (60, 200, 60), 2, cv2.LINE_AA)
        cv2.imwrite(str(out / "live_annotated.png"), ann)
        picks = retriever.sample(frame.image, scenario=retrieval.scenario, query=None)
        cv2.imwrite(str(out / "retrieved.png"), contact_sheet(frame.image, retriever, picks))

        # 4. closed loop with re-planning
        _stage(4, f"closed loop: tracking, re-planning after {loop.replan_after} points")
        recorder = _Recording(planner)
        run_ = run_closed_loop(scene, frame.robot.floor, (frame.goal.floor_x, frame.goal.floor_y),
                               recorder, replan_after=loop.replan_after, dt=loop.dt,
                               max_plans=loop.max_plans, params=frame.keypoint_params,
                               tracker=loop.gains.as_kwargs() or None)
        if run_.plans:
            cv2.imwrite(str(out / "run.png"), draw_closed_loop(scene, run_))

        # 5. the record: transcripts, JSON, HTML
        _stage(5, "writing the transcript, run.json and index.html")
        plans = recorder.plans
        transcripts: Any = [p.transcript for p in [first, *plans] if p.transcript is not None]
        if not transcripts:
            from select2plan.planners.base import no_vlm_transcript

            transcripts = no_vlm_transcript(first.planner)
        (out / "transcript.json").write_text(json.dumps(transcripts, indent=1))
        usage = first.usage.__class__()
        for p in [first, *plans]:
            usage = usage + p.usage
        summary: dict[str, Any] = {
            "planner": first.planner, "seed": seed, "reached": run_.reached,
            "collided": run_.collided, "first_plan": first.to_json(),
            "closed_loop": {k_: v for k_, v in run_.to_json().items() if k_ != "poses"},
            "usage": usage.to_json(),
            "memory": {"records": len(retriever), "embedder": retriever.embedder.id,
                       "location": retriever.describe()},
            "outputs": ["live_annotated.png", "retrieved.png", "run.png", "transcript.json",
                        "run.json", "index.html"]}
        (out / "run.json").write_text(json.dumps(summary, indent=1))
        _write_html(out / "index.html", summary, vlm.kind)
        status = ("reached the goal" if run_.reached else
                  "collided" if run_.collided else run_.stop_reason)
        say(f"closed loop: {status} after {len(run_.plans)} plans, {run_.time_s:.1f} s, "
            f"{run_.path_length:.2f} m; outputs in {out}/ (open index.html)")
    finally:
        retriever.close()
    return summary


def _write_html(path: Path, summary: dict[str, Any], vlm: str) -> None:
    """The demo's page: the live frame and plan, the retrieved experiences, the closed loop."""
    plan = summary["first_plan"]
    loop = summary["closed_loop"]
    note = ("The planner is the geometric fallback (no VLM)." if vlm == "geometric" else
            f"The planner is Select2Plan with {html.escape(plan['planner'])}.")
    verdict = ("The robot reached the goal." if loop["reached"] else
               "The robot collided." if loop["collided"] else
               "The robot did NOT reach the goal.")
    rows = "".join(f"<tr><td>{i + 1}</td><td>{html.escape(str(p['labels']))}</td></tr>"
                   for i, p in enumerate(loop["plans"]))
    path.write_text(f"""<!doctype html><html><head><meta charset="utf-8">
<title>select2plan demo</title>
<style>body{{font-family:sans-serif;max-width:1300px;margin:2em auto}}img{{max-width:100%}}
td{{padding:2px 8px;border-bottom:1px solid #ddd}}</style></head><body>
<h1>select2plan demo</h1><p>{note} Memory: {summary['memory']['records']}
experiences, embedded with {html.escape(summary['memory']['embedder'])}.</p>
<h2>Live frame and first plan</h2><img src="live_annotated.png">
<p>Labels {html.escape(str(plan['labels']))}; dangerous {html.escape(str(plan['dangerous']))};
{html.escape(plan['explanation'])} {html.escape(plan['error'] or '')}</p>
<h2>Retrieved experiences (MMR)</h2><img src="retrieved.png">
<h2>Closed loop</h2><p><b>{verdict}</b> ({html.escape(loop['stop_reason'])}):
{len(loop['plans'])} plans, {loop['time_s']} s, {loop['path_length']} m driven,
{loop['goal_distance']} m from the goal at the end.</p><img src="run.png">
<table><tr><th>plan</th><th>labels</th></tr>{rows}</table>
<p>Prompts and answers: <a href="transcript.json">transcript.json</a>; everything:
<a href="run.json">run.json</a>.</p></body></html>""")


def demo(args: argparse.Namespace) -> int:
    """`select2plan demo`: exits 1 when the first plan (on the live frame) failed."""
    loop = ClosedLoopConfig(replan_after=args.replan_after, horizon=args.horizon,
                            max_plans=args.max_plans)
    summary = run(Path(args.out), vlm=vlm_config(args), retrieval=retrieval_config(args),
                  loop=loop, seed=args.seed)
    emit(summary)
    return 0 if summary["first_plan"]["labels"] and not summary["first_plan"]["error"] else 1


def retrieval_demo(args: argparse.Namespace) -> int:
    """`select2plan retrieval-demo`."""
    from select2plan.cli import _retrieval_demo

    emit(_retrieval_demo.run(Path(args.out), n=args.frames, dim=args.dim, k=args.k,
                             lambda_=args.lambda_, seed=args.seed))
    return 0


def add_parsers(sub: Any) -> None:
    """The `demo` and `retrieval-demo` commands."""
    d = sub.add_parser("demo", help="the whole TPV pipeline on a synthetic CCTV room: memory, "
                       "retrieval, planning, closed loop, pictures and an HTML page; exits 1 "
                       "when the first plan failed")
    add_output_option(d, "demo-out")
    add_vlm_options(d)
    add_memory_option(d, help="plan from this existing memory instead of building one")
    add_embedder_option(d, building=True, default_note=(
        f"embedder of the demo's memory (default: {OFFLINE_EMBEDDER}, the offline fallback, so "
        "the demo needs no download; swin: the paper's, needs the swin extra)"))
    add_retrieval_options(d, memory=False, embedder=False)
    add_closed_loop_options(d)
    d.add_argument("--max-plans", type=positive_int, default=DEMO_MAX_PLANS,
                   help=f"stop the closed loop after this many plans (default: "
                   f"{DEMO_MAX_PLANS})")
    add_seed_option(d, "seed of the synthetic rooms", default=DEMO_SEED)
    add_cache_options(d)
    d.set_defaults(func=demo)

    rd = sub.add_parser("retrieval-demo", help="retrieval only: plain top-k vs exact MMR on a "
                        "synthetic memory of embeddings, with timings and a picture")
    add_output_option(rd, "retrieval-demo-out")
    rd.add_argument("--frames", type=positive_int, default=200_000,
                    help="memory size (default: 200000)")
    rd.add_argument("--dim", type=positive_int, default=768,
                    help="embedding dimension (default: 768)")
    add_retrieval_options(rd, memory=False, embedder=False, scenario=False)
    add_seed_option(rd)
    rd.set_defaults(func=retrieval_demo)
