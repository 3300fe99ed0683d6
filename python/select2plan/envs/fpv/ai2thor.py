"""AI2-THOR ObjectNav adapter: :class:`AI2ThorEnv` implements
:class:`~select2plan.envs.fpv.base.FPVEnvironment` on ``ai2thor.controller.Controller``.

Install with ``pip install "select2plan[ai2thor]"``. ``ai2thor`` itself is a small Python package,
but the **first real start of a Controller downloads the Unity build** (about 0.5-1 GB, into
``~/.ai2thor``) and rendering needs a GPU or an X display: on a headless GPU machine use
``platform="CloudRendering"`` (the default here), on a desktop ``platform=None`` (X11). Nothing
is downloaded or started until the first :meth:`AI2ThorEnv.reset` / :meth:`AI2ThorEnv.episodes`
call (or never, when you pass your own ``controller``).

Scenes are the iTHOR floor plans: ``FloorPlan1-30`` kitchens, ``201-230`` living rooms,
``301-330`` bedrooms, ``401-430`` bathrooms. Split choice (ours; the paper does not list its
scenes): in each scene type the **first 20** floor plans are the "known" scenes (where the
experiential memory may be recorded) and the **last 10** are the "novel" scenes, mirroring
AI2-THOR's own 20 / 5 / 5 train / val / test convention with val + test held out together.

``ai2thor`` is imported only inside methods (through :func:`select2plan._deps.require`, which
names the extra to install), so importing this module is cheap and works without the package
installed. A bad argument raises :class:`~select2plan.errors.InputError`; an action or start
pose that AI2-THOR refuses, or calling in the wrong order, :class:`FPVEnvError`.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from select2plan._deps import require
from select2plan.envs.fpv.base import (
    SCENE_TYPES,
    AgentState,
    EpisodeSpec,
    FPVEnvError,
    ObjectInfo,
    Observation,
)
from select2plan.errors import InputError

__all__ = [
    "ITHOR_SCENE_RANGES",
    "KNOWN_SCENES_PER_TYPE",
    "SUPPORTED_ACTIONS",
    "AI2ThorEnv",
    "FPVEnvError",
    "SceneInfo",
    "ithor_scenes",
    "observation_from_event",
    "scene_type_of",
]

_WHAT = "the AI2-THOR environment"

# First and last floor-plan number (inclusive) per scene type.
ITHOR_SCENE_RANGES: dict[str, tuple[int, int]] = {
    "kitchen": (1, 30),
    "living_room": (201, 230),
    "bedroom": (301, 330),
    "bathroom": (401, 430),
}
KNOWN_SCENES_PER_TYPE = 20  # first 20 of each type are "known", the last 10 "novel"

SUPPORTED_ACTIONS = ("MoveAhead", "MoveBack", "MoveLeft", "MoveRight", "RotateLeft",
                     "RotateRight", "LookUp", "LookDown", "Teleport", "TeleportFull", "Done")


def ithor_scenes(scene_type: str | None = None, split: str = "all") -> list[str]:
    """iTHOR scene names of ``scene_type`` (all types when ``None``); ``split`` is
    ``"known"`` (first 20 per type), ``"novel"`` (last 10) or ``"all"``."""
    if split not in ("known", "novel", "all"):
        raise InputError(f"split must be 'known', 'novel' or 'all', got {split!r}")
    types = SCENE_TYPES if scene_type is None else (scene_type,)
    out: list[str] = []
    for t in types:
        if t not in ITHOR_SCENE_RANGES:
            raise InputError(f"scene_type must be one of {SCENE_TYPES}, got {t!r}")
        lo, hi = ITHOR_SCENE_RANGES[t]
        nums = list(range(lo, hi + 1))
        if split == "known":
            nums = nums[:KNOWN_SCENES_PER_TYPE]
        elif split == "novel":
            nums = nums[KNOWN_SCENES_PER_TYPE:]
        out.extend(f"FloorPlan{i}" for i in nums)
    return out


def scene_type_of(scene_name: str) -> str:
    """Scene type of an iTHOR scene name (``"FloorPlan212"`` or ``"FloorPlan212_physics"``)."""
    base = scene_name.removesuffix("_physics")
    if base.startswith("FloorPlan") and base[len("FloorPlan"):].isdigit():
        num = int(base[len("FloorPlan"):])
        for t, (lo, hi) in ITHOR_SCENE_RANGES.items():
            if lo <= num <= hi:
                return t
    raise InputError(f"not an iTHOR scene name: {scene_name!r}")


def _xyz(v: Mapping[str, Any]) -> tuple[float, float, float]:
    return float(v["x"]), float(v["y"]), float(v["z"])


def _vec(p: Sequence[float] | Mapping[str, float]) -> dict[str, float]:
    """(x, y, z) or a dict -> AI2-THOR's ``{"x", "y", "z"}`` dict."""
    if isinstance(p, Mapping):
        return {"x": float(p["x"]), "y": float(p["y"]), "z": float(p["z"])}
    x, y, z = p
    return {"x": float(x), "y": float(y), "z": float(z)}


def _rot(r: float | Mapping[str, float]) -> dict[str, float]:
    """A yaw in degrees or a rotation dict -> ``{"x": 0, "y": yaw, "z": 0}``."""
    if isinstance(r, Mapping):
        return {"x": float(r.get("x", 0.0)), "y": float(r["y"]), "z": float(r.get("z", 0.0))}
    return {"x": 0.0, "y": float(r), "z": 0.0}


def observation_from_event(event: Any, action: str, *, width: int = 0,
                           height: int = 0) -> Observation:
    """An :class:`Observation` from an ``ai2thor.server.Event`` (RGB ``event.frame`` -> BGR;
    a black frame of ``height`` x ``width`` when the step rendered no image)."""
    md = event.metadata
    frame = getattr(event, "frame", None)
    if frame is None:
        bgr = np.zeros((height, width, 3), dtype=np.uint8)
    else:
        bgr = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[..., 2::-1])
    agent = md["agent"]
    state = AgentState(position=_xyz(agent["position"]), rotation=float(agent["rotation"]["y"]),
                       horizon=float(agent["cameraHorizon"]))
    objects = tuple(
        ObjectInfo(object_id=str(o["objectId"]), object_type=str(o["objectType"]),
                   position=_xyz(o["position"]), visible=bool(o["visible"]),
                   distance=float(o["distance"]))
        for o in md.get("objects") or ())
    return Observation(frame=bgr, agent=state, objects=objects,
                       last_action=str(md.get("lastAction") or action),
                       last_action_success=bool(md["lastActionSuccess"]),
                       error_message=str(md.get("errorMessage") or ""), metadata=md)


@dataclass(frozen=True)
class SceneInfo:
    """What :meth:`AI2ThorEnv.episodes` needs of a scene: object types present and the
    agent's reachable positions."""

    object_types: frozenset[str]
    reachable: tuple[tuple[float, float, float], ...]


class AI2ThorEnv:
    """ObjectNav on AI2-THOR (iTHOR scenes) behind the :class:`FPVEnvironment` interface.

    ``controller``: an existing ``ai2thor.controller.Controller`` (then never started or stopped
    here); otherwise one is created on first use with ``platform`` (``"CloudRendering"``, a name
    or class from ``ai2thor.platform``, or ``None`` for X11) and ``controller_kwargs``.
    """

    def __init__(self, *, controller: Any = None, platform: Any = "CloudRendering",
                 width: int = 300, height: int = 300, grid_size: float = 0.25,
                 rotate_step: float = 30, visibility_distance: float = 1.5,
                 field_of_view: float = 90, look_step: float = 30,
                 **controller_kwargs: Any) -> None:
        if rotate_step <= 0 or 360 % rotate_step:
            raise InputError(f"rotate_step must divide 360, got {rotate_step}")
        self._controller = controller
        self._owns_controller = controller is None
        self.platform = platform
        self.width = int(width)
        self.height = int(height)
        self.grid_size = float(grid_size)
        self.rotate_step = rotate_step
        self.visibility_distance = float(visibility_distance)
        self.field_of_view = float(field_of_view)
        self.look_step = look_step
        self.controller_kwargs = dict(controller_kwargs)
        self._episode: EpisodeSpec | None = None
        self._scene_info: dict[str, SceneInfo] = {}

    # ---- controller ---------------------------------------------------------------------

    def _init_params(self) -> dict[str, Any]:
        return {"gridSize": self.grid_size, "visibilityDistance": self.visibility_distance,
                "rotateStepDegrees": self.rotate_step, "fieldOfView": self.field_of_view,
                "width": self.width, "height": self.height}

    def _resolve_platform(self) -> Any:
        if not isinstance(self.platform, str):
            return self.platform
        platforms = require("ai2thor.platform", _WHAT)
        try:
            return getattr(platforms, self.platform)
        except AttributeError:
            raise InputError(f"unknown ai2thor platform {self.platform!r}") from None

    def _create_controller(self, scene: str) -> Any:
        """Start a Controller in ``scene`` (a real start downloads the Unity build once)."""
        controller_cls = require("ai2thor.controller", _WHAT).Controller
        params = self._init_params()
        kwargs: dict[str, Any] = {"scene": scene, "platform": self._resolve_platform(),
                                  "width": params.pop("width"), "height": params.pop("height")}
        kwargs.update(params)
        kwargs.update(self.controller_kwargs)
        return controller_cls(**kwargs)

    @property
    def controller(self) -> Any:
        """The ai2thor Controller (``None`` until the first reset when created here)."""
        return self._controller

    def _load_scene(self, scene: str) -> Any:
        """Reset the controller into ``scene`` (creating it if needed); returns the Event."""
        if self._controller is None:
            self._controller = self._create_controller(scene)
            return self._controller.last_event
        return self._controller.reset(scene=scene, **self._init_params())

    # ---- FPVEnvironment -----------------------------------------------------------------

    def reset(self, episode: EpisodeSpec) -> Observation:
        """Load ``episode.scene`` and teleport the agent to ``episode.start`` (standing)."""
        self._load_scene(episode.scene)
        s = episode.start
        event = self._controller.step(action="TeleportFull", position=_vec(s.position),
                                      rotation=_rot(s.rotation), horizon=float(s.horizon),
                                      standing=True)
        if not event.metadata["lastActionSuccess"]:
            raise FPVEnvError(f"cannot teleport to the start of episode {episode.episode_id!r} "
                               f"in {episode.scene}: {event.metadata.get('errorMessage', '')}")
        self._episode = episode
        return self._observe(event, "TeleportFull")

    def step(self, action: str, **kwargs: Any) -> Observation:
        """Run one AI2-THOR action (``SUPPORTED_ACTIONS``). Rotations default to
        ``rotate_step`` degrees, looks to ``look_step``; ``Teleport`` takes ``position``
        ((x, y, z) or dict), ``rotation`` (yaw or dict), ``horizon``, ``standing``."""
        if self._controller is None:
            raise FPVEnvError("call reset(episode) before step()")
        if action not in SUPPORTED_ACTIONS:
            raise InputError(f"unsupported action {action!r}; expected one of {SUPPORTED_ACTIONS}")
        args: dict[str, Any] = dict(kwargs)
        if action in ("RotateLeft", "RotateRight"):
            args["degrees"] = float(args.get("degrees", self.rotate_step))
        elif action in ("LookUp", "LookDown"):
            args["degrees"] = float(args.get("degrees", self.look_step))
        elif action in ("Teleport", "TeleportFull"):
            if "position" in args:
                args["position"] = _vec(args["position"])
            if "rotation" in args:
                args["rotation"] = _rot(args["rotation"])
            if "horizon" in args:
                args["horizon"] = float(args["horizon"])
            if action == "TeleportFull":
                args.setdefault("standing", True)
        event = self._controller.step(action=action, **args)
        return self._observe(event, action)

    def _observe(self, event: Any, action: str) -> Observation:
        return observation_from_event(event, action, width=self.width, height=self.height)

    def shortest_path_length(self, target: str, start: AgentState | None = None) -> float:
        """Length (metres) of AI2-THOR's ``GetShortestPath`` polyline from ``start`` (default:
        the episode start) to the nearest object of type ``target``, as
        ``ai2thor.util.metrics`` computes it for SPL. Raises :class:`InputError` (a ``ValueError``)
        when THOR finds no path (or the type is absent)."""
        if start is None:
            if self._episode is None:
                raise FPVEnvError("call reset(episode) first or pass start")
            start = self._episode.start
        if self._controller is None:
            raise FPVEnvError("call reset(episode) before shortest_path_length()")
        metrics = require("ai2thor.util.metrics", _WHAT)
        try:
            corners = metrics.get_shortest_path_to_object_type(
                self._controller, target, _vec(start.position), _rot(start.rotation))
        except ValueError as e:  # THOR found no path, or no such object in the scene
            raise InputError(str(e)) from e
        return float(metrics.path_distance(corners))

    def scene_info(self, scene: str) -> SceneInfo:
        """Object types and reachable positions of ``scene`` (loads it once, then cached)."""
        info = self._scene_info.get(scene)
        if info is None:
            event = self._load_scene(scene)
            types = frozenset(str(o["objectType"]) for o in event.metadata.get("objects") or ())
            ev = self._controller.step(action="GetReachablePositions")
            if not ev.metadata["lastActionSuccess"]:
                raise FPVEnvError(f"GetReachablePositions failed in {scene}: "
                                   f"{ev.metadata.get('errorMessage', '')}")
            reach = tuple(_xyz(p) for p in ev.metadata["actionReturn"] or ())
            info = SceneInfo(object_types=types, reachable=reach)
            self._scene_info[scene] = info
        return info

    def episodes(self, *, scene_types: Sequence[str], objects: Sequence[str], scenes: str,
                 n: int, seed: int) -> list[EpisodeSpec]:
        """``n`` seeded episodes cycling over the (shuffled) ``scenes`` split of
        ``scene_types``; each target is drawn from the ``objects`` present in its scene, the
        start from ``GetReachablePositions`` with a yaw that is a multiple of ``rotate_step``
        and a level camera. Scenes holding none of ``objects`` are skipped."""
        if n < 0:
            raise InputError(f"n must be >= 0, got {n}")
        pool: list[str] = []
        for t in scene_types:
            pool.extend(ithor_scenes(t, scenes))
        if n == 0:
            return []
        if not pool:
            raise InputError("scene_types is empty")
        rng = random.Random(seed)
        rng.shuffle(pool)
        wanted = list(dict.fromkeys(objects))
        yaws = [k * self.rotate_step for k in range(int(360 // self.rotate_step))]
        usable: dict[str, bool] = {}
        out: list[EpisodeSpec] = []
        i = 0
        while len(out) < n:
            scene = pool[i % len(pool)]
            i += 1
            if usable.get(scene) is False:
                if not any(usable.get(s, True) for s in pool):
                    raise InputError(f"no scene of {list(scene_types)} ({scenes}) holds any of "
                                     f"{wanted} with a reachable position")
                continue
            info = self.scene_info(scene)
            targets = [o for o in wanted if o in info.object_types]
            usable[scene] = bool(targets) and bool(info.reachable)
            if not usable[scene]:
                continue
            target = rng.choice(targets)
            pos = rng.choice(info.reachable)
            start = AgentState(position=pos, rotation=float(rng.choice(yaws)), horizon=0.0)
            out.append(EpisodeSpec(scene=scene, scene_type=scene_type_of(scene), target=target,
                                   start=start, episode_id=f"{scene}-{len(out):04d}-{target}"))
        return out

    def close(self) -> None:
        """Stop the Controller if this adapter created it."""
        if self._controller is not None and self._owns_controller:
            self._controller.stop()
            self._controller = None

    def __enter__(self) -> AI2ThorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

