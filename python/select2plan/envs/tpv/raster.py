"""The rasteriser of the synthetic world: a small z-buffer on numpy + OpenCV.

Every planar face is filled with ``cv2.fillPoly`` and its exact per-pixel depth comes from the
ray-plane intersection, so occlusion (and with it the floor mask) is exact, unlike a painter's
algorithm on face centroids. :func:`render_static` renders the room and the furniture once per
scene (with the floor and obstacle masks); :func:`draw_goal`, :func:`draw_robot` and
:func:`sensor_image` add what changes from frame to frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.envs.tpv.camera import NEAR, PinholeCamera
from select2plan.envs.tpv.geometry import FloatArray, edges
from select2plan.envs.tpv.state import FloorPose, GoalState

#: ArUco dictionary and id of the robot's marker.
ROBOT_MARKER_DICT = "DICT_4X4_50"
ROBOT_MARKER_ID = 0
#: The marker's side as a fraction of the top plate's inscribed square (radius * sqrt 2).
MARKER_SIDE = 0.88

LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])
FLOOR_ID, WALL_ID = 0, 1  # face kinds; obstacles are 2 + index, the robot ROBOT_ID
ROBOT_ID = 1000


def clip_near(pc: FloatArray, near: float) -> FloatArray:
    """Sutherland-Hodgman clip of a camera-space polygon against the plane z = near."""
    out: list[FloatArray] = []
    n = len(pc)
    for i in range(n):
        a, b = pc[i], pc[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


class ZBuffer:
    """Depth (camera z) and face-index buffers filled face by face."""

    def __init__(self, camera: PinholeCamera, rays: FloatArray) -> None:
        self.camera = camera
        self.rays = rays
        self.origin = camera.position
        self.depth = np.full((camera.height, camera.width), np.inf)
        self.face = np.full((camera.height, camera.width), -1, dtype=np.int32)

    def draw(self, vertices: FloatArray, normal: FloatArray, face_index: int) -> None:
        """Rasterise one planar convex-or-concave face with an exact per-pixel depth test."""
        cv2 = cv2_module()

        cam = self.camera
        if float(np.dot(self.origin - vertices[0], normal)) <= 1e-9:
            return  # back face
        pc = clip_near(vertices @ cam.R.T + cam.t, NEAR)
        if len(pc) < 3:
            return
        uv = pc[:, :2] / pc[:, 2:3] * np.diag(cam.K)[:2] + cam.K[:2, 2]
        x0 = max(int(math.floor(uv[:, 0].min())), 0)
        y0 = max(int(math.floor(uv[:, 1].min())), 0)
        x1 = min(int(math.ceil(uv[:, 0].max())), cam.width - 1)
        y1 = min(int(math.ceil(uv[:, 1].max())), cam.height - 1)
        if x0 > x1 or y0 > y1:
            return
        uv = np.clip(uv, -1e5, 1e5)  # only far off-image vertices move; fillPoly clips anyway
        region = np.zeros((y1 - y0 + 1, x1 - x0 + 1), dtype=np.uint8)
        pts = np.round((uv - [x0, y0]) * 16.0).astype(np.int32)
        cv2.fillPoly(region, [pts], 1, lineType=cv2.LINE_8, shift=4)
        ys, xs = np.nonzero(region)
        if len(ys) == 0:
            return
        ys, xs = ys + y0, xs + x0
        d = self.rays[ys, xs]
        denom = d @ normal
        ok = np.abs(denom) > 1e-12
        depth = np.full(len(ys), np.inf)
        depth[ok] = float(np.dot(normal, vertices[0] - self.origin)) / denom[ok]
        closer = (depth > 0) & (depth < self.depth[ys, xs])
        self.depth[ys[closer], xs[closer]] = depth[closer]
        self.face[ys[closer], xs[closer]] = face_index


@dataclass
class Face:
    """One planar polygon of the scene: vertices [k, 3], outward normal, kind, colour (BGR)."""

    vertices: FloatArray
    normal: FloatArray
    kind: int  # FLOOR_ID, WALL_ID, 2 + obstacle index, ROBOT_ID
    color: tuple[float, float, float]
    wall: int = -1  # index of the wall edge


def shade(normal: FloatArray) -> float:
    """Lambert shading factor of a face with this normal (ambient 0.62)."""
    return 0.62 + 0.38 * max(0.0, float(np.dot(normal, LIGHT)))


def hash01(a: npt.NDArray[np.int64], b: npt.NDArray[np.int64], salt: int) -> FloatArray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (texture variation)."""
    h = (a * 73856093) ^ (b * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float64) / 65536.0


@dataclass
class StaticView:
    """The static part of one view (room + furniture), rendered once per scene."""

    image: npt.NDArray[np.float32]
    depth: FloatArray
    face: npt.NDArray[np.int32]
    world: FloatArray  # [H, W, 3] hit points (nan where nothing was hit)
    floor_mask: npt.NDArray[np.bool_]
    obstacle_mask: npt.NDArray[np.bool_]
    floor_pixels: npt.NDArray[np.bool_]  # the floor plane is the visible surface


@dataclass
class Materials:
    """Colours and textures of one room (BGR, 0..255)."""

    floor: str = "tiles"  # tiles | wood | carpet
    floor_color: tuple[float, float, float] = (170.0, 175.0, 180.0)
    wall_color: tuple[float, float, float] = (205.0, 215.0, 222.0)
    baseboard_color: tuple[float, float, float] = (80.0, 85.0, 90.0)
    door_wall: int = -1
    door_at: float = 0.0
    door_color: tuple[float, float, float] = (60.0, 95.0, 140.0)
    board_wall: int = -1
    board_at: float = 0.0
    texture_salt: int = 0


def render_static(camera: PinholeCamera, rays: FloatArray, faces: Sequence[Face],
                  footprints: Sequence[FloatArray], floor_polygon: FloatArray,
                  wall_height: float, materials: Materials, seed: int) -> StaticView:
    """Render the room and furniture: colours, depth, hit points and the masks.

    The floor mask is the visible floor minus the obstacle footprints (projected exactly, as
    clipped floor polygons); the obstacle mask is furniture plus the floor under it.
    """
    cv2 = cv2_module()

    cam = camera
    zb = ZBuffer(cam, rays)
    for i, f in enumerate(faces):
        zb.draw(f.vertices, f.normal, i)
    hit = zb.face >= 0
    world = np.full((cam.height, cam.width, 3), np.nan)
    world[hit] = cam.position + zb.depth[hit][:, None] * zb.rays[hit]
    kinds = np.array([f.kind for f in faces] + [-1])
    kind = kinds[zb.face]  # -1 indexes the sentinel
    floor_px = hit & (kind == FLOOR_ID)

    # Footprints projected into the image (exact: homography of a clipped floor polygon).
    fz = ZBuffer(cam, zb.rays)  # footprints do not overlap: one buffer holds them all
    for k, fp in enumerate(footprints):
        fz.draw(np.column_stack([fp, np.zeros(len(fp))]), np.array([0.0, 0.0, 1.0]), k)
    foot = fz.face >= 0
    floor_mask = floor_px & ~foot
    obstacle_mask = (hit & (kind >= 2)) | (floor_px & foot)

    rng = np.random.default_rng([seed, 7])
    img = np.zeros((cam.height, cam.width, 3), dtype=np.float64)
    img[:] = (58.0, 60.0, 62.0)  # ceiling / nothing hit
    colors = np.array([f.color for f in faces] + [(0.0, 0.0, 0.0)])
    shades = np.array([shade(f.normal) for f in faces] + [1.0])
    flat = colors[zb.face] * shades[zb.face][..., None]
    obst = hit & (kind >= 2)
    img[obst] = flat[obst]
    img[obst] *= 1.0 + 0.04 * rng.standard_normal((int(obst.sum()), 1))

    walls = hit & (kind == WALL_ID)
    if walls.any():
        img[walls] = wall_texture(world[walls], zb.face[walls], faces, flat[walls],
                                  floor_polygon, wall_height, materials)
    if floor_px.any():
        img[floor_px] = floor_texture(world[floor_px][:, :2], rng, materials, floor_polygon,
                                      footprints)

    img = np.clip(img, 0, 255).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    for a in (floor_mask, obstacle_mask):
        a.setflags(write=False)
    return StaticView(image=img, depth=zb.depth, face=zb.face, world=world,
                      floor_mask=floor_mask, obstacle_mask=obstacle_mask, floor_pixels=floor_px)


def wall_texture(world: FloatArray, face: npt.NDArray[np.int32], faces: Sequence[Face],
                 flat: FloatArray, floor_polygon: FloatArray, wall_height: float,
                 m: Materials) -> FloatArray:
    """Colours of wall pixels (hit points ``world``): height shading, door, board, baseboard."""
    out = flat.copy()
    z = world[:, 2]
    out *= (0.93 + 0.07 * np.clip(z / wall_height, 0, 1))[:, None]
    wall_idx = np.array([f.wall for f in faces])[face]
    a, b = edges(floor_polygon)
    shades = np.array([shade(f.normal) for f in faces])[face][:, None]
    for w in np.unique(wall_idx):
        sel = wall_idx == w
        e = b[w] - a[w]
        s = (world[sel, :2] - a[w]) @ (e / np.linalg.norm(e))
        zz = z[sel]
        col = out[sel]
        if w == m.door_wall:
            door = (s > m.door_at) & (s < m.door_at + 0.9) & (zz < 2.05)
            col[door] = np.array(m.door_color) * shades[sel][door]
            frame = door & ((s < m.door_at + 0.04) | (s > m.door_at + 0.86) | (zz > 2.01))
            col[frame] *= 0.7
            handle = (np.abs(s - (m.door_at + 0.78)) < 0.03) & (np.abs(zz - 1.0) < 0.02)
            col[handle] = (40.0, 40.0, 40.0)
        if w == m.board_wall:
            board = (s > m.board_at) & (s < m.board_at + 1.6) & (zz > 1.0) & (zz < 2.0)
            col[board] = np.array((238.0, 240.0, 240.0)) * shades[sel][board]
            rim = board & ((s < m.board_at + 0.03) | (s > m.board_at + 1.57) |
                           (zz < 1.03) | (zz > 1.97))
            col[rim] = (120.0, 120.0, 125.0)
        base = zz < 0.09
        col[base] = np.array(m.baseboard_color) * shades[sel][base]
        out[sel] = col
    return out


def floor_texture(xy: FloatArray, rng: np.random.Generator, m: Materials,
                  floor_polygon: FloatArray, footprints: Sequence[FloatArray]) -> FloatArray:
    """Colours of floor pixels (floor points ``xy``): tiles, wood or carpet, contact shadows."""
    base = np.array(m.floor_color)
    x, y = xy[:, 0], xy[:, 1]
    salt = m.texture_salt
    if m.floor == "wood":
        pw, pl = 0.18, 1.2
        iy = np.floor(y / pw).astype(np.int64)
        off = hash01(iy, iy * 0 + 3, salt) * pl
        ix = np.floor((x + off) / pl).astype(np.int64)
        v = 0.85 + 0.25 * hash01(ix, iy, salt)
        grain = 1.0 + 0.04 * np.sin(x * 40.0 + 7.0 * hash01(ix, iy, salt + 1))
        seam = (np.mod(y, pw) < 0.008) | (np.mod(x + off, pl) < 0.008)
        col = base[None] * (v * grain)[:, None]
        col[seam] *= 0.72
    elif m.floor == "carpet":
        ts = 0.5
        ix, iy = np.floor(x / ts).astype(np.int64), np.floor(y / ts).astype(np.int64)
        v = 0.93 + 0.1 * ((ix + iy) % 2) + 0.03 * hash01(ix, iy, salt)
        col = base[None] * v[:, None] * (1 + 0.06 * rng.standard_normal((len(x), 1)))
    else:
        ts = 0.6
        ix, iy = np.floor(x / ts).astype(np.int64), np.floor(y / ts).astype(np.int64)
        v = 0.95 + 0.08 * hash01(ix, iy, salt)
        grout = (np.mod(x, ts) < 0.012) | (np.mod(y, ts) < 0.012)
        col = base[None] * v[:, None]
        col[grout] *= 0.78
    col *= 1.0 + 0.025 * rng.standard_normal((len(x), 1))
    # Contact shadows: darker near (and under) furniture and along the walls.
    d_obst, d_wall = floor_distances(xy, floor_polygon, footprints)
    col *= (1.0 - 0.33 * np.exp(-d_obst / 0.12))[:, None]
    col *= (1.0 - 0.18 * np.exp(-d_wall / 0.25))[:, None]
    return col


def floor_distances(xy: FloatArray, floor_polygon: FloatArray,
                    footprints: Sequence[FloatArray], cell: float = 0.01
                    ) -> tuple[FloatArray, FloatArray]:
    """Approximate distances (m) from floor points to footprints and to walls.

    Only for shading: a distance transform on a 1 cm raster of the floor plane.
    """
    cv2 = cv2_module()

    lo = floor_polygon.min(axis=0) - 0.5
    size = np.ceil((floor_polygon.max(axis=0) + 0.5 - lo) / cell).astype(int) + 1

    def raster(polys: Sequence[FloatArray], inside: int) -> npt.NDArray[np.uint8]:
        img = np.full((size[1], size[0]), 255 - inside, dtype=np.uint8)
        for poly in polys:
            pts = np.round((poly - lo) / cell * 16).astype(np.int32)
            cv2.fillPoly(img, [pts], inside, lineType=cv2.LINE_8, shift=4)
        return img

    ij = np.clip(np.round((xy - lo) / cell).astype(np.int64), 0, size - 1)
    free = raster(footprints, 0)
    d_obst = cv2.distanceTransform(free, cv2.DIST_L2, 5)[ij[:, 1], ij[:, 0]] * cell
    if not len(footprints):
        d_obst = np.full(len(xy), np.inf)
    room = raster([floor_polygon], 255)
    d_wall = cv2.distanceTransform(room, cv2.DIST_L2, 5)[ij[:, 1], ij[:, 0]] * cell
    return d_obst.astype(np.float64), d_wall.astype(np.float64)


# --------------------------------------------------------------------------------------------
# what changes from frame to frame: the goal, the robot, the sensor


def draw_goal(img: FloatArray, static: StaticView, goal: GoalState) -> None:
    """Paint the red goal circle on the visible floor of ``img`` (float BGR, in place)."""
    st = static
    r = goal.floor_radius
    d = np.hypot(st.world[..., 0] - goal.floor_x, st.world[..., 1] - goal.floor_y)
    sel = st.floor_pixels & (d < r + 0.02)
    a = np.clip((r + 0.01 - d[sel]) / 0.02, 0.0, 1.0)[:, None]
    red = np.array([38.0, 36.0, 205.0])
    img[sel] = a * red + (1 - a) * img[sel]


def robot_faces(pose: FloorPose, radius: float, height: float) -> list[Face]:
    """The robot's disc body as faces: the top plate (index 0) and 20 side quads."""
    n = 20
    ang = pose.theta + np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.column_stack([pose.x + radius * np.cos(ang), pose.y + radius * np.sin(ang)])
    h = height
    body = (48.0, 50.0, 52.0)
    faces = [Face(np.column_stack([ring, np.full(n, h)]), np.array([0.0, 0.0, 1.0]),
                  ROBOT_ID, (235.0, 235.0, 235.0))]
    for i in range(n):
        j = (i + 1) % n
        quad = np.array([[*ring[i], 0.0], [*ring[j], 0.0], [*ring[j], h], [*ring[i], h]])
        mid = (ang[i] + ang[j]) / 2 + (math.pi if j == 0 else 0.0)
        faces.append(Face(quad, np.array([math.cos(mid), math.sin(mid), 0.0]),
                          ROBOT_ID + 1, body))
    return faces


def marker_value(wx: FloatArray, wy: FloatArray, pose: FloorPose,
                 bits: npt.NDArray[np.uint8], radius: float) -> FloatArray:
    """Brightness (0..1) of the robot's top plate at world points (marker + white plate)."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = wx - pose.x, wy - pose.y
    fwd, left = dx * c + dy * s, -dx * s + dy * c
    side = radius * math.sqrt(2.0) * MARKER_SIDE
    cells = bits.shape[0]
    row = np.floor((side / 2 - fwd) / side * cells).astype(np.int64)  # top row = forward
    col = np.floor((side / 2 - left) / side * cells).astype(np.int64)  # left column = left
    inside = (row >= 0) & (row < cells) & (col >= 0) & (col < cells)
    val = np.full(wx.shape, 0.93)
    val[inside] = bits[row[inside], col[inside]] / 255.0 * 0.93 + 0.04
    rim = np.hypot(dx, dy) > radius * 0.97
    val[rim] = 0.35
    return val


def draw_robot(img: FloatArray, static: StaticView, camera: PinholeCamera, rays: FloatArray,
               pose: FloorPose, radius: float, height: float) -> None:
    """Paint the robot at ``pose`` into ``img`` (float BGR, in place): a soft contact shadow,
    then its faces against the static depth buffer, the marker supersampled 3x3."""
    st = static
    cam = camera
    d = np.hypot(st.world[..., 0] - pose.x, st.world[..., 1] - pose.y)
    sh = st.floor_pixels & (d < radius * 1.6)
    img[sh] *= (1.0 - 0.45 * np.exp(-np.maximum(d[sh] - radius, 0) / 0.05))[:, None]
    zb = ZBuffer(cam, rays)
    zb.depth = st.depth.copy()
    zb.face = np.full_like(st.face, -1)
    faces = robot_faces(pose, radius, height)
    for i, f in enumerate(faces):
        zb.draw(f.vertices, f.normal, i)
    ys, xs = np.nonzero(zb.face >= 0)
    if not len(ys):
        return
    fidx = zb.face[ys, xs]
    top = fidx == 0
    if (~top).any():  # a robot seen from right above (or half hidden) can show its top alone
        side_col = np.array([faces[i].color for i in fidx[~top]])
        side_sh = np.array([shade(faces[i].normal) for i in fidx[~top]])[:, None]
        img[ys[~top], xs[~top]] = side_col * side_sh
    if top.any():
        bits = marker_bits()
        ty, tx = ys[top].astype(np.float64), xs[top].astype(np.float64)
        acc = np.zeros(len(ty))
        offs = (-1 / 3, 0.0, 1 / 3)
        for oy in offs:
            for ox in offs:
                r = cam.pixel_rays(tx + ox, ty + oy)
                tt = (height - cam.position[2]) / r[:, 2]
                wx = cam.position[0] + tt * r[:, 0]
                wy = cam.position[1] + tt * r[:, 1]
                acc += marker_value(wx, wy, pose, bits, radius)
        val = acc / 9.0 * 250.0 * shade(np.array([0.0, 0.0, 1.0]))
        img[ys[top], xs[top]] = val[:, None]


def sensor_image(img: FloatArray, seed: int, noise_seed: int, noise: float
                 ) -> npt.NDArray[np.uint8]:
    """The camera's output: a slight blur, then Gaussian noise (std ``noise`` grey levels)
    seeded by the scene ``seed`` and ``noise_seed``, rounded to uint8."""
    cv2 = cv2_module()

    rng = np.random.default_rng([seed, 11, int(noise_seed) & 0xFFFFFFFF])
    out = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.5).astype(np.float64)
    if noise > 0:
        out += noise * rng.standard_normal(out.shape)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def marker_bits() -> npt.NDArray[np.uint8]:
    """The robot's marker as 6x6 cells (4x4 bits + a one-cell black border), 0 or 255."""
    global _MARKER
    if _MARKER is None:
        cv2 = cv2_module()

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ROBOT_MARKER_DICT))
        _MARKER = cv2.aruco.generateImageMarker(dictionary, ROBOT_MARKER_ID, 6)
    return _MARKER


_MARKER: npt.NDArray[np.uint8] | None = None


__all__ = ["ROBOT_MARKER_DICT", "ROBOT_MARKER_ID", "Face", "Materials", "StaticView", "ZBuffer",
           "draw_goal", "draw_robot", "floor_distances", "floor_texture", "marker_bits",
           "render_static", "robot_faces", "sensor_image", "shade", "wall_texture"]
