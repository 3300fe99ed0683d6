"""``select2plan_tpv``: drive a robot seen by a fixed camera to a goal (the rclpy node around
:class:`~select2plan.ros.controller.TPVController`).

Topics (all relative, so ``__ns:=`` and remapping work): subscribes ``image``
(``sensor_msgs/Image``; ``image/compressed`` with ``compressed:=true``), ``robot_pose``
(``geometry_msgs/PoseStamped``, floor frame, with ``robot_source:=topic``; the robot comes
from its ArUco marker with ``robot_source:=image``, from a YOLO detector with
``robot_source:=yolo`` and ``yolo_weights``: then the heading is learned by the controller's
heading bootstrap), ``goal``
(``geometry_msgs/PointStamped``, frame ``pixel`` or the floor frame, with ``goal_source:=topic``);
publishes ``cmd_vel`` (``Twist``, or ``TwistStamped`` with ``twist_stamped:=true``), ``plan``
(``nav_msgs/Path`` in ``floor_frame``), ``annotated_image`` and ``status`` (``std_msgs/String``,
JSON). Perception and planning run on worker threads; the control timer only tracks.
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from select2plan.errors import InputError
from select2plan.perception.calibration import Calibration
from select2plan.ros import rclpy_module
from select2plan.ros.controller import (
    ControlSettings,
    LastSeenGoal,
    Observation,
    TPVController,
    goal_from_point,
)
from select2plan.ros.messages import compressed_to_bgr, image_to_bgr, quaternion_to_yaw

NODE_NAME = "select2plan_tpv"
CALIBRATION_RETRY = 2.0  # s between reads of a calibration folder that could not be read


@dataclass(frozen=True)
class NodeOptions:
    """The node's ROS parameters (CLI flags give their defaults; ``--ros-args -p`` wins)."""

    calibration: str = ""
    compressed: bool = False
    twist_stamped: bool = False
    robot_source: str = "image"   # image (ArUco) | topic (robot_pose) | yolo (yolo_weights)
    goal_source: str = "image"    # image (red disc) | topic (goal)
    floor_frame: str = "floor"
    status_period: float = 0.5
    yolo_weights: str = ""        # local .pt (robot_source:=yolo)
    yolo_class: str = ""          # the robot's class: index or name; "" = any class
    yolo_conf: float = 0.25
    yolo_device: str = ""         # torch device; "" = ultralytics' default
    yolo_imgsz: int = 640
    yolo_anchor: str = "bottom"   # bottom (moved robot_radius beyond) | center


def make_yolo_locator(o: NodeOptions) -> Any:
    """The YOLO robot locator the options describe; InputError for missing or unreadable
    weights, an ImportError naming the ``yolo`` extra without ultralytics."""
    from select2plan.perception.yolo import Anchor, YoloLocator, local_weights

    if not o.yolo_weights:
        raise InputError("yolo_weights: required with robot_source:=yolo (--yolo-weights "
                         "W.pt or -p yolo_weights:=W.pt: a local ultralytics .pt file)")
    local_weights(o.yolo_weights, "yolo_weights")
    cls: int | str | None = None
    if o.yolo_class != "":
        cls = int(o.yolo_class) if o.yolo_class.strip().isdigit() else o.yolo_class
    anchor: Anchor
    if o.yolo_anchor == "bottom":
        anchor = "bottom"
    elif o.yolo_anchor == "center":
        anchor = "center"
    else:
        raise InputError(f"yolo_anchor: must be 'bottom' or 'center', got {o.yolo_anchor!r}")
    try:
        return YoloLocator(o.yolo_weights, class_id=cls, conf=o.yolo_conf,
                           device=o.yolo_device or None, anchor=anchor, imgsz=o.yolo_imgsz)
    except ImportError:
        raise
    except Exception as e:  # ValueError of the locator, or weights ultralytics cannot read
        raise InputError(f"yolo_weights: {o.yolo_weights}: {type(e).__name__}: {e}") from e


def _ros_time(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def run_tpv_node(options: NodeOptions, settings: ControlSettings,
                 make_planner: Callable[[Calibration, ControlSettings], Any],
                 ros_args: list[str] | None = None) -> int:
    """Run the node until SIGINT / SIGTERM; publishes a zero command on the way out.
    ``make_planner(calibration, settings)`` builds the planner once the calibration is read
    (``settings`` as the ROS parameters left them: robot_radius, safety_margin); a
    calibration that cannot be read is logged once, the robot is held stopped and the folder
    is read again every ``CALIBRATION_RETRY`` s (the node keeps running)."""
    rclpy = rclpy_module()
    from geometry_msgs.msg import PointStamped, PoseStamped, Twist, TwistStamped
    from nav_msgs.msg import Path
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import String

    from select2plan.perception.calibration import load_calibration, locator_for

    rclpy.init(args=["select2plan", "--ros-args", *(ros_args or [])]
               if ros_args else None, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME)
    try:
        p = _declare(node, options, settings)
        options, settings = p
        log = node.get_logger()

        def now() -> float:
            return float(node.get_clock().now().nanoseconds) * 1e-9

        twist_type = TwistStamped if options.twist_stamped else Twist
        cmd_pub = node.create_publisher(twist_type, "cmd_vel", 10)
        # the current plan and the frame it was made on are latched (transient local): a viewer
        # (RViz, Foxglove) or a logger that joins late still gets them
        from rclpy.qos import DurabilityPolicy, QoSProfile

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        plan_pub = node.create_publisher(Path, "plan", latched)
        ann_pub = node.create_publisher(Image, "annotated_image", latched)
        status_pub = node.create_publisher(String, "status", 10)

        def on_plan(plan: Any, wp_floor: Any, wp_img: Any, obs: Observation) -> None:
            _publish_plan(node, plan_pub, ann_pub, plan, wp_floor, wp_img, obs, options, True)

        st: dict[str, Any] = {"ctl": None, "cal": None, "locator": None, "error": None,
                              "tried": -math.inf, "logged": None, "planner": None}

        def setup() -> None:
            """Read the calibration and build the controller (InputError: held stopped)."""
            st["tried"] = time.monotonic()
            try:
                cal = load_calibration(options.calibration)
                planner = make_planner(cal, settings)
                ctl = TPVController(cal, planner, settings, clock=now, log=log.error,
                                    info=log.info, on_plan=on_plan)
                st["locator"] = (make_yolo_locator(options) if options.robot_source == "yolo"
                                 else locator_for(cal))
                st["goal"] = LastSeenGoal(lambda image: _detect_goal(image, cal))
            except (InputError, ImportError) as e:  # logged once; held stopped, read again
                st["error"] = str(e)
                return
            st.update(cal=cal, ctl=ctl, error=None, planner=planner)
            log.info(f"{NODE_NAME}: calibration {options.calibration} ({cal.width}x"
                     f"{cal.height}), planner {getattr(planner, 'name', '?')}, control at "
                     f"{settings.control_rate:g} Hz")

        setup()
        goal_topic: list[Any] = [None]
        pose_topic: list[Any] = [None]
        perception = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="perception")
        busy = threading.Lock()
        latest: list[Any] = [None]

        def locate(image: Any) -> Any:
            if options.robot_source == "topic":
                if pose_topic[0] is None:
                    raise InputError("robot_pose: nothing received yet (robot_source:=topic)")
                return pose_topic[0]
            det = st["locator"].locate(image)
            if options.robot_source == "yolo" and det.heading is not None:
                # the box track's pixel heading is not used: the controller's heading bootstrap
                # and robot track (fused with the commanded twist) give it
                import dataclasses

                det = dataclasses.replace(det, heading=None, source="yolo")
            return det

        def goal(image: Any) -> Any:
            if options.goal_source == "topic":
                if goal_topic[0] is None:
                    raise InputError("goal: nothing received yet (goal_source:=topic)")
                if isinstance(goal_topic[0], InputError):
                    raise goal_topic[0]
                return goal_topic[0]
            return st["goal"](image)

        def work() -> None:
            while True:
                item = latest[0]
                latest[0] = None
                if item is None:
                    return
                image, stamp = item
                ctl = st["ctl"]
                if ctl is None:
                    continue
                if isinstance(image, str):
                    ctl.observe(Observation(stamp=stamp, error=image))
                else:
                    ctl.observe(ctl.perceive(image, stamp, locate, goal))

        def submit(item: tuple[Any, float]) -> None:
            latest[0] = item  # only the newest frame is perceived
            if busy.acquire(blocking=False):
                def run() -> None:
                    try:
                        work()
                    finally:
                        busy.release()
                perception.submit(run)

        def on_image(msg: Any) -> None:
            t = now()
            ctl = st["ctl"]
            if ctl is None:
                return
            stamp = _ros_time(msg.header.stamp) or t
            stamp = min(stamp, t)
            # fresh by when the frame was taken, not when it arrived: a frame delivered late
            # (a backlog under load) must not restart a robot stopped for a stale image
            ctl.frame_received(stamp)
            try:
                if options.compressed:
                    img: Any = compressed_to_bgr(msg.data)
                else:
                    img = image_to_bgr(msg.encoding, msg.width, msg.height, msg.step, msg.data)
            except InputError as e:
                submit((str(e), stamp))
                return
            submit((img, stamp))

        if options.compressed:
            node.create_subscription(CompressedImage, "image/compressed", on_image, 2)
        else:
            node.create_subscription(Image, "image", on_image, 2)

        def on_pose(msg: Any) -> None:
            from select2plan.perception._common import RobotDetection

            cal = st["cal"]
            if cal is None:
                return
            q = msg.pose.orientation
            fx, fy = float(msg.pose.position.x), float(msg.pose.position.y)
            yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
            from select2plan.envs.tpv.camera import apply_homography

            H = np.linalg.inv(cal.homography)
            px = apply_homography(H, [[fx, fy]])[0]
            pose_topic[0] = RobotDetection(x=float(px[0]), y=float(px[1]), heading=None,
                                           confidence=1.0, source="robot_pose",
                                           method="floor_contact", floor_xy=(fx, fy),
                                           floor_heading=yaw)

        def on_goal(msg: Any) -> None:
            cal = st["cal"]
            if cal is None:
                return
            try:
                goal_topic[0] = goal_from_point(cal, float(msg.point.x), float(msg.point.y),
                                                msg.header.frame_id)
            except InputError as e:  # logged once; the robot stops until a good goal comes
                goal_topic[0] = e
                if st.get("goal_error") != str(e):
                    st["goal_error"] = str(e)
                    log.error(str(e))

        node.create_subscription(PoseStamped, "robot_pose", on_pose, 10)
        node.create_subscription(PointStamped, "goal", on_goal, 10)
        last_status: dict[str, Any] = {"t": 0.0, "key": ""}

        def publish_cmd(v: float, w: float) -> None:
            msg = twist_type()
            tw = msg.twist if options.twist_stamped else msg
            if options.twist_stamped:
                msg.header.stamp = node.get_clock().now().to_msg()
                msg.header.frame_id = "base_link"
            tw.linear.x, tw.angular.z = float(v), float(w)
            cmd_pub.publish(msg)

        def control() -> None:
            ctl = st["ctl"]
            t = time.monotonic()
            if ctl is None:  # no calibration: held stopped, read it again now and then
                if t - st["tried"] >= CALIBRATION_RETRY:
                    setup()
                publish_cmd(0.0, 0.0)
                if st["error"] is not None and st["error"] != st["logged"]:
                    log.error(st["error"])
                st["logged"] = st["error"]
                text = json.dumps({"state": "failed", "labels": [], "error": st["error"],
                                   "pose": None, "plans": 0, "planning": False})
                key = json.dumps(["failed", st["error"], 0])
            else:
                cmd = ctl.command()
                publish_cmd(cmd.v, cmd.omega)
                text = ctl.status_json()
                key = json.dumps([cmd.state, cmd.error, ctl.plans])
            if key != last_status["key"] or t - last_status["t"] >= options.status_period:
                status_pub.publish(String(data=text))
                last_status.update(t=t, key=key)

        node.create_timer(1.0 / settings.control_rate, control)
        stop = threading.Event()

        def on_signal(signum: int, frame: Any) -> None:
            stop.set()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            while not stop.is_set():
                rclpy.spin_once(node, timeout_sec=0.05)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            if st["ctl"] is not None:
                st["ctl"].stop()
            for _ in range(3):  # a zero command on the way out, never a stale one
                publish_cmd(0.0, 0.0)
                time.sleep(0.02)
            status_pub.publish(String(data=json.dumps({"state": "idle", "labels": [],
                                                       "error": "shut down"})))
            time.sleep(0.3)  # let DDS deliver them before the node goes
            perception.shutdown(wait=False, cancel_futures=True)
            log.info(f"{NODE_NAME}: stopped, zero cmd_vel sent")
        return 0
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _declare(node: Any, o: NodeOptions, s: ControlSettings) -> tuple[NodeOptions, ControlSettings]:
    """Declare every parameter with the CLI's value as its default; read back what ROS set."""
    def get(name: str, default: Any) -> Any:
        return node.declare_parameter(name, default).value

    opts = NodeOptions(calibration=get("calibration", o.calibration),
                       compressed=bool(get("compressed", o.compressed)),
                       twist_stamped=bool(get("twist_stamped", o.twist_stamped)),
                       robot_source=str(get("robot_source", o.robot_source)),
                       goal_source=str(get("goal_source", o.goal_source)),
                       floor_frame=str(get("floor_frame", o.floor_frame)),
                       status_period=float(get("status_period", o.status_period)),
                       yolo_weights=str(get("yolo_weights", o.yolo_weights)),
                       yolo_class=str(get("yolo_class", o.yolo_class)),
                       yolo_conf=float(get("yolo_conf", float(o.yolo_conf))),
                       yolo_device=str(get("yolo_device", o.yolo_device)),
                       yolo_imgsz=int(get("yolo_imgsz", o.yolo_imgsz)),
                       yolo_anchor=str(get("yolo_anchor", o.yolo_anchor)))
    if opts.robot_source not in ("image", "topic", "yolo"):
        raise InputError(f"robot_source: must be 'image', 'topic' or 'yolo', got "
                         f"{opts.robot_source!r}")
    if opts.goal_source not in ("image", "topic"):
        raise InputError(f"goal_source: must be 'image' or 'topic', got {opts.goal_source!r}")
    sets = ControlSettings(control_rate=float(get("control_rate", float(s.control_rate))),
                           replan_after=int(get("replan_after", s.replan_after)),
                           image_timeout=float(get("image_timeout", float(s.image_timeout))),
                           pose_timeout=float(get("pose_timeout", float(s.pose_timeout))),
                           goal_tolerance=float(get("goal_tolerance", float(s.goal_tolerance))),
                           retry_after=float(get("retry_after", float(s.retry_after))),
                           max_missed_frames=int(get("max_missed_frames",
                                                     s.max_missed_frames)),
                           robot_radius=float(get("robot_radius", float(s.robot_radius))),
                           safety_margin=float(get("safety_margin", float(s.safety_margin))),
                           creep_distance=float(get("creep_distance", float(s.creep_distance))),
                           creep_speed=float(get("creep_speed", float(s.creep_speed))),
                           gains=s.gains)
    if not opts.calibration:
        raise InputError("calibration: required (--calibration CAL or -p calibration:=CAL)")
    return opts, sets


def _detect_goal(image: Any, cal: Any) -> Any:
    """The red goal disc on the floor: ((x, y, r) pixels, (x, y) floor metres); GoalNotFound
    (GoalAmbiguous lists the candidates) when there is not exactly one."""
    from select2plan.envs.tpv.camera import apply_homography
    from select2plan.perception import detect_red_goal

    x, y, r = detect_red_goal(image, floor_mask=cal.floor_mask, homography=cal.homography,
                              radius=cal.goal_radius)
    f = apply_homography(cal.homography, [[x, y]])[0]
    return (float(x), float(y), float(r)), (float(f[0]), float(f[1]))


def _publish_plan(node: Any, plan_pub: Any, ann_pub: Any, plan: Any, wp_floor: Any, wp_img: Any,
                  obs: Observation, options: NodeOptions, metric: bool) -> None:
    """``plan`` (nav_msgs/Path from the robot through the waypoints, floor metres) and
    ``annotated_image`` (the frame the planner saw, keypoints, the path)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from sensor_msgs.msg import Image

    from select2plan._deps import cv2_module
    from select2plan.annotate import annotate_tpv
    from select2plan.keypoints import scale_pixels
    from select2plan.ros.messages import fill_image

    stamp = node.get_clock().now().to_msg()
    path = Path()
    path.header.stamp = stamp
    path.header.frame_id = options.floor_frame if metric else "pixel"
    start = obs.robot_px if not metric else (
        None if obs.robot_floor is None else obs.robot_floor[:2])
    pts = np.asarray(wp_floor if metric else wp_img, dtype=np.float64)
    if start is not None:
        pts = np.vstack([np.asarray(start, dtype=np.float64)[None], pts])
    for x, y in pts:
        ps = PoseStamped()
        ps.header = path.header
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation.w = 1.0
        path.poses.append(ps)
    plan_pub.publish(path)
    if plan is None or obs.image is None:
        return
    cv2 = cv2_module()
    img = (plan.annotated if plan.annotated is not None else
           annotate_tpv(obs.image, plan.keypoints, goal=obs.goal_px).image).copy()
    line = np.vstack([np.asarray(obs.robot_px)[None], np.asarray(wp_img)])
    # the planner's annotated image is the one the model saw, at its image budget's size
    line = scale_pixels(line, img.shape[1] / obs.image.shape[1],
                        img.shape[0] / obs.image.shape[0])
    cv2.polylines(img, [np.round(line).astype(np.int32)], False, (60, 200, 60), 2, cv2.LINE_AA)
    msg = fill_image(Image(), img)
    msg.header.stamp = stamp
    msg.header.frame_id = "camera"
    ann_pub.publish(msg)


__all__ = ["NODE_NAME", "NodeOptions", "make_yolo_locator", "run_tpv_node"]
