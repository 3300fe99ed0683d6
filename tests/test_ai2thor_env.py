"""The AI2-THOR adapter against the real ``ai2thor`` Python side, without Unity.

What is real: ``ai2thor.controller.Controller`` (started with ``start_unity=False``, i.e. its
"Unity editor" mode, which uses ``ai2thor.build.EditorBuild`` and downloads nothing), its
``ai2thor.fifo_server.FifoServer`` (named pipes, msgpack metadata, raw image fields),
``ai2thor.server.Event`` built by the server from what arrives, and
``ai2thor.util.metrics`` for the shortest path. What is fake: the Unity peer on the other end of
the pipes, :class:`FakeUnity`, which speaks the FIFO wire protocol as ai2thor's own
``ai2thor/tests/fifo_client.py`` does and simulates a tiny grid world with iTHOR-shaped metadata.
Any attempt to look up or download a Unity build fails the test.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import threading
from typing import Any

import ai2thor.build
import ai2thor.controller
import ai2thor.downloader
import msgpack
import numpy as np
import pytest
from ai2thor.fifo_server import FieldType, FifoServer

import select2plan.envs
import select2plan.envs.fpv
from select2plan.envs.fpv.ai2thor import (
    KNOWN_SCENES_PER_TYPE,
    AI2ThorEnv,
    ithor_scenes,
    scene_type_of,
)
from select2plan.envs.fpv.base import (
    SCENE_TYPES,
    AgentState,
    EpisodeSpec,
    FPVEnvError,
    FPVEnvironment,
)
from select2plan.errors import InputError, MissingDependencyError, Select2PlanError

W, H = 40, 24
Y = 0.9  # agent height in iTHOR scenes


def _obj(kind: str, x: float, z: float, y: float = 0.9) -> dict[str, Any]:
    oid = f"{kind}|{x:+.2f}|{y:+.2f}|{z:+.2f}"
    return {"name": f"{kind}_1", "objectId": oid, "objectType": kind,
            "position": {"x": x, "y": y, "z": z}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0},
            "pickupable": False, "receptacle": True, "isInteractable": False}


GRID = [(x / 4, z / 4) for x in range(-2, 5) for z in range(-2, 5)]  # -0.5 .. 1.0 both ways
SCENES: dict[str, dict[str, Any]] = {
    "FloorPlan1": {"objects": [_obj("Fridge", 1.0, 0.75), _obj("Toaster", -0.5, 1.0),
                               _obj("Apple", 0.25, 0.5)], "reachable": GRID},
    "FloorPlan2": {"objects": [_obj("Sink", 0.5, -0.5), _obj("Apple", 0.0, 0.5)],
                   "reachable": GRID[:10]},
    "FloorPlan25": {"objects": [_obj("Toaster", 0.0, 1.0)], "reachable": GRID[5:20]},
}
DEFAULT_SCENE = {"objects": [_obj("Apple", 0.0, 0.5)], "reachable": GRID}


class FakeUnity:
    """The Unity end of ai2thor's FIFO protocol over a tiny grid world.

    Records every action dict it receives (``actions``) and the RGB frame it sends last
    (``last_rgb``), sent as RGBA rows bottom-up as CloudRendering does.
    """

    def __init__(self) -> None:
        self.actions: list[dict[str, Any]] = []
        self.last_rgb: np.ndarray | None = None
        self.threads: list[threading.Thread] = []
        self.scene = "FloorPlan1"
        self.pos = (0.0, Y, 0.0)
        self.yaw = 0.0
        self.horizon = 0.0
        self.count = 0
        self.visibility = 1.5

    # -- wire protocol (as ai2thor/tests/fifo_client.py) --
    def attach(self, server_pipe_path: str, client_pipe_path: str) -> None:
        t = threading.Thread(target=self._serve, args=(server_pipe_path, client_pipe_path),
                             daemon=True)
        t.start()
        self.threads.append(t)

    @staticmethod
    def _field(pipe: Any, kind: FieldType, body: bytes) -> None:
        pipe.write(struct.pack(FifoServer.header_format, kind, len(body)) + body)

    def _reply(self, pipe: Any, agent_md: dict[str, Any], seq: int) -> None:
        self._field(pipe, FieldType.METADATA,
                    msgpack.dumps({"agents": [agent_md], "sequenceId": seq}))
        rgb = self.last_rgb
        assert rgb is not None
        rgba = np.concatenate([rgb, np.full((H, W, 1), 255, np.uint8)], axis=2)
        self._field(pipe, FieldType.RGB_IMAGE, np.flipud(rgba).tobytes())
        self._field(pipe, FieldType.END_OF_MESSAGE, b"")
        pipe.flush()

    def _serve(self, server_pipe_path: str, client_pipe_path: str) -> None:
        with open(server_pipe_path, "wb") as out:
            self._reply(out, self._metadata("", True), 0)  # the first message after start
            with open(client_pipe_path, "rb") as inp:
                while True:
                    header = inp.read(FifoServer.header_size)
                    if len(header) < FifoServer.header_size:
                        return  # the server closed its end
                    kind, length = struct.unpack(FifoServer.header_format, header)
                    if kind == FieldType.END_OF_MESSAGE:
                        continue
                    assert kind == FieldType.ACTION
                    action = json.loads(inp.read(length))
                    self.actions.append(action)
                    try:
                        self._reply(out, self._handle(action), action["sequenceId"])
                    except (BrokenPipeError, ValueError):
                        return

    # -- the simulated world --
    def _scene(self) -> dict[str, Any]:
        return SCENES.get(self.scene, DEFAULT_SCENE)

    def _reachable(self, x: float, z: float) -> bool:
        return any(abs(x - a) < 1e-6 and abs(z - b) < 1e-6 for a, b in self._scene()["reachable"])

    def _objects(self) -> list[dict[str, Any]]:
        out = []
        for o in self._scene()["objects"]:
            p = o["position"]
            dx, dz = p["x"] - self.pos[0], p["z"] - self.pos[2]
            dist = math.dist(self.pos, (p["x"], p["y"], p["z"]))
            bearing = (math.degrees(math.atan2(dx, dz)) - self.yaw + 180.0) % 360.0 - 180.0
            visible = dist <= self.visibility and abs(bearing) <= 45.0
            out.append({**o, "distance": dist, "visible": visible})
        return out

    def _metadata(self, action: str, ok: bool, error: str = "", code: str = "",
                  ret: Any = None) -> dict[str, Any]:
        self.count += 1
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = np.arange(H, dtype=np.uint8)[:, None] * 5
        rgb[..., 1] = np.arange(W, dtype=np.uint8)[None, :] * 3
        rgb[..., 2] = self.count % 256
        self.last_rgb = rgb
        x, y, z = self.pos
        return {
            "agent": {"name": "agent", "position": {"x": x, "y": y, "z": z},
                      "rotation": {"x": 0.0, "y": self.yaw, "z": 0.0},
                      "cameraHorizon": self.horizon, "isStanding": True,
                      "inHighFrictionArea": False},
            "objects": self._objects(), "sceneName": f"{self.scene}_physics",
            "lastAction": action, "lastActionSuccess": ok, "errorMessage": error,
            "errorCode": code, "actionReturn": ret, "screenWidth": W, "screenHeight": H,
            "thirdPartyCameras": [], "fov": 90.0, "colors": [],
        }

    def _handle(self, a: dict[str, Any]) -> dict[str, Any]:
        name = a["action"]
        if name == "GetScenesInBuild":
            scenes = [f"{s}_physics" for t in SCENE_TYPES for s in ithor_scenes(t)]
            return self._metadata(name, True, ret=scenes)
        if name == "Reset":
            self.scene = a["sceneName"].removesuffix("_physics")
            x, z = self._scene()["reachable"][0]
            self.pos, self.yaw, self.horizon = (x, Y, z), 0.0, 0.0
            return self._metadata(name, True)
        if name == "Initialize":
            self.visibility = float(a.get("visibilityDistance", 1.5))
            return self._metadata(name, True)
        if name in ("Teleport", "TeleportFull"):
            p = a.get("position", {"x": self.pos[0], "y": Y, "z": self.pos[2]})
            if not self._reachable(p["x"], p["z"]):
                return self._metadata(name, False, "Teleport target is not on the navmesh")
            self.pos = (p["x"], p["y"], p["z"])
            self.yaw = a.get("rotation", {"y": self.yaw})["y"] % 360.0
            self.horizon = a.get("horizon", self.horizon)
            return self._metadata(name, True)
        if name == "MoveAhead":
            step = a.get("moveMagnitude", 0.25)
            x = round(self.pos[0] + step * math.sin(math.radians(self.yaw)), 4)
            z = round(self.pos[2] + step * math.cos(math.radians(self.yaw)), 4)
            if not self._reachable(x, z):
                return self._metadata(name, False, "Collided with: Wall")
            self.pos = (x, Y, z)
            return self._metadata(name, True)
        if name in ("RotateLeft", "RotateRight"):
            sign = -1.0 if name == "RotateLeft" else 1.0
            self.yaw = (self.yaw + sign * a["degrees"]) % 360.0
            return self._metadata(name, True)
        if name in ("LookUp", "LookDown"):
            h = self.horizon + (a["degrees"] if name == "LookDown" else -a["degrees"])
            if not -30.0 <= h <= 60.0:
                return self._metadata(name, False, "can't look beyond the camera limits")
            self.horizon = h
            return self._metadata(name, True)
        if name == "GetReachablePositions":
            ret = [{"x": x, "y": Y, "z": z} for x, z in self._scene()["reachable"]]
            return self._metadata(name, True, ret=ret)
        if name == "GetShortestPath":
            objs = [o for o in self._scene()["objects"] if o["objectType"] == a["objectType"]]
            if not objs:
                return self._metadata(name, False, f"No {a['objectType']} in scene")
            s, t = a["position"], objs[0]["position"]
            corners = [dict(s), {"x": s["x"], "y": s["y"], "z": t["z"]},
                       {"x": t["x"], "y": s["y"], "z": t["z"]}]
            return self._metadata(name, True, ret={"corners": corners})
        if name == "Done":
            return self._metadata(name, True)
        return self._metadata(name, False, f"Invalid action: {name}", "InvalidAction")

    def sent(self, name: str) -> list[dict[str, Any]]:
        """Received actions called ``name``, without ai2thor's ``sequenceId``."""
        return [{k: v for k, v in a.items() if k != "sequenceId"}
                for a in self.actions if a["action"] == name]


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


# ---- reset / step ------------------------------------------------------------------------


def test_lazy_controller_reset_initialises_and_teleports(env: AI2ThorEnv,
                                                         unity: FakeUnity) -> None:
    assert isinstance(env, FPVEnvironment)
    assert env.controller is None  # nothing started before the first reset
    obs = env.reset(episode(x=0.5, z=0.25, yaw=90.0, horizon=30.0))
    assert isinstance(env.controller, ai2thor.controller.Controller)
    assert unity.sent("Reset") == [{"action": "Reset", "sceneName": "FloorPlan1_physics"}]
    (init,) = unity.sent("Initialize")
    assert init["gridSize"] == 0.25 and init["visibilityDistance"] == 1.5
    assert init["rotateStepDegrees"] == 30 and init["fieldOfView"] == 90
    assert unity.sent("TeleportFull") == [{
        "action": "TeleportFull", "position": {"x": 0.5, "y": Y, "z": 0.25},
        "rotation": {"x": 0.0, "y": 90.0, "z": 0.0}, "horizon": 30.0, "standing": True}]
    assert obs.agent == AgentState(position=(0.5, Y, 0.25), rotation=90.0, horizon=30.0)
    assert obs.last_action == "TeleportFull" and obs.last_action_success
    assert obs.metadata["sceneName"] == "FloorPlan1_physics"


def test_given_controller_is_reset_and_not_stopped(unity: FakeUnity) -> None:
    ctrl = ai2thor.controller.Controller(scene="FloorPlan2", width=W, height=H, **CTRL_KW)
    try:
        env = AI2ThorEnv(controller=ctrl, width=W, height=H, grid_size=0.5, rotate_step=45,
                         visibility_distance=1.0, field_of_view=60)
        env.reset(episode("FloorPlan1", x=0.0, z=0.0))
        assert unity.sent("Reset")[-1]["sceneName"] == "FloorPlan1_physics"
        init = unity.sent("Initialize")[-1]
        assert (init["gridSize"], init["rotateStepDegrees"]) == (0.5, 45)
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
    assert obs.agent.rotation == 30.0
    obs = env.step("RotateLeft", degrees=60)
    assert obs.agent.rotation == 330.0
    obs = env.step("LookDown")
    assert obs.agent.horizon == 30.0
    obs = env.step("LookUp", degrees=10)
    assert obs.agent.horizon == 20.0
    obs = env.step("Teleport", position=(0.75, Y, 1.0), rotation=180, horizon=0)
    assert obs.agent == AgentState(position=(0.75, Y, 1.0), rotation=180.0, horizon=0.0)
    obs = env.step("Done")
    assert obs.last_action == "Done" and obs.last_action_success
    names = [a["action"] for a in unity.actions]
    assert names[-7:] == ["MoveAhead", "RotateRight", "RotateLeft", "LookDown", "LookUp",
                          "Teleport", "Done"]
    assert unity.sent("MoveAhead") == [{"action": "MoveAhead"}]
    assert unity.sent("RotateRight") == [{"action": "RotateRight", "degrees": 30.0}]
    assert unity.sent("RotateLeft") == [{"action": "RotateLeft", "degrees": 60.0}]
    assert unity.sent("LookDown") == [{"action": "LookDown", "degrees": 30.0}]
    assert unity.sent("LookUp") == [{"action": "LookUp", "degrees": 10.0}]
    assert unity.sent("Teleport") == [{
        "action": "Teleport", "position": {"x": 0.75, "y": Y, "z": 1.0},
        "rotation": {"x": 0.0, "y": 180.0, "z": 0.0}, "horizon": 0.0}]
    with pytest.raises(InputError, match="unsupported action"):
        env.step("PickupObject")


def test_frame_is_bgr_of_thor_rgb(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode())
    obs = env.step("RotateRight")
    rgb = unity.last_rgb
    assert obs.frame.shape == (H, W, 3) and obs.frame.dtype == np.uint8
    assert obs.frame.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(obs.frame, rgb[..., ::-1])
    np.testing.assert_array_equal(obs.frame[..., 2], rgb[..., 0])  # red rows -> last channel
    np.testing.assert_array_equal(env.controller.last_event.cv2img, obs.frame)


def test_objects_come_from_metadata(env: AI2ThorEnv, unity: FakeUnity) -> None:
    obs = env.reset(episode(x=0.25, z=0.0))  # facing +z: the Apple at (0.25, 0.5) is ahead
    md_objects = env.controller.last_event.metadata["objects"]
    assert [o.object_id for o in obs.objects] == [o["objectId"] for o in md_objects]
    by_type = {o.object_type: o for o in obs.objects}
    assert set(by_type) == {"Fridge", "Toaster", "Apple"}
    apple = by_type["Apple"]
    assert apple.object_id == "Apple|+0.25|+0.90|+0.50"
    assert apple.position == (0.25, 0.9, 0.5)
    assert apple.visible and apple.distance == pytest.approx(0.5)
    fridge = by_type["Fridge"]
    assert fridge.distance == pytest.approx(math.hypot(0.75, 0.75))
    assert fridge.visible  # bearing +45 degrees, at the edge of the 90 degree view
    assert [o.object_type for o in obs.visible_objects(0.6)] == ["Apple"]
    assert obs.visible_objects(0.4) == []
    behind = env.step("RotateRight", degrees=180)  # now everything is behind the agent
    assert not any(o.visible for o in behind.objects) and behind.visible_objects() == []
    assert [o.distance for o in behind.objects] == [o.distance for o in obs.objects]


def test_failed_actions_map_to_observation(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=1.0))  # at the +z edge of the grid, facing +z
    obs = env.step("MoveAhead")
    assert not obs.last_action_success and obs.error_message == "Collided with: Wall"
    assert obs.agent.position == (0.0, Y, 1.0)
    obs = env.step("LookUp", degrees=45)
    assert not obs.last_action_success and "camera limits" in obs.error_message
    assert obs.agent.horizon == 0.0
    obs = env.step("RotateLeft")
    assert obs.last_action_success and obs.error_message == ""
    with pytest.raises(FPVEnvError, match="cannot teleport") as refused:
        env.reset(episode(x=3.0, z=3.0))
    assert isinstance(refused.value, RuntimeError)  # as before the error hierarchy


def test_shortest_path_length_sums_corners(env: AI2ThorEnv, unity: FakeUnity) -> None:
    env.reset(episode(x=0.0, z=0.0, yaw=90.0))
    # corners (0, 0) -> (0, 0.75) -> (1.0, 0.75): 0.75 + 1.0
    assert env.shortest_path_length("Fridge") == pytest.approx(1.75)
    assert unity.sent("GetShortestPath")[-1] == {
        "action": "GetShortestPath", "objectType": "Fridge",
        "position": {"x": 0.0, "y": Y, "z": 0.0}, "rotation": {"x": 0.0, "y": 90.0, "z": 0.0}}
    # from another start: (0.5, -0.5) -> (0.5, 1.0) -> (-0.5, 1.0): 1.5 + 1.0
    assert env.shortest_path_length("Toaster", start_at(0.5, -0.5)) == pytest.approx(2.5)
    with pytest.raises(InputError, match="No Bed in scene"):
        env.shortest_path_length("Bed")


def test_episodes_draw_targets_present_in_scene(env: AI2ThorEnv, unity: FakeUnity) -> None:
    objects = ["Fridge", "Sink", "Toaster", "Bed"]
    eps = env.episodes(scene_types=["kitchen"], objects=objects, scenes="known", n=8, seed=3)
    assert len(eps) == 8
    present = {s: {o["objectType"] for o in d["objects"]} for s, d in SCENES.items()}
    assert {e.scene for e in eps} == {"FloorPlan1", "FloorPlan2"}  # the others hold none
    for e in eps:
        assert e.scene_type == "kitchen" and e.target in present[e.scene] & set(objects)
        x, y, z = e.start.position
        assert (x, z) in SCENES[e.scene]["reachable"] and y == Y
        assert e.start.rotation % 30 == 0 and 0 <= e.start.rotation < 360
        assert e.start.horizon == 0.0
    assert len({e.episode_id for e in eps}) == 8
    # the scene metadata came from resets + GetReachablePositions, once per scene
    assert len(unity.sent("GetReachablePositions")) == KNOWN_SCENES_PER_TYPE
    again = env.episodes(scene_types=["kitchen"], objects=objects, scenes="known", n=8, seed=3)
    assert again == eps
    assert len(unity.sent("GetReachablePositions")) == KNOWN_SCENES_PER_TYPE  # cached
    novel = env.episodes(scene_types=["kitchen"], objects=["Toaster"], scenes="novel", n=3,
                         seed=0)
    assert {(e.scene, e.target) for e in novel} == {("FloorPlan25", "Toaster")}
    # an episode it drew runs: reset teleports to its start
    obs = env.reset(novel[0])
    assert obs.agent.position == novel[0].start.position
    with pytest.raises(ValueError, match="holds any of"):
        env.episodes(scene_types=["kitchen"], objects=["Bed"], scenes="known", n=1, seed=0)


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
    with pytest.raises(FPVEnvError, match="reset"):
        AI2ThorEnv().step("MoveAhead")
    with pytest.raises(FPVEnvError, match="reset"):
        AI2ThorEnv().shortest_path_length("Fridge")
    with pytest.raises(InputError, match="platform"):
        AI2ThorEnv(platform="NoSuchPlatform")._resolve_platform()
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
            "assert fpv.AI2ThorEnv.__module__ == 'select2plan.envs.fpv.ai2thor'\n"
            "assert fpv.OfflineFPVEnv and fpv.CommandSet\n"
            "print(sorted(m for m in sys.modules if m == 'ai2thor' or m.startswith('ai2thor.')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
