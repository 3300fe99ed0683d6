"""`select2plan plan`: plan for one camera frame."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from select2plan.cli._common import (
    UsageError,
    add_cache_options,
    add_horizon_option,
    add_output_option,
    add_retrieval_options,
    add_vlm_options,
    emit,
    floats,
    note_embedder,
    read_image,
    retrieval_config,
    say,
    vlm_config,
)

GEOMETRIC_NOTE = "planner: the geometric fallback (no VLM, a non-VLM baseline)"


def plan_tpv(args: argparse.Namespace) -> int:
    """Plan one TPV frame: the plan as JSON on stdout, the annotated image in --out."""
    import numpy as np

    from select2plan._deps import cv2_module
    from select2plan.annotate import annotate_tpv
    from select2plan.factory import make_retriever, make_tpv_planner
    from select2plan.perception import (
        GoalNotFound,
        RobotNotFound,
        detect_red_goal,
        floor_mask_from_file,
    )
    from select2plan.perception.calibration import load_calibration, locator_for
    from select2plan.planners import TPVInput

    cv2 = cv2_module()
    vlm = vlm_config(args)
    retrieval = retrieval_config(args)
    image = read_image(args.image)
    cal = None if args.calibration is None else load_calibration(args.calibration)
    if cal is not None:
        cal.check_image(image, args.image)
    if args.floor_mask is not None:
        mask = floor_mask_from_file(args.floor_mask, shape=image.shape[:2],
                                    option="--floor-mask")
    elif cal is not None and cal.floor_mask is not None:
        mask = cal.floor_mask
    else:
        raise UsageError("--floor-mask is required (or a --calibration with a floor mask)")
    robot: dict[str, Any]
    if args.robot:
        rx, ry = args.robot
        robot = {"xy": [rx, ry], "method": "given", "heading": None}
    else:
        try:
            det = locator_for(cal).locate(image)
        except RobotNotFound as e:
            raise RobotNotFound(f"{e}; give the robot's pixel with --robot x,y") from None
        rx, ry = det.x, det.y
        robot = det.to_json()
        if det.method == "marker_centre":
            say("robot: the marker centre (no --calibration, so not the floor contact point "
                "below it)")
    if args.goal:
        g = args.goal
        goal = (g[0], g[1], g[2] if len(g) == 3 else 10.0)
        goal_src = "given"
    else:
        try:
            goal = detect_red_goal(image, floor_mask=mask,
                                   homography=None if cal is None else cal.homography,
                                   radius=None if cal is None else cal.goal_radius)
        except GoalNotFound as e:  # GoalAmbiguous lists the candidates and names --goal itself
            raise GoalNotFound(f"{e}; give the goal with --goal x,y[,r]") from None
        goal_src = "detected"
    if vlm.kind == "geometric":
        say(GEOMETRIC_NOTE)
        retriever = None
    else:
        retriever = make_retriever(retrieval)
        if retriever is not None:
            note_embedder(retriever.embedder)
            if args.room:
                from select2plan.memory import QueryContext, check_query_known

                try:
                    check_query_known(retriever, QueryContext(room=args.room))
                except Exception:
                    retriever.close()
                    raise
    try:
        planner = make_tpv_planner(vlm, retriever, horizon=args.horizon,
                                   scenario=retrieval.scenario, fail_fast=True,
                                   leave_episode_out=retrieval.leave_episode_out,
                                   allow_empty=retrieval.allow_empty)
        plan = planner.plan(TPVInput(image=image, robot_xy=(rx, ry), goal=goal,
                                     floor_mask=mask, room=args.room))
    finally:
        if retriever is not None:
            retriever.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ann = annotate_tpv(image, plan.keypoints, goal=goal).image.copy()
    if plan.labels:
        cv2.polylines(ann, [np.round(plan.pixel_path).astype(np.int32)], False, (60, 200, 60),
                      2, cv2.LINE_AA)
    draw_robot_and_goal(ann, (rx, ry), robot.get("heading"), goal)
    if not cv2.imwrite(str(out / "annotated.png"), ann):
        raise OSError(f"{out / 'annotated.png'}: could not be written")
    if plan.annotated is not None:  # what the VLM was shown, at its image budget's size
        if not cv2.imwrite(str(out / "vlm_image.jpg"), plan.annotated):
            raise OSError(f"{out / 'vlm_image.jpg'}: could not be written")
    from select2plan.planners.base import no_vlm_transcript

    (out / "transcript.json").write_text(json.dumps(
        plan.transcript if plan.transcript is not None else no_vlm_transcript(plan.planner),
        indent=1))
    if not plan.ok:
        say(f"plan failed: {plan.error or 'no labels'}")
    doc = plan.to_json()
    doc["robot"] = robot
    doc["goal"] = {"xy": [round(float(goal[0]), 2), round(float(goal[1]), 2)],
                   "radius": round(float(goal[2]), 2), "method": goal_src}
    emit(doc)
    return 0 if plan.ok else 1


def draw_robot_and_goal(image: Any, robot_xy: tuple[float, float], heading: float | None,
                        goal: tuple[float, float, float]) -> None:
    """Mark the robot (a cyan ring, a heading tick) and the goal (a yellow ring) the plan used,
    in place."""
    import math

    from select2plan._deps import cv2_module

    cv2 = cv2_module()
    x, y = int(round(robot_xy[0])), int(round(robot_xy[1]))
    cv2.circle(image, (x, y), 7, (255, 255, 0), 2, cv2.LINE_AA)
    if heading is not None:
        cv2.line(image, (x, y), (int(round(x + 18 * math.cos(heading))),
                                 int(round(y + 18 * math.sin(heading)))), (255, 255, 0), 2,
                 cv2.LINE_AA)
    cv2.circle(image, (int(round(goal[0])), int(round(goal[1]))),
               max(int(round(goal[2])) + 3, 4), (0, 255, 255), 2, cv2.LINE_AA)


def add_parsers(sub: Any) -> None:
    """The `plan` command group."""
    pl = sub.add_parser("plan", help="plan for one camera frame")
    psub = pl.add_subparsers(dest="plan_command", required=True)
    pt = psub.add_parser("tpv", help="plan a TPV frame: prints the plan as JSON and writes the "
                         "annotated image; exits 1 when the plan failed")
    pt.add_argument("image")
    pt.add_argument("--floor-mask", help="floor mask image (single-channel or binary, non-zero "
                    "= floor; default: the --calibration's)")
    pt.add_argument("--calibration", metavar="CAL",
                    help="camera calibration folder (select2plan calibrate tpv): the robot's "
                    "floor contact point, the goal disc's size on the floor")
    pt.add_argument("--robot", type=floats(2),
                    help="x,y pixel of the robot (default: find its ArUco marker)")
    pt.add_argument("--goal", type=floats(2, 3),
                    help="x,y[,radius] of the goal (default: detect the red disc on the floor; "
                    "several candidates are an error listing them)")
    add_retrieval_options(pt)
    pt.add_argument("--room", help="the frame's room (scenario D)")
    add_vlm_options(pt)
    add_horizon_option(pt)
    add_output_option(pt, "plan-out")
    add_cache_options(pt)
    pt.set_defaults(func=plan_tpv)

