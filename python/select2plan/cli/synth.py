"""`select2plan synth`: generate synthetic datasets (the TPV CCTV world)."""

from __future__ import annotations

import argparse
import time
from typing import Any

from select2plan.cli._common import (
    add_output_option,
    add_seed_option,
    emit,
    image_side,
    positive_int,
    progress,
    say,
    unit_interval,
)


def synth_tpv(args: argparse.Namespace) -> int:
    """Render rooms x cameras x frames synthetic CCTV frames into a TPV dataset."""
    from select2plan.datasets.tpv import TPVDatasetWriter
    from select2plan.envs import generate_frames, generate_scenes

    total = args.rooms * args.cameras * args.frames
    scenes = generate_scenes(args.seed, args.rooms, args.cameras, width=args.width,
                             height=args.height)
    meta: dict[str, Any] = {
        "generator": {"command": "select2plan synth tpv", "seed": args.seed,
                      "rooms": args.rooms, "cameras": args.cameras,
                      "frames_per_camera": args.frames, "width": args.width,
                      "height": args.height, "blocked_fraction": args.blocked_fraction},
        "scenes": [sc.describe() for sc in scenes]}
    start = time.perf_counter()
    blocked, lengths = 0, []
    bar = progress("synth tpv")
    redraws: list[dict[str, Any]] = []
    with TPVDatasetWriter(args.out, overwrite=args.overwrite, meta=meta) as writer:
        bar(0, total)
        frames = generate_frames(args.frames, args.seed, rooms=args.rooms, cameras=args.cameras,
                                 width=args.width, height=args.height,
                                 blocked_fraction=args.blocked_fraction, redraws=redraws)
        for i, frame in enumerate(frames, start=1):
            writer.add_frame(frame)
            gt = frame.ground_truth
            assert gt is not None
            blocked += gt.blocked
            lengths.append(len(gt.labels))
            bar(i, total)
        # replaced scenes and re-drawn frames, recorded in dataset.json (written on close)
        writer.meta["redraws"] = [{k: v for k, v in r.items() if k != "description"}
                                  for r in redraws]
        ids = [sc.camera_id for sc in scenes]
        for r in redraws:
            if "scene" in r and r["scene"] in ids:
                k = ids.index(r["scene"])
                ids[k] = r["replaced_by"]
                writer.meta["scenes"][k] = r["description"]
        if redraws:
            say(f"re-drew {len(redraws)} frame(s) or scene(s) that had no valid robot/goal "
                "pair (listed in dataset.json under redraws)")
    seconds = time.perf_counter() - start
    mean_len = sum(lengths) / max(1, len(lengths))
    say(f"wrote {total} frames ({args.rooms} rooms x {args.cameras} cameras x {args.frames} "
        f"frames) to {args.out} in {seconds:.1f} s: {blocked} with an obstacle between robot "
        f"and goal, mean ground-truth length {mean_len:.1f} labels")
    emit({"dataset": str(args.out), "frames": total, "rooms": args.rooms,
          "cameras": args.cameras, "frames_per_camera": args.frames, "seed": args.seed,
          "blocked": blocked, "mean_ground_truth_labels": round(mean_len, 3)})
    return 0


def add_parsers(sub: Any) -> None:
    """The `synth` command group."""
    s = sub.add_parser("synth", help="generate synthetic datasets")
    ssub = s.add_subparsers(dest="synth_command", required=True)
    t = ssub.add_parser("tpv", help="synthetic CCTV (TPV) rooms with a robot, a red goal and "
                        "ground-truth keypoint paths, written as a TPV dataset "
                        "(docs/tpv-dataset.md)")
    add_output_option(t, None, help="output folder (must be empty or absent)")
    t.add_argument("--frames", type=positive_int, default=10,
                   help="frames per camera (default: 10)")
    add_seed_option(t)
    t.add_argument("--rooms", type=positive_int, default=2, help="rooms (default: 2)")
    t.add_argument("--cameras", type=positive_int, default=2,
                   help="camera placements per room (default: 2)")
    t.add_argument("--width", type=image_side, default=640,
                   help="image width in pixels (default: 640)")
    t.add_argument("--height", type=image_side, default=480,
                   help="image height in pixels (default: 480)")
    t.add_argument("--blocked-fraction", type=unit_interval, default=0.5,
                   help="share of frames with an obstacle between robot and goal "
                   "(default: 0.5)")
    t.add_argument("--overwrite", action="store_true",
                   help="replace a dataset already in --out")
    t.set_defaults(func=synth_tpv)
