"""`select2plan eval`: evaluate planners (TPV: Trajectory Score and dangerous count; FPV: SR and
SPL) into resumable run folders, and compare finished runs."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from select2plan.cli._common import (
    UsageError,
    add_cache_options,
    add_horizon_option,
    add_output_option,
    add_retrieval_options,
    add_seed_option,
    add_vlm_options,
    emit,
    nonnegative_int,
    note_embedder,
    positive_float,
    positive_int,
    progress,
    retrieval_config,
    say,
    vlm_config,
)
from select2plan.config import FPVEvalSettings, TPVEvalSettings

_TPV = TPVEvalSettings()
_FPV = FPVEvalSettings()

GEOMETRIC_NOTE = ("planner: the geometric fallback (no VLM, a non-VLM baseline); the scenario "
                  "does not change its answers")
ORACLE_NOTE = ("planner: the ORACLE (follows the environment's privileged shortest path; a "
               "non-VLM reference, not Select2Plan)")


def _finish(summary: dict[str, Any], strict: bool) -> int:
    """Print the summary and return the evaluation's exit code (1: every row failed, or any
    row with --strict)."""
    from select2plan.eval import exit_status

    if summary.get("warning"):
        say(f"warning: {summary['warning']}")
    elif summary.get("failed_rows"):
        say(f"{summary['failed_rows']} of {summary['rows']} rows failed (first error: "
            f"{summary.get('first_error')})" + ("; --strict makes that exit 1" if not strict
                                                else ""))
    emit(summary)
    return exit_status(summary, strict)


def eval_tpv(args: argparse.Namespace) -> int:
    """Plan every frame of a TPV dataset, score it, write the run folder."""
    from select2plan.eval.tpv import EvalConfig, TPVEvaluation, dataset_hash
    from select2plan.factory import make_retriever, make_tpv_planner

    vlm = vlm_config(args)
    retrieval = retrieval_config(args)
    settings = TPVEvalSettings(runs=args.runs, horizon=args.horizon,
                               cross_radius=args.cross_radius, concurrency=args.concurrency,
                               limit=args.limit, gt_labels=args.gt_labels,
                               on_bad_record=args.on_bad_record, strict=args.strict)
    ds_dir = Path(args.dataset)
    if not ds_dir.is_dir():
        raise FileNotFoundError(2, "no such TPV dataset folder", str(ds_dir))
    if vlm.uses_service and retrieval.scenario != "zero-shot" and not retrieval.memory:
        raise UsageError("--memory: needed for in-context examples (or use --scenario "
                         "zero-shot)")
    prompt_hash = None
    if vlm.uses_service:
        from select2plan.prompts import PromptTemplates

        prompt_hash = PromptTemplates.load().digest()
    if vlm.kind == "geometric":
        say(GEOMETRIC_NOTE)
    retriever = make_retriever(retrieval)  # with the geometric fallback: for the manifest only
    if retriever is not None and vlm.kind != "geometric":
        note_embedder(retriever.embedder)
    try:
        if retriever is not None and vlm.kind != "geometric":
            from select2plan.memory import check_scenario_records

            check_scenario_records(retriever, retrieval.scenario, setting="tpv",
                                   allow_empty=retrieval.allow_empty)
        if args.dry_run:
            return _dry_run_tpv(args, vlm, retrieval, retriever, settings, ds_dir)
        cfg = EvalConfig(dataset=str(ds_dir), dataset_hash=dataset_hash(ds_dir),
                         scenario=retrieval.scenario, runs=settings.runs,
                         planner="geometric-fallback" if vlm.kind == "geometric" else vlm.kind,
                         model=vlm.model_id, memory=retrieval.memory,
                         memory_hash=retriever.content_hash() if retriever else None,
                         k=retrieval.k, lambda_=retrieval.lambda_, horizon=settings.horizon,
                         cross_radius=settings.cross_radius, prompt_hash=prompt_hash,
                         limit=settings.limit, gt_labels=settings.scored_labels,
                         leave_episode_out=retrieval.leave_episode_out)

        def planner_for(run: int) -> Any:
            cache = str(Path(vlm.cache) / f"run{run}") if vlm.cache else None
            return make_tpv_planner(vlm, retriever, horizon=settings.horizon,
                                    scenario=retrieval.scenario, cache=cache,
                                    leave_episode_out=retrieval.leave_episode_out,
                                    allow_empty=retrieval.allow_empty)

        ev = TPVEvaluation(ds_dir, args.out, cfg, planner_for,
                           concurrency=settings.concurrency, progress=progress("eval tpv"),
                           on_bad_record=settings.on_bad_record)
        for e in ev.dataset.skipped:
            say(f"skipped: {e}")
        summary = ev.run()
    finally:
        if retriever is not None:
            retriever.close()
    return _finish(summary, settings.strict)


def _no_vlm_dry_run(vlm: Any) -> int:
    """``--dry-run`` without a VLM: nothing would be sent."""
    say(f"dry run: the {vlm.kind} planner asks no VLM; a run sends nothing")
    emit({"dry_run": True, "sent": 0, "provider": None, "model": None, "requests": 0,
          "images": 0, "input_tokens_estimate": 0, "cost_usd_estimate": 0.0,
          "price_known": True, "note": f"{vlm.kind}: no VLM"})
    return 0


def _say_dry_run(doc: dict[str, Any]) -> None:
    cost = (f"about ${doc['cost_usd_estimate']:.4f} at {doc['model']}'s list price"
            if doc["cost_usd_estimate"] is not None else
            f"no price known for {doc['model']} (pass --prices FILE)")
    say(f"dry run (nothing sent): {doc['requests']} VLM requests, {doc['images']} images, "
        f"about {doc['input_tokens_estimate']} input tokens; {cost}")


def _dry_run_tpv(args: argparse.Namespace, vlm: Any, retrieval: Any, retriever: Any,
                 settings: TPVEvalSettings, ds_dir: Path) -> int:
    """``eval tpv --dry-run``: requests, images, tokens and cost of the run; nothing sent."""
    from select2plan.eval.dryrun import dry_run_tpv
    from select2plan.planners import TPVPlanner
    from select2plan.vlm.estimate import load_prices

    if not vlm.uses_service:
        return _no_vlm_dry_run(vlm)
    doc = dry_run_tpv(ds_dir, lambda client: TPVPlanner(
        client, retriever, horizon=settings.horizon, scenario=retrieval.scenario,
        leave_episode_out=retrieval.leave_episode_out), provider=vlm.kind, model=vlm.model_id,
        runs=settings.runs, limit=settings.limit, prices=load_prices(args.prices),
        image_budget=vlm.image_budget(), max_request_bytes=vlm.max_request_bytes)
    _say_dry_run(doc)
    emit(doc)
    return 0


def eval_fpv(args: argparse.Namespace) -> int:
    """Run ObjectNav episodes (offline environment or AI2-THOR) into a run folder."""
    from select2plan.envs.fpv import TEST_OBJECTS, TRAIN_OBJECTS
    from select2plan.eval.fpv import FPVEvaluation
    from select2plan.factory import load_commands, make_fpv_env, make_fpv_policy, make_retriever

    vlm = vlm_config(args)
    retrieval = retrieval_config(args)
    types = tuple(t.strip() for t in args.scene_types.split(",") if t.strip())
    try:
        settings = FPVEvalSettings(env=args.env, episodes=args.episodes, seed=args.seed,
                                   scene_types=types, objects=args.objects, scenes=args.scenes,
                                   max_steps=args.max_steps, strict=args.strict,
                                   workers=args.workers,
                                   visibility_distance=args.visibility_distance,
                                   platform=None if args.platform == "auto" else args.platform)
    except ValueError as e:
        name, _, rest = str(e).partition(": ")
        raise UsageError(f"--{name.replace('_', '-')}: {rest}") from None
    commands = load_commands(args.commands)
    retriever = None
    if vlm.kind == "oracle":
        say(ORACLE_NOTE)
    else:
        retriever = make_retriever(retrieval)
        if retriever is not None:
            note_embedder(retriever.embedder)
    env = None
    try:
        env = make_fpv_env(settings.env, seed=settings.seed,
                           visibility_distance=settings.visibility_distance,
                           platform=settings.platform)
        objects = TRAIN_OBJECTS if settings.objects == "known" else TEST_OBJECTS
        episodes = env.episodes(scene_types=list(settings.scene_types), objects=objects,
                                scenes=settings.scenes, n=settings.episodes, seed=settings.seed)
        absent = list(getattr(env, "absent_targets", []) or [])
        if absent:
            say(f"objects in no {settings.scenes} scene of {', '.join(settings.scene_types)} "
                f"(not drawn): {', '.join(absent)}")
        if args.dry_run:
            if not vlm.uses_service:
                return _no_vlm_dry_run(vlm)
            from select2plan.eval.dryrun import dry_run_fpv
            from select2plan.vlm.estimate import load_prices

            doc = dry_run_fpv(env, lambda client: make_fpv_policy(
                vlm, env, commands, retriever, max_steps=settings.max_steps, client=client),
                episodes, commands, provider="gemini" if vlm.kind == "gemini" else "openai",
                model=vlm.model_id, max_steps=settings.max_steps,
                prices=load_prices(args.prices), image_budget=vlm.image_budget(),
                max_request_bytes=vlm.max_request_bytes)
            _say_dry_run(doc)
            emit(doc)
            return 0
        planner = make_fpv_policy(vlm, env, commands, retriever, max_steps=settings.max_steps)
        config: dict[str, Any] = {
            "env": settings.env, "planner": vlm.kind, "model": vlm.model_id,
            "objects": settings.objects, "scenes": settings.scenes,
            "scene_types": list(settings.scene_types),
            "seed": settings.seed, "commands": commands.to_json(), "memory": retrieval.memory,
            "episodes_per_scene_type": settings.episodes,
            "visibility_distance": settings.visibility_distance}
        if settings.env == "ai2thor":
            config["platform"] = settings.platform
        if absent:
            config["absent_objects"] = absent
        if retriever is not None:
            config.update({"memory_hash": retriever.content_hash(), "k": retrieval.k,
                           "lambda_": retrieval.lambda_})
        parallel: dict[str, Any] = {}
        if settings.workers > 1:
            from select2plan.factory import FPVWorkerSpec

            spec = FPVWorkerSpec(settings.env, settings.seed, settings.visibility_distance,
                                 settings.platform, vlm, retrieval, commands, settings.max_steps)
            parallel = {"workers": settings.workers, "make_worker": spec,
                        "parallel": spec.parallel}
            kind = "processes" if spec.parallel == "process" else "threads"
            say(f"{settings.workers} workers ({kind}, one environment each)")
        ev = FPVEvaluation(env, planner, commands, episodes, args.out, config,
                           max_steps=settings.max_steps, progress=progress("eval fpv"),
                           **parallel)
        summary = ev.run()
    finally:
        if env is not None:
            env.close()
        if retriever is not None:
            retriever.close()
    return _finish(summary, settings.strict)


def eval_compare(args: argparse.Namespace) -> int:
    """A table of several evaluation runs (TPV or FPV), like the paper's."""
    from select2plan.eval.comparison import compare_html, compare_table, load_summaries

    kind, runs = load_summaries(args.runs)
    table = compare_table(args.runs)
    say(table)
    doc: dict[str, Any] = {"kind": kind, "table": table,
                           "runs": [{"run": r.name, "folder": str(r.folder), **r.data}
                                    for r in runs]}
    if args.html:
        doc["html"] = str(compare_html(args.runs, args.html))
        say(f"wrote {doc['html']}")
    emit(doc)
    return 0


def _add_strict(p: argparse.ArgumentParser, unit: str) -> None:
    p.add_argument("--strict", action="store_true",
                   help=f"exit 1 when any {unit} failed (default: only when every {unit} "
                   "failed)")


def _add_dry_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dry-run", action="store_true",
                   help="send nothing: print the VLM requests, images, estimated input tokens "
                   "and, when the model's price is known, the estimated cost of the run")
    p.add_argument("--prices", help="JSON {\"model\": [input, output]} in US dollars per "
                   "million tokens, over the package's price table (--dry-run)")


def add_parsers(sub: Any) -> None:
    """The `eval` command group."""
    ev = sub.add_parser("eval", help="evaluate planners (TPV: Trajectory Score, dangerous "
                        "count; FPV: SR, SPL)")
    esub = ev.add_subparsers(dest="eval_command", required=True)

    et = esub.add_parser("tpv", help="plan every frame of a TPV dataset and score it "
                         "(resumable; writes manifest, frames.csv, summary.json, report.html)")
    et.add_argument("dataset")
    add_retrieval_options(et, memory_help="experiential memory (built from this or another "
                          "dataset)")
    et.add_argument("--runs", type=positive_int, default=_TPV.runs,
                    help=f"repetitions (default: {_TPV.runs})")
    add_vlm_options(et)
    add_horizon_option(et)
    et.add_argument("--cross-radius", type=positive_float, default=_TPV.cross_radius,
                    help="a path within this many pixels of a dangerous keypoint crosses it "
                    f"(default: {_TPV.cross_radius:g})")
    et.add_argument("--concurrency", type=positive_int, default=_TPV.concurrency,
                    help=f"frames planned at once (VLM calls in flight; default: "
                    f"{_TPV.concurrency})")
    et.add_argument("--limit", type=positive_int, default=_TPV.limit,
                    help="only the first N frames")
    et.add_argument("--gt-labels", type=nonnegative_int, default=_TPV.gt_labels,
                    help="score against the first N ground-truth labels (default: --horizon, "
                    "since planners answer a few points ahead; 0: the whole chain)")
    et.add_argument("--on-bad-record", choices=["skip", "refuse"], default=_TPV.on_bad_record)
    _add_strict(et, "frame")
    _add_dry_run(et)
    add_cache_options(et, what="one sub-folder per run")
    add_output_option(et, None, help="the run folder (re-run to resume)")
    et.set_defaults(func=eval_tpv)

    ef = esub.add_parser("fpv", help="ObjectNav episodes (offline environment or AI2-THOR): "
                         "SR and SPL, resumable; writes manifest, episodes.csv, summary.json, "
                         "report.html")
    ef.add_argument("--env", choices=["offline", "ai2thor"], default=_FPV.env)
    ef.add_argument("--episodes", type=positive_int, default=_FPV.episodes,
                    help=f"episodes per scene type (default: {_FPV.episodes}; the paper: 300)")
    ef.add_argument("--visibility-distance", type=positive_float,
                    default=_FPV.visibility_distance,
                    help="AI2-THOR's visibilityDistance in metres: success is the target "
                    f"visible within it at DONE (default: {_FPV.visibility_distance:g}, "
                    "AI2-THOR's own; the ObjectNav challenges use 1.0)")
    ef.add_argument("--platform", choices=["CloudRendering", "Linux64", "OSXIntel64", "auto"],
                    default=_FPV.platform or "auto",
                    help="AI2-THOR rendering platform (--env ai2thor): CloudRendering = "
                    "headless Linux + Vulkan + NVIDIA driver, Linux64 = an X display, auto = "
                    f"ai2thor picks (default: {_FPV.platform})")
    add_seed_option(ef)
    ef.add_argument("--scene-types", default=",".join(_FPV.scene_types),
                    help=f"comma-separated (default: {','.join(_FPV.scene_types)})")
    ef.add_argument("--objects", choices=["known", "novel"], default=_FPV.objects,
                    help="training (known) or test (novel) object types (the paper's split; "
                    f"default: {_FPV.objects})")
    ef.add_argument("--scenes", choices=["known", "novel"], default=_FPV.scenes,
                    help=f"default: {_FPV.scenes}")
    add_vlm_options(ef, kinds=("oracle", "gemini", "openai"), default="oracle")
    add_retrieval_options(ef, scenario=False,
                          memory_help="experiential memory of FPV episodes")
    ef.add_argument("--commands", help="CommandSet JSON (command -> actions)")
    ef.add_argument("--max-steps", type=positive_int, default=_FPV.max_steps,
                    help=f"commands per episode (default: {_FPV.max_steps})")
    ef.add_argument("--workers", type=positive_int, default=_FPV.workers,
                    help="environments running episodes side by side (offline: one process "
                    "each; AI2-THOR: one Controller each); the results are written in episode "
                    f"order and a run resumes with any number (default: {_FPV.workers})")
    _add_strict(ef, "episode")
    _add_dry_run(ef)
    add_cache_options(ef)
    add_output_option(ef, None, help="the run folder (re-run to resume)")
    ef.set_defaults(func=eval_fpv)

    ec = esub.add_parser("compare", help="a table of several evaluation runs (TPV or FPV), "
                         "like the paper's")
    ec.add_argument("runs", nargs="+")
    ec.add_argument("--html", help="also write an HTML page (a table and a bar chart)")
    ec.set_defaults(func=eval_compare)
