"""`select2plan ros`: the ROS 2 nodes (``ros tpv`` drives a robot from a fixed camera,
``ros sim-tpv`` is the synthetic CCTV world as a robot and a camera). Everything after
``--ros-args`` goes to ROS (remapping, ``__ns:=``, ``-p name:=value``)."""

from __future__ import annotations

import argparse
import math
from typing import Any

from select2plan.cli._common import (
    UsageError,
    add_cache_options,
    add_closed_loop_options,
    add_retrieval_options,
    add_seed_option,
    add_vlm_options,
    emit,
    nonnegative_int,
    note_embedder,
    positive_float,
    positive_int,
    retrieval_config,
    say,
    unit_interval,
    vlm_config,
)


def nonnegative_float(text: str) -> float:
    """argparse type: a finite float >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text}")
    return value


def ros_tpv(args: argparse.Namespace) -> int:
    """Run the ``select2plan_tpv`` node until SIGINT / SIGTERM (a zero cmd_vel on the way out)."""
    from select2plan.factory import make_retriever, make_tpv_planner
    from select2plan.ros import rclpy_module
    from select2plan.ros.controller import ControlSettings
    from select2plan.ros.tpv_node import NodeOptions, run_tpv_node

    rclpy_module()  # the install hint before anything slow
    if args.robot_source == "yolo":  # what the CLI can tell before ROS starts
        from select2plan.perception._common import require
        from select2plan.perception.yolo import local_weights

        if not args.yolo_weights:
            raise UsageError("--yolo-weights: required with --robot-source yolo (a local "
                             "ultralytics .pt file)")
        local_weights(args.yolo_weights, "--yolo-weights")
        require("ultralytics", "the YOLO robot locator (--robot-source yolo)")
    vlm = vlm_config(args)
    retrieval = retrieval_config(args)
    retriever = None
    if vlm.kind != "geometric":
        retriever = make_retriever(retrieval)
        if retriever is not None:
            note_embedder(retriever.embedder)
    from select2plan.keypoints import KeypointParams

    def make_planner(cal: Any, sets: ControlSettings) -> Any:
        # the geometric fallback keeps robot_radius + safety_margin, and where nothing makes
        # progress at that, the robot's radius itself (its retry)
        return make_tpv_planner(vlm, retriever, horizon=args.horizon,
                                scenario=retrieval.scenario,
                                keypoints=KeypointParams.default(cal.width, cal.height),
                                cache=vlm.cache,
                                clearance_m=sets.robot_radius + sets.safety_margin,
                                fallback_clearance_m=sets.robot_radius)

    try:
        settings = ControlSettings(control_rate=args.control_rate,
                                   replan_after=args.replan_after,
                                   image_timeout=args.image_timeout,
                                   pose_timeout=args.pose_timeout,
                                   goal_tolerance=args.goal_tolerance,
                                   max_missed_frames=args.max_missed_frames,
                                   robot_radius=args.robot_radius,
                                   safety_margin=args.safety_margin,
                                   creep_distance=args.creep_distance,
                                   creep_speed=args.creep_speed)
        options = NodeOptions(calibration=args.calibration, compressed=args.compressed,
                              twist_stamped=args.twist_stamped, robot_source=args.robot_source,
                              goal_source=args.goal_source, floor_frame=args.floor_frame,
                              yolo_weights=args.yolo_weights or "",
                              yolo_class=args.yolo_class, yolo_conf=args.yolo_conf,
                              yolo_device=args.yolo_device, yolo_imgsz=args.yolo_imgsz,
                              yolo_anchor=args.yolo_anchor)
        code = run_tpv_node(options, settings, make_planner, getattr(args, "ros_args", None))
    finally:
        if retriever is not None:
            retriever.close()
    emit({"node": "select2plan_tpv", "stopped": True})
    return code


def ros_sim_tpv(args: argparse.Namespace) -> int:
    """Run the ``select2plan_sim_tpv`` node; with --exit-on-done exit 0 at the goal, 1 on a
    collision or time-out."""
    from select2plan.envs import generate_frames, generate_scene
    from select2plan.ros import rclpy_module
    from select2plan.ros.sim_node import SimOptions, run_sim_node, scene_calibration

    rclpy_module()
    redraws: list[dict[str, Any]] = []
    frame = list(generate_frames(args.frame + 1, args.seed, rooms=1, cameras=1,
                                 redraws=redraws))[-1]
    variant = max((int(r["variant"]) for r in redraws if "variant" in r), default=0)
    scene = generate_scene(args.seed, 0, 0, variant=variant, width=args.width,
                           height=args.height)
    assert frame.goal is not None
    goal = (frame.goal.floor_x, frame.goal.floor_y)
    start = frame.robot.floor
    if args.calibration_out:
        scene_calibration(scene, f"ros sim-tpv seed {args.seed} frame {args.frame} scene "
                          f"{scene.camera_id}").save(args.calibration_out)
        say(f"ros sim-tpv: wrote the calibration folder {args.calibration_out}")
    options = SimOptions(rate=args.rate, physics_rate=args.physics_rate,
                         cmd_timeout=args.cmd_timeout, max_time=args.max_time,
                         twist_stamped=args.twist_stamped, exit_on_done=args.exit_on_done,
                         wheel_base=args.wheel_base or 0.0,
                         max_wheel_speed=args.max_wheel_speed or 0.0)
    code, status = run_sim_node(scene, (start.x, start.y, start.theta), goal, options,
                                getattr(args, "ros_args", None))
    emit({"node": "select2plan_sim_tpv", "scene": scene.camera_id, "seed": args.seed,
          "frame": args.frame, **status})
    return code


def add_parsers(sub: Any) -> None:
    """The `ros` command group."""
    from select2plan.ros.controller import ControlSettings
    from select2plan.ros.sim_node import SimOptions

    cs, so = ControlSettings(), SimOptions()
    r = sub.add_parser("ros", help="ROS 2 nodes (needs rclpy: the ros extra or a system ROS 2; "
                       "arguments after --ros-args go to ROS)")
    rsub = r.add_subparsers(dest="ros_command", required=True)
    t = rsub.add_parser("tpv", help="node select2plan_tpv: image -> plan -> cmd_vel for a "
                        "robot seen by a fixed camera; runs until SIGINT/SIGTERM")
    t.add_argument("--calibration", required=True, metavar="CAL",
                   help="camera calibration folder (select2plan calibrate tpv)")
    add_vlm_options(t)
    add_retrieval_options(t)
    add_cache_options(t)
    add_closed_loop_options(t)
    t.add_argument("--control-rate", type=positive_float, default=cs.control_rate,
                   help=f"Hz of the control timer and cmd_vel (default: {cs.control_rate:g})")
    t.add_argument("--image-timeout", type=positive_float, default=cs.image_timeout,
                   help=f"s without a frame before stopping (default: {cs.image_timeout:g})")
    t.add_argument("--pose-timeout", type=positive_float, default=cs.pose_timeout,
                   help=f"s since the frame the robot was last located in before stopping "
                   f"(default: {cs.pose_timeout:g})")
    t.add_argument("--goal-tolerance", type=positive_float, default=cs.goal_tolerance,
                   help=f"m from the goal that counts as reached (default: "
                   f"{cs.goal_tolerance:g})")
    t.add_argument("--max-missed-frames", type=nonnegative_int, default=cs.max_missed_frames,
                   help="frames in a row the robot track bridges when the robot is not found "
                   f"(moved by the commanded twist; 0: stop at once; default: "
                   f"{cs.max_missed_frames})")
    t.add_argument("--compressed", action="store_true",
                   help="subscribe image/compressed (sensor_msgs/CompressedImage)")
    t.add_argument("--twist-stamped", action="store_true",
                   help="publish cmd_vel as geometry_msgs/TwistStamped (recent Nav2)")
    t.add_argument("--robot-source", choices=("image", "topic", "yolo"), default="image",
                   help="image: the robot's ArUco marker; topic: robot_pose (PoseStamped, "
                   "floor frame); yolo: a YOLO detector (--yolo-weights; the heading is "
                   "learned by a short straight creep, see --creep-distance) (default: image)")
    t.add_argument("--yolo-weights", metavar="W.pt",
                   help="local ultralytics weights of the robot detector (--robot-source yolo)")
    t.add_argument("--yolo-class", default="",
                   help="the robot's class: an index or a name of the model (default: any)")
    t.add_argument("--yolo-conf", type=unit_interval, default=0.25,
                   help="minimum detection confidence (default: 0.25)")
    t.add_argument("--yolo-device", default="",
                   help="torch device for the detector, e.g. cpu, cuda:0 (default: "
                   "ultralytics' choice)")
    t.add_argument("--yolo-imgsz", type=positive_int, default=640,
                   help="detector inference size (default: 640)")
    t.add_argument("--yolo-anchor", choices=("bottom", "center"), default="bottom",
                   help="the robot's point of the box: bottom (its centre is put "
                   "--robot-radius beyond, away from the camera) or center (default: bottom)")
    t.add_argument("--robot-radius", type=nonnegative_float, default=cs.robot_radius,
                   help=f"m, the robot's footprint: clearance of the heading bootstrap and "
                   f"of the geometric planner, offset of a box bottom (default: "
                   f"{cs.robot_radius:g})")
    t.add_argument("--safety-margin", type=nonnegative_float, default=cs.safety_margin,
                   help=f"m the geometric planner keeps beyond --robot-radius (where nothing "
                   f"makes progress at that, it retries at --robot-radius); raise it by the "
                   f"localisation error, e.g. with a YOLO box (default: {cs.safety_margin:g})")
    t.add_argument("--creep-distance", type=positive_float, default=cs.creep_distance,
                   help=f"m, the most the heading bootstrap drives straight ahead, only where "
                   f"the floor is free that far (+ robot radius) in every direction, shortened "
                   f"to the free floor (default: {cs.creep_distance:g}, 0.05 to 1)")
    t.add_argument("--creep-speed", type=positive_float, default=cs.creep_speed,
                   help=f"m/s of the heading bootstrap's creep (default: {cs.creep_speed:g}, "
                   "at most 0.2)")
    t.add_argument("--goal-source", choices=("image", "topic"), default="image",
                   help="image: the red disc; topic: goal (PointStamped, frame 'pixel' or the "
                   "floor frame) (default: image)")
    t.add_argument("--floor-frame", default="floor",
                   help="frame_id of plan and of floor-frame inputs (default: floor)")
    t.set_defaults(func=ros_tpv)

    s = rsub.add_parser("sim-tpv", help="node select2plan_sim_tpv: the synthetic CCTV world as "
                        "a camera (image) and a robot (cmd_vel); sim/status as JSON")
    add_seed_option(s)
    s.add_argument("--frame", type=nonnegative_int, default=0,
                   help="which sampled start/goal (default: 0)")
    s.add_argument("--width", type=positive_int, default=960, help="frame width (default: 960)")
    s.add_argument("--height", type=positive_int, default=720,
                   help="frame height (default: 720)")
    s.add_argument("--rate", type=positive_float, default=so.rate,
                   help=f"camera Hz (default: {so.rate:g})")
    s.add_argument("--physics-rate", type=positive_float, default=so.physics_rate,
                   help=f"integration Hz (default: {so.physics_rate:g})")
    s.add_argument("--cmd-timeout", type=positive_float, default=so.cmd_timeout,
                   help=f"s a cmd_vel is held before the base stops (default: "
                   f"{so.cmd_timeout:g})")
    s.add_argument("--max-time", type=positive_float, default=so.max_time,
                   help=f"s before giving up (default: {so.max_time:g})")
    s.add_argument("--twist-stamped", action="store_true",
                   help="cmd_vel is geometry_msgs/TwistStamped")
    s.add_argument("--wheel-base", type=positive_float,
                   help="m; with --max-wheel-speed a differential drive (default: unicycle)")
    s.add_argument("--max-wheel-speed", type=positive_float, help="m/s per wheel")
    s.add_argument("--exit-on-done", action="store_true",
                   help="exit when done: 0 reached the goal, 1 collision or time-out")
    s.add_argument("--calibration-out", metavar="DIR",
                   help="write the scene's camera calibration folder here")
    s.set_defaults(func=ros_sim_tpv)
