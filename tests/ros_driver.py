"""The DDS scenarios of test_ros_dds.py, run INSIDE a loopback-only network namespace (the test
starts this file under ``unshare --net``): it launches the real ``select2plan ros ...`` commands
as child processes, watches and feeds them with a probe rclpy node, and prints one JSON object
(what it saw) as its last stdout line. Every wait is bounded; the children are killed at exit.

Usage: python ros_driver.py SCENARIO WORKDIR  (closed_loop | safety | slow_vlm | topics | yolo)
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image
from std_msgs.msg import String

CLI = [sys.executable, "-m", "select2plan.cli"]


class Child:
    """One ``select2plan`` command, its stdout/stderr in WORKDIR/<name>.out|.err."""

    def __init__(self, name: str, args: list[str], work: Path, cli: list[str] | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.name = name
        self.out = work / f"{name}.out"
        self.err = work / f"{name}.err"
        self.p = subprocess.Popen((cli or CLI) + args, cwd=work, stdout=self.out.open("w"),
                                  stderr=self.err.open("w"), env=env)

    def wait(self, timeout: float) -> int | None:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)


class Probe:
    """The test's rclpy node: records cmd_vel, status, sim/status; publishes images."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("probe")
        self.lock = threading.Lock()
        self.cmds: list[tuple[float, float, float]] = []
        self.status: list[tuple[float, dict[str, Any]]] = []
        self.node.create_subscription(Twist, "cmd_vel", self._cmd, 50)
        self.node.create_subscription(String, "status", self._status, 50)
        self.paths: list[tuple[str, list[list[float]]]] = []
        self.annotated: list[tuple[int, int, str]] = []
        # plan / annotated_image are latched: a probe that discovers the node after the first
        # plan still receives it
        from rclpy.qos import DurabilityPolicy, QoSProfile

        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(PathMsg, "plan", self._path, latched)
        self.node.create_subscription(Image, "annotated_image", self._annotated, latched)
        self.image_pub = self.node.create_publisher(Image, "image", 2)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def _cmd(self, m: Twist) -> None:
        with self.lock:
            self.cmds.append((time.monotonic(), m.linear.x, m.angular.z))

    def _status(self, m: String) -> None:
        with self.lock:
            self.status.append((time.monotonic(), json.loads(m.data)))

    def _path(self, m: PathMsg) -> None:
        with self.lock:
            self.paths.append((m.header.frame_id, [[p.pose.position.x, p.pose.position.y]
                                                   for p in m.poses]))

    def _annotated(self, m: Image) -> None:
        with self.lock:
            self.annotated.append((m.width, m.height, m.encoding))

    def cmds_since(self, t: float) -> list[tuple[float, float, float]]:
        with self.lock:
            return [c for c in self.cmds if c[0] >= t]

    def status_since(self, t: float) -> list[dict[str, Any]]:
        with self.lock:
            return [s for ts, s in self.status if ts >= t]

    def wait_for(self, pred: Any, timeout: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if pred():
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.shutdown()


class Camera:
    """Publishes prepared frames on ``image`` at ``rate`` Hz while ``on`` (a thread)."""

    def __init__(self, probe: Probe, frames: list[Any], rate: float = 4.0) -> None:
        self.probe, self.frames, self.rate = probe, frames, rate
        self.on = threading.Event()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        i = 0
        while not self.done.is_set():
            if self.on.is_set():
                msg = self.frames[i % len(self.frames)]
                msg.header.stamp = self.probe.node.get_clock().now().to_msg()
                self.probe.image_pub.publish(msg)
                i += 1
            time.sleep(1.0 / self.rate)

    def close(self) -> None:
        self.done.set()
        self.thread.join(5)


def _frames(width: int = 960, height: int = 720) -> tuple[Any, list[Any]]:
    """The sim's scene and its camera calibration, and two frames of the robot at the start."""
    from select2plan.envs import generate_frames, generate_scene
    from select2plan.ros.messages import fill_image

    frame = list(generate_frames(1, 0, rooms=1, cameras=1))[-1]
    scene = generate_scene(0, 0, 0, width=width, height=height)
    goal = (frame.goal.floor_x, frame.goal.floor_y)
    msgs = [fill_image(Image(), scene.render(frame.robot.floor, goal_floor=goal,
                                             noise_seed=i).image) for i in range(2)]
    return scene, msgs


def _moving(c: tuple[float, float, float]) -> bool:
    return (c[1], c[2]) != (0.0, 0.0)


def _sigint(child: Child, probe: Probe) -> dict[str, Any]:
    """SIGINT the node; what it published afterwards and how it exited."""
    t = time.monotonic()
    child.p.send_signal(signal.SIGINT)
    rc = child.wait(30)
    time.sleep(0.5)
    after = probe.cmds_since(t)
    return {"rc": rc, "cmds_after": [[v, w] for _, v, w in after]}


def _start_sim(work: Path, kids: list[Child], t0: float, seed: int = 0, frame: int = 0
               ) -> Child:
    """``ros sim-tpv`` (start/goal ``frame`` of ``seed``) that writes the calibration folder
    CAL and exits when done; returns once CAL is written (within 60 s of ``t0``)."""
    sim = Child("sim", ["ros", "sim-tpv", "--calibration-out", "CAL", "--exit-on-done",
                        "--max-time", "170", "--seed", str(seed), "--frame", str(frame)], work)
    kids.append(sim)
    while not (work / "CAL" / "calibration.json").exists():
        assert time.monotonic() - t0 < 60 and sim.p.poll() is None, "no calibration"
        time.sleep(0.2)
    return sim


def closed_loop(work: Path, probe: Probe, kids: list[Child]) -> dict[str, Any]:
    t0 = time.monotonic()
    sim = _start_sim(work, kids, t0)
    tpv = Child("tpv", ["ros", "tpv", "--calibration", "CAL", "--vlm", "geometric"], work)
    kids.append(tpv)
    sim_rc = sim.wait(200)
    wall = time.monotonic() - t0
    moving = [c for c in probe.cmds_since(t0) if _moving(c)]
    states = sorted({s["state"] for s in probe.status_since(t0)})
    stop = _sigint(tpv, probe)
    out = sim.out.read_text().strip()
    sim_doc = json.loads(out) if out else None
    return {"sim_rc": sim_rc, "sim": sim_doc, "wall_s": round(wall, 1),
            "paths": probe.paths[:3], "n_paths": len(probe.paths),
            "annotated": probe.annotated[:1],
            "moving_cmds": len(moving), "states": states, "sigint": stop,
            "max_v": max((c[1] for c in moving), default=0.0)}


def safety(work: Path, probe: Probe, kids: list[Child]) -> dict[str, Any]:
    from select2plan.ros.messages import fill_image
    from select2plan.ros.sim_node import scene_calibration

    scene, frames = _frames()
    cam = Camera(probe, frames)
    try:
        # 0. no calibration folder yet: held stopped, says so, keeps running; then it appears
        tpv = Child("tpv", ["ros", "tpv", "--calibration", "CAL", "--vlm", "geometric",
                            "--image-timeout", "1.5", "--pose-timeout", "30"], work)
        kids.append(tpv)
        res: dict[str, Any] = {}
        t_0 = time.monotonic()
        cam.on.set()
        probe.wait_for(lambda: len(probe.status_since(t_0)) >= 3, 60)
        time.sleep(3.0)  # a few calibration retries
        res["no_cal_cmds"] = [[v, w] for t, v, w in probe.cmds_since(t_0)]
        res["no_cal_status"] = probe.status_since(t_0)[-1:]
        res["alive_without_cal"] = tpv.p.poll() is None
        scene_calibration(scene).save(work / "CAL")
        t0 = time.monotonic()
        res["tracked"] = probe.wait_for(lambda: any(map(_moving, probe.cmds_since(t0))), 120)
        # 1. the camera stops: zero within image_timeout (+ one control period and transport)
        cam.on.clear()
        t1 = time.monotonic()
        time.sleep(4.0)
        res["after_stale"] = [[v, w] for t, v, w in probe.cmds_since(t1 + 2.0)]
        res["stale_status"] = [s for s in probe.status_since(t1 + 2.0)][-1:]
        # a frame delivered late (taken 3 s ago, arriving now: a backlog) is stale too
        late = frames[0]
        t_late = time.monotonic()
        for _ in range(3):
            stamp = probe.node.get_clock().now().nanoseconds - 3_000_000_000
            late.header.stamp.sec, late.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            probe.image_pub.publish(late)
            time.sleep(0.25)
        time.sleep(1.0)
        res["after_late"] = [[v, w] for t, v, w in probe.cmds_since(t_late)]
        # 2. bad frames: an unknown encoding, then a frame of another size
        bad = Image()
        bad.width, bad.height, bad.encoding, bad.step = 4, 2, "yuv422", 8
        bad.data = bytes(16)
        small = fill_image(Image(), np.zeros((240, 320, 3), np.uint8))
        for name, msg in (("encoding", bad), ("size", small)):
            cam.frames = [msg]
            t2 = time.monotonic()
            cam.on.set()
            time.sleep(3.0)
            cam.on.clear()
            res[f"bad_{name}_cmds"] = [[v, w] for t, v, w in probe.cmds_since(t2)]
            res[f"bad_{name}_status"] = [s for s in probe.status_since(t2)][-1:]
        res["alive_after_bad"] = tpv.p.poll() is None
        # 3. good frames again: it plans and drives again
        cam.frames = frames
        t3 = time.monotonic()
        cam.on.set()
        res["recovered"] = probe.wait_for(lambda: any(map(_moving, probe.cmds_since(t3))), 120)
        # 4. SIGINT while driving: a zero command on the way out
        res["moving_before_sigint"] = _moving(probe.cmds_since(t3)[-1]) if res["recovered"] \
            else False
        res["sigint"] = _sigint(tpv, probe)
        res["stderr"] = tpv.err.read_text()
        return res
    finally:
        cam.close()


def slow_vlm(work: Path, probe: Probe, kids: list[Child]) -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).parent))
    from stubs import LoopbackServer, Reply, openai_answer

    from select2plan.ros.sim_node import scene_calibration

    delay = 4.0
    plan = json.dumps({"labels": [1], "dangerous": [], "explanation": "stub: toward 1"})

    def respond(_req: Any) -> Reply:
        time.sleep(delay)  # a slow VLM
        return openai_answer(plan, tin=100, tout=7)

    scene, frames = _frames()
    scene_calibration(scene).save(work / "CAL")
    cam = Camera(probe, frames)
    with LoopbackServer(respond, lifetime_s=200) as server:
        try:
            tpv = Child("tpv", ["ros", "tpv", "--calibration", "CAL", "--vlm", "openai",
                                "--base-url", server.url + "/v1", "--model", "stub-vlm",
                                "--pose-timeout", "60", "--image-timeout", "10",
                                "--control-rate", "10"], work)
            kids.append(tpv)
            t0 = time.monotonic()
            cam.on.set()
            res: dict[str, Any] = {}
            res["got_request"] = probe.wait_for(lambda: len(server.requests) >= 1, 120)
            t_req = time.monotonic()
            res["planned"] = probe.wait_for(
                lambda: any(s.get("plans", 0) >= 1 for s in probe.status_since(t0)), 60)
            t_plan = time.monotonic()
            # up to half a second before the status said planned: the step that takes the
            # plan publishes its first command before its status
            pending = [c for c in probe.cmds_since(t_req) if c[0] <= t_plan - 0.5]
            res["pending_s"] = round(t_plan - 0.5 - t_req, 2)
            res["cmds_while_pending"] = len(pending)
            res["pending_all_zero"] = all(not _moving(c) for c in pending)
            res["pending_states"] = sorted({s["state"] for s in probe.status_since(t_req)
                                            if s.get("plans", 0) == 0})
            res["moving"] = probe.wait_for(lambda: any(map(_moving, probe.cmds_since(t_plan))),
                                           30)
            res["labels"] = next((s["labels"] for s in probe.status_since(t_req)
                                  if s.get("plans", 0) >= 1), None)
            req = server.requests[0]
            body = req.body or {}
            content = (body.get("messages") or [{}])[-1].get("content")
            res["request_path"] = req.path
            res["request_model"] = body.get("model")
            res["request_has_image"] = "image_url" in json.dumps(content)[:100000]
            res["sigint"] = _sigint(tpv, probe)
            return res
        finally:
            cam.close()


def topics(work: Path, probe: Probe, kids: list[Child]) -> dict[str, Any]:
    """The other inputs and outputs, in a namespace: image/compressed (PNG), robot_pose
    (PoseStamped, floor), goal (PointStamped, floor), cmd_vel as TwistStamped."""
    from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped
    from sensor_msgs.msg import CompressedImage

    from select2plan._deps import cv2_module
    from select2plan.envs import generate_frames, generate_scene
    from select2plan.ros.messages import yaw_to_quaternion
    from select2plan.ros.sim_node import scene_calibration

    cv2 = cv2_module()
    frame = list(generate_frames(1, 0, rooms=1, cameras=1))[-1]
    scene = generate_scene(0, 0, 0, width=960, height=720)
    scene_calibration(scene).save(work / "CAL")
    # the picture shows no marker and no disc: robot and goal come from the topics
    img = scene.render((100.0, 100.0, 0.0), goal_floor=None).image
    comp = CompressedImage()
    comp.format = "png"
    comp.data = cv2.imencode(".png", img)[1].tobytes()
    node = probe.node
    stamped: list[tuple[float, float, float, str]] = []
    node.create_subscription(TwistStamped, "/r1/cmd_vel", lambda m: stamped.append(
        (time.monotonic(), m.twist.linear.x, m.twist.angular.z, m.header.frame_id)), 50)
    status: list[dict[str, Any]] = []
    node.create_subscription(String, "/r1/status", lambda m: status.append(json.loads(m.data)),
                             50)
    img_pub = node.create_publisher(CompressedImage, "/r1/image/compressed", 2)
    pose_pub = node.create_publisher(PoseStamped, "/r1/robot_pose", 2)
    goal_pub = node.create_publisher(PointStamped, "/r1/goal", 2)
    tpv = Child("tpv", ["ros", "tpv", "--calibration", "CAL", "--vlm", "geometric",
                        "--compressed", "--twist-stamped", "--robot-source", "topic",
                        "--goal-source", "topic", "--ros-args", "-r", "__ns:=/r1", "-p",
                        "control_rate:=8.0"], work)
    kids.append(tpv)
    r, g = frame.robot.floor, frame.goal
    done = threading.Event()

    def feed() -> None:
        while not done.is_set():
            stamp = node.get_clock().now().to_msg()
            comp.header.stamp = stamp
            img_pub.publish(comp)
            ps = PoseStamped()
            ps.header.stamp, ps.header.frame_id = stamp, "floor"
            ps.pose.position.x, ps.pose.position.y = r.x, r.y
            q = yaw_to_quaternion(r.theta)
            (ps.pose.orientation.x, ps.pose.orientation.y, ps.pose.orientation.z,
             ps.pose.orientation.w) = q
            pose_pub.publish(ps)
            gp = PointStamped()
            gp.header.stamp, gp.header.frame_id = stamp, "floor"
            gp.point.x, gp.point.y = g.floor_x, g.floor_y
            goal_pub.publish(gp)
            time.sleep(0.25)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        moving = probe.wait_for(lambda: any(_moving((c[0], c[1], c[2])) for c in stamped), 120)
        # the status topic and cmd_vel are separate publishers: the first moving twist can
        # arrive before the 'tracking' status that goes with it (seen on a loaded CI machine)
        probe.wait_for(lambda: any(s["state"] == "tracking" for s in status), 30)
        res: dict[str, Any] = {"moving": moving, "frame_ids": sorted({c[3] for c in stamped}),
                               "states": sorted({s["state"] for s in status}),
                               "errors": sorted({s["error"] for s in status if s["error"]})}
        tpv.p.send_signal(signal.SIGINT)
        t = time.monotonic()
        res["rc"] = tpv.wait(30)
        time.sleep(0.5)
        res["cmds_after"] = [[v, w] for ts, v, w, _ in stamped if ts >= t]
        return res
    finally:
        done.set()
        th.join(5)


def yolo(work: Path, probe: Probe, kids: list[Child]) -> dict[str, Any]:
    """``ros tpv --robot-source yolo`` drives the sim robot toward the goal, the heading learned
    by the bootstrap (tests/yolo_boundary.py: the real CLI, node, ultralytics.YOLO from
    WORK/robot.pt and YoloLocator; only ``Model.predict`` is a box detector on the image).
    First, in namespaces /a1 and /a2 (robot_source given as ROS parameters, so the CLI's own
    check does not see it): weights that do not exist, and ultralytics not importable: each
    logged once, the robot stopped, the node alive."""
    here = Path(__file__).parent
    weights = work / "robot.pt"
    assert weights.is_file(), "the test saves the untrained YOLO weights first"
    node = probe.node
    seen: dict[str, list[Any]] = {"a1_cmd": [], "a2_cmd": [], "a1_st": [], "a2_st": [],
                                  "sim": []}
    for ns in ("a1", "a2"):
        node.create_subscription(Twist, f"/{ns}/cmd_vel", lambda m, ns=ns: seen[f"{ns}_cmd"].append(
            [m.linear.x, m.angular.z]), 50)
        node.create_subscription(String, f"/{ns}/status", lambda m, ns=ns: seen[f"{ns}_st"].append(
            json.loads(m.data)), 50)
    node.create_subscription(String, "sim/status", lambda m: seen["sim"].append(
        (time.monotonic(), json.loads(m.data))), 50)
    t0 = time.monotonic()
    # the test's scene is seed 0, frame 0; S2P_YOLO_SIM=seed,frame runs another, and
    # S2P_YOLO_ARGS adds flags to the tpv command line (diagnostics)
    seed, frame = (int(v) for v in os.environ.get("S2P_YOLO_SIM", "0,0").split(","))
    sim = _start_sim(work, kids, t0, seed, frame)
    # a fake ultralytics package that cannot be imported, ahead on the path of /a2
    fake = work / "no_ultralytics" / "ultralytics"
    fake.mkdir(parents=True, exist_ok=True)
    (fake / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'ultralytics'\", name='ultralytics')\n")
    env2 = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(fake.parent), os.environ.get("PYTHONPATH", "")])}
    base = ["ros", "tpv", "--calibration", "CAL", "--vlm", "geometric", "--ros-args"]
    a1 = Child("a1", base + ["-r", "__ns:=/a1", "-p", "robot_source:=yolo", "-p",
                            f"yolo_weights:={work / 'missing.pt'}"], work)
    a2 = Child("a2", base + ["-r", "__ns:=/a2", "-p", "robot_source:=yolo", "-p",
                            f"yolo_weights:={weights}"], work, env=env2)
    kids += [a1, a2]
    probe.wait_for(lambda: len(seen["a1_st"]) >= 8 and len(seen["a2_st"]) >= 8, 90)
    time.sleep(2.5)  # a calibration/locator retry (every 2 s) or more
    res: dict[str, Any] = {"bad": {}}
    for k, c in (("a1", a1), ("a2", a2)):
        res["bad"][k] = {"cmds": list(seen[f"{k}_cmd"]), "status": seen[f"{k}_st"][-1:],
                         "alive": c.p.poll() is None}
        c.p.send_signal(signal.SIGINT)
    for k, c in (("a1", a1), ("a2", a2)):
        res["bad"][k]["rc"] = c.wait(30)
        res["bad"][k]["stderr"] = c.err.read_text()
    # the closed loop with the YOLO locator
    t1 = time.monotonic()
    tpv = Child("tpv", ["ros", "tpv", "--calibration", "CAL", "--vlm", "geometric",
                        "--robot-source", "yolo", "--yolo-weights", str(weights),
                        "--yolo-device", "cpu", "--yolo-imgsz", "320",
                        *os.environ.get("S2P_YOLO_ARGS", "").split()], work,
                cli=[sys.executable, str(here / "yolo_boundary.py")],
                env={**os.environ, "S2P_YOLO_SCENE": f"{seed},{frame},960,720"})
    kids.append(tpv)
    sim_rc = sim.wait(200)
    res["wall_s"] = round(time.monotonic() - t0, 1)
    with probe.lock:
        cmds = [c for c in probe.cmds if c[0] >= t1]
        status = [(t, s) for t, s in probe.status if t >= t1]
    first_track = next((t for t, s in status if s["state"] == "tracking"), None)
    res["states"] = sorted({s["state"] for _, s in status})
    res["headings"] = sorted({str(s.get("heading")) for _, s in status})
    res["first_track"] = first_track is not None
    # what was commanded before the first status with the heading known (the bootstrap's end;
    # the first plan is asked for only then, so the tracker's first turn comes seconds later):
    # the creep only (and zeros). Keyed on that status, not on the first "tracking" one: under
    # load the probe may take the tracker's first commands before that status (one run did)
    first_known = next((t for t, s in status if s.get("heading") == "known"), None)
    res["before_track"] = sorted({(v, w) for t, v, w in cmds
                                  if first_known is None or t < first_known - 0.3})
    res["moving_cmds"] = sum(1 for c in cmds if _moving(c))
    # the learned heading against the simulator's: the first status with a known heading,
    # while the robot stands (planning), and the sim's pose at that time
    known = next(((t, s) for t, s in status if s.get("heading") == "known" and s.get("pose")),
                 None)
    res["heading_check"] = None
    if known is not None:
        t_k, s_k = known
        sim_at = min(seen["sim"], key=lambda ts: abs(ts[0] - t_k), default=None)
        if sim_at is not None:
            d = s_k["pose"][2] - sim_at[1]["pose"][2]
            res["heading_check"] = {"node": s_k["pose"], "sim": sim_at[1]["pose"],
                                    "err_deg": abs(math.degrees(math.atan2(math.sin(d),
                                                                           math.cos(d)))),
                                    "state": s_k["state"]}
    # the node's pose against the simulator's over the run (what a miss is diagnosed from)
    res["trace"] = []
    for t, s in status:
        sim_at = min(seen["sim"], key=lambda ts: abs(ts[0] - t), default=None)
        if s.get("pose") and sim_at is not None:
            res["trace"].append([round(t - t1, 2), s["state"], [round(x, 3) for x in s["pose"]],
                                 [round(x, 3) for x in sim_at[1]["pose"]]])
    res["sigint"] = _sigint(tpv, probe)
    out = sim.out.read_text().strip()
    res["sim_rc"], res["sim"] = sim_rc, json.loads(out) if out else None
    res["tpv_err"] = tpv.err.read_text()[-4000:]
    return res


def main() -> int:
    scenario, work = sys.argv[1], Path(sys.argv[2])
    work.mkdir(parents=True, exist_ok=True)
    kids: list[Child] = []
    probe = Probe()
    try:
        res = {"closed_loop": closed_loop, "safety": safety, "slow_vlm": slow_vlm,
               "topics": topics, "yolo": yolo}[scenario](
            work, probe, kids)
    finally:
        for k in kids:
            k.kill()
        probe.close()
    print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
