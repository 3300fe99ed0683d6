"""The offline FPV environment's camera: a column raycaster over the room grid.

A pinhole camera at :data:`CAMERA_HEIGHT` above the floor with focal length ``focal`` pixels and
a tilt (``horizon``, degrees, positive = looking down, as AI2-THOR) that shifts the horizon row.
Each image column casts one ray through the grid (an exact cell traversal) to the first wall;
object boxes crossed on the way are painted back to front (their front face, the top face when
below the camera, the bottom face when above, and a grey stand under ``mount="table"``
objects). Floor and ceiling are shaded by distance. Deterministic and pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from select2plan.envs.fpv.scenes import FREE, WALL, OfflineScene

CAMERA_HEIGHT = 1.5  # camera height above the floor (metres)
WALL_HEIGHT = 2.5


def render_view(scene: OfflineScene, x: float, z: float, yaw_deg: float, horizon_deg: float, *,
                width: int, height: int, focal: float, grid_size: float
                ) -> npt.NDArray[np.uint8]:
    """The BGR frame (``height`` x ``width`` x 3 uint8) seen from floor point (``x``, ``z``)
    metres at yaw ``yaw_deg`` (AI2-THOR: 0 = +z, clockwise from above) and tilt
    ``horizon_deg``; ``grid_size`` is the cell size the environment walks on."""
    w, h, f, g = width, height, focal, grid_size
    hz = h / 2 - f * math.tan(math.radians(horizon_deg))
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
    ax, az = x, z
    yaw = math.radians(yaw_deg)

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
        i, j = int(math.floor(ax / g)), int(math.floor(az / g))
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
        for k, t_in, t_out, face in reversed(runs):
            o = scene.objects[int(k)]
            d_in, d_out = t_in * cos_off, t_out * cos_off
            s = (0.8 if face else 1.0) / (1.0 + 0.15 * d_in)
            if o.mount == "table":
                paint(c, row(o.y0, d_in), row(0.0, d_in), (120, 120, 120), s)
            if o.y1 < CAMERA_HEIGHT:  # top face seen from above
                paint(c, row(o.y1, d_out), row(o.y1, d_in), o.color, 1.15 * s)
            if o.y0 > CAMERA_HEIGHT:  # bottom face seen from below
                paint(c, row(o.y0, d_in), row(o.y0, d_out), o.color, 0.6 * s)
            paint(c, row(o.y1, d_in), row(o.y0, d_in), o.color, s)
    return np.clip(img, 0, 255).astype(np.uint8)


__all__ = ["CAMERA_HEIGHT", "WALL_HEIGHT", "render_view"]
