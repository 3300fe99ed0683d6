"""The ROS 2 nodes over real rclpy and Fast DDS. Each test runs tests/ros_driver.py (which starts
the real ``select2plan ros ...`` commands and a probe node) inside a network namespace with only
loopback (``unshare --net``, then ``ip link set lo up``; root, as CI runs), with its own
``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, bounded in time; the whole
process group is killed when it ends or overruns."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import select2plan

DRIVER = Path(__file__).with_name("ros_driver.py")
_DOMAINS = iter(range(61, 101))


def run_in_netns(scenario: str, work: Path, timeout: float) -> dict[str, Any]:
    """Run one driver scenario in a loopback-only network namespace; its JSON result."""
    path = [str(Path(select2plan.__file__).parent.parent), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "ROS_DOMAIN_ID": str(next(_DOMAINS)),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join(p for p in path if p)}
    cmd = ["unshare", "--net", "--", "sh", "-c", 'ip link set lo up && exec "$0" "$@"',
           sys.executable, str(DRIVER), scenario, str(work)]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate(10)
        logs = {f.name: f.read_text()[-3000:] for f in work.glob("*.err")}
        pytest.fail(f"{scenario}: over {timeout} s; driver stderr: {err[-3000:]}; logs: {logs}")
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # whatever the driver left behind
        except ProcessLookupError:
            pass
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    logs = {f.name: f.read_text()[-3000:] for f in work.glob("*.err")}
    assert p.returncode == 0 and lines, f"{scenario}: rc {p.returncode}: {err[-3000:]} {logs}"
    res: dict[str, Any] = json.loads(lines[-1])
    res["_logs"] = logs
    return res


def _all_zero(cmds: list[list[float]]) -> bool:
    return bool(cmds) and all(v == 0.0 and w == 0.0 for v, w in cmds)


def _stopped(cmds: list[list[float]]) -> bool:
    """Some zero command, and nothing but zero commands from the first one on."""
    first = next((i for i, (v, w) in enumerate(cmds) if v == 0.0 and w == 0.0), None)
    return first is not None and _all_zero(cmds[first:])


def test_closed_loop_over_dds_reaches_the_goal_with_the_geometric_planner(tmp_path) -> None:
    """The must-hold: sim-tpv --calibration-out CAL --exit-on-done and tpv --calibration CAL
    --vlm geometric reach the goal (the sim exits 0) within 3 minutes."""
    r = run_in_netns("closed_loop", tmp_path, timeout=240)
    assert r["sim_rc"] == 0, (r["sim"], r["_logs"])
    assert r["sim"]["reached"] and not r["sim"]["collided"], r["sim"]
    # within 3 minutes of simulated time (the sim's clock; wall time is the benchmark's concern,
    # and the 240 s bound above stops a run that hangs)
    assert r["sim"]["t"] <= 180, r["sim"]
    assert r["moving_cmds"] > 0 and "tracking" in r["states"]
    # each plan on `plan` in the floor frame, from the robot (the sim's start, 2.37, 1.94 m
    # for seed 0 frame 0) through its waypoints; the frame the planner saw on annotated_image
    assert r["n_paths"] >= 1 and r["paths"][0][0] == "floor" and len(r["paths"][0][1]) >= 2
    assert r["paths"][0][1][0] == pytest.approx([2.373, 1.936], abs=0.05)
    assert r["annotated"] == [[960, 720, "bgr8"]]
    # SIGINT stops it: from the first zero command on, only zero commands (a command published
    # just before the signal may still be in flight when it is sent)
    assert r["sigint"]["rc"] == 0 and _stopped(r["sigint"]["cmds_after"]), r["sigint"]


def test_stale_image_bad_input_and_sigint_stop_the_robot(tmp_path) -> None:
    r = run_in_netns("safety", tmp_path, timeout=420)
    # no calibration folder yet: stopped, the status names it, the node runs on and picks it up
    assert _all_zero(r["no_cal_cmds"]) and r["alive_without_cal"], r
    assert "does not exist" in r["no_cal_status"][0]["error"]
    assert r["no_cal_status"][0]["state"] == "failed"
    assert r["stderr"].count("does not exist") == 1, r["stderr"]
    assert r["tracked"], r["_logs"]
    # a stale image stops the robot: every command 2 s after the last frame (1.5 s timeout) is 0
    assert _all_zero(r["after_stale"]), r["after_stale"]
    assert "image_timeout" in (r["stale_status"][0]["error"] or "")
    # ... and a frame that arrives late (its stamp 3 s old) does not restart it
    assert _all_zero(r["after_late"]), r["after_late"]
    # bad input: the robot stays stopped, the status says what is wrong, the node keeps running
    assert _all_zero(r["bad_encoding_cmds"]) and _all_zero(r["bad_size_cmds"])
    assert "unknown encoding 'yuv422'" in r["bad_encoding_status"][0]["error"]
    assert "320x240" in r["bad_size_status"][0]["error"]
    assert r["bad_size_status"][0]["state"] == "failed"
    assert r["alive_after_bad"] and r["recovered"]
    # ... logged once each (about ten bad frames were sent of each kind)
    assert r["stderr"].count("unknown encoding 'yuv422'") == 1, r["stderr"]
    assert r["stderr"].count("is 320x240 but the calibration") == 1, r["stderr"]
    # SIGINT while driving: the last command it sends is zero
    assert r["moving_before_sigint"]
    assert r["sigint"]["rc"] == 0 and r["sigint"]["cmds_after"], r["sigint"]
    assert r["sigint"]["cmds_after"][-1] == [0.0, 0.0]


def test_slow_vlm_never_blocks_the_control_timer(tmp_path) -> None:
    """A VLM (OpenAI-compatible client against a loopback stub) that takes 4 s per answer: the
    zero cmd_vel keeps coming at the control rate while the plan is pending; then it drives."""
    r = run_in_netns("slow_vlm", tmp_path, timeout=300)
    assert r["got_request"] and r["planned"], r["_logs"]
    assert r["request_path"].endswith("/chat/completions") and r["request_model"] == "stub-vlm"
    assert r["request_has_image"]
    # 10 Hz for the >= 4 s the answer takes: at least half the commands arrive (a loaded CI
    # machine), every one of them zero, the status 'planning'
    assert r["pending_s"] >= 3.0, r
    assert r["cmds_while_pending"] >= 0.5 * 10 * r["pending_s"], r
    assert r["pending_all_zero"] and "planning" in r["pending_states"], r
    assert r["moving"] and r["labels"] == [1]
    assert r["sigint"]["rc"] == 0 and r["sigint"]["cmds_after"], r["sigint"]
    assert r["sigint"]["cmds_after"][-1] == [0.0, 0.0], r["sigint"]


def test_compressed_image_pose_and_goal_topics_twist_stamped_in_a_namespace(tmp_path) -> None:
    """image/compressed (PNG), robot_pose and goal (floor frame) instead of the marker and the
    disc, cmd_vel as TwistStamped, all under __ns:=/r1 given after --ros-args."""
    r = run_in_netns("topics", tmp_path, timeout=240)
    assert r["moving"], r
    assert r["frame_ids"] == ["base_link"] and "tracking" in r["states"], r
    assert r["rc"] == 0 and r["cmds_after"] and r["cmds_after"][-1] == [0.0, 0.0], r


def test_yolo_robot_source_bootstraps_the_heading_and_reaches_the_goal(tmp_path) -> None:
    """``ros tpv --robot-source yolo --yolo-weights W.pt`` learns the heading of the sim robot
    of ``ros sim-tpv`` by the bootstrap's creep, then tracks its plan to the goal without a
    collision. W.pt is a real, untrained YOLOv8n the test
    builds (no download); ultralytics.YOLO loads it and YoloLocator reads real Results/Boxes,
    but an untrained model detects nothing, so the one replaced piece is ``Model.predict``:
    tests/yolo_boundary.py answers with the box of the robot found in the image by background
    subtraction (the image only, no pose from the simulator; a box and no heading, as a YOLO
    gives). The node
    logic is not replaced: the heading comes from the bootstrap's creep. Before that, weights
    that do not exist and ultralytics that cannot be imported (robot_source given as ROS
    parameters) each stop the robot with one logged error and the node stays alive."""
    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    YOLO("yolov8n.yaml").save(str(tmp_path / "robot.pt"))
    r = run_in_netns("yolo", tmp_path, timeout=330)
    bad = r["bad"]
    for k, what in (("a1", "is not an existing file"), ("a2", 'pip install "select2plan[yolo]"')):
        assert bad[k]["alive"] and bad[k]["rc"] == 0, (k, bad[k])
        assert _all_zero(bad[k]["cmds"]), (k, bad[k]["cmds"][-5:])
        assert bad[k]["status"][0]["state"] == "failed", bad[k]["status"]
        assert what in bad[k]["status"][0]["error"], bad[k]["status"]
        assert bad[k]["stderr"].count(what) == 1, (k, bad[k]["stderr"])
    # the closed loop: the heading learned by the creep, nothing but the creep before the heading
    # is known, the goal reached (the sim exits 0) without a collision within 3 minutes of
    # simulated time. (It missed in 2 of 10 runs before the robot track's chord correction and
    # the tracker's aim: the trace below shows the node's pose against the sim's.)
    assert r["sim_rc"] == 0, (r["sim"], r["tpv_err"], r["trace"][-5:], r["_logs"])
    assert r["sim"]["reached"] and not r["sim"]["collided"] and r["sim"]["t"] <= 180, r["sim"]
    assert r["moving_cmds"] > 0, r
    assert "bootstrapping" in r["states"] and "tracking" in r["states"], r["states"]
    assert {"creep", "known"} <= set(r["headings"]), r["headings"]
    before = {tuple(c) for c in r["before_track"]}
    assert r["first_track"] and before <= {(0.0, 0.0), (0.05, 0.0)}, r["before_track"]
    assert (0.05, 0.0) in before, r["before_track"]
    hc = r["heading_check"]
    assert hc is not None and hc["err_deg"] < 10.0, hc
    assert "heading bootstrap: heading" in r["tpv_err"]
    assert r["sigint"]["rc"] == 0 and _stopped(r["sigint"]["cmds_after"]), r["sigint"]
    print(json.dumps({"reached": r["sim"]["reached"], "sim_t": r["sim"]["t"], "wall_s": r["wall_s"],
                      "distance": r["sim"]["distance"], "heading": hc}))
