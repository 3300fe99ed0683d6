"""An offline first-person ObjectNav environment: procedurally generated rooms on a grid, a
column raycaster for the frames, exact shortest paths. Needs no download and no GPU.

World. A room (rectangular or L-shaped) is a grid of square cells of ``grid_size`` metres
(x to the right, z forward seen from above, y up); cell ``(i, j)`` spans
``[i*g, (i+1)*g] x [j*g, (j+1)*g]``; the outer ring of cells is wall. Objects are axis-aligned
boxes covering a rectangle of cells (every covered cell is an obstacle) between heights ``y0`` and
``y1``; small objects stand on a grey stand (``mount="table"``), wall objects (paintings,
mirrors, light switches) hang in a cell next to a wall. Scenes are a pure function of the scene
name (``"offline-kitchen-3"``) and the environment ``seed``: 10 "known" (indices 0-9) and 5
"novel" (10-14) scenes per scene type.

Agent. The agent stands on cell centres; its yaw follows AI2-THOR (degrees, 0 = +z, clockwise
seen from above, so 90 = +x), its camera horizon is in degrees (positive = looking down) within
[-30, 60]. Actions use AI2-THOR's names: ``MoveAhead`` / ``MoveBack`` / ``MoveLeft`` /
``MoveRight``, ``RotateLeft`` / ``RotateRight`` (``degrees``, a multiple of ``rotate_step``),
``LookUp`` / ``LookDown`` (``degrees``, default 30), ``Teleport`` / ``TeleportFull``
(``position``, ``rotation``, ``horizon``), ``Done`` and ``Pass`` (no-ops).

Movement model (the documented choice). A move goes one cell along the nearest of the 8 compass
directions of the movement yaw (``round(yaw / 45)``): yaw 0 -> +z, 90 -> +x, 45 -> diagonal;
with a 30 degree rotate step yaws 30 and 60 both move diagonally (+x, +z). A diagonal move is
``grid_size * sqrt(2)`` long and needs both side cells free (no corner cutting). A blocked move
fails with ``lastActionSuccess`` False and an ``errorMessage`` and leaves the agent in place.
The frame is still rendered at the true yaw.

Visibility model. An object is ``visible`` when the centre of one of its cells lies within the
horizontal field of view (``|bearing| <= hfov/2``) and the grid segment from the agent's
position to that point crosses no wall and no other object's cell (an exact grid traversal; a
segment through a grid corner is blocked if either side cell blocks). Visibility ignores the
camera horizon and the distance; ``distance`` is the horizontal distance from the agent's
position to the nearest point of the object's footprint, so "visible within the visibility
distance" is ``visible and distance <= visibility_distance``
(:meth:`Observation.visible_objects`).

Shortest paths. The goal cells of a target type are the free cells from which some object of
that type is within ``visibility_distance`` and visible after rotating in place (at one of the
yaws reachable from the start yaw by ``rotate_step`` turns). :meth:`shortest_path_length` is an
exact Dijkstra over free cells with the moves above (the directions reachable from the start
yaw; rotations cost no distance), in metres; ``math.inf`` when no goal is reachable.
:meth:`shortest_path_actions` returns the action sequence that follows that path and ends
facing the target.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan.envs.fpv_base import (
    SCENE_TYPES,
    TEST_OBJECTS,
    TRAIN_OBJECTS,
    AgentState,
    EpisodeSpec,
    ObjectInfo,
    Observation,
)

WALL = -2
FREE = -1
HORIZON_MIN = -30.0
HORIZON_MAX = 60.0
AGENT_Y = 0.9  # agent position height, as AI2-THOR reports it
CAMERA_HEIGHT = 1.5  # camera height above the floor (metres)
WALL_HEIGHT = 2.5
KNOWN_SCENES = 10
NOVEL_SCENES = 5
# 8 compass directions (di, dj): index k covers yaw k*45 (0 = +z, 90 = +x).
DIRECTIONS: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))

Action = tuple[str, dict[str, Any]]


@dataclass(frozen=True)
class ObjectSpec:
    """How an object type is generated: footprint ranges (cells), heights, mount, colour."""

    width: tuple[int, int]
    depth: tuple[int, int]
    y0: float
    y1: float
    mount: str  # "floor", "table" (on a grey stand) or "wall" (hangs, no stand)
    against_wall: bool
    color: tuple[int, int, int]  # BGR


_S = ObjectSpec
OBJECT_SPECS: dict[str, ObjectSpec] = {
    "Fridge": _S((2, 3), (2, 3), 0.0, 1.8, "floor", True, (235, 235, 225)),
    "Cabinet": _S((2, 4), (1, 2), 0.0, 0.9, "floor", True, (40, 90, 140)),
    "TableTop": _S((3, 5), (2, 3), 0.0, 0.75, "floor", False, (30, 60, 110)),
    "Sink": _S((2, 3), (1, 2), 0.0, 0.9, "floor", True, (200, 190, 170)),
    "Toaster": _S((1, 1), (1, 1), 0.9, 1.1, "table", True, (60, 60, 200)),
    "Microwave": _S((1, 2), (1, 1), 0.9, 1.25, "table", True, (50, 50, 50)),
    "Knife": _S((1, 1), (1, 1), 0.85, 1.0, "table", False, (200, 200, 255)),
    "Bowl": _S((1, 1), (1, 1), 0.8, 0.95, "table", False, (0, 165, 255)),
    "HousePlant": _S((1, 2), (1, 2), 0.0, 1.1, "floor", False, (40, 170, 40)),
    "Chair": _S((1, 2), (1, 2), 0.0, 0.9, "floor", False, (20, 100, 160)),
    "LightSwitch": _S((1, 1), (1, 1), 1.2, 1.45, "wall", True, (250, 250, 250)),
    "Candle": _S((1, 1), (1, 1), 0.8, 1.0, "table", False, (180, 240, 255)),
    "Cloth": _S((1, 1), (1, 1), 0.6, 0.7, "table", False, (200, 80, 200)),
    "KeyChain": _S((1, 1), (1, 1), 0.8, 0.9, "table", False, (0, 215, 255)),
    "WateringCan": _S((1, 1), (1, 1), 0.0, 0.45, "floor", False, (130, 160, 30)),
    "Bed": _S((4, 6), (5, 8), 0.0, 0.6, "floor", True, (180, 120, 60)),
    "Lamp": _S((1, 1), (1, 1), 0.0, 1.6, "floor", False, (120, 230, 250)),
    "Book": _S((1, 1), (1, 1), 0.8, 0.9, "table", False, (30, 30, 160)),
    "Painting": _S((1, 2), (1, 1), 1.2, 1.8, "wall", True, (160, 40, 120)),
    "Watch": _S((1, 1), (1, 1), 0.8, 0.88, "table", False, (140, 140, 140)),
    "Toilet": _S((2, 2), (2, 2), 0.0, 0.8, "floor", True, (245, 245, 245)),
    "SprayBottle": _S((1, 1), (1, 1), 0.9, 1.15, "table", False, (230, 200, 40)),
    "Television": _S((2, 3), (1, 1), 0.6, 1.3, "table", True, (25, 25, 25)),
    "Laptop": _S((1, 1), (1, 1), 0.75, 0.95, "table", False, (110, 110, 110)),
    "RemoteControl": _S((1, 1), (1, 1), 0.6, 0.7, "table", False, (60, 20, 20)),
    "CellPhone": _S((1, 1), (1, 1), 0.8, 0.88, "table", False, (90, 30, 30)),
    "Mirror": _S((1, 2), (1, 1), 1.0, 1.8, "wall", True, (230, 220, 190)),
    "AlarmClock": _S((1, 1), (1, 1), 0.6, 0.8, "table", False, (0, 0, 230)),
    "ToiletPaper": _S((1, 1), (1, 1), 0.6, 0.8, "table", True, (255, 255, 255)),
    "SoapBottle": _S((1, 1), (1, 1), 0.9, 1.1, "table", False, (180, 105, 255)),
    "Sofa": _S((2, 2), (4, 5), 0.0, 0.8, "floor", True, (90, 60, 130)),
    "Dresser": _S((2, 3), (1, 2), 0.0, 1.0, "floor", True, (50, 80, 120)),
    "Bathtub": _S((3, 3), (5, 6), 0.0, 0.6, "floor", True, (220, 220, 200)),
}
# Per scene type: (objects always attempted, optional pool, how many optional, room size in cells)
SCENE_OBJECTS: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[int, int],
                               tuple[int, int]]] = {
    "kitchen": (("Fridge", "Sink", "Cabinet", "TableTop", "Toaster", "Microwave", "Knife",
                 "Bowl"),
                ("HousePlant", "Chair", "LightSwitch", "SprayBottle", "Candle", "Cloth",
                 "WateringCan", "CellPhone", "Cabinet"), (2, 5), (14, 22)),
    "living_room": (("Television", "Laptop", "RemoteControl", "HousePlant", "Painting", "Sofa"),
                    ("TableTop", "Chair", "Lamp", "Book", "LightSwitch", "Candle", "KeyChain",
                     "Watch", "WateringCan", "CellPhone", "Cabinet"), (3, 6), (16, 26)),
    "bedroom": (("Bed", "Lamp", "AlarmClock", "CellPhone", "Book"),
                ("Laptop", "Painting", "Chair", "LightSwitch", "Candle", "KeyChain", "Watch",
                 "Cloth", "HousePlant", "Mirror", "Dresser"), (3, 6), (14, 22)),
    "bathroom": (("Toilet", "ToiletPaper", "SoapBottle", "Mirror", "Sink"),
                 ("SprayBottle", "Cloth", "Candle", "LightSwitch", "HousePlant", "Bathtub",
                  "Cabinet"), (1, 3), (11, 16)),
}


@dataclass(frozen=True)
class OfflineObject:
    """One object: a box over cells ``[i0, i1) x [j0, j1)`` between heights ``y0`` and ``y1``."""

    object_id: str
    object_type: str
    cells: tuple[int, int, int, int]  # i0, j0, i1, j1 (end exclusive)
    y0: float
    y1: float
    mount: str
    color: tuple[int, int, int]


@dataclass(frozen=True)
class OfflineScene:
    """A generated (or hand-made) room: ``grid[i, j]`` is WALL, FREE or an object index."""

    name: str
    scene_type: str
    grid_size: float
    grid: npt.NDArray[np.int16]
    objects: tuple[OfflineObject, ...]
    wall_color: tuple[int, int, int] = (170, 180, 190)
    floor_color: tuple[int, int, int] = (90, 120, 150)
    ceiling_color: tuple[int, int, int] = (215, 215, 215)

    def free_cells(self) -> list[tuple[int, int]]:
        """All free cells, in index order."""
        ii, jj = np.nonzero(self.grid == FREE)
        return [(int(i), int(j)) for i, j in zip(ii, jj, strict=True)]

    def object_types(self) -> list[str]:
        """The object types present, sorted."""
        return sorted({o.object_type for o in self.objects})


def scene_names(scene_type: str, scenes: str = "known") -> list[str]:
    """The offline scene names of ``scene_type`` in split ``scenes`` ("known" / "novel")."""
    if scene_type not in SCENE_TYPES:
        raise ValueError(f"scene_type must be one of {SCENE_TYPES}, got {scene_type!r}")
    if scenes == "known":
        idx = range(KNOWN_SCENES)
    elif scenes == "novel":
        idx = range(KNOWN_SCENES, KNOWN_SCENES + NOVEL_SCENES)
    else:
        raise ValueError(f"scenes must be 'known' or 'novel', got {scenes!r}")
    return [f"offline-{scene_type}-{i}" for i in idx]


def _object_id(kind: str, x: float, y: float, z: float) -> str:
    return f"{kind}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


def _make_object(kind: str, cells: tuple[int, int, int, int], y0: float, y1: float,
                 mount: str, color: tuple[int, int, int], g: float) -> OfflineObject:
    i0, j0, i1, j1 = cells
    x, z = (i0 + i1) * g / 2, (j0 + j1) * g / 2
    return OfflineObject(_object_id(kind, x, (y0 + y1) / 2, z), kind, cells, y0, y1, mount, color)


def _connected(free: npt.NDArray[np.bool_]) -> bool:
    """Whether the free cells form one 4-connected component."""
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free)
    stack = [tuple(cells[0])]
    seen[stack[0]] = True
    count = 0
    while stack:
        i, j = stack.pop()
        count += 1
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if free[a, b] and not seen[a, b]:
                seen[a, b] = True
                stack.append((a, b))
    return count == len(cells)


def generate_scene(name: str, *, grid_size: float = 0.25, seed: int = 0) -> OfflineScene:
    """The room of an offline scene name ``offline-<scene_type>-<index>`` (deterministic)."""
    parts = name.split("-")
    scene_type = "-".join(parts[1:-1])
    if len(parts) < 3 or parts[0] != "offline" or scene_type not in SCENE_TYPES:
        raise ValueError(f"not an offline scene name: {name!r} (want offline-<type>-<index>)")
    rng = np.random.default_rng(zlib.crc32(f"{seed}:{name}:{grid_size}".encode()))
    required, pool, n_opt, size = SCENE_OBJECTS[scene_type]
    nx, nz = (int(rng.integers(size[0], size[1] + 1)) for _ in range(2))
    grid = np.full((nx + 2, nz + 2), WALL, dtype=np.int16)
    grid[1:-1, 1:-1] = FREE
    if rng.random() < 0.4:  # L-shape: cut a corner
        cw, cd = int(rng.integers(nx // 3, nx // 2 + 1)), int(rng.integers(nz // 3, nz // 2 + 1))
        ci = 1 if rng.random() < 0.5 else nx + 1 - cw
        cj = 1 if rng.random() < 0.5 else nz + 1 - cd
        grid[ci:ci + cw, cj:cj + cd] = WALL
    k_opt = int(rng.integers(n_opt[0], n_opt[1] + 1))
    optional = [str(t) for t in rng.permutation(pool)[:k_opt]]
    objects: list[OfflineObject] = []
    for kind in list(required) + optional:
        spec = OBJECT_SPECS[kind]
        for _ in range(60):
            w = int(rng.integers(spec.width[0], spec.width[1] + 1))
            d = int(rng.integers(spec.depth[0], spec.depth[1] + 1))
            if rng.random() < 0.5:
                w, d = d, w
            i0 = int(rng.integers(1, nx + 2 - w))
            j0 = int(rng.integers(1, nz + 2 - d))
            rect = grid[i0:i0 + w, j0:j0 + d]
            if not np.all(rect == FREE):
                continue
            ring = grid[i0 - 1:i0 + w + 1, j0 - 1:j0 + d + 1]
            if np.any(ring >= 0):  # keep a free cell between objects
                continue
            if spec.against_wall != bool(np.any(ring == WALL)):
                continue
            trial = grid.copy()
            trial[i0:i0 + w, j0:j0 + d] = len(objects)
            if not _connected(trial == FREE):
                continue
            grid = trial
            objects.append(_make_object(kind, (i0, j0, i0 + w, j0 + d), spec.y0, spec.y1,
                                        spec.mount, spec.color, grid_size))
            break
    wall = tuple(int(v) for v in rng.integers(140, 225, size=3))
    floor = tuple(int(v) for v in rng.integers(60, 150, size=3))
    return OfflineScene(name, scene_type, grid_size, grid, tuple(objects),
                        wall, floor, (215, 215, 215))  # type: ignore[arg-type]


def scene_from_ascii(name: str, scene_type: str, rows: Sequence[str],
                     legend: Mapping[str, str | tuple[str, float, float, str]], *,
                     grid_size: float = 0.25) -> OfflineScene:
    """A hand-made scene: ``rows[0]`` is the largest z, columns are x; ``#`` wall, ``.`` free,
    a legend letter an object cell (``legend[c]``: a type, or (type, y0, y1, mount)); each
    letter's cells must form a rectangle. Cells outside the rows are wall."""
    nz, nx = len(rows), max(len(r) for r in rows)
    grid = np.full((nx + 2, nz + 2), WALL, dtype=np.int16)
    letters: dict[str, list[tuple[int, int]]] = {}
    for r, line in enumerate(rows):
        for c, ch in enumerate(line):
            i, j = c + 1, nz - r
            if ch == ".":
                grid[i, j] = FREE
            elif ch in legend:
                letters.setdefault(ch, []).append((i, j))
            elif ch != "#":
                raise ValueError(f"unknown cell {ch!r} at row {r}, column {c}")
    objects: list[OfflineObject] = []
    for ch in sorted(letters):
        cells = letters[ch]
        i0, i1 = min(c[0] for c in cells), max(c[0] for c in cells) + 1
        j0, j1 = min(c[1] for c in cells), max(c[1] for c in cells) + 1
        if len(cells) != (i1 - i0) * (j1 - j0):
            raise ValueError(f"object {ch!r} is not a rectangle")
        entry = legend[ch]
        if isinstance(entry, str):
            spec = OBJECT_SPECS.get(entry, ObjectSpec((1, 1), (1, 1), 0.0, 1.0, "floor", False,
                                                      (0, 0, 255)))
            kind, y0, y1, mount, color = entry, spec.y0, spec.y1, spec.mount, spec.color
        else:
            kind, y0, y1, mount = entry
            color = OBJECT_SPECS[kind].color if kind in OBJECT_SPECS else (0, 0, 255)
        grid[i0:i1, j0:j1] = len(objects)
        objects.append(_make_object(kind, (i0, j0, i1, j1), y0, y1, mount, color, grid_size))
    return OfflineScene(name, scene_type, grid_size, grid, tuple(objects))


def _norm_yaw(yaw: float) -> float:
    y = math.fmod(float(yaw), 360.0)
    y = y + 360.0 if y < 0 else y
    return 0.0 if abs(y - 360.0) < 1e-9 or abs(y) < 1e-9 else round(y, 6)


def yaw_direction(yaw: float) -> int:
    """Index into :data:`DIRECTIONS` of a move at ``yaw`` (the nearest of 8 compass dirs)."""
    return int(math.floor(_norm_yaw(yaw) / 45.0 + 0.5)) % 8


def _bearing(yaw: float, dx: float, dz: float) -> float:
    """Signed angle (degrees, clockwise positive) of (dx, dz) relative to ``yaw``."""
    ang = math.degrees(math.atan2(dx, dz))
    return (ang - yaw + 180.0) % 360.0 - 180.0


class OfflineFPVEnv:
    """The offline FPV environment (see the module docstring for the models)."""

    def __init__(self, width: int = 320, height: int = 240, grid_size: float = 0.25,
                 rotate_step: float = 30, visibility_distance: float = 1.5,
                 hfov_deg: float = 90, seed: int = 0) -> None:
        if width <= 0 or height <= 0 or grid_size <= 0 or rotate_step <= 0:
            raise ValueError("width, height, grid_size and rotate_step must be positive")
        if not 0 < hfov_deg < 180:
            raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        self.width, self.height = int(width), int(height)
        self.grid_size = float(grid_size)
        self.rotate_step = float(rotate_step)
        self.visibility_distance = float(visibility_distance)
        self.hfov_deg = float(hfov_deg)
        self.seed = int(seed)
        self.focal = (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        self._scenes: dict[str, OfflineScene] = {}
        self._goal_cache: dict[tuple[str, str, float], frozenset[tuple[int, int]]] = {}
        self.scene: OfflineScene | None = None
        self.episode: EpisodeSpec | None = None
        self._cell = (0, 0)
        self._yaw = 0.0
        self._horizon = 0.0
        self.last_observation: Observation | None = None

    # ----- scenes -----
    def add_scene(self, scene: OfflineScene) -> None:
        """Register a hand-made scene (see :func:`scene_from_ascii`) under its name."""
        if abs(scene.grid_size - self.grid_size) > 1e-9:
            raise ValueError("scene grid_size differs from the environment's")
        self._scenes[scene.name] = scene

    def get_scene(self, name: str) -> OfflineScene:
        """The scene called ``name`` (generated on first use, then cached)."""
        if name not in self._scenes:
            self._scenes[name] = generate_scene(name, grid_size=self.grid_size, seed=self.seed)
        return self._scenes[name]

    def _cell_of(self, x: float, z: float) -> tuple[int, int]:
        return int(math.floor(x / self.grid_size)), int(math.floor(z / self.grid_size))

    def _centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        return (cell[0] + 0.5) * self.grid_size, (cell[1] + 0.5) * self.grid_size

    def _free(self, scene: OfflineScene, i: int, j: int) -> bool:
        g = scene.grid
        return 0 <= i < g.shape[0] and 0 <= j < g.shape[1] and g[i, j] == FREE

    # ----- the protocol -----
    def reset(self, episode: EpisodeSpec) -> Observation:
        """Load the episode's scene and put the agent at its start pose."""
        scene = self.get_scene(episode.scene)
        x, _, z = episode.start.position
        cell = self._cell_of(x, z)
        if not self._free(scene, *cell):
            raise ValueError(f"start position {episode.start.position} is not a free cell")
        if not HORIZON_MIN <= episode.start.horizon <= HORIZON_MAX:
            raise ValueError(f"start horizon {episode.start.horizon} outside [-30, 60]")
        self.scene, self.episode = scene, episode
        self._cell, self._yaw = cell, _norm_yaw(episode.start.rotation)
        self._horizon = float(episode.start.horizon)
        return self._observe("Reset", True, "")

    def step(self, action: str, **kwargs: Any) -> Observation:
        """Apply an AI2-THOR action; failures set ``last_action_success`` False."""
        scene = self._require_scene()
        ok, err = True, ""
        if action in ("MoveAhead", "MoveBack", "MoveLeft", "MoveRight"):
            offset = {"MoveAhead": 0, "MoveRight": 90, "MoveBack": 180, "MoveLeft": 270}[action]
            mag = kwargs.get("moveMagnitude", self.grid_size)
            if abs(float(mag) - self.grid_size) > 1e-9:
                ok, err = False, f"moveMagnitude must be the grid size {self.grid_size}"
            else:
                ok, err = self._try_move(scene, self._yaw + offset)
        elif action in ("RotateLeft", "RotateRight"):
            deg = float(kwargs.get("degrees", self.rotate_step))
            k = deg / self.rotate_step
            if abs(k - round(k)) > 1e-6:
                ok, err = False, f"degrees={deg} is not a multiple of {self.rotate_step}"
            else:
                self._yaw = _norm_yaw(self._yaw + (deg if action == "RotateRight" else -deg))
        elif action in ("LookUp", "LookDown"):
            deg = float(kwargs.get("degrees", 30.0))
            new = self._horizon + (deg if action == "LookDown" else -deg)
            if not HORIZON_MIN - 1e-9 <= new <= HORIZON_MAX + 1e-9:
                ok, err = False, (f"{action}: horizon {new:g} would leave "
                                  f"[{HORIZON_MIN:g}, {HORIZON_MAX:g}]")
            else:
                self._horizon = new
        elif action in ("Teleport", "TeleportFull"):
            ok, err = self._teleport(scene, **kwargs)
        elif action in ("Done", "Pass"):
            pass
        else:
            raise ValueError(f"unknown action {action!r}")
        return self._observe(action, ok, err)

    def _try_move(self, scene: OfflineScene, yaw: float) -> tuple[bool, str]:
        di, dj = DIRECTIONS[yaw_direction(yaw)]
        i, j = self._cell
        target = (i + di, j + dj)
        blockers = [target] + ([(i + di, j), (i, j + dj)] if di and dj else [])
        for c in blockers:
            if not self._free(scene, *c):
                v = int(scene.grid[c])
                what = "a wall" if v == WALL else scene.objects[v].object_id
                return False, f"MoveAhead blocked: cell {c} is {what}"
        self._cell = target
        return True, ""

    def _teleport(self, scene: OfflineScene, position: Any = None, rotation: Any = None,
                  horizon: Any = None, **_: Any) -> tuple[bool, str]:
        cell, yaw, hor = self._cell, self._yaw, self._horizon
        if position is not None:
            if isinstance(position, Mapping):
                x, z = float(position["x"]), float(position["z"])
            else:
                x, z = float(position[0]), float(position[2])
            cell = self._cell_of(x, z)
            if not self._free(scene, *cell):
                return False, f"Teleport: position ({x:g}, {z:g}) is not a free cell"
        if rotation is not None:
            yaw = float(rotation["y"] if isinstance(rotation, Mapping) else rotation)
        if horizon is not None:
            hor = float(horizon)
            if not HORIZON_MIN <= hor <= HORIZON_MAX:
                return False, f"Teleport: horizon {hor:g} outside [-30, 60]"
        self._cell, self._yaw, self._horizon = cell, _norm_yaw(yaw), hor
        return True, ""

    def _require_scene(self) -> OfflineScene:
        if self.scene is None:
            raise RuntimeError("call reset(episode) first")
        return self.scene

    @property
    def agent(self) -> AgentState:
        """The current agent pose."""
        x, z = self._centre(self._cell)
        return AgentState((x, AGENT_Y, z), self._yaw, self._horizon)

    def close(self) -> None:
        """Nothing to release."""
        self._scenes.clear()
        self._goal_cache.clear()

    # ----- visibility -----
    def _blocked_cell(self, scene: OfflineScene, i: int, j: int, allowed: int) -> bool:
        v = int(scene.grid[i, j])
        return v != FREE and v != allowed

    def line_of_sight(self, scene: OfflineScene, a: tuple[float, float],
                      b: tuple[float, float], allowed: int = FREE) -> bool:
        """Whether the segment a -> b (x, z metres) crosses no wall and no object other than
        ``allowed`` (exact grid traversal; corners block if either side cell blocks)."""
        g = self.grid_size
        (ax, az), (bx, bz) = a, b
        i, j = self._cell_of(ax, az)
        ti, tj = self._cell_of(bx, bz)
        dx, dz = bx - ax, bz - az
        si, sj = (1 if dx > 0 else -1), (1 if dz > 0 else -1)
        inf = math.inf
        tdx = g / abs(dx) if dx else inf
        tdz = g / abs(dz) if dz else inf
        tmx = (((i + (si > 0)) * g - ax) / dx) if dx else inf
        tmz = (((j + (sj > 0)) * g - az) / dz) if dz else inf
        eps = 1e-9
        while (i, j) != (ti, tj):
            if abs(tmx - tmz) < eps:
                if tmx > 1.0:
                    break
                if (self._blocked_cell(scene, i + si, j, allowed)
                        or self._blocked_cell(scene, i, j + sj, allowed)):
                    return False
                i, j = i + si, j + sj
                tmx, tmz = tmx + tdx, tmz + tdz
            elif tmx < tmz:
                if tmx > 1.0:
                    break
                i, tmx = i + si, tmx + tdx
            else:
                if tmz > 1.0:
                    break
                j, tmz = j + sj, tmz + tdz
            if (i, j) != (ti, tj) and self._blocked_cell(scene, i, j, allowed):
                return False
        return True

    def _object_distance(self, obj: OfflineObject, x: float, z: float) -> float:
        g = self.grid_size
        i0, j0, i1, j1 = obj.cells
        ddx = max(i0 * g - x, 0.0, x - i1 * g)
        ddz = max(j0 * g - z, 0.0, z - j1 * g)
        return math.hypot(ddx, ddz)

    def _visible_points(self, scene: OfflineScene, k: int,
                        cell: tuple[int, int]) -> list[tuple[float, float]]:
        """Bearings' targets: the object's cell centres in line of sight from ``cell``."""
        obj = scene.objects[k]
        a = self._centre(cell)
        i0, j0, i1, j1 = obj.cells
        pts = []
        for i in range(i0, i1):
            for j in range(j0, j1):
                b = self._centre((i, j))
                if self.line_of_sight(scene, a, b, allowed=k):
                    pts.append(b)
        return pts

    def _is_visible(self, scene: OfflineScene, k: int, cell: tuple[int, int],
                    yaw: float) -> bool:
        ax, az = self._centre(cell)
        half = self.hfov_deg / 2 + 1e-6
        return any(abs(_bearing(yaw, bx - ax, bz - az)) <= half
                   for bx, bz in self._visible_points(scene, k, cell))

    def _objects(self, scene: OfflineScene) -> tuple[ObjectInfo, ...]:
        ax, az = self._centre(self._cell)
        out = []
        for k, o in enumerate(scene.objects):
            i0, j0, i1, j1 = o.cells
            pos = ((i0 + i1) * self.grid_size / 2, (o.y0 + o.y1) / 2,
                   (j0 + j1) * self.grid_size / 2)
            out.append(ObjectInfo(o.object_id, o.object_type, pos,
                                  self._is_visible(scene, k, self._cell, self._yaw),
                                  self._object_distance(o, ax, az)))
        return tuple(out)

    # ----- shortest paths -----
    def _reachable_yaws(self, yaw: float) -> list[float]:
        n = max(1, round(360.0 / self.rotate_step))
        ys = {_norm_yaw(yaw + k * self.rotate_step) for k in range(2 * n + 1)}
        return sorted(ys)

    def goal_cells(self, scene: OfflineScene, target: str,
                   start_yaw: float = 0.0) -> frozenset[tuple[int, int]]:
        """Free cells from which an object of type ``target`` is within the visibility
        distance and visible at one of the yaws reachable from ``start_yaw``."""
        yaws = self._reachable_yaws(start_yaw)
        key = (scene.name, target, yaws[0])
        if key in self._goal_cache:
            return self._goal_cache[key]
        g = self.grid_size
        reach = int(math.ceil(self.visibility_distance / g)) + 1
        goals: set[tuple[int, int]] = set()
        for k, o in enumerate(scene.objects):
            if o.object_type != target:
                continue
            i0, j0, i1, j1 = o.cells
            for i in range(max(0, i0 - reach), min(scene.grid.shape[0], i1 + reach)):
                for j in range(max(0, j0 - reach), min(scene.grid.shape[1], j1 + reach)):
                    if (i, j) in goals or scene.grid[i, j] != FREE:
                        continue
                    x, z = self._centre((i, j))
                    if self._object_distance(o, x, z) > self.visibility_distance + 1e-9:
                        continue
                    if any(self._is_visible(scene, k, (i, j), y) for y in yaws):
                        goals.add((i, j))
        result = frozenset(goals)
        self._goal_cache[key] = result
        return result

    def _dijkstra(self, scene: OfflineScene, target: str, start: AgentState
                  ) -> tuple[float, list[tuple[int, int]]]:
        cell = self._cell_of(start.position[0], start.position[2])
        if not self._free(scene, *cell):
            raise ValueError(f"start position {start.position} is not a free cell")
        goals = self.goal_cells(scene, target, start.rotation)
        dirs = sorted({yaw_direction(y) for y in self._reachable_yaws(start.rotation)})
        dist = {cell: 0.0}
        prev: dict[tuple[int, int], tuple[int, int]] = {}
        heap = [(0.0, cell)]
        while heap:
            d, c = heapq.heappop(heap)
            if d > dist.get(c, math.inf):
                continue
            if c in goals:
                path = [c]
                while path[-1] in prev:
                    path.append(prev[path[-1]])
                return d, path[::-1]
            for k in dirs:
                di, dj = DIRECTIONS[k]
                n = (c[0] + di, c[1] + dj)
                if not self._free(scene, *n):
                    continue
                if di and dj and not (self._free(scene, c[0] + di, c[1])
                                      and self._free(scene, c[0], c[1] + dj)):
                    continue
                nd = d + self.grid_size * (math.sqrt(2.0) if di and dj else 1.0)
                if nd < dist.get(n, math.inf) - 1e-12:
                    dist[n], prev[n] = nd, c
                    heapq.heappush(heap, (nd, n))
        return math.inf, []

    def shortest_path_length(self, target: str, start: AgentState | None = None) -> float:
        """Metres from ``start`` (default: the episode start) to the nearest goal cell of
        ``target``; 0 when the target is visible after rotating in place; inf if unreachable."""
        scene = self._require_scene()
        if start is None:
            assert self.episode is not None
            start = self.episode.start
        return self._dijkstra(scene, target, start)[0]

    def shortest_path_actions(self, target: str, start: AgentState | None = None
                              ) -> list[Action]:
        """Actions (name, kwargs) that follow the shortest path from ``start`` (default: the
        current pose) and end facing a ``target`` object within the visibility distance;
        empty when no goal is reachable."""
        scene = self._require_scene()
        start = self.agent if start is None else start
        length, path = self._dijkstra(scene, target, start)
        if not math.isfinite(length):
            return []
        yaws = self._reachable_yaws(start.rotation)
        actions: list[Action] = []
        yaw = _norm_yaw(start.rotation)

        def turn_to(options: Iterable[float]) -> None:
            nonlocal yaw
            best = min(options, key=lambda y: (abs((y - yaw + 180) % 360 - 180), y))
            delta = (best - yaw + 180) % 360 - 180
            if abs(delta) > 1e-9:
                name = "RotateRight" if delta > 0 else "RotateLeft"
                actions.append((name, {"degrees": round(abs(delta), 6)}))
            yaw = best

        for a, b in zip(path, path[1:], strict=False):
            k = DIRECTIONS.index((b[0] - a[0], b[1] - a[1]))
            turn_to(y for y in yaws if yaw_direction(y) == k)
            actions.append(("MoveAhead", {}))
        end = path[-1]
        ex, ez = self._centre(end)
        facing = [y for y in yaws if any(
            o.object_type == target
            and self._object_distance(o, ex, ez) <= self.visibility_distance + 1e-9
            and self._is_visible(scene, k, end, y) for k, o in enumerate(scene.objects))]
        if facing:
            turn_to(facing)
        return actions

    # ----- episodes -----
    def episodes(self, *, scene_types: Sequence[str], objects: Sequence[str] | str,
                 scenes: str, n: int, seed: int) -> list[EpisodeSpec]:
        """``n`` seeded episodes, cycling over ``scene_types``; the target is a type of
        ``objects`` (or "known"/"novel" for the paper's split) present and reachable in the
        scene; the start is a random free cell and yaw from which the target is not yet
        visible within the visibility distance."""
        if isinstance(objects, str):
            objects = {"known": TRAIN_OBJECTS, "train": TRAIN_OBJECTS, "novel": TEST_OBJECTS,
                       "test": TEST_OBJECTS}.get(objects, (objects,))
        wanted = set(objects)
        rng = np.random.default_rng(seed)
        prev = (self.scene, self.episode)
        out: list[EpisodeSpec] = []
        types = list(scene_types)
        if not types:
            raise ValueError("scene_types is empty")
        yaw_steps = max(1, round(360.0 / self.rotate_step))
        usable: dict[str, list[OfflineScene]] = {}
        for st in types:
            usable[st] = [s for s in (self.get_scene(nm) for nm in scene_names(st, scenes))
                          if wanted & set(s.object_types())]
        if not any(usable.values()):
            raise ValueError(f"no {scenes} scene of {types} holds any of {sorted(wanted)}")
        i = 0
        attempts = 0
        while len(out) < n:
            attempts += 1
            if attempts > 50 * max(n, 1):
                raise RuntimeError("could not sample enough episodes")
            st = types[i % len(types)]
            i += 1
            if not usable[st]:
                continue
            scene = usable[st][int(rng.integers(len(usable[st])))]
            kinds = sorted(wanted & set(scene.object_types()))
            target = kinds[int(rng.integers(len(kinds)))]
            free = scene.free_cells()
            self.scene = scene
            for _ in range(30):
                cell = free[int(rng.integers(len(free)))]
                yaw = _norm_yaw(int(rng.integers(yaw_steps)) * self.rotate_step)
                x, z = self._centre(cell)
                start = AgentState((x, AGENT_Y, z), yaw, 0.0)
                if cell in self.goal_cells(scene, target, yaw):
                    continue
                length = self._dijkstra(scene, target, start)[0]
                if math.isfinite(length) and length > 0:
                    out.append(EpisodeSpec(scene.name, st, target, start,
                                           f"{scene.name}:{target}:{len(out)}"))
                    break
            else:
                i -= 1  # retry this scene type
        self.scene, self.episode = prev
        return out

    # ----- rendering -----
    def _observe(self, action: str, ok: bool, err: str) -> Observation:
        scene = self._require_scene()
        frame = self.render()
        objs = self._objects(scene)
        agent = self.agent
        meta = {
            "agent": {"position": dict(zip("xyz", agent.position, strict=True)),
                      "rotation": {"x": 0.0, "y": agent.rotation, "z": 0.0},
                      "cameraHorizon": agent.horizon},
            "objects": [{"objectId": o.object_id, "objectType": o.object_type,
                         "position": dict(zip("xyz", o.position, strict=True)),
                         "visible": o.visible, "distance": o.distance} for o in objs],
            "lastAction": action,
            "lastActionSuccess": ok,
            "errorMessage": err,
            "sceneName": scene.name,
            "screenWidth": self.width,
            "screenHeight": self.height,
        }
        obs = Observation(frame, agent, objs, action, ok, err, meta)
        self.last_observation = obs
        return obs

    def render(self) -> npt.NDArray[np.uint8]:
        """The BGR frame (H x W x 3 uint8) from the current pose, by column raycasting."""
        scene = self._require_scene()
        w, h, f, g = self.width, self.height, self.focal, self.grid_size
        hz = h / 2 - f * math.tan(math.radians(self._horizon))
        rows = np.arange(h, dtype=np.float64) + 0.5
        img = np.empty((h, w, 3), dtype=np.float64)
        below = rows > hz
        # floor: shade by the distance of the floor point on each row; ceiling: a gradient
        dfl = np.where(below, f * CAMERA_HEIGHT / np.maximum(rows - hz, 1e-6), 0.0)
        fshade = 1.0 / (1.0 + 0.18 * dfl)
        dce = np.where(~below, f * (WALL_HEIGHT - CAMERA_HEIGHT) / np.maximum(hz - rows, 1e-6),
                       0.0)
        cshade = 1.0 / (1.0 + 0.12 * dce)
        shade = np.where(below, fshade, cshade)[:, None]
        base = np.where(below[:, None], np.array(scene.floor_color, float),
                        np.array(scene.ceiling_color, float))
        img[:] = (base * (0.35 + 0.65 * shade))[:, None, :]
        ax, az = self._centre(self._cell)
        yaw = math.radians(self._yaw)

        def row(y: float, d: float) -> float:
            return hz + f * (CAMERA_HEIGHT - y) / max(d, 1e-3)

        def paint(c: int, top: float, bottom: float, color: Sequence[float], s: float) -> None:
            r0, r1 = max(0, int(round(top))), min(h, int(round(bottom)))
            if r1 > r0:
                img[r0:r1, c] = np.asarray(color, float) * s

        for c in range(w):
            off = math.atan((c + 0.5 - w / 2) / f)
            cos_off = math.cos(off)
            dx, dz = math.sin(yaw + off), math.cos(yaw + off)
            i, j = self._cell_of(ax, az)
            si, sj = (1 if dx > 0 else -1), (1 if dz > 0 else -1)
            tdx = g / abs(dx) if abs(dx) > 1e-12 else math.inf
            tdz = g / abs(dz) if abs(dz) > 1e-12 else math.inf
            tmx = ((i + (si > 0)) * g - ax) / dx if abs(dx) > 1e-12 else math.inf
            tmz = ((j + (sj > 0)) * g - az) / dz if abs(dz) > 1e-12 else math.inf
            runs: list[list[float]] = []  # [object index, t_in, t_out, side]
            wall_t, wall_side = 0.0, 0
            cur = FREE
            for _ in range(4 * sum(scene.grid.shape)):
                if tmx < tmz:
                    t, side, i, tmx = tmx, 0, i + si, tmx + tdx
                else:
                    t, side, j, tmz = tmz, 1, j + sj, tmz + tdz
                v = int(scene.grid[i, j])
                if cur >= 0 and v != cur:
                    runs[-1][2] = t
                    cur = FREE
                if v == WALL:
                    wall_t, wall_side = t, side
                    break
                if v >= 0 and v != cur:
                    runs.append([v, t, t, side])
                    cur = v
            d = wall_t * cos_off
            s = (0.8 if wall_side else 1.0) / (1.0 + 0.15 * d)
            paint(c, row(WALL_HEIGHT, d), row(0.0, d), scene.wall_color, s)
            for k, t_in, t_out, side in reversed(runs):
                o = scene.objects[int(k)]
                d_in, d_out = t_in * cos_off, t_out * cos_off
                s = (0.8 if side else 1.0) / (1.0 + 0.15 * d_in)
                if o.mount == "table":
                    paint(c, row(o.y0, d_in), row(0.0, d_in), (120, 120, 120), s)
                if o.y1 < CAMERA_HEIGHT:  # top face seen from above
                    paint(c, row(o.y1, d_out), row(o.y1, d_in), o.color, 1.15 * s)
                if o.y0 > CAMERA_HEIGHT:  # bottom face seen from below
                    paint(c, row(o.y0, d_in), row(o.y0, d_out), o.color, 0.6 * s)
                paint(c, row(o.y1, d_in), row(o.y0, d_in), o.color, s)
        return np.clip(img, 0, 255).astype(np.uint8)
