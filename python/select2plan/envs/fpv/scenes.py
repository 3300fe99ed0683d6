"""Rooms of the offline FPV environment: generated from a scene name, or drawn as ASCII.

A room (rectangular or L-shaped) is a grid of square cells of ``grid_size`` metres (x to the
right, z forward seen from above, y up); cell ``(i, j)`` spans ``[i*g, (i+1)*g] x [j*g, (j+1)*g]``;
the outer ring of cells is wall. ``grid[i, j]`` is :data:`WALL`, :data:`FREE` or the index of the
object covering it. Objects are axis-aligned boxes covering a rectangle of cells (every covered
cell is an obstacle) between heights ``y0`` and ``y1``; small objects stand on a grey stand
(``mount="table"``), wall objects (paintings, mirrors, light switches) hang in a cell next to a
wall. Generated scenes are a pure function of the scene name (``"offline-kitchen-3"``), the grid
size and the seed: :data:`KNOWN_SCENES` "known" (indices 0-9) and :data:`NOVEL_SCENES` "novel"
(10-14) scenes per scene type.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from select2plan.envs.fpv.base import SCENE_TYPES
from select2plan.errors import InputError

WALL = -2
FREE = -1
KNOWN_SCENES = 10
NOVEL_SCENES = 5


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
        raise InputError(f"scene_type must be one of {SCENE_TYPES}, got {scene_type!r}")
    if scenes == "known":
        idx = range(KNOWN_SCENES)
    elif scenes == "novel":
        idx = range(KNOWN_SCENES, KNOWN_SCENES + NOVEL_SCENES)
    else:
        raise InputError(f"scenes must be 'known' or 'novel', got {scenes!r}")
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
        raise InputError(f"not an offline scene name: {name!r} (want offline-<type>-<index>)")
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
                raise InputError(f"unknown cell {ch!r} at row {r}, column {c}")
    objects: list[OfflineObject] = []
    for ch in sorted(letters):
        cells = letters[ch]
        i0, i1 = min(c[0] for c in cells), max(c[0] for c in cells) + 1
        j0, j1 = min(c[1] for c in cells), max(c[1] for c in cells) + 1
        if len(cells) != (i1 - i0) * (j1 - j0):
            raise InputError(f"object {ch!r} is not a rectangle")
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


__all__ = ["FREE", "KNOWN_SCENES", "NOVEL_SCENES", "OBJECT_SPECS", "SCENE_OBJECTS", "WALL",
           "ObjectSpec", "OfflineObject", "OfflineScene", "generate_scene", "scene_from_ascii",
           "scene_names"]
