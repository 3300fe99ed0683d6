"""The AI2-THOR adapter against the real ``ai2thor`` Python side and a fake Unity peer that
refuses what Unity refuses (:mod:`fake_thor`, read from allenai/ai2thor's Unity sources).

What is real: ``ai2thor.controller.Controller`` (started with ``start_unity=False``, i.e. its
"Unity editor" mode, which uses ``ai2thor.build.EditorBuild`` and downloads nothing), its
``ai2thor.fifo_server.FifoServer`` (named pipes, msgpack metadata, raw image fields),
``ai2thor.server.Event`` and ``ai2thor.util.metrics``. Any attempt to look up or download a
Unity build fails the test. No sockets: the pipes are files in a temporary folder.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from typing import Any

import ai2thor.build
import ai2thor.controller
import ai2thor.downloader
import numpy as np
import pytest
from ai2thor.fifo_server import FifoServer
from ai2thor.util import metrics
from fake_thor import FakeUnity, H, W, Y

import select2plan.envs
import select2plan.envs.fpv
from select2plan.envs.fpv import ai2thor as thor
from select2plan.envs.fpv.ai2thor import (
    KNOWN_SCENES_PER_TYPE,
    AI2ThorEnv,
    NoPathError,
    clean_horizon,
    ithor_scenes,
    scene_type_of,
    thor_types,
)
from select2plan.envs.fpv.base import (
    SCENE_TYPES,
    TEST_OBJECTS,
    TRAIN_OBJECTS,
    AgentState,
    EpisodeSpec,
    FPVEnvError,
    FPVEnvironment,
)
from select2plan.envs.fpv.commands import CommandSet
from select2plan.errors import InputError, MissingDependencyError, Select2PlanError
from select2plan.eval.fpv import FPVEvaluation, run_episode
from select2plan.planners.base import Decision
from select2plan.planners.oracles.fpv import OracleFPVPlanner


@pytest.fixture
def unity(monkeypatch: pytest.MonkeyPatch) -> FakeUnity:
    """A FakeUnity attached to every FifoServer ai2thor starts; no build lookup or download."""
    fake = FakeUnity()
    real_start = FifoServer.start

    def start(self: FifoServer) -> None:
        real_start(self)
        fake.attach(self.server_pipe_path, self.client_pipe_path)

    def no_download(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the test tried to find or download a Unity build")

    monkeypatch.setattr(FifoServer, "start", start)
    monkeypatch.setattr(ai2thor.controller.Controller, "find_build", no_download)
    monkeypatch.setattr(ai2thor.build.Build, "download", no_download)
    monkeypatch.setattr(ai2thor.downloader, "download", no_download)
    yield fake
    for t in fake.threads:
        t.join(timeout=5)


CTRL_KW = {"start_unity": False, "server_class": FifoServer, "server_timeout": 10.0,
           "server_start_timeout": 10.0}


@pytest.fixture
def env(unity: FakeUnity) -> AI2ThorEnv:
    """An adapter that creates its own (real, Unity-less) Controller on first use."""
    e = AI2ThorEnv(platform=None, width=W, height=H, **CTRL_KW)
    yield e
    e.close()


def start_at(x: float, z: float, yaw: float = 0.0, horizon: float = 0.0) -> AgentState:
    return AgentState(position=(x, Y, z), rotation=yaw, horizon=horizon)


def episode(scene: str = "FloorPlan1", target: str = "Fridge", **kw: Any) -> EpisodeSpec:
    return EpisodeSpec(scene=scene, scene_type=scene_type_of(scene), target=target,
                       start=start_at(**kw) if kw else start_at(0.0, 0.0), episode_id="e0")


class Scripted:
    """A planner that answers from a list."""

    def __init__(self, commands: list[int]) -> None:
        self.commands = commands

    def decide(self, obs: Any, target: str, memory: Any, step: int) -> Decision:
        return Decision(self.commands[min(step, len(self.commands) - 1)], {}, "scripted")


# ---- scenes ------------------------------------------------------------------------------


def test_scene_lists_and_split() -> None:
    assert ithor_scenes("kitchen") == [f"FloorPlan{i}" for i in range(1, 31)]
    assert ithor_scenes("living_room")[0] == "FloorPlan201"
    assert ithor_scenes("bedroom")[-1] == "FloorPlan330"
    assert ithor_scenes("bathroom", "known") == [f"FloorPlan{i}" for i in range(401, 421)]
    assert ithor_scenes("bathroom", "novel") == [f"FloorPlan{i}" for i in range(421, 431)]
    assert len(ithor_scenes()) == 120 and len(ithor_scenes(split="novel")) == 40
    assert KNOWN_SCENES_PER_TYPE == 20
    for t in SCENE_TYPES:
        known, novel = ithor_scenes(t, "known"), ithor_scenes(t, "novel")
        assert len(known) == 20 and len(novel) == 10 and not set(known) & set(novel)
        assert known + novel == ithor_scenes(t)
        assert {scene_type_of(s) for s in ithor_scenes(t)} == {t}
    assert scene_type_of("FloorPlan212_physics") == "living_room"
    for bad in ("FloorPlan31", "FloorPlan_Train1_1", "kitchen"):
        with pytest.raises(ValueError, match="iTHOR"):
            scene_type_of(bad)
    with pytest.raises(ValueError, match="split"):
        ithor_scenes("kitchen", "train")
    with pytest.raises(ValueError, match="scene_type"):
        ithor_scenes("garage")


# ---- the fake refuses what Unity refuses -------------------------------------------------


def test_fake_unity_validates_like_unity(unity: FakeUnity) -> None:
    """Initialize's rules, the dispatcher's error codes (raised as ValueError by the real
    Controller), TeleportFull's checks, continuous moves, float noise, errorCode None."""
    refused = ai2thor.controller.Controller.__new__(ai2thor.controller.Controller)
    with pytest.raises(RuntimeError, match="'snapToGrid': 'True' is not supported"):
        refused.__init__(scene="FloorPlan1", width=W, height=H, rotateStepDegrees=30,
                         **CTRL_KW)
    refused.stop()
    ctrl = ai2thor.controller.Controller(scene="FloorPlan1", width=W, height=H,
                                         rotateStepDegrees=30, snapToGrid=False, **CTRL_KW)
    try:
        ev = ctrl.last_event
        assert ev.metadata["lastActionSuccess"] and ev.metadata["errorCode"] is None
        with pytest.raises(RuntimeError, match=r"fov must be set to \(0, 180\)"):
            ctrl.reset(scene="FloorPlan1", fieldOfView=180)
        with pytest.raises(RuntimeError, match=r"grid size must be in the range \(0,5\]"):
            ctrl.reset(scene="FloorPlan1", fieldOfView=90, gridSize=6)
        ctrl.reset(scene="FloorPlan1", gridSize=0.25)
        with pytest.raises(ValueError, match="Invalid action: Fly"):
            ctrl.step(action="Fly")
        assert ctrl.last_event.metadata["errorCode"] == "InvalidAction"
        with pytest.raises(ValueError, match="missing the following arguments: rotation,"
                                             "horizon,standing"):
            ctrl.step(action="TeleportFull", position={"x": 0.0, "y": Y, "z": 0.0})
        with pytest.raises(ValueError, match="invalid argument: 'speeed'"):
            ctrl.step(action="MoveAhead", speeed=2)
        assert ctrl.last_event.metadata["errorCode"] == "InvalidArgument"
        ev = ctrl.step(action="RotateRight", degrees=30)
        assert ev.metadata["errorCode"] is None
        yaw = ev.metadata["agent"]["rotation"]["y"]
        assert yaw != 30.0 and yaw == pytest.approx(30.0, abs=1e-4)  # float noise
        ev = ctrl.step(action="MoveAhead")  # continuous: along 30 degrees, off the grid
        x, z = ev.metadata["agent"]["position"]["x"], ev.metadata["agent"]["position"]["z"]
        assert (x, z) == pytest.approx((0.25 * math.sin(math.radians(30)),
                                        0.25 * math.cos(math.radians(30))))
        ev = ctrl.step(action="LookUp", degrees=30)
        assert ev.metadata["agent"]["cameraHorizon"] == pytest.approx(-30.00002)
        bad = ctrl.step(action="TeleportFull", position={"x": x, "y": Y, "z": z},
                        rotation={"x": 0, "y": 30, "z": 0}, horizon=-30.00002, standing=True)
        assert not bad.metadata["lastActionSuccess"]
        assert "Each horizon must be in [-30:60]. You gave -30.00002" in bad.metadata[
            "errorMessage"]
        assert bad.metadata["errorCode"] is None  # a thrown exception sets no code
        bad = ctrl.step(action="TeleportFull", position={"x": x, "y": Y, "z": z},
                        rotation={"x": 10, "y": 30, "z": 0}, horizon=0, standing=True)
        assert "pitch or roll" in bad.metadata["errorMessage"]
        bad = ctrl.step(action="TeleportFull", position={"x": -1.15, "y": Y, "z": -1.2},
                        rotation={"x": 0, "y": 0, "z": 0}, horizon=0, standing=True)
        assert "Collided with: DiningTable" in bad.metadata["errorMessage"]
        ok = ctrl.step(action="TeleportFull", position={"x": x, "y": Y, "z": z},
                       rotation={"x": 0, "y": 30, "z": 0}, horizon=-30, standing=True)
        assert ok.metadata["lastActionSuccess"]  # off the grid is fine without snapping
        bad = ctrl.step(action="GetShortestPath", objectType="CellPhone",
                        position={"x": 0, "y": Y, "z": 0}, rotation={"x": 0, "y": 0, "z": 0})
        assert "Multiple objects of type CellPhone were found in the scene, cannot " \
               "disambiguate." in bad.metadata["errorMessage"]
        bad = ctrl.step(action="GetShortestPath", objectType="Bed",
                        position={"x": 0, "y": Y, "z": 0}, rotation={"x": 0, "y": 0, "z": 0})
        assert "Object type Bed was not found in the scene." in bad.metadata["errorMessage"]
        ids = [o["objectId"] for o in bad.metadata["objects"]
               if o["objectType"] == "CellPhone"]
        enclosed = [o["objectId"] for o in bad.metadata["objects"]
                    if o["objectType"] == "CellPhone" and o["parentReceptacles"]]
        bad = ctrl.step(action="GetShortestPath", objectId=enclosed[0],
                        position={"x": 0, "y": Y, "z": 0}, rotation={"x": 0, "y": 0, "z": 0})
        assert "is not visible on navigation path" in bad.metadata["errorMessage"]
        assert len(ids) == 2
    finally:
        ctrl.stop()


# ---- 1: Initialize, off the grid ----------------------------------------------------------


def test_start_passes_initialize_and_everything_holds_off_grid(env: AI2ThorEnv,
                                                               unity: FakeUnity) -> None:
    assert isinstance(env, FPVEnvironment)
    assert env.controller is None  # nothing started before the first reset
    obs = env.reset(episode(x=0.5, z=0.25, yaw=90.0, horizon=30.0))
    assert isinstance(env.controller, ai2thor.controller.Controller)
    assert unity.sent("Reset") == [{"action": "Reset", "sceneName": "FloorPlan1_physics"}]
    (init,) = unity.sent("Initialize")
    assert init["rotateStepDegrees"] == 30 and init["snapToGrid"] is False
    assert init["gridSize"] == 0.25 and init["visibilityDistance"] == 1.5
    assert init["fieldOfView"] == 90 and unity.initialized and not unity.snap
    assert unity.sent("TeleportFull") == [{
        "action": "TeleportFull", "position": {"x": 0.5, "y": Y, "z": 0.25},
        "rotation": {"x": 0.0, "y": 90.0, "z": 0.0}, "horizon": 30.0, "standing": True}]
    assert obs.agent.position == (0.5, Y, 0.25) and obs.last_action_success
    # 30 degree turns and continuous moves leave the grid; teleporting back there works
    env.step("RotateLeft")  # 60 degrees
    moved = env.step("MoveAhead")
    x, _, z = moved.agent.position
    assert (x, z) == pytest.approx((0.5 + 0.25 * math.sin(math.radians(60)),
                                    0.25 + 0.25 * math.cos(math.radians(60))))
    assert abs(x / 0.25 - round(x / 0.25)) > 0.01  # off the grid
    env.step("RotateRight", degrees=90)
    back = env.step("Teleport", position=moved.agent.position, rotation=moved.agent.rotation,
                    horizon=moved.agent.horizon)
    assert back.last_action_success and back.agent.position == pytest.approx(
        moved.agent.position)
    # episodes start from GetReachablePositions, which is anchored at the agent, not at 0.25s
    unity.room("FloorPlan2").start = (0.1, 0.05)
    eps = env.episodes(scene_types=["kitchen"], objects=["Toaster"], scenes="known", n=2,
                       seed=1)
    for e in eps:
        assert env.reset(e).agent.position == pytest.approx(e.start.position)
    with pytest.raises(InputError, match="snapToGrid"):
        AI2ThorEnv(snap_to_grid=True, rotate_step=30)


def test_given_controller_is_reset_and_not_stopped(unity: FakeUnity) -> None:
    ctrl = ai2thor.controller.Controller(scene="FloorPlan2", width=W, height=H,
                                         snapToGrid=False, **CTRL_KW)
    try:
        env = AI2ThorEnv(controller=ctrl, width=W, height=H, grid_size=0.5, rotate_step=45,
                         visibility_distance=1.0, field_of_view=60)
        env.reset(episode("FloorPlan1", x=0.0, z=0.0))
        assert unity.sent("Reset")[-1]["sceneName"] == "FloorPlan1_physics"
        init = unity.sent("Initialize")[-1]
        assert (init["gridSize"], init["rotateStepDegrees"], init["snapToGrid"]) == (0.5, 45,
                                                                                    False)
        assert (init["visibilityDistance"], init["fieldOfView"]) == (1.0, 60)
        env.close()
        assert env.controller is ctrl and ctrl.step(action="Done").metadata["lastActionSuccess"]
    finally:
        ctrl.stop()


def test_step_sends_thor_actions(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=0.0))
    obs = env.step("MoveAhead")
    assert obs.agent.position == (0.0, Y, 0.25) and obs.last_action == "MoveAhead"
    obs = env.step("RotateRight")
    assert obs.agent.rotation == pytest.approx(30.0, abs=1e-3)
    obs = env.step("RotateLeft", degrees=60)
    assert obs.agent.rotation == pytest.approx(330.0, abs=1e-3)
    obs = env.step("LookDown")
    assert obs.agent.horizon == pytest.approx(30.0)
    obs = env.step("MoveBack")
    assert obs.last_action_success
    obs = env.step("Done")
    assert obs.last_action == "Done" and obs.last_action_success
    assert unity.sent("MoveAhead") == [{"action": "MoveAhead"}]
    assert unity.sent("RotateRight") == [{"action": "RotateRight", "degrees": 30.0}]
    assert unity.sent("RotateLeft") == [{"action": "RotateLeft", "degrees": 60.0}]
    assert unity.sent("LookDown") == [{"action": "LookDown", "degrees": 30.0}]
    with pytest.raises(InputError, match="unsupported action"):
        env.step("PickupObject")


def test_frame_is_bgr_of_thor_rgb(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode())
    obs = env.step("RotateRight")
    rgb = unity.last_rgb
    assert obs.frame.shape == (H, W, 3) and obs.frame.dtype == np.uint8
    assert obs.frame.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(obs.frame, rgb[..., ::-1])
    np.testing.assert_array_equal(env.controller.last_event.cv2img, obs.frame)


# ---- 2: shortest paths with several objects of a type -------------------------------------


def test_shortest_path_over_every_object_of_the_type(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=0.0, yaw=90.0))
    md = env.controller.last_event.metadata["objects"]
    phones = [o["objectId"] for o in md if o["objectType"] == "CellPhone"]
    assert len(phones) == 2  # one on the table, one in a closed cabinet
    got = env.shortest_path_length("CellPhone")
    sent = unity.sent("GetShortestPath")
    assert [a["objectId"] for a in sent] == phones and "objectType" not in sent[0]
    assert sent[0]["allowedError"] == thor.SHORTEST_PATH_ALLOWED_ERROR
    assert sent[0]["position"] == {"x": 0.0, "y": Y, "z": 0.0}
    assert sent[0]["rotation"] == {"x": 0.0, "y": 90.0, "z": 0.0}
    # the reachable one's path, as ai2thor.util.metrics measures it
    ctrl = env.controller
    ev = ctrl.step(action="GetShortestPath", objectId=phones[0],
                   position={"x": 0.0, "y": Y, "z": 0.0}, rotation={"x": 0, "y": 90, "z": 0})
    assert got == pytest.approx(metrics.path_distance(ev.metadata["actionReturn"]["corners"]))
    assert 0 < got < 3
    chairs = env.shortest_path_length("Chair")  # two chairs
    assert math.isfinite(chairs)
    with pytest.raises(NoPathError, match="no Bed"):
        env.shortest_path_length("Bed")
    env.reset(episode("FloorPlan301", "KeyChain", x=0.0, z=0.5))  # only in a closed drawer
    with pytest.raises(NoPathError, match="not visible on navigation path") as e:
        env.shortest_path_length("KeyChain")
    assert isinstance(e.value, ValueError) and isinstance(e.value, FPVEnvError)


# ---- 3 + 8: episodes are pathable, per scene type; failures are error rows ---------------


def test_episodes_are_pathable_and_counted_per_scene_type(env: AI2ThorEnv,
                                                          unity: FakeUnity) -> None:
    eps = env.episodes(scene_types=["kitchen", "bedroom"], objects=["CellPhone", "KeyChain",
                                                                    "Toaster"],
                       scenes="known", n=6, seed=3)
    assert len(eps) == 12
    assert [e.scene_type for e in eps].count("kitchen") == 6
    assert [e.scene_type for e in eps].count("bedroom") == 6
    assert "KeyChain" not in {e.target for e in eps}  # enclosed: never drawn
    for e in eps:
        assert e.target in {"CellPhone", "Toaster"}
        assert e.start.rotation % 30 == 0 and e.start.horizon == 0.0
        env.reset(e)
        assert math.isfinite(env.shortest_path_length(e.target))
    assert len({e.episode_id for e in eps}) == 12
    calls = len(unity.sent("GetReachablePositions"))
    again = env.episodes(scene_types=["kitchen", "bedroom"], objects=["CellPhone", "KeyChain",
                                                                      "Toaster"],
                         scenes="known", n=6, seed=3)
    assert again == eps and len(unity.sent("GetReachablePositions")) == calls  # cached
    with pytest.raises(InputError, match="no known kitchen scene holds"):
        env.episodes(scene_types=["kitchen"], objects=["Bed"], scenes="known", n=1, seed=0)


def test_a_failure_mid_run_is_an_error_row_and_the_run_goes_on(env: AI2ThorEnv,
                                                              unity: FakeUnity,
                                                              tmp_path) -> None:
    cmds = CommandSet.default()
    good = episode(target="Toaster", x=0.0, z=0.0)
    enclosed = EpisodeSpec("FloorPlan301", "bedroom", "KeyChain", start_at(0.0, 0.5),
                           "enclosed")

    class Flaky:
        """Raises on its third step, like a Unity that crashed."""

        def __init__(self) -> None:
            self.steps = 0

        def __getattr__(self, name: str) -> Any:
            return getattr(env, name)

        def step(self, action: str, **kw: Any) -> Any:
            self.steps += 1
            if self.steps == 3:
                raise TimeoutError("Unity did not answer")
            return env.step(action, **kw)

    flaky = Flaky()
    res = run_episode(flaky, Scripted([4]), good, cmds, max_steps=5)
    assert "TimeoutError: Unity did not answer" in res.env_error and not res.success
    res = run_episode(env, Scripted([0]), enclosed, cmds)
    assert "not visible on navigation path" in res.env_error and res.steps == 0
    out = tmp_path / "run"
    s = FPVEvaluation(env, Scripted([4, 0]), cmds,
                      [enclosed, EpisodeSpec(**{**good.__dict__, "episode_id": "ok"})], out,
                      {"env": "ai2thor", "planner": "scripted"}, max_steps=3).run()
    assert s["rows"] == 2 and s["failed_rows"] == 1 and s["env_errors"] == 1
    assert "not visible on navigation path" in s["first_error"]
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert rows[0]["env_error"] and not rows[1]["env_error"] and rows[1]["steps"] == "2"


# ---- 4: the oracle restores the pose -----------------------------------------------------


def test_the_oracle_teleports_back_when_a_probe_raises(env: AI2ThorEnv, unity: FakeUnity) -> None:
    obs = env.reset(episode(target="Toaster", x=0.0, z=-0.5, yaw=180.0))
    calls = {"n": 0}

    class Probing:
        visibility_distance = env.visibility_distance

        def __getattr__(self, name: str) -> Any:
            return getattr(env, name)

        def shortest_path_length(self, target: str, start: Any = None) -> float:
            calls["n"] += 1
            if calls["n"] % 2:  # every other probe: THOR finds no path from there
                raise NoPathError("Could not find path")
            return env.shortest_path_length(target, start)

    dec = OracleFPVPlanner(Probing(), CommandSet.default()).decide(obs, "Toaster", None, 0)
    assert dec.command in CommandSet.default().drawn and dec.error is None
    now = env.controller.last_event.metadata["agent"]
    assert (now["position"]["x"], now["position"]["z"]) == pytest.approx((0.0, -0.5))
    assert now["rotation"]["y"] == pytest.approx(180.0, abs=1e-3)
    assert calls["n"] == 7  # one probe per drawn command


# ---- 5: teleport horizons ----------------------------------------------------------------


def test_teleports_send_a_clean_current_horizon(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=0.0))
    up = env.step("LookUp")
    assert up.agent.horizon == pytest.approx(-30.00002) and up.agent.horizon < -30
    back = env.step("Teleport", position=up.agent.position, rotation=up.agent.rotation,
                    horizon=up.agent.horizon)
    assert back.last_action_success, back.error_message
    assert unity.sent("Teleport")[-1]["horizon"] == -30.0
    env.step("Teleport", position=(0.25, Y, 0.0))  # no horizon given: the current one is sent
    assert unity.sent("Teleport")[-1]["horizon"] == -30.0
    assert clean_horizon(60.000002) == 60.0 and clean_horizon(12.34567) == 12.346
    assert clean_horizon(-45) == -30.0


# ---- 6: success = the target type visible at DONE -----------------------------------------


def test_success_is_thors_visible_flag_not_the_pivot_distance(env: AI2ThorEnv,
                                                              unity: FakeUnity) -> None:
    bed = EpisodeSpec("FloorPlan301", "bedroom", "Bed", start_at(-0.5, 0.45, 135.0), "bed")
    obs = env.reset(bed)
    (b,) = [o for o in obs.objects if o.object_type == "Bed"]
    assert b.visible and b.distance > 1.5  # in view, but its pivot is far from the body
    assert [o.object_type for o in obs.visible_objects()].count("Bed") == 1
    res = run_episode(env, Scripted([0]), bed, CommandSet.default())
    assert res.done_issued and res.success
    # beyond visibilityDistance AI2-THOR reports it invisible, and DONE fails
    far = EpisodeSpec("FloorPlan301", "bedroom", "Bed", start_at(-1.25, 1.25, 135.0), "far")
    assert not run_episode(env, Scripted([0]), far, CommandSet.default()).success
    near = AI2ThorEnv(platform=None, width=W, height=H, visibility_distance=1.0, **CTRL_KW)
    try:
        near.reset(bed)
        assert unity.sent("Initialize")[-1]["visibilityDistance"] == 1.0
    finally:
        near.close()


# ---- 7: the object split -----------------------------------------------------------------


def test_paper_names_map_to_thor_types_and_absent_names_are_refused(env: AI2ThorEnv,
                                                                   unity: FakeUnity) -> None:
    assert thor_types("TableTop") == ("DiningTable", "CoffeeTable", "SideTable")
    assert thor_types("Lamp") == ("FloorLamp", "DeskLamp")
    assert thor_types("Mirror") == ("Mirror",)
    for name in TRAIN_OBJECTS + TEST_OBJECTS:
        thor_types(name)  # every paper name maps to real types
    with pytest.raises(InputError, match="not an AI2-THOR object type"):
        thor_types("Spaceship")
    eps = env.episodes(scene_types=list(SCENE_TYPES), objects=TRAIN_OBJECTS, scenes="known",
                       n=8, seed=0)
    targets = {e.target for e in eps}
    assert targets <= {t for n in TRAIN_OBJECTS for t in thor_types(n)}
    assert "TableTop" not in targets and "Lamp" not in targets
    lamps = env.episodes(scene_types=["living_room", "bedroom"], objects=["Lamp"],
                         scenes="known", n=3, seed=2)
    assert {e.target for e in lamps} <= {"FloorLamp", "DeskLamp"} and len(lamps) == 6
    with pytest.raises(InputError, match=r"\['Safe'\] are in no novel iTHOR scene"):
        env.episodes(scene_types=list(SCENE_TYPES), objects=["Toaster", "Safe"],
                     scenes="novel", n=1, seed=0)
    eps = env.episodes(scene_types=["kitchen"], objects=["Toaster", "Bed"], scenes="novel",
                       n=2, seed=0)
    assert env.absent_targets == ["Bed"] and {e.target for e in eps} == {"Toaster"}


# ---- 9: field of view --------------------------------------------------------------------


def test_the_vertical_field_of_view_is_converted(unity: FakeUnity, tmp_path) -> None:
    assert thor.horizontal_fov(90, 300, 300) == pytest.approx(90.0)
    assert thor.horizontal_fov(90, 400, 300) == pytest.approx(
        math.degrees(2 * math.atan(4 / 3)))
    env = AI2ThorEnv(platform=None, width=W, height=H, **CTRL_KW)
    try:
        assert env.horizontal_fov == pytest.approx(math.degrees(2 * math.atan(W / H)))
        ev = FPVEvaluation(env, Scripted([0]), CommandSet.default(), [], tmp_path / "r", {})
        assert ev.hfov == pytest.approx(env.horizontal_fov) and ev.hfov > 110
        # a Toaster 52 degrees to the side is in view of a 40 x 24 camera with a 90 degree
        # vertical field of view
        obs = env.reset(episode(target="Toaster", x=-0.6, z=0.0, yaw=310.0))
        (toaster,) = [o for o in obs.objects if o.object_type == "Toaster"]
        assert toaster.visible
    finally:
        env.close()


# ---- 10: platform and start errors -------------------------------------------------------


def test_cloud_rendering_names_what_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    real = thor._cloud_rendering_missing

    def probe() -> list[str]:  # a Linux machine without libvulkan and without NVIDIA driver
        return real(system="linux", find_library=lambda name: None, which=lambda name: None,
                    exists=lambda p: False)

    assert thor._cloud_rendering_missing(
        system="linux", find_library=lambda name: "libvulkan.so.1", which=lambda name: None,
        exists=lambda p: p == "/proc/driver/nvidia/version") == []
    assert len(thor._cloud_rendering_missing(
        system="darwin", find_library=lambda name: None, which=lambda name: None,
        exists=lambda p: False)) == 3
    monkeypatch.setattr(thor, "_cloud_rendering_missing", probe)
    started = []
    monkeypatch.setattr(ai2thor.controller.Controller, "__init__",
                        lambda self, **kw: started.append(kw))
    env = AI2ThorEnv()  # CloudRendering
    with pytest.raises(FPVEnvError) as e:
        env.reset(episode())
    msg = str(e.value)
    assert "libvulkan1" in msg and "vulkaninfo" in msg and "NVIDIA driver" in msg
    assert "--platform Linux64" in msg and started == [] and env.controller is None
    with pytest.raises(InputError, match="unknown ai2thor platform"):
        AI2ThorEnv(platform="Windows")


def test_a_missing_build_says_it_is_downloaded_on_first_use(monkeypatch) -> None:
    def no_build(self: Any, *a: Any) -> None:
        raise ValueError("Invalid commit_id: 5d0ab8 - no build exists for arch=Linux "
                         "platforms=CloudRendering")

    monkeypatch.setattr(ai2thor.controller.Controller, "find_build", no_build)
    monkeypatch.setattr(thor, "_cloud_rendering_missing", lambda: [])
    env = AI2ThorEnv()
    with pytest.raises(FPVEnvError, match="downloads its Unity build") as e:
        env.reset(episode())
    assert "on first use" in str(e.value) and "network" in str(e.value)
    assert "Invalid commit_id" in str(e.value)  # ai2thor's own words kept at the end


def test_a_controller_that_fails_to_start_is_stopped(unity: FakeUnity) -> None:
    env = AI2ThorEnv(platform=None, width=W, height=H, **CTRL_KW, snapToGrid=True)
    with pytest.raises(FPVEnvError, match="'snapToGrid': 'True' is not supported"):
        env.reset(episode())
    assert env.controller is None
    assert unity.closed.wait(5)  # the half-started Controller closed its pipes


# ---- 11: action errors are failed steps --------------------------------------------------


def test_refused_actions_are_failed_steps_with_unitys_message(env: AI2ThorEnv,
                                                              unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=0.0))
    obs = env.step("MoveAhead", speeed=2)
    assert not obs.last_action_success and "invalid argument: 'speeed'" in obs.error_message
    obs = env.step("TeleportFull", position=(0.0, Y, 0.25))  # no rotation
    assert not obs.last_action_success and "missing the following arguments: rotation" in \
        obs.error_message
    assert obs.agent.position == (0.0, Y, 0.0)
    obs = env.step("MoveAhead")  # the environment goes on
    assert obs.last_action_success
    env.reset(episode(x=0.0, z=0.7))  # facing the counter
    obs = env.step("MoveAhead")
    assert not obs.last_action_success and "is blocking Agent 0 from moving" in \
        obs.error_message
    with pytest.raises(FPVEnvError, match="cannot teleport") as refused:
        env.reset(episode(x=-1.15, z=-1.2))  # inside the dining table
    assert isinstance(refused.value, RuntimeError)


# ---- must hold: eval fpv --env ai2thor --------------------------------------------------


def test_eval_fpv_on_ai2thor_runs_20_episodes_per_scene_type(unity: FakeUnity, tmp_path,
                                                             run_cli, monkeypatch) -> None:
    """The CLI end to end on the real Controller + the fake Unity: 20 episodes per scene type
    with the oracle, multi-instance targets among them, SR and SPL at the end."""
    real = ai2thor.controller.Controller

    class Editor(real):  # the Unity "editor" mode: no download, the fake on the pipes
        def __init__(self, **kw: Any) -> None:
            super().__init__(**{**kw, **CTRL_KW, "width": W, "height": H})

    monkeypatch.setattr(ai2thor.controller, "Controller", Editor)
    out = tmp_path / "run"
    r = run_cli("eval", "fpv", "--env", "ai2thor", "--platform", "Linux64", "--episodes", "20",
                "--vlm", "oracle", "--visibility-distance", "1.5", "--out", str(out))
    assert r.code == 0, r.err
    s = json.loads((out / "summary.json").read_text())
    print({k: s[k] for k in ("sr", "spl", "episodes", "failed_rows", "env_errors")})
    assert s["episodes"] == 80 and 0 <= s["spl"] <= s["sr"] <= 1 and s["sr"] > 0.5
    assert {t: v["episodes"] for t, v in s["per_scene_type"].items()} == {
        t: 20 for t in SCENE_TYPES}
    assert s["env_errors"] == 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert all(0 < float(row["shortest_path_length"]) < 10 for row in rows)
    multi = [row for row in rows if row["target"] in {"CellPhone", "RemoteControl", "Mirror",
                                                      "SoapBottle"}]
    assert multi and any(row["success"] == "1" for row in multi)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["visibility_distance"] == 1.5 and manifest["platform"] == "Linux64"
    assert manifest["episodes_per_scene_type"] == 20
    init = unity.sent("Initialize")[-1]
    assert init["snapToGrid"] is False and init["rotateStepDegrees"] == 30


def test_eval_fpv_with_two_workers_gives_each_its_own_controller(tmp_path, run_cli,
                                                                monkeypatch) -> None:
    """`eval fpv --env ai2thor --workers 2`: two real Controllers (each on its own fake Unity),
    each driven by one worker thread, every episode run once, and the same per-episode
    outcome, SR and SPL as the sequential run."""
    import threading

    fakes: list[FakeUnity] = []
    real_start = FifoServer.start

    def start(self: FifoServer) -> None:  # one Unity per Controller, as the real build is
        real_start(self)
        fakes.append(FakeUnity())
        fakes[-1].attach(self.server_pipe_path, self.client_pipe_path)

    def no_download(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the test tried to find or download a Unity build")

    monkeypatch.setattr(FifoServer, "start", start)
    monkeypatch.setattr(ai2thor.controller.Controller, "find_build", no_download)
    monkeypatch.setattr(ai2thor.build.Build, "download", no_download)
    real = ai2thor.controller.Controller
    users: dict[int, set[int]] = {}  # controller -> the threads that stepped it
    met = threading.Barrier(2, timeout=60)  # both workers have begun before either goes on

    class Editor(real):  # the Unity "editor" mode: no download, a fake on the pipes
        def __init__(self, **kw: Any) -> None:
            super().__init__(**{**kw, **CTRL_KW, "width": W, "height": H})

        def step(self, action: Any = None, **kw: Any) -> Any:
            me = threading.get_ident()
            if me != threading.main_thread().ident:
                if not any(me in u for u in users.values()):
                    users.setdefault(id(self), set()).add(me)
                    met.wait()
                users.setdefault(id(self), set()).add(me)
            return super().step(action, **kw)

    monkeypatch.setattr(ai2thor.controller, "Controller", Editor)
    common = ("eval", "fpv", "--env", "ai2thor", "--platform", "Linux64", "--episodes", "3",
              "--scene-types", "kitchen,bedroom", "--vlm", "oracle")
    par = run_cli(*common, "--workers", "2", "--out", str(tmp_path / "par"))
    assert par.code == 0, par.err
    assert "2 workers (threads" in par.err
    assert len(fakes) == 2 and all(f.sent("Initialize") for f in fakes)
    assert len(users) == 2 and all(len(u) == 1 for u in users.values())
    assert len(set.union(*users.values())) == 2  # two threads, one Controller each
    fakes.clear()
    seq = run_cli(*common, "--out", str(tmp_path / "seq"))
    assert seq.code == 0, seq.err
    assert len(fakes) == 1
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("par", "seq"))
    assert a["episodes"] == b["episodes"] == 6 and (a["sr"], a["spl"]) == (b["sr"], b["spl"])
    assert a["sr"] > 0 and a["env_errors"] == 0
    cols = ("episode", "scene", "target", "success", "steps", "path_length",
            "shortest_path_length", "spl")
    rows = [[{c: r[c] for c in cols} for r in csv.DictReader(open(tmp_path / d / "episodes.csv"))]
            for d in ("par", "seq")]
    assert rows[0] == rows[1]


# ---- packaging ---------------------------------------------------------------------------


def test_missing_ai2thor_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ai2thor.controller", None)
    env = AI2ThorEnv(platform=None)
    with pytest.raises(ImportError, match=r'pip install "select2plan\[ai2thor\]"') as missing:
        env.reset(episode())
    assert isinstance(missing.value, MissingDependencyError)
    assert missing.value.extra == "ai2thor" and "--env offline" in str(missing.value)
    assert env.controller is None  # nothing was started


def test_arguments_are_checked() -> None:
    with pytest.raises(InputError, match="rotate_step"):
        AI2ThorEnv(rotate_step=70)
    with pytest.raises(InputError, match="field_of_view"):
        AI2ThorEnv(field_of_view=180)
    with pytest.raises(InputError, match="grid_size"):
        AI2ThorEnv(grid_size=6)
    with pytest.raises(FPVEnvError, match="reset"):
        AI2ThorEnv().step("MoveAhead")
    with pytest.raises(FPVEnvError, match="reset"):
        AI2ThorEnv().shortest_path_length("Fridge")
    assert issubclass(FPVEnvError, Select2PlanError) and issubclass(FPVEnvError, RuntimeError)
    assert issubclass(InputError, ValueError)


def test_old_import_paths_and_lazy_package() -> None:
    """The old module path re-exports the adapter; importing the FPV package (and even the
    adapter module) does not import the ai2thor package."""
    from select2plan.envs import ai2thor_env

    assert ai2thor_env.AI2ThorEnv is AI2ThorEnv and ai2thor_env.ithor_scenes is ithor_scenes
    assert select2plan.envs.AI2ThorEnv is AI2ThorEnv
    assert select2plan.envs.fpv.AI2ThorEnv is AI2ThorEnv
    code = ("import sys\n"
            "import select2plan.envs.fpv as fpv\n"
            "import select2plan.envs.fpv.ai2thor\n"
            "assert fpv.AI2ThorEnv.__module__ == 'select2plan.envs.fpv.ai2thor'\n"
            "assert fpv.OfflineFPVEnv and fpv.CommandSet\n"
            "print(sorted(m for m in sys.modules if m == 'ai2thor' or m.startswith('ai2thor.')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
