"""The `select2plan` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path


def _retrieval_demo(args: argparse.Namespace) -> int:
    from select2plan import _retrieval_demo

    _retrieval_demo.run(Path(args.out), n=args.frames, dim=args.dim, k=args.k,
                        lambda_=args.lambda_, seed=args.seed)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from select2plan import _demo

    _demo.run(Path(args.out), vlm=args.vlm, model=args.model, base_url=args.base_url,
              seed=args.seed, k=args.k, lambda_=args.lambda_, replan_after=args.replan_after,
              max_plans=args.max_plans, cache=args.cache, cache_mode=args.cache_mode,
              embedder=args.embedder)
    return 0


def _parse_floats(text: str, n: tuple[int, ...], what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{what}: expected {' or '.join(map(str, n))} comma-separated numbers, "
                         f"got {text!r}") from None
    if len(vals) not in n:
        raise ValueError(f"{what}: expected {' or '.join(map(str, n))} comma-separated numbers, "
                         f"got {text!r}")
    return vals


def _plan_tpv(args: argparse.Namespace) -> int:
    import cv2

    from select2plan._demo import make_planner
    from select2plan.perception import ArucoLocator, detect_red_goal, floor_mask_from_file
    from select2plan.planners import TPVInput

    image = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{args.image}: cannot read the image (missing, or not an image)")
    mask = floor_mask_from_file(args.floor_mask, shape=image.shape[:2])
    if args.robot:
        rx, ry = _parse_floats(args.robot, (2,), "--robot")
    else:
        pose = ArucoLocator().locate(image)
        rx, ry = pose.x, pose.y
    if args.goal:
        g = _parse_floats(args.goal, (2, 3), "--goal")
        goal = (g[0], g[1], g[2] if len(g) == 3 else 10.0)
    else:
        goal = detect_red_goal(image)
    sampler = None
    memory = None
    if args.memory:
        from select2plan.embedders import get_embedder
        from select2plan.memory import ExperientialMemory, Sampler

        memory = ExperientialMemory.open(args.memory)
        spec = memory.embedder_spec
        if not spec:
            raise ValueError(f"{args.memory}: records no embedder spec")
        sampler = Sampler(memory, get_embedder(spec), k=args.k, lambda_=args.lambda_)
    if args.vlm == "geometric":
        print("planner: the geometric fallback (no VLM, a non-VLM baseline)", file=sys.stderr)
    planner = make_planner(args.vlm, model=args.model, base_url=args.base_url, sampler=sampler,
                           horizon=args.horizon, cache=args.cache, cache_mode=args.cache_mode)
    if args.vlm != "geometric":
        planner.scenario = args.scenario
    plan = planner.plan(TPVInput(image=image, robot_xy=(rx, ry), goal=goal, floor_mask=mask,
                                 room=args.room))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from select2plan.annotate import annotate_tpv

    ann = annotate_tpv(image, plan.keypoints, goal=goal).image.copy()
    if plan.labels:
        import numpy as np

        cv2.polylines(ann, [np.round(plan.pixel_path).astype(np.int32)], False, (60, 200, 60),
                      2, cv2.LINE_AA)
    cv2.imwrite(str(out / "annotated.png"), ann)
    if plan.transcript is not None:
        (out / "transcript.json").write_text(json.dumps(plan.transcript, indent=1))
    print(json.dumps(plan.to_json(), indent=1))
    if memory is not None:
        memory.close()
    return 0 if plan.ok else 1


def _unit_interval(text: str) -> float:
    """argparse type: a float in [0, 1]."""
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """argparse type: an int in [lo, hi] (no upper bound when hi is None)."""

    def parse(text: str) -> int:
        value = int(text)
        if value < lo or (hi is not None and value > hi):
            span = f"at least {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return value

    return parse


_positive_int = _int_in(1)
_nonnegative_int = _int_in(0)
_image_side = _int_in(96, 4096)


def _progress(done: int, total: int, label: str) -> None:
    """A one-line progress bar on stderr (redrawn in place)."""
    width = 30
    filled = width * done // max(total, 1)
    end = "\n" if done >= total else ""
    print(f"\r{label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}", end=end,
          file=sys.stderr, flush=True)


def _synth_tpv(args: argparse.Namespace) -> int:
    import time

    from select2plan.envs import tpv_dataset, tpv_synth

    total = args.rooms * args.cameras * args.frames
    scenes = tpv_synth.generate_scenes(args.seed, args.rooms, args.cameras, width=args.width,
                                       height=args.height)
    meta = {"generator": {"command": "select2plan synth tpv", "seed": args.seed,
                          "rooms": args.rooms, "cameras": args.cameras,
                          "frames_per_camera": args.frames, "width": args.width,
                          "height": args.height, "blocked_fraction": args.blocked_fraction},
            "scenes": [sc.describe() for sc in scenes]}
    start = time.perf_counter()
    blocked, lengths = 0, []
    with tpv_dataset.TPVDatasetWriter(args.out, overwrite=args.overwrite, meta=meta) as writer:
        _progress(0, total, "synth tpv")
        frames = tpv_synth.generate_frames(args.frames, args.seed, rooms=args.rooms,
                                           cameras=args.cameras, width=args.width,
                                           height=args.height,
                                           blocked_fraction=args.blocked_fraction)
        for i, frame in enumerate(frames, start=1):
            writer.add_frame(frame)
            gt = frame.ground_truth
            assert gt is not None
            blocked += gt.blocked
            lengths.append(len(gt.labels))
            _progress(i, total, "synth tpv")
    print(f"wrote {total} frames ({args.rooms} rooms x {args.cameras} cameras x {args.frames} "
          f"frames) to {args.out} in {time.perf_counter() - start:.1f} s: {blocked} with an "
          f"obstacle between robot and goal, mean ground-truth length "
          f"{sum(lengths) / len(lengths):.1f} labels")
    return 0


def _sim_tpv(args: argparse.Namespace) -> int:
    import cv2

    from select2plan.envs import (
        draw_closed_loop,
        generate_frames,
        generate_scene,
        oracle_planner,
        run_closed_loop,
    )

    frame = list(generate_frames(args.frame + 1, args.seed, rooms=1, cameras=1))[-1]
    scene = generate_scene(args.seed, 0, 0)
    print("closed loop with the synthetic world's ground-truth planner (an oracle, no VLM)")
    run = run_closed_loop(scene, frame.robot.floor, (frame.goal.floor_x, frame.goal.floor_y),
                          oracle_planner(args.horizon), replan_after=args.replan_after,
                          dt=args.dt)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "run.png"), draw_closed_loop(scene, run))
    (out / "run.json").write_text(json.dumps(run.to_json(), indent=1))
    status = "reached the goal" if run.reached else run.stop_reason
    print(f"{status}: {len(run.plans)} plans, {run.time_s:.1f} s, {run.path_length:.2f} m, "
          f"{run.goal_distance:.2f} m from the goal; wrote {out / 'run.png'}, "
          f"{out / 'run.json'}")
    return 0


def _memory_build(args: argparse.Namespace) -> int:
    from select2plan.embedders import get_embedder
    from select2plan.memory import ExperientialMemory, importers

    sources = [a for a in ("from_dataset", "from_episodes", "from_video", "from_human")
               if getattr(args, a)]
    if len(sources) != 1:
        raise ValueError("memory build: give exactly one of --from-dataset, --from-episodes, "
                         "--from-video, --from-human")
    if args.embedder.split(":")[0] == "classical":
        print("embedder: the classical descriptor (offline fallback, not Swin)", file=sys.stderr)
    embedder = get_embedder(args.embedder)
    total = None
    if args.from_dataset:
        from select2plan.envs.tpv_dataset import load_tpv_dataset

        total = len(load_tpv_dataset(args.from_dataset))
        records = importers.records_from_tpv_dataset(args.from_dataset, crop=args.crop)
    elif args.from_episodes:
        records = importers.records_from_episodes(args.from_episodes)
    elif args.from_video:
        records = importers.records_from_video(
            args.from_video, every=args.every, labels=args.labels, setting=args.setting,
            room=args.room, camera=args.camera, source=args.source)
    else:
        if not (args.track and args.floor_mask):
            raise ValueError("--from-human: needs --track CSV and --floor-mask FILE")
        records = importers.records_from_human_traversal(
            args.from_human, args.track, args.floor_mask, every=args.every, room=args.room,
            camera=args.camera)
    with ExperientialMemory.open_or_create(args.out, embedder, spec=args.embedder) as mem:
        report = importers.build_memory(mem, records, embedder, batch_size=args.batch_size,
                                        progress=importers.stderr_progress("memory build"),
                                        total=total)
        print(json.dumps({**report.to_json(), "records": len(mem), "memory": str(args.out)}))
    return 0


def _memory_info(args: argparse.Namespace) -> int:
    from select2plan.memory import ExperientialMemory

    with ExperientialMemory.open(args.memory) as mem:
        print(json.dumps(mem.info(), indent=1))
    return 0


def _memory_query(args: argparse.Namespace) -> int:
    import cv2

    from select2plan.embedders import get_embedder
    from select2plan.memory import ExperientialMemory, QueryContext, Sampler, contact_sheet
    from select2plan.memory.importers import retrieved_json

    image = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{args.image}: cannot read the image (missing, or not an image)")
    with ExperientialMemory.open(args.memory) as mem:
        spec = args.embedder or mem.embedder_spec
        if not spec:
            raise ValueError(f"{args.memory}: records no embedder spec; pass --embedder")
        sampler = Sampler(mem, get_embedder(spec), k=args.k, lambda_=args.lambda_)
        q = QueryContext(uid=args.uid, room=args.room, episode=args.episode)
        picks = sampler.sample(image, scenario=args.scenario, query=q)
        print(json.dumps({"memory": str(args.memory), "scenario": args.scenario, "k": args.k,
                          "lambda": args.lambda_,
                          "picks": [retrieved_json(p.record, p.score) for p in picks]},
                         indent=1))
        out = Path(args.sheet)
        out.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(out), contact_sheet(image, mem, picks)):
            raise ValueError(f"--sheet: could not write {out} (use a .png or .jpg name)")
        print(f"contact sheet: {out}", file=sys.stderr)
    return 0


def _memory_export_qdrant(args: argparse.Namespace) -> int:
    from select2plan.memory import ExperientialMemory
    from select2plan.memory.importers import stderr_progress
    from select2plan.memory.qdrant import export_to_qdrant

    if (args.url is None) == (args.path is None):
        raise ValueError("memory export-qdrant: give exactly one of --url and --path")
    with ExperientialMemory.open(args.memory) as mem:
        n = export_to_qdrant(mem, args.url or args.path, args.collection,
                             progress=stderr_progress("export-qdrant"))
    print(json.dumps({"exported": n, "collection": args.collection,
                      "target": args.url or args.path}))
    return 0


def _eval_tpv(args: argparse.Namespace) -> int:
    from select2plan._demo import make_planner
    from select2plan.eval.tpv import EvalConfig, TPVEvaluation, dataset_hash
    from select2plan.memory.importers import stderr_progress

    ds_dir = Path(args.dataset)
    memory = sampler = None
    if args.vlm != "geometric" and args.scenario != "zero-shot" and not args.memory:
        raise ValueError("--memory: needed for in-context examples (or use --scenario zero-shot)")
    prompt_hash = None
    if args.vlm != "geometric":
        from select2plan.prompts import PromptTemplates

        prompt_hash = PromptTemplates.load().digest()
    if args.memory:
        from select2plan.embedders import get_embedder
        from select2plan.memory import ExperientialMemory, Sampler

        memory = ExperientialMemory.open(args.memory)
        if not memory.embedder_spec:
            raise ValueError(f"{args.memory}: records no embedder spec")
        sampler = Sampler(memory, get_embedder(memory.embedder_spec), k=args.k,
                          lambda_=args.lambda_)
    if args.vlm == "geometric":
        print("planner: the geometric fallback (no VLM, a non-VLM baseline); the scenario "
              "does not change its answers", file=sys.stderr)
    cfg = EvalConfig(dataset=str(ds_dir), dataset_hash=dataset_hash(ds_dir),
                     scenario=args.scenario, runs=args.runs,
                     planner="geometric-fallback" if args.vlm == "geometric" else args.vlm,
                     model=None if args.vlm == "geometric" else (args.model or
                                                                 "gemini-2.5-flash"),
                     memory=args.memory, memory_hash=memory.content_hash() if memory else None,
                     k=args.k, lambda_=args.lambda_, horizon=args.horizon,
                     cross_radius=args.cross_radius, prompt_hash=prompt_hash, limit=args.limit,
                     gt_labels=None if args.gt_labels == 0 else (args.gt_labels or args.horizon))

    def planner_for(run: int):
        cache = str(Path(args.cache) / f"run{run}") if args.cache else None
        p = make_planner(args.vlm, model=args.model, base_url=args.base_url, sampler=sampler,
                         horizon=args.horizon, cache=cache, cache_mode=args.cache_mode)
        if args.vlm != "geometric":
            p.scenario = args.scenario
        return p

    ev = TPVEvaluation(ds_dir, args.out, cfg, planner_for, concurrency=args.concurrency,
                       progress=stderr_progress("eval tpv"), on_bad_record=args.on_bad_record)
    for e in ev.dataset.skipped:
        print(f"skipped: {e}", file=sys.stderr)
    summary = ev.run()
    print(json.dumps(summary, indent=1))
    if memory is not None:
        memory.close()
    return 0


def _eval_fpv(args: argparse.Namespace) -> int:
    from select2plan.annotate.fpv import CommandSet
    from select2plan.envs.fpv_base import SCENE_TYPES, TEST_OBJECTS, TRAIN_OBJECTS
    from select2plan.eval.fpv import FPVEvaluation
    from select2plan.memory.importers import stderr_progress
    from select2plan.planners.fpv import FPVPlanner, OracleFPVPlanner

    types = [t.strip() for t in args.scene_types.split(",") if t.strip()]
    bad = [t for t in types if t not in SCENE_TYPES]
    if bad or not types:
        raise ValueError(f"--scene-types: {bad or types} not in {', '.join(SCENE_TYPES)}")
    commands = (CommandSet.from_json(json.loads(Path(args.commands).read_text()))
                if args.commands else CommandSet.default())
    if args.env == "offline":
        from select2plan.envs.fpv_offline import OfflineFPVEnv

        env = OfflineFPVEnv(seed=args.seed)
    else:
        from select2plan.envs.ai2thor_env import AI2ThorEnv

        env = AI2ThorEnv()
    objects = TRAIN_OBJECTS if args.objects == "known" else TEST_OBJECTS
    episodes = env.episodes(scene_types=types, objects=objects, scenes=args.scenes,
                            n=args.episodes, seed=args.seed)
    if args.vlm == "oracle":
        print("planner: the ORACLE (follows the environment's privileged shortest path; a "
              "non-VLM reference, not Select2Plan)", file=sys.stderr)
        planner = OracleFPVPlanner(env, commands)
    else:
        from select2plan.vlm import make_client

        sampler = None
        if args.memory:
            from select2plan.embedders import get_embedder
            from select2plan.memory import ExperientialMemory, Sampler

            memory = ExperientialMemory.open(args.memory)
            sampler = Sampler(memory, get_embedder(memory.embedder_spec or "classical"),
                              k=args.k)
        kw = {}
        if args.cache:
            from select2plan.vlm import ResponseCache

            kw["cache"] = ResponseCache(args.cache)
        planner = FPVPlanner(make_client(args.vlm, args.model or "gemini-2.5-flash",
                                         base_url=args.base_url, **kw), commands, sampler)
    config = {"env": args.env, "planner": "oracle" if args.vlm == "oracle" else args.vlm,
              "model": None if args.vlm == "oracle" else (args.model or "gemini-2.5-flash"),
              "objects": args.objects, "scenes": args.scenes, "scene_types": types,
              "episodes_requested": args.episodes, "seed": args.seed,
              "commands": commands.to_json(), "memory": args.memory}
    ev = FPVEvaluation(env, planner, commands, episodes, args.out, config,
                       max_steps=args.max_steps, progress=stderr_progress("eval fpv"))
    summary = ev.run()
    env.close()
    print(json.dumps(summary, indent=1))
    return 0


def _record_fpv(args: argparse.Namespace) -> int:
    from select2plan._record_fpv import main_record

    return main_record(args)


def _eval_compare(args: argparse.Namespace) -> int:
    from select2plan.eval.tpv import compare, compare_html

    kinds = set()
    for d in args.runs:
        f = Path(d) / "summary.json"
        if not f.is_file():
            raise ValueError(f"{d}: has no summary.json (is it an evaluation folder?)")
        kinds.add("fpv" if "sr" in json.loads(f.read_text()) else "tpv")
    if kinds == {"fpv"}:
        from select2plan.eval.fpv import fpv_table

        print(fpv_table(args.runs))
        return 0
    if len(kinds) > 1:
        raise ValueError("eval compare: give TPV runs or FPV runs, not both")
    print(compare(args.runs))
    if args.html:
        compare_html(args.runs, args.html)
        print(f"wrote {args.html}", file=sys.stderr)
    return 0


def _positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = float(text)
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    p = argparse.ArgumentParser(prog="select2plan", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="the whole TPV pipeline on a synthetic CCTV room: memory, "
                       "retrieval, planning, closed loop, pictures and an HTML page")
    d.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    d.add_argument("--vlm", choices=["geometric", "gemini", "openai"], default="geometric",
                   help="planner: geometric (the non-VLM fallback, default), gemini "
                   "(GEMINI_API_KEY), openai (any OpenAI-compatible server)")
    d.add_argument("--model", help="VLM model id (gemini default: gemini-2.5-flash)")
    d.add_argument("--base-url", help="VLM server URL (e.g. http://localhost:8000/v1)")
    d.add_argument("--k", type=_positive_int, default=6, help="in-context examples (default 6)")
    d.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5,
                   help="MMR relevance weight in [0, 1] (default: 0.5)")
    d.add_argument("--replan-after", type=_positive_int, default=2)
    d.add_argument("--max-plans", type=_positive_int, default=12,
                   help="stop the closed loop after this many plans (default: 12)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--embedder", default="classical",
                   help="memory embedder: classical (the offline fallback, default), swin, "
                   "swin:<dir>")
    d.add_argument("--cache", help="VLM response cache folder (replays a run offline)")
    d.add_argument("--cache-mode", choices=["readwrite", "read", "off"], default="readwrite",
                   help="read: replay only, never call the VLM (default: readwrite)")
    d.set_defaults(func=_demo)

    rd = sub.add_parser("retrieval-demo", help="retrieval only: plain top-k vs exact MMR on a "
                        "synthetic memory of embeddings, with timings and a picture")
    rd.add_argument("--out", default="retrieval-demo-out",
                    help="output folder (default: retrieval-demo-out)")
    rd.add_argument("--frames", type=_positive_int, default=200_000,
                    help="memory size (default: 200000)")
    rd.add_argument("--dim", type=_positive_int, default=768,
                    help="embedding dimension (default: 768)")
    rd.add_argument("--k", type=_positive_int, default=10,
                    help="examples to pick (default: 10, as the paper)")
    rd.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5,
                    help="MMR relevance weight in [0, 1] (default: 0.5)")
    rd.add_argument("--seed", type=int, default=0)
    rd.set_defaults(func=_retrieval_demo)

    ev = sub.add_parser("eval", help="evaluate planners (TPV: Trajectory Score, dangerous "
                        "count)")
    esub = ev.add_subparsers(dest="eval_command", required=True)
    et = esub.add_parser("tpv", help="plan every frame of a TPV dataset and score it "
                         "(resumable; writes manifest, frames.csv, summary.json, report.html)")
    et.add_argument("dataset")
    et.add_argument("--memory", help="experiential memory (built from this or another dataset)")
    et.add_argument("--scenario", choices=["A", "D", "H", "O", "zero-shot", "all"],
                    default="A")
    et.add_argument("--runs", type=_positive_int, default=3, help="repetitions (default: 3)")
    et.add_argument("--vlm", choices=["geometric", "gemini", "openai"], default="geometric")
    et.add_argument("--model")
    et.add_argument("--base-url")
    et.add_argument("--k", type=_positive_int, default=10)
    et.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5)
    et.add_argument("--horizon", type=_positive_int, default=4)
    et.add_argument("--cross-radius", type=_positive_float, default=10.0,
                    help="a path within this many pixels of a dangerous keypoint crosses it")
    et.add_argument("--concurrency", type=_positive_int, default=4,
                    help="frames planned at once (VLM calls in flight)")
    et.add_argument("--limit", type=_positive_int, help="only the first N frames")
    et.add_argument("--gt-labels", type=_nonnegative_int, default=None,
                    help="score against the first N ground-truth labels (default: --horizon, "
                    "since planners answer a few points ahead; 0: the whole chain)")
    et.add_argument("--on-bad-record", choices=["skip", "refuse"], default="skip")
    et.add_argument("--cache", help="VLM response cache folder (one sub-folder per run)")
    et.add_argument("--cache-mode", choices=["readwrite", "read", "off"], default="readwrite")
    et.add_argument("--out", required=True, help="the run folder (re-run to resume)")
    et.set_defaults(func=_eval_tpv)
    ef = esub.add_parser("fpv", help="ObjectNav episodes (offline environment or AI2-THOR): "
                         "SR and SPL, resumable; writes manifest, episodes.csv, summary.json, "
                         "report.html")
    ef.add_argument("--env", choices=["offline", "ai2thor"], default="offline")
    ef.add_argument("--episodes", type=_positive_int, default=20)
    ef.add_argument("--seed", type=int, default=0)
    ef.add_argument("--scene-types", default="kitchen,living_room,bedroom,bathroom")
    ef.add_argument("--objects", choices=["known", "novel"], default="novel",
                    help="training (known) or test (novel) object types (the paper's split)")
    ef.add_argument("--scenes", choices=["known", "novel"], default="novel")
    ef.add_argument("--vlm", choices=["oracle", "gemini", "openai"], default="oracle",
                    help="oracle: the privileged shortest-path reference (no VLM)")
    ef.add_argument("--model")
    ef.add_argument("--base-url")
    ef.add_argument("--memory", help="experiential memory of FPV episodes")
    ef.add_argument("--k", type=_positive_int, default=10)
    ef.add_argument("--commands", help="CommandSet JSON (command -> actions)")
    ef.add_argument("--max-steps", type=_positive_int, default=25)
    ef.add_argument("--cache", help="VLM response cache folder")
    ef.add_argument("--out", required=True)
    ef.set_defaults(func=_eval_fpv)
    ec = esub.add_parser("compare", help="a table of several evaluation runs, like the paper's")
    ec.add_argument("runs", nargs="+")
    ec.add_argument("--html", help="also write a bar chart of TS per scenario to this file")
    ec.set_defaults(func=_eval_compare)

    rc = sub.add_parser("record", help="record experiences by hand")
    rsub = rc.add_subparsers(dest="record_command", required=True)
    rf = rsub.add_parser("fpv", help="drive the agent by typing command numbers and a reason "
                         "per step; each step is stored in the experiential memory")
    rf.add_argument("--memory", required=True, help="the memory folder (created or extended)")
    rf.add_argument("--env", choices=["offline", "ai2thor"], default="offline")
    rf.add_argument("--scene-type", choices=["kitchen", "living_room", "bedroom", "bathroom"],
                    default="kitchen")
    rf.add_argument("--scenes", choices=["known", "novel"], default="known")
    rf.add_argument("--objects", choices=["known", "novel"], default="known")
    rf.add_argument("--episode", type=_nonnegative_int, default=0,
                    help="which sampled episode (default: 0)")
    rf.add_argument("--seed", type=int, default=0)
    rf.add_argument("--embedder", default="classical",
                    help="classical (the offline fallback, default), swin, swin:<dir>")
    rf.add_argument("--max-steps", type=_positive_int, default=25)
    rf.add_argument("--out", default="record-out", help="where current.png is written")
    rf.set_defaults(func=_record_fpv)

    pl = sub.add_parser("plan", help="plan for one camera frame")
    psub = pl.add_subparsers(dest="plan_command", required=True)
    pt = psub.add_parser("tpv", help="plan a TPV frame: prints the plan as JSON and writes the "
                         "annotated image")
    pt.add_argument("image")
    pt.add_argument("--floor-mask", required=True, help="floor mask image (non-zero = floor)")
    pt.add_argument("--robot", help="x,y pixel of the robot (default: find its ArUco marker)")
    pt.add_argument("--goal", help="x,y[,radius] of the goal (default: detect the red circle)")
    pt.add_argument("--memory", help="experiential memory for in-context examples")
    pt.add_argument("--k", type=_positive_int, default=10)
    pt.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5)
    pt.add_argument("--scenario", choices=["all", "A", "D", "H", "O", "zero-shot"],
                    default="all")
    pt.add_argument("--room", help="the frame's room (scenario D)")
    pt.add_argument("--vlm", choices=["geometric", "gemini", "openai"], default="geometric")
    pt.add_argument("--model")
    pt.add_argument("--base-url")
    pt.add_argument("--horizon", type=_positive_int, default=4)
    pt.add_argument("--out", default="plan-out", help="output folder (default: plan-out)")
    pt.add_argument("--cache", help="VLM response cache folder (replays a run offline)")
    pt.add_argument("--cache-mode", choices=["readwrite", "read", "off"], default="readwrite",
                   help="read: replay only, never call the VLM (default: readwrite)")
    pt.set_defaults(func=_plan_tpv)

    s = sub.add_parser("synth", help="generate synthetic datasets")
    ssub = s.add_subparsers(dest="synth_command", required=True)
    t = ssub.add_parser("tpv", help="synthetic CCTV (TPV) rooms with a robot, a red goal and "
                        "ground-truth keypoint paths, written as a TPV dataset "
                        "(docs/tpv-dataset.md)")
    t.add_argument("--out", required=True, help="output folder (must be empty or absent)")
    t.add_argument("--frames", type=_positive_int, default=10,
                   help="frames per camera (default: 10)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--rooms", type=_positive_int, default=2, help="rooms (default: 2)")
    t.add_argument("--cameras", type=_positive_int, default=2,
                   help="camera placements per room (default: 2)")
    t.add_argument("--width", type=_image_side, default=640,
                   help="image width in pixels (default: 640)")
    t.add_argument("--height", type=_image_side, default=480,
                   help="image height in pixels (default: 480)")
    t.add_argument("--blocked-fraction", type=_unit_interval, default=0.5,
                   help="share of frames with an obstacle between robot and goal "
                   "(default: 0.5)")
    t.add_argument("--overwrite", action="store_true",
                   help="replace a dataset already in --out")
    t.set_defaults(func=_synth_tpv)

    m = sub.add_parser("sim", help="closed-loop simulations")
    msub = m.add_subparsers(dest="sim_command", required=True)
    c = msub.add_parser("tpv", help="track the synthetic world's ground-truth plan in closed "
                        "loop (oracle planner, no VLM) and draw the run")
    c.add_argument("--out", default="sim-out", help="output folder (default: sim-out)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--frame", type=_nonnegative_int, default=0,
                   help="which sampled start/goal (default: 0)")
    c.add_argument("--replan-after", type=_positive_int, default=2,
                   help="re-plan after this many tracked points (default: 2, as the paper)")
    c.add_argument("--horizon", type=_positive_int, default=4,
                   help="labels per plan (default: 4)")
    c.add_argument("--dt", type=_positive_float, default=0.05, help="control period, s")
    c.set_defaults(func=_sim_tpv)

    mem = sub.add_parser("memory", help="experiential memory: build, inspect, query, export")
    msub2 = mem.add_subparsers(dest="memory_command", required=True)
    b = msub2.add_parser("build", help="embed and store experiences (re-running adds only the "
                         "missing records)")
    b.add_argument("--out", required=True, help="the memory folder (created or extended)")
    b.add_argument("--from-dataset", help="a TPV dataset folder (ground truth as answers)")
    b.add_argument("--from-episodes", help="a folder of <episode>/episode.json")
    b.add_argument("--from-video", help="a video clip (frames sampled with OpenCV)")
    b.add_argument("--from-human", help="a video of a person walking (needs --track, "
                   "--floor-mask)")
    b.add_argument("--track", help="t,x,y CSV of the person's floor point (--from-human)")
    b.add_argument("--floor-mask", help="floor mask image (--from-human)")
    b.add_argument("--labels", help="JSON labels of video frames (--from-video)")
    b.add_argument("--every", type=_positive_float, default=1.0,
                   help="sample a video frame every this many seconds (default: 1)")
    b.add_argument("--setting", choices=["tpv", "fpv"], default="tpv")
    b.add_argument("--room", default="")
    b.add_argument("--camera", default="")
    b.add_argument("--source", choices=["robot", "human", "online"], default="online",
                   help="source of video frames (default: online)")
    b.add_argument("--crop", action="store_true", help="store annotated images cropped to "
                   "the labels and goal")
    b.add_argument("--embedder", default="swin",
                   help="swin (default: microsoft/swin-base-patch4-window7-224), "
                   "swin:<dir-or-hub-id>, or classical (the offline fallback, no weights)")
    b.add_argument("--batch-size", type=_positive_int, default=16)
    b.set_defaults(func=_memory_build)
    i = msub2.add_parser("info", help="print a memory's summary as JSON")
    i.add_argument("memory")
    i.set_defaults(func=_memory_info)
    q = msub2.add_parser("query", help="retrieve k examples for an image (MMR) and write a "
                         "contact sheet")
    q.add_argument("memory")
    q.add_argument("image")
    q.add_argument("--k", type=_positive_int, default=10)
    q.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5)
    q.add_argument("--scenario", choices=["all", "A", "D", "H", "O", "zero-shot"],
                   default="all")
    q.add_argument("--room", help="the query's room (scenario D)")
    q.add_argument("--episode", help="the query's episode (scenario A excludes it)")
    q.add_argument("--uid", help="the query's own record, excluded")
    q.add_argument("--embedder", help="override the memory's embedder spec")
    q.add_argument("--sheet", default="query-sheet.png",
                   help="contact sheet PNG (default: query-sheet.png)")
    q.set_defaults(func=_memory_query)
    x = msub2.add_parser("export-qdrant", help="copy a memory (records + vectors) to Qdrant")
    x.add_argument("memory")
    x.add_argument("--url", help="a Qdrant server, e.g. http://localhost:6333")
    x.add_argument("--path", help="a local Qdrant folder (qdrant-client local mode)")
    x.add_argument("--collection", default="select2plan")
    x.set_defaults(func=_memory_export_qdrant)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `select2plan` script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError, ImportError) as e:  # bad input, missing file/model, extra
        print(f"select2plan: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
