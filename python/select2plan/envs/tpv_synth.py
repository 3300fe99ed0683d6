"""A seeded synthetic third-person ("CCTV") world for the TPV setting, with ground truth.

A room on the floor plane (metres, z up): a rectangular or L-shaped floor, walls, furniture
(boxes, chairs, tables) as obstacles, a disc robot carrying an ArUco marker (DICT_4X4_50, id 0,
marker "up" = robot forward) and a red goal circle on the floor. A pinhole camera mounted
2.5-3.5 m high looks down at the room like a security camera.

Rendering is a small z-buffer rasteriser on numpy + OpenCV: every planar face is filled with
``cv2.fillPoly`` and its exact per-pixel depth comes from the ray-plane intersection, so
occlusion (and with it the floor mask) is exact, unlike a painter's algorithm on face centroids.
The static part of a view (room, furniture, floor mask) is rendered once per scene; a frame adds
the goal, the robot and sensor noise, so a closed-loop simulation can re-render any robot pose.

Ground truth follows the paper's annotation: the concentric keypoints of the frame (the Rust
``concentric_keypoints`` on the floor mask, centred on the robot), the label sequence a careful
human would pick (the shortest collision-free chain of neighbouring keypoints from the robot to
the reachable keypoint nearest the goal, by floor length) and the dangerous labels (keypoints
closer than robot radius + margin to an obstacle footprint or a wall).

Same seed, same machine -> byte-identical images and identical ground truth.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from select2plan._geometry import shortest_paths

if TYPE_CHECKING:
    from select2plan._geometry import Keypoints
    from select2plan.envs.tpv_dataset import KeypointParams

FloatArray = npt.NDArray[np.float64]

#: ArUco dictionary and id of the robot's marker.
ROBOT_MARKER_DICT = "DICT_4X4_50"
ROBOT_MARKER_ID = 0

_NEAR = 0.05  # near clipping plane (m)
_LIGHT = np.array([0.35, 0.55, 1.0]) / np.linalg.norm([0.35, 0.55, 1.0])
_FLOOR_ID, _WALL_ID = 0, 1  # face kinds; obstacles are 2 + index, the robot _ROBOT_ID
_ROBOT_ID = 1000


# --------------------------------------------------------------------------------------------
# planar geometry (floor metres)


def _as_points(xy: npt.ArrayLike) -> FloatArray:
    pts = np.asarray(xy, dtype=np.float64)
    return pts.reshape(-1, 2)


def points_in_polygon(points: npt.ArrayLike, polygon: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Crossing-number test of each point against a simple polygon ([k, 2] vertices)."""
    pts = _as_points(points)
    poly = np.asarray(polygon, dtype=np.float64)
    x, y = pts[:, :1], pts[:, 1:]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    straddles = (y1 > y) != (y2 > y)
    dy = np.where(y2 == y1, 1.0, y2 - y1)
    x_cross = x1 + (y - y1) * (x2 - x1) / dy
    return ((straddles & (x < x_cross)).sum(axis=1) % 2) == 1


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distances [n, m] from points p [n, 2] to segments a->b ([m, 2] each)."""
    ab = b - a
    denom = np.maximum((ab * ab).sum(axis=1), 1e-18)
    ap = p[:, None, :] - a[None, :, :]
    s = np.clip((ap * ab[None]).sum(axis=2) / denom[None], 0.0, 1.0)
    d = ap - s[..., None] * ab[None]
    return np.sqrt((d * d).sum(axis=2))


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (
        a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def segment_distances(p1: npt.ArrayLike, p2: npt.ArrayLike, q1: npt.ArrayLike,
                      q2: npt.ArrayLike) -> FloatArray:
    """Distances [n, m] between segments p1->p2 ([n, 2]) and q1->q2 ([m, 2]); 0 if they cross."""
    p1, p2, q1, q2 = (_as_points(v) for v in (p1, p2, q1, q2))
    d = np.minimum.reduce([
        _point_segment_distance(p1, q1, q2), _point_segment_distance(p2, q1, q2),
        _point_segment_distance(q1, p1, p2).T, _point_segment_distance(q2, p1, p2).T])
    a, b = p1[:, None, :], p2[:, None, :]
    c, e = q1[None, :, :], q2[None, :, :]
    d1, d2 = _cross(c, e, a), _cross(c, e, b)
    d3, d4 = _cross(a, b, c), _cross(a, b, e)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, d)


def _edges(polygon: FloatArray) -> tuple[FloatArray, FloatArray]:
    return polygon, np.roll(polygon, -1, axis=0)


def _rect(cx: float, cy: float, lx: float, ly: float, yaw: float) -> FloatArray:
    """Corners (counter-clockwise) of a rotated rectangle."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]) / 2.0
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def polygon_area(polygon: npt.ArrayLike) -> float:
    """Shoelace area (positive for counter-clockwise vertices)."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


# --------------------------------------------------------------------------------------------
# scene description


@dataclass(frozen=True)
class Cuboid:
    """A box standing on or above the floor: centre (x, y), size (lx, ly), z0..z1, yaw (rad)."""

    center: tuple[float, float]
    size: tuple[float, float]
    z0: float
    z1: float
    yaw: float
    color: tuple[int, int, int]  # BGR

    def footprint(self) -> FloatArray:
        """The box's rectangle on the floor plane ([4, 2], counter-clockwise)."""
        return _rect(self.center[0], self.center[1], self.size[0], self.size[1], self.yaw)

    def faces(self) -> list[tuple[FloatArray, FloatArray]]:
        """(vertices [4, 3], outward normal) of the six faces."""
        fp = self.footprint()
        lo = np.column_stack([fp, np.full(4, self.z0)])
        hi = np.column_stack([fp, np.full(4, self.z1)])
        out = [(hi.copy(), np.array([0.0, 0.0, 1.0])),
               (lo[::-1].copy(), np.array([0.0, 0.0, -1.0]))]
        for i in range(4):
            j = (i + 1) % 4
            quad = np.array([lo[i], lo[j], hi[j], hi[i]])
            edge = fp[j] - fp[i]
            n = np.array([edge[1], -edge[0], 0.0])
            out.append((quad, n / np.linalg.norm(n)))
        return out

    def ray_hit(self, origin: npt.ArrayLike, target: npt.ArrayLike) -> bool:
        """Whether the open segment origin->target crosses this box (slab test, for checks)."""
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(target, dtype=np.float64) - o
        c, s = math.cos(-self.yaw), math.sin(-self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ol = rot @ (o - np.array([self.center[0], self.center[1], 0.0]))
        dl = rot @ d
        lo = np.array([-self.size[0] / 2, -self.size[1] / 2, self.z0])
        hi = np.array([self.size[0] / 2, self.size[1] / 2, self.z1])
        t0, t1 = 0.0, 1.0
        for k in range(3):
            if abs(dl[k]) < 1e-12:
                if not lo[k] <= ol[k] <= hi[k]:
                    return False
                continue
            a, b = (lo[k] - ol[k]) / dl[k], (hi[k] - ol[k]) / dl[k]
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
            if t0 > t1:
                return False
        return t1 > 1e-9 and t0 < 1.0 - 1e-9


@dataclass(frozen=True)
class Obstacle:
    """One piece of furniture: its parts (cuboids) and its footprint on the floor (metres).

    ``kind`` is "box", "chair" or "table". The footprint is what the robot must not enter: the
    whole box, the seat of a chair, the top of a table (the floor under a chair is visible but
    not traversable).
    """

    kind: str
    footprint: FloatArray
    height: float
    parts: tuple[Cuboid, ...]

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "height": round(self.height, 4),
                "footprint": np.round(self.footprint, 4).tolist()}


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A pinhole camera: intrinsics ``K``, world->camera rotation ``R`` and translation ``t``.

    Camera axes follow OpenCV (x right, y down, z forward); pixel centres sit at integer
    coordinates, x = column, y = row.
    """

    K: FloatArray
    R: FloatArray
    t: FloatArray
    width: int
    height: int

    @classmethod
    def look_at(cls, position: Sequence[float], target: Sequence[float], *, hfov_deg: float,
                width: int, height: int) -> PinholeCamera:
        """A level (no roll) camera at ``position`` looking at ``target`` (3-D, metres)."""
        pos = np.asarray(position, dtype=np.float64)
        fwd = np.asarray(target, dtype=np.float64) - pos
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        return cls(K=K, R=R, t=-R @ pos, width=int(width), height=int(height))

    @property
    def position(self) -> FloatArray:
        """Optical centre in world coordinates (metres)."""
        return -self.R.T @ self.t

    def project(self, points: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixels [n, 2] and depths [n] of world points [n, 3] (depth <= 0: behind)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pc = p @ self.R.T + self.t
        z = pc[:, 2]
        safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
        uv = (pc[:, :2] / safe[:, None]) * np.diag(self.K)[:2] + self.K[:2, 2]
        return uv, z

    def floor_to_image(self) -> FloatArray:
        """Homography floor (x, y, z=0) metres -> image pixels, normalised to H[2, 2] = 1."""
        H = self.K @ np.column_stack([self.R[:, 0], self.R[:, 1], self.t])
        return H / H[2, 2]

    def image_to_floor(self) -> FloatArray:
        """Homography image pixels -> floor metres (inverse of :meth:`floor_to_image`)."""
        Hi = np.linalg.inv(self.floor_to_image())
        return Hi / Hi[2, 2]

    def pixel_rays(self, xs: npt.ArrayLike | None = None,
                   ys: npt.ArrayLike | None = None) -> FloatArray:
        """World ray directions (camera-depth 1) of pixels; all pixels [H, W, 3] by default."""
        if xs is None or ys is None:
            ys, xs = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
        cam = np.stack([(xs - self.K[0, 2]) / self.K[0, 0], (ys - self.K[1, 2]) / self.K[1, 1],
                        np.ones_like(xs)], axis=-1)
        return cam @ self.R  # (R^T c) for every row

    def to_json(self) -> dict[str, Any]:
        return {"K": np.round(self.K, 6).tolist(), "R": np.round(self.R, 9).tolist(),
                "t": np.round(self.t, 9).tolist(), "width": self.width, "height": self.height}


def apply_homography(H: npt.ArrayLike, xy: npt.ArrayLike) -> FloatArray:
    """Map points [n, 2] (or one point) through a 3x3 homography."""
    pts = _as_points(xy)
    h = np.column_stack([pts, np.ones(len(pts))]) @ np.asarray(H, dtype=np.float64).T
    return h[:, :2] / h[:, 2:3]


@dataclass(frozen=True)
class RobotPose:
    """Robot pose on the floor: centre (x, y) in metres, heading theta (rad, CCW from +x)."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class RobotState:
    """The robot as seen in one frame.

    ``x, y``: pixel of its floor contact point (the disc centre on the floor), ``heading``: the
    image direction of its forward axis, ``atan2(d_row, d_col)`` in radians (0 = towards +x of
    the image, pi/2 = down the image); ``marker_xy``: the pixel of the marker centre (on top);
    ``floor``: the floor pose.
    """

    x: float
    y: float
    heading: float
    marker_xy: tuple[float, float]
    floor: RobotPose


@dataclass(frozen=True)
class GoalState:
    """The red goal circle: pixel centre and mean pixel radius, floor centre and radius (m)."""

    x: float
    y: float
    radius: float
    floor_x: float
    floor_y: float
    floor_radius: float


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth annotation of one frame (labels of its keypoints).

    ``labels``: the full chain from the robot (label 0, not included) to ``final_label``, the
    reachable keypoint nearest the goal; planners that predict a few points ahead (the paper's
    3-4) compare with a prefix. ``dangerous``: keypoints whose floor point is closer than
    ``clearance`` metres (robot radius + margin) to an obstacle footprint or a wall.
    ``reachable``: keypoints connected to the robot in the collision-free keypoint graph.
    """

    labels: tuple[int, ...]
    dangerous: tuple[int, ...]
    final_label: int | None
    reachable: tuple[int, ...]
    path_length: float  # floor metres along robot -> labels
    goal_distance: float  # floor metres from final_label (or the robot) to the goal
    clearance: float
    blocked: bool  # the straight robot->goal segment hits an inflated obstacle

    def to_json(self) -> dict[str, Any]:
        return {"labels": list(self.labels), "dangerous": list(self.dangerous),
                "final_label": self.final_label, "path_length": round(self.path_length, 4),
                "goal_distance": round(self.goal_distance, 4),
                "clearance": self.clearance, "blocked": self.blocked}


@dataclass(frozen=True, eq=False)
class TPVFrame:
    """One rendered frame with its geometry and (when computed) its ground truth.

    ``image`` BGR uint8 [H, W, 3]; ``floor_mask`` bool [H, W]: visible traversable floor of the
    static scene (no robot, the paper's once-per-setup mask; obstacle footprints and anything
    occluded by furniture or walls excluded); ``obstacle_mask`` bool [H, W]: pixels showing
    furniture or the floor under its footprint; ``image_to_floor`` / ``floor_to_image``: 3x3
    homographies pixels <-> floor metres.
    """

    image: npt.NDArray[np.uint8]
    floor_mask: npt.NDArray[np.bool_]
    obstacle_mask: npt.NDArray[np.bool_]
    image_to_floor: FloatArray
    floor_to_image: FloatArray
    robot: RobotState
    goal: GoalState | None
    room: str
    camera: str
    source: str = "robot"
    frame_id: str | None = None
    keypoints: Keypoints | None = None
    keypoint_params: KeypointParams | None = None
    ground_truth: GroundTruth | None = None
    episode: str | None = None
    step: int | None = None


# --------------------------------------------------------------------------------------------
# the rasteriser


def _clip_near(pc: FloatArray, near: float) -> FloatArray:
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


class _ZBuffer:
    """Depth (camera z) and face-index buffers filled face by face."""

    def __init__(self, camera: PinholeCamera, rays: FloatArray) -> None:
        self.camera = camera
        self.rays = rays
        self.origin = camera.position
        self.depth = np.full((camera.height, camera.width), np.inf)
        self.face = np.full((camera.height, camera.width), -1, dtype=np.int32)

    def draw(self, vertices: FloatArray, normal: FloatArray, face_index: int) -> None:
        """Rasterise one planar convex-or-concave face with an exact per-pixel depth test."""
        import cv2

        cam = self.camera
        if float(np.dot(self.origin - vertices[0], normal)) <= 1e-9:
            return  # back face
        pc = _clip_near(vertices @ cam.R.T + cam.t, _NEAR)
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
class _Face:
    vertices: FloatArray
    normal: FloatArray
    kind: int  # _FLOOR_ID, _WALL_ID, 2 + obstacle index, _ROBOT_ID
    color: tuple[float, float, float]
    wall: int = -1  # index of the wall edge


def _shade(normal: FloatArray) -> float:
    return 0.62 + 0.38 * max(0.0, float(np.dot(normal, _LIGHT)))


def _hash01(a: npt.NDArray[np.int64], b: npt.NDArray[np.int64], salt: int) -> FloatArray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (texture variation)."""
    h = (a * 73856093) ^ (b * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float64) / 65536.0


# --------------------------------------------------------------------------------------------
# the scene


@dataclass
class _Static:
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


class TPVScene:
    """One room seen by one camera: geometry, rendering and ground truth.

    Coordinates: floor metres (x, y; z up) and image pixels (x = column, y = row). The static
    view (room + furniture) is rendered lazily once; :meth:`render` adds a robot at any floor
    pose and the goal, so closed-loop simulations can move the robot and re-render.
    """

    def __init__(self, floor_polygon: npt.ArrayLike, obstacles: Sequence[Obstacle],
                 camera: PinholeCamera, *, room: str = "room", camera_id: str = "cam",
                 wall_height: float = 3.8, robot_radius: float = 0.2,
                 robot_height: float = 0.2, margin: float = 0.05, goal_radius: float = 0.2,
                 goal_floor: tuple[float, float] | None = None,
                 materials: Materials | None = None, seed: int = 0) -> None:
        poly = np.asarray(floor_polygon, dtype=np.float64).reshape(-1, 2)
        if len(poly) < 3:
            raise ValueError("floor_polygon: needs at least 3 vertices")
        if polygon_area(poly) < 0:
            poly = poly[::-1].copy()
        self.floor_polygon: FloatArray = poly
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        self.camera = camera
        self.room = room
        self.camera_id = camera_id
        self.wall_height = float(wall_height)
        self.robot_radius = float(robot_radius)
        self.robot_height = float(robot_height)
        self.margin = float(margin)
        self.goal_radius = float(goal_radius)
        self.goal_floor = goal_floor
        self.materials = materials or Materials()
        self.seed = int(seed)
        self.floor_to_image: FloatArray = camera.floor_to_image()
        self.image_to_floor: FloatArray = camera.image_to_floor()
        self._static: _Static | None = None
        self._rays: FloatArray | None = None
        fps = [o.footprint for o in self.obstacles]
        self._block_a = np.concatenate([_edges(p)[0] for p in [poly, *fps]])
        self._block_b = np.concatenate([_edges(p)[1] for p in [poly, *fps]])

    # ---- geometry ---------------------------------------------------------------------------

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def clearance_radius(self) -> float:
        """Robot radius + safety margin (m): the inflation used by ground truth and dangers."""
        return self.robot_radius + self.margin

    def clearance(self, floor_xy: npt.ArrayLike) -> FloatArray:
        """Distance (m) from each floor point to the nearest wall or obstacle footprint.

        0 for points outside the room or inside a footprint.
        """
        pts = _as_points(floor_xy)
        d = _point_segment_distance(pts, self._block_a, self._block_b).min(axis=1)
        bad = ~points_in_polygon(pts, self.floor_polygon)
        for o in self.obstacles:
            bad |= points_in_polygon(pts, o.footprint)
        return np.where(bad, 0.0, d)

    def is_collision_free(self, floor_xy: npt.ArrayLike,
                          radius: float | None = None) -> npt.NDArray[np.bool_] | bool:
        """Whether a disc of ``radius`` (default: the robot's) at each point touches nothing."""
        r = self.robot_radius if radius is None else float(radius)
        c = self.clearance(floor_xy)
        ok = (c >= r) & (c > 0)
        return bool(ok[0]) if np.ndim(floor_xy) == 1 else ok

    def segment_clearance(self, a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
        """Distance (m) from each floor segment a->b to walls and footprints (0 if it enters)."""
        pa, pb = _as_points(a), _as_points(b)
        d = segment_distances(pa, pb, self._block_a, self._block_b).min(axis=1)
        return np.minimum(d, np.minimum(self.clearance(pa), self.clearance(pb)))

    def to_image(self, floor_xy: npt.ArrayLike) -> FloatArray:
        """Floor points [n, 2] (metres) -> pixels [n, 2]."""
        return apply_homography(self.floor_to_image, floor_xy)

    def to_floor(self, image_xy: npt.ArrayLike) -> FloatArray:
        """Pixels [n, 2] -> floor points [n, 2] (metres)."""
        return apply_homography(self.image_to_floor, image_xy)

    # ---- static rendering ------------------------------------------------------------------

    def _faces(self) -> list[_Face]:
        m = self.materials
        faces = [_Face(np.column_stack([self.floor_polygon, np.zeros(len(self.floor_polygon))]),
                       np.array([0.0, 0.0, 1.0]), _FLOOR_ID, m.floor_color)]
        a, b = _edges(self.floor_polygon)
        for i in range(len(a)):
            quad = np.array([[*a[i], 0.0], [*b[i], 0.0], [*b[i], self.wall_height],
                             [*a[i], self.wall_height]])
            e = b[i] - a[i]
            n = np.array([-e[1], e[0], 0.0]) / np.linalg.norm(e)  # inward (CCW polygon)
            faces.append(_Face(quad, n, _WALL_ID, m.wall_color, wall=i))
        for k, o in enumerate(self.obstacles):
            for part in o.parts:
                for verts, n in part.faces():
                    faces.append(_Face(verts, n, 2 + k, part.color))
        return faces

    def _pixel_rays(self) -> FloatArray:
        if self._rays is None:
            self._rays = self.camera.pixel_rays()
        return self._rays

    def _render_static(self) -> _Static:
        if self._static is not None:
            return self._static
        import cv2

        cam = self.camera
        faces = self._faces()
        zb = _ZBuffer(cam, self._pixel_rays())
        for i, f in enumerate(faces):
            zb.draw(f.vertices, f.normal, i)
        hit = zb.face >= 0
        world = np.full((cam.height, cam.width, 3), np.nan)
        world[hit] = cam.position + zb.depth[hit][:, None] * zb.rays[hit]
        kinds = np.array([f.kind for f in faces] + [-1])
        kind = kinds[zb.face]  # -1 indexes the sentinel
        floor_px = hit & (kind == _FLOOR_ID)

        # Footprints projected into the image (exact: homography of a clipped floor polygon).
        fz = _ZBuffer(cam, zb.rays)  # footprints do not overlap: one buffer holds them all
        for k, o in enumerate(self.obstacles):
            fz.draw(np.column_stack([o.footprint, np.zeros(len(o.footprint))]),
                    np.array([0.0, 0.0, 1.0]), k)
        foot = fz.face >= 0
        floor_mask = floor_px & ~foot
        obstacle_mask = (hit & (kind >= 2)) | (floor_px & foot)

        rng = np.random.default_rng([self.seed, 7])
        img = np.zeros((cam.height, cam.width, 3), dtype=np.float64)
        img[:] = (58.0, 60.0, 62.0)  # ceiling / nothing hit
        colors = np.array([f.color for f in faces] + [(0.0, 0.0, 0.0)])
        shades = np.array([_shade(f.normal) for f in faces] + [1.0])
        flat = colors[zb.face] * shades[zb.face][..., None]
        obst = hit & (kind >= 2)
        img[obst] = flat[obst]
        img[obst] *= 1.0 + 0.04 * rng.standard_normal((int(obst.sum()), 1))

        walls = hit & (kind == _WALL_ID)
        if walls.any():
            img[walls] = self._wall_texture(world[walls], zb.face[walls], faces, flat[walls])
        if floor_px.any():
            img[floor_px] = self._floor_texture(world[floor_px][:, :2], rng)

        img = np.clip(img, 0, 255).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), 0.6)
        for a in (floor_mask, obstacle_mask):
            a.setflags(write=False)
        self._static = _Static(image=img, depth=zb.depth, face=zb.face, world=world,
                               floor_mask=floor_mask, obstacle_mask=obstacle_mask,
                               floor_pixels=floor_px)
        return self._static

    def _wall_texture(self, world: FloatArray, face: npt.NDArray[np.int32], faces: list[_Face],
                      flat: FloatArray) -> FloatArray:
        m = self.materials
        out = flat.copy()
        z = world[:, 2]
        out *= (0.93 + 0.07 * np.clip(z / self.wall_height, 0, 1))[:, None]
        wall_idx = np.array([f.wall for f in faces])[face]
        a, b = _edges(self.floor_polygon)
        shades = np.array([_shade(f.normal) for f in faces])[face][:, None]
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

    def _floor_texture(self, xy: FloatArray, rng: np.random.Generator) -> FloatArray:
        m = self.materials
        base = np.array(m.floor_color)
        x, y = xy[:, 0], xy[:, 1]
        salt = m.texture_salt
        if m.floor == "wood":
            pw, pl = 0.18, 1.2
            iy = np.floor(y / pw).astype(np.int64)
            off = _hash01(iy, iy * 0 + 3, salt) * pl
            ix = np.floor((x + off) / pl).astype(np.int64)
            v = 0.85 + 0.25 * _hash01(ix, iy, salt)
            grain = 1.0 + 0.04 * np.sin(x * 40.0 + 7.0 * _hash01(ix, iy, salt + 1))
            seam = (np.mod(y, pw) < 0.008) | (np.mod(x + off, pl) < 0.008)
            col = base[None] * (v * grain)[:, None]
            col[seam] *= 0.72
        elif m.floor == "carpet":
            ts = 0.5
            ix, iy = np.floor(x / ts).astype(np.int64), np.floor(y / ts).astype(np.int64)
            v = 0.93 + 0.1 * ((ix + iy) % 2) + 0.03 * _hash01(ix, iy, salt)
            col = base[None] * v[:, None] * (1 + 0.06 * rng.standard_normal((len(x), 1)))
        else:
            ts = 0.6
            ix, iy = np.floor(x / ts).astype(np.int64), np.floor(y / ts).astype(np.int64)
            v = 0.95 + 0.08 * _hash01(ix, iy, salt)
            grout = (np.mod(x, ts) < 0.012) | (np.mod(y, ts) < 0.012)
            col = base[None] * v[:, None]
            col[grout] *= 0.78
        col *= 1.0 + 0.025 * rng.standard_normal((len(x), 1))
        # Contact shadows: darker near (and under) furniture and along the walls.
        d_obst, d_wall = self._floor_distances(xy)
        col *= (1.0 - 0.33 * np.exp(-d_obst / 0.12))[:, None]
        col *= (1.0 - 0.18 * np.exp(-d_wall / 0.25))[:, None]
        return col

    def _floor_distances(self, xy: FloatArray, cell: float = 0.01
                         ) -> tuple[FloatArray, FloatArray]:
        """Approximate distances (m) from floor points to footprints and to walls.

        Only for shading: a distance transform on a 1 cm raster of the floor plane.
        """
        import cv2

        lo = self.floor_polygon.min(axis=0) - 0.5
        size = np.ceil((self.floor_polygon.max(axis=0) + 0.5 - lo) / cell).astype(int) + 1

        def raster(polys: list[FloatArray], inside: int) -> npt.NDArray[np.uint8]:
            img = np.full((size[1], size[0]), 255 - inside, dtype=np.uint8)
            for poly in polys:
                pts = np.round((poly - lo) / cell * 16).astype(np.int32)
                cv2.fillPoly(img, [pts], inside, lineType=cv2.LINE_8, shift=4)
            return img

        ij = np.clip(np.round((xy - lo) / cell).astype(np.int64), 0, size - 1)
        free = raster([o.footprint for o in self.obstacles], 0)
        d_obst = cv2.distanceTransform(free, cv2.DIST_L2, 5)[ij[:, 1], ij[:, 0]] * cell
        if not self.obstacles:
            d_obst = np.full(len(xy), np.inf)
        room = raster([self.floor_polygon], 255)
        d_wall = cv2.distanceTransform(room, cv2.DIST_L2, 5)[ij[:, 1], ij[:, 0]] * cell
        return d_obst.astype(np.float64), d_wall.astype(np.float64)

    def floor_mask(self) -> npt.NDArray[np.bool_]:
        """Visible traversable floor of the static view (bool [H, W], read-only)."""
        return self._render_static().floor_mask

    def obstacle_mask(self) -> npt.NDArray[np.bool_]:
        """Pixels showing furniture or the floor under a footprint (bool [H, W], read-only)."""
        return self._render_static().obstacle_mask

    def floor_point_visible(self, floor_xy: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each floor point falls on the floor mask (inside the image, not occluded)."""
        pts = _as_points(floor_xy)
        uv, depth = self.camera.project(np.column_stack([pts, np.zeros(len(pts))]))
        px = np.round(np.where(depth[:, None] > _NEAR, uv, -1.0)).astype(np.int64)
        inside = ((px[:, 0] >= 0) & (px[:, 0] < self.width) & (px[:, 1] >= 0)
                  & (px[:, 1] < self.height))
        out = np.zeros(len(px), dtype=bool)
        mask = self.floor_mask()
        out[inside] = mask[px[inside, 1], px[inside, 0]]
        return out

    # ---- frames ----------------------------------------------------------------------------

    def robot_state(self, pose: RobotPose) -> RobotState:
        """Pixel position and image heading of a floor pose."""
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        px = self.to_image([[pose.x, pose.y], [pose.x + 0.1 * c, pose.y + 0.1 * s]])
        d = px[1] - px[0]
        muv, _ = self.camera.project([[pose.x, pose.y, self.robot_height]])
        return RobotState(x=float(px[0, 0]), y=float(px[0, 1]),
                          heading=float(math.atan2(d[1], d[0])),
                          marker_xy=(float(muv[0, 0]), float(muv[0, 1])), floor=pose)

    def goal_state(self, goal_floor: Sequence[float]) -> GoalState:
        """Pixel centre and mean pixel radius of the goal circle at ``goal_floor``."""
        gx, gy = float(goal_floor[0]), float(goal_floor[1])
        ang = np.linspace(0, 2 * math.pi, 24, endpoint=False)
        ring = np.column_stack([gx + self.goal_radius * np.cos(ang),
                                gy + self.goal_radius * np.sin(ang)])
        c = self.to_image([[gx, gy]])[0]
        r = float(np.linalg.norm(self.to_image(ring) - c, axis=1).mean())
        return GoalState(x=float(c[0]), y=float(c[1]), radius=r, floor_x=gx, floor_y=gy,
                         floor_radius=self.goal_radius)

    def _robot_faces(self, pose: RobotPose) -> list[_Face]:
        n = 20
        ang = pose.theta + np.linspace(0, 2 * math.pi, n, endpoint=False)
        ring = np.column_stack([pose.x + self.robot_radius * np.cos(ang),
                                pose.y + self.robot_radius * np.sin(ang)])
        h = self.robot_height
        body = (48.0, 50.0, 52.0)
        faces = [_Face(np.column_stack([ring, np.full(n, h)]), np.array([0.0, 0.0, 1.0]),
                       _ROBOT_ID, (235.0, 235.0, 235.0))]
        for i in range(n):
            j = (i + 1) % n
            quad = np.array([[*ring[i], 0.0], [*ring[j], 0.0], [*ring[j], h], [*ring[i], h]])
            mid = (ang[i] + ang[j]) / 2 + (math.pi if j == 0 else 0.0)
            faces.append(_Face(quad, np.array([math.cos(mid), math.sin(mid), 0.0]),
                               _ROBOT_ID + 1, body))
        return faces

    def _marker_value(self, wx: FloatArray, wy: FloatArray, pose: RobotPose,
                      bits: npt.NDArray[np.uint8]) -> FloatArray:
        """Brightness (0..1) of the robot's top plate at world points (marker + white plate)."""
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        dx, dy = wx - pose.x, wy - pose.y
        fwd, left = dx * c + dy * s, -dx * s + dy * c
        side = self.robot_radius * math.sqrt(2.0) * 0.88
        cells = bits.shape[0]
        row = np.floor((side / 2 - fwd) / side * cells).astype(np.int64)  # top row = forward
        col = np.floor((side / 2 - left) / side * cells).astype(np.int64)  # left column = left
        inside = (row >= 0) & (row < cells) & (col >= 0) & (col < cells)
        val = np.full(wx.shape, 0.93)
        val[inside] = bits[row[inside], col[inside]] / 255.0 * 0.93 + 0.04
        rim = np.hypot(dx, dy) > self.robot_radius * 0.97
        val[rim] = 0.35
        return val

    def render(self, robot_pose: RobotPose | Sequence[float], *,
               goal_floor: Sequence[float] | None = None, noise_seed: int = 0,
               noise: float = 2.0) -> TPVFrame:
        """Render the view with the robot at ``robot_pose`` (floor x, y, theta) and the goal.

        ``goal_floor`` defaults to the scene's ``goal_floor`` (no goal drawn when both are
        None). Sensor noise (std ``noise`` grey levels) is seeded by ``noise_seed`` and the
        scene seed, so a frame is a pure function of its arguments.
        """
        import cv2

        pose = robot_pose if isinstance(robot_pose, RobotPose) else RobotPose(
            *(float(v) for v in robot_pose))
        st = self._render_static()
        cam = self.camera
        img = st.image.astype(np.float64)
        goal_xy = goal_floor if goal_floor is not None else self.goal_floor
        goal = None
        if goal_xy is not None:
            goal = self.goal_state(goal_xy)
            d = np.hypot(st.world[..., 0] - goal.floor_x, st.world[..., 1] - goal.floor_y)
            sel = st.floor_pixels & (d < self.goal_radius + 0.02)
            a = np.clip((self.goal_radius + 0.01 - d[sel]) / 0.02, 0.0, 1.0)[:, None]
            red = np.array([38.0, 36.0, 205.0])
            img[sel] = a * red + (1 - a) * img[sel]

        # The robot: a soft contact shadow, then its faces against the static depth buffer.
        d = np.hypot(st.world[..., 0] - pose.x, st.world[..., 1] - pose.y)
        sh = st.floor_pixels & (d < self.robot_radius * 1.6)
        img[sh] *= (1.0 - 0.45 * np.exp(-np.maximum(d[sh] - self.robot_radius, 0) / 0.05))[
            :, None]
        zb = _ZBuffer(cam, self._pixel_rays())
        zb.depth = st.depth.copy()
        zb.face = np.full_like(st.face, -1)
        faces = self._robot_faces(pose)
        for i, f in enumerate(faces):
            zb.draw(f.vertices, f.normal, i)
        ys, xs = np.nonzero(zb.face >= 0)
        if len(ys):
            fidx = zb.face[ys, xs]
            top = fidx == 0
            side_col = np.array([faces[i].color for i in fidx[~top]])
            side_sh = np.array([_shade(faces[i].normal) for i in fidx[~top]])[:, None]
            img[ys[~top], xs[~top]] = side_col * side_sh
            if top.any():
                bits = _marker_bits()
                ty, tx = ys[top].astype(np.float64), xs[top].astype(np.float64)
                acc = np.zeros(len(ty))
                offs = (-1 / 3, 0.0, 1 / 3)
                for oy in offs:
                    for ox in offs:
                        r = cam.pixel_rays(tx + ox, ty + oy)
                        tt = (self.robot_height - cam.position[2]) / r[:, 2]
                        wx = cam.position[0] + tt * r[:, 0]
                        wy = cam.position[1] + tt * r[:, 1]
                        acc += self._marker_value(wx, wy, pose, bits)
                val = acc / 9.0 * 250.0 * _shade(np.array([0.0, 0.0, 1.0]))
                img[ys[top], xs[top]] = val[:, None]
        rng = np.random.default_rng([self.seed, 11, int(noise_seed) & 0xFFFFFFFF])
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.5).astype(np.float64)
        if noise > 0:
            img += noise * rng.standard_normal(img.shape)
        image = np.clip(np.round(img), 0, 255).astype(np.uint8)
        return TPVFrame(image=image, floor_mask=st.floor_mask, obstacle_mask=st.obstacle_mask,
                        image_to_floor=self.image_to_floor.copy(),
                        floor_to_image=self.floor_to_image.copy(),
                        robot=self.robot_state(pose), goal=goal, room=self.room,
                        camera=self.camera_id)

    # ---- ground truth ----------------------------------------------------------------------

    def ground_truth(self, frame: TPVFrame, params: KeypointParams | None = None,
                     keypoints: Keypoints | None = None) -> TPVFrame:
        """``frame`` with keypoints (computed with ``params`` unless given) and ground truth."""
        from select2plan.envs.tpv_dataset import KeypointParams

        if frame.goal is None:
            raise ValueError("frame: has no goal, so it has no ground truth")
        p = params or KeypointParams.default_for(self.width, self.height)
        if keypoints is None:
            keypoints = p.compute(frame.floor_mask, (frame.robot.x, frame.robot.y),
                                  homography=frame.image_to_floor)
        gt = plan_keypoint_path(self, keypoints, (frame.robot.floor.x, frame.robot.floor.y),
                                (frame.goal.floor_x, frame.goal.floor_y),
                                neighbour_radius=1.5 * p.ring_spacing, on_floor=p.on_floor)
        return dataclasses.replace(frame, keypoints=keypoints, keypoint_params=p,
                                   ground_truth=gt)

    def describe(self) -> dict[str, Any]:
        """The scene geometry as JSON (for datasets and debugging)."""
        return {"room": self.room, "camera": self.camera_id,
                "floor_polygon": np.round(self.floor_polygon, 4).tolist(),
                "wall_height": self.wall_height, "robot_radius": self.robot_radius,
                "robot_height": self.robot_height, "margin": self.margin,
                "goal_radius": self.goal_radius,
                "obstacles": [o.to_json() for o in self.obstacles],
                "intrinsics": self.camera.to_json()}


def _marker_bits() -> npt.NDArray[np.uint8]:
    """The robot's marker as 6x6 cells (4x4 bits + a one-cell black border), 0 or 255."""
    global _MARKER
    if _MARKER is None:
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ROBOT_MARKER_DICT))
        _MARKER = cv2.aruco.generateImageMarker(dictionary, ROBOT_MARKER_ID, 6)
    return _MARKER


_MARKER: npt.NDArray[np.uint8] | None = None


# --------------------------------------------------------------------------------------------
# ground truth


def plan_keypoint_path(scene: TPVScene, keypoints: Keypoints, robot_floor: Sequence[float],
                       goal_floor: Sequence[float], *, neighbour_radius: float,
                       on_floor: bool = False, clearance: float | None = None) -> GroundTruth:
    """The label sequence a careful human would pick, and the dangerous labels.

    Graph: the robot (label 0) and every keypoint that is not dangerous; an edge joins two
    nodes closer than ``neighbour_radius`` (pixels, or floor metres when ``on_floor``) whose
    floor segment keeps ``clearance`` (default robot radius + margin) from walls and obstacle
    footprints; weights are floor lengths. Dijkstra from the robot; the final label is the
    reachable keypoint nearest the goal (ties to the lower label); the sequence is its shortest
    chain. Chains of neighbours, not straight shots, because annotators pick points ring by ring.
    """
    clear = scene.clearance_radius if clearance is None else float(clearance)
    labels = keypoints.labels.astype(np.int64)
    if keypoints.floor_xy is not None:
        kf = keypoints.floor_xy.astype(np.float64)
    else:
        kf = scene.to_floor(keypoints.xy.astype(np.float64)) if len(labels) else np.zeros((0, 2))
    robot = np.asarray(robot_floor, dtype=np.float64)[:2]
    goal = np.asarray(goal_floor, dtype=np.float64)[:2]
    blocked = bool(scene.segment_clearance(robot, goal)[0] < clear)
    danger = scene.clearance(kf) < clear if len(labels) else np.zeros(0, dtype=bool)
    dangerous = tuple(int(v) for v in labels[danger])
    safe = np.flatnonzero(~danger)
    nodes_floor = np.vstack([robot[None], kf[safe]])
    if on_floor:
        nodes_layout = nodes_floor
    else:
        c = np.asarray(keypoints.center, dtype=np.float64)
        nodes_layout = np.vstack([c[None], keypoints.xy.astype(np.float64)[safe]])
    n = len(nodes_floor)
    diff = nodes_layout[:, None, :] - nodes_layout[None, :, :]
    near = np.hypot(diff[..., 0], diff[..., 1]) <= neighbour_radius
    ii, jj = np.nonzero(np.triu(near, k=1))
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    if len(ii):
        # a robot already inside the inflation (closed loop) may leave it: its edges need only
        # keep the clearance it has
        need = np.where(ii == 0, min(clear, float(scene.clearance(robot)[0]) - 1e-9), clear)
        ok = scene.segment_clearance(nodes_floor[ii], nodes_floor[jj]) >= need
        lengths = np.hypot(*(nodes_floor[ii] - nodes_floor[jj]).T)
        for i, j, good, w in zip(ii.tolist(), jj.tolist(), ok.tolist(), lengths.tolist(),
                                 strict=True):
            if good:
                adj[i].append((j, w))
                adj[j].append((i, w))
    dist, prev = shortest_paths(adj)
    reach = np.flatnonzero(np.isfinite(dist[1:])) + 1
    reachable = tuple(sorted(int(labels[safe[r - 1]]) for r in reach))
    if len(reach) == 0:
        return GroundTruth(labels=(), dangerous=dangerous, final_label=None, reachable=(),
                           path_length=0.0, goal_distance=float(np.linalg.norm(goal - robot)),
                           clearance=clear, blocked=blocked)
    gd = np.linalg.norm(nodes_floor[reach] - goal, axis=1)
    order = np.lexsort((labels[safe[reach - 1]], np.round(gd, 9)))
    best = int(reach[order[0]])
    chain = []
    v = best
    while v > 0:
        chain.append(int(labels[safe[v - 1]]))
        v = int(prev[v])
    chain.reverse()
    return GroundTruth(labels=tuple(chain), dangerous=dangerous, final_label=chain[-1],
                       reachable=reachable, path_length=float(dist[best]),
                       goal_distance=float(gd[order[0]]), clearance=clear, blocked=blocked)


# --------------------------------------------------------------------------------------------
# random scenes


_BOX_COLORS = [(70, 125, 170), (60, 110, 150), (85, 140, 185), (150, 150, 150), (40, 40, 45),
               (180, 120, 60), (60, 150, 90)]
_CHAIR_COLORS = [(160, 80, 30), (40, 40, 170), (45, 45, 50), (60, 130, 60), (120, 120, 120),
                 (30, 120, 200)]
_TABLE_COLORS = [(90, 140, 190), (200, 205, 210), (60, 90, 120), (230, 230, 230)]
_FLOORS = [("tiles", (170.0, 176.0, 182.0)), ("tiles", (150.0, 165.0, 175.0)),
           ("wood", (95.0, 140.0, 180.0)), ("wood", (80.0, 115.0, 150.0)),
           ("carpet", (120.0, 105.0, 95.0)), ("carpet", (110.0, 115.0, 120.0))]
_WALLS = [(205.0, 215.0, 222.0), (190.0, 210.0, 225.0), (215.0, 215.0, 210.0),
          (200.0, 205.0, 195.0)]


def _jitter(rng: np.random.Generator, color: tuple[int, int, int], amount: float = 15.0
            ) -> tuple[int, int, int]:
    c = np.clip(np.asarray(color, dtype=np.float64) + rng.uniform(-amount, amount, 3), 0, 255)
    return (int(c[0]), int(c[1]), int(c[2]))


def _make_obstacle(kind: str, rng: np.random.Generator, cx: float, cy: float,
                   yaw: float) -> Obstacle:
    c, s = math.cos(yaw), math.sin(yaw)

    def at(u: float, v: float) -> tuple[float, float]:
        return (cx + u * c - v * s, cy + u * s + v * c)

    if kind == "box":
        lx, ly = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8)
        h = rng.uniform(0.3, 0.9)
        col = _jitter(rng, _BOX_COLORS[int(rng.integers(len(_BOX_COLORS)))])
        parts: tuple[Cuboid, ...] = (Cuboid((cx, cy), (lx, ly), 0.0, h, yaw, col),)
        if rng.random() < 0.3:  # a second, smaller box stacked on top
            top = _jitter(rng, col, 25)
            parts += (Cuboid(at(rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)),
                             (lx * 0.7, ly * 0.7), h, h + rng.uniform(0.15, 0.35),
                             yaw + rng.uniform(-0.3, 0.3), top),)
        fp = _rect(cx, cy, lx, ly, yaw)
        return Obstacle("box", fp, max(p.z1 for p in parts), parts)
    if kind == "chair":
        w = rng.uniform(0.42, 0.52)
        sh = rng.uniform(0.42, 0.48)
        col = _jitter(rng, _CHAIR_COLORS[int(rng.integers(len(_CHAIR_COLORS)))])
        leg = (45, 45, 50)
        lw = 0.04
        parts = tuple(Cuboid(at(u * (w / 2 - lw), v * (w / 2 - lw)), (lw, lw), 0.0, sh, yaw, leg)
                      for u in (-1, 1) for v in (-1, 1))
        parts += (Cuboid((cx, cy), (w, w), sh, sh + 0.05, yaw, col),
                  Cuboid(at(-w / 2 + 0.03, 0.0), (0.05, w), sh + 0.05,
                         sh + 0.05 + rng.uniform(0.35, 0.5), yaw, col))
        return Obstacle("chair", _rect(cx, cy, w, w, yaw), max(p.z1 for p in parts), parts)
    lx, ly = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9)
    h = rng.uniform(0.72, 0.77)
    col = _jitter(rng, _TABLE_COLORS[int(rng.integers(len(_TABLE_COLORS)))], 10)
    legc = (70, 70, 75)
    lw = 0.05
    parts = tuple(Cuboid(at(u * (lx / 2 - lw), v * (ly / 2 - lw)), (lw, lw), 0.0, h - 0.04,
                         yaw, legc) for u in (-1, 1) for v in (-1, 1))
    parts += (Cuboid((cx, cy), (lx, ly), h - 0.04, h, yaw, col),)
    return Obstacle("table", _rect(cx, cy, lx, ly, yaw), h, parts)


def _room_polygon(rng: np.random.Generator) -> FloatArray:
    w, d = rng.uniform(4.5, 8.0), rng.uniform(4.0, 7.0)
    if rng.random() < 0.35:
        a, b = rng.uniform(0.3, 0.45) * w, rng.uniform(0.3, 0.45) * d
        corner = int(rng.integers(4))
        # L-shape: the rectangle minus one corner rectangle, counter-clockwise
        pts = [(0, 0), (w, 0), (w, d - b), (w - a, d - b), (w - a, d), (0, d)]
        poly = np.array(pts, dtype=np.float64)
        if corner in (1, 2):
            poly[:, 0] = w - poly[:, 0]
        if corner in (2, 3):
            poly[:, 1] = d - poly[:, 1]
        if polygon_area(poly) < 0:
            poly = poly[::-1].copy()
        return poly
    return np.array([(0, 0), (w, 0), (w, d), (0, d)], dtype=np.float64)


def _place_obstacles(poly: FloatArray, rng: np.random.Generator) -> list[Obstacle]:
    area = polygon_area(poly)
    count = min(int(area / 6.0) + int(rng.integers(2, 4)), 9)
    out: list[Obstacle] = []
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    a_wall, b_wall = _edges(poly)
    for _ in range(count):
        kind = str(rng.choice(["box", "chair", "table"], p=[0.45, 0.35, 0.2]))
        for _attempt in range(60):
            cx, cy = rng.uniform(lo[0] + 0.3, hi[0] - 0.3), rng.uniform(lo[1] + 0.3, hi[1] - 0.3)
            yaw = float(rng.uniform(-math.pi, math.pi))
            if rng.random() < 0.5:
                yaw = float(rng.integers(4)) * math.pi / 2 + rng.uniform(-0.15, 0.15)
            obs = _make_obstacle(kind, rng, cx, cy, yaw)
            fp = obs.footprint
            if not points_in_polygon(fp, poly).all():
                continue
            fa, fb = _edges(fp)
            if segment_distances(fa, fb, a_wall, b_wall).min() < 0.08:
                continue
            if any(segment_distances(fa, fb, *_edges(o.footprint)).min() < 0.35
                   or points_in_polygon(fp[:1], o.footprint)[0]
                   or points_in_polygon(o.footprint[:1], fp)[0] for o in out):
                continue
            out.append(obs)
            break
    return out


def _camera_spots(poly: FloatArray) -> list[tuple[FloatArray, str]]:
    """Candidate mounting points: convex corners and middles of long walls, inset 0.2 m."""
    spots: list[tuple[FloatArray, str]] = []
    n = len(poly)
    for i in range(n):
        p, a, b = poly[i], poly[i - 1], poly[(i + 1) % n]
        e1, e2 = (p - a) / np.linalg.norm(p - a), (b - p) / np.linalg.norm(b - p)
        if e1[0] * e2[1] - e1[1] * e2[0] <= 0:
            continue  # reflex corner of an L
        n1, n2 = np.array([-e1[1], e1[0]]), np.array([-e2[1], e2[0]])
        bis = (n1 + n2) / np.linalg.norm(n1 + n2)
        spots.append((p + bis * 0.25, "corner"))
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        if np.linalg.norm(e) >= 4.0:
            nrm = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            spots.append(((a + b) / 2 + nrm * 0.2, "wall"))
    return [s for s in spots if points_in_polygon(s[0], poly)[0]]


def generate_scene(seed: int, room: int, camera: int, *, width: int = 640,
                   height: int = 480) -> TPVScene:
    """Room ``room`` of ``seed`` seen by its camera ``camera`` (all seeded, independent of the
    number of rooms or cameras asked for)."""
    if width < 32 or height < 32:
        raise ValueError(f"width, height: must be at least 32 pixels, got {width}x{height}")
    rr = np.random.default_rng([int(seed) & 0xFFFFFFFF, 1, int(room)])
    poly = _room_polygon(rr)
    obstacles = _place_obstacles(poly, rr)
    floor, fcol = _FLOORS[int(rr.integers(len(_FLOORS)))]
    n_walls = len(poly)
    lengths = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    long_walls = np.flatnonzero(lengths > 2.5)
    door_wall = int(rr.choice(long_walls)) if len(long_walls) else -1
    board_wall = int(rr.choice(long_walls)) if len(long_walls) else -1
    mats = Materials(floor=floor, floor_color=fcol,
                     wall_color=_WALLS[int(rr.integers(len(_WALLS)))],
                     door_wall=door_wall,
                     door_at=float(rr.uniform(0.3, max(lengths[door_wall] - 1.2, 0.31)))
                     if door_wall >= 0 else 0.0,
                     board_wall=board_wall if board_wall != door_wall else (board_wall + 1)
                     % n_walls,
                     board_at=float(rr.uniform(0.3, 1.0)), texture_salt=int(rr.integers(1 << 16)))
    spots = _camera_spots(poly)
    order = rr.permutation(len(spots))
    rc = np.random.default_rng([int(seed) & 0xFFFFFFFF, 2, int(room), int(camera)])
    pos2, _kind = spots[int(order[camera % len(order)])]
    if camera >= len(order):  # more cameras than spots: move along the same spot
        pos2 = pos2 + rc.uniform(-0.4, 0.4, 2)
        if not points_in_polygon(pos2, poly)[0]:
            pos2 = spots[int(order[camera % len(order)])][0]
    cam_h = float(rc.uniform(2.5, 3.5))
    centroid = poly.mean(axis=0) if len(poly) == 4 else _polygon_centroid(poly)
    target = centroid + rc.uniform(-0.6, 0.6, 2)
    if not points_in_polygon(target, poly)[0]:
        target = centroid
    # aim a little beyond the centre so the far floor, not the near wall, fills the picture
    target = pos2 + (target - pos2) * rc.uniform(0.9, 1.15)
    cam = PinholeCamera.look_at([pos2[0], pos2[1], cam_h], [target[0], target[1], 0.0],
                                hfov_deg=float(rc.uniform(80.0, 95.0)), width=width,
                                height=height)
    return TPVScene(poly, obstacles, cam, room=f"synth{seed}-room{room:02d}",
                    camera_id=f"synth{seed}-room{room:02d}-cam{camera:02d}",
                    wall_height=max(3.8, cam_h + 0.4), materials=mats,
                    seed=(int(seed) * 1_000_003 + room * 1009 + camera) & 0xFFFFFFFF)


def _polygon_centroid(poly: FloatArray) -> FloatArray:
    x, y = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y2 - x2 * y
    a = cr.sum() / 2.0
    return np.array([((x + x2) * cr).sum() / (6 * a), ((y + y2) * cr).sum() / (6 * a)])


def generate_scenes(seed: int, rooms: int = 1, cameras: int = 1, *, width: int = 640,
                    height: int = 480) -> list[TPVScene]:
    """``rooms`` x ``cameras`` scenes, room-major."""
    if rooms < 1 or cameras < 1:
        raise ValueError(f"rooms, cameras: must be at least 1, got {rooms}, {cameras}")
    return [generate_scene(seed, r, c, width=width, height=height)
            for r in range(rooms) for c in range(cameras)]


@dataclass
class _SampleConfig:
    min_goal_distance: float = 1.5
    goal_tolerance: float = 0.75
    border: float = 0.05  # share of the image size kept free at the border
    attempts: int = 400


def sample_frame(scene: TPVScene, rng: np.random.Generator, *, blocked: bool,
                 params: KeypointParams | None = None, noise_seed: int = 0,
                 frame_id: str | None = None) -> TPVFrame:
    """A random robot pose and goal in ``scene`` with ground truth.

    Robot and goal stand in free space (clearance > robot radius + margin), both visible on the
    floor mask, at least 1.5 m apart; with ``blocked`` the straight line between them crosses
    an inflated obstacle; the reachable keypoint nearest the goal is within 0.75 m of it.
    """
    from select2plan.envs.tpv_dataset import KeypointParams

    cfg = _SampleConfig()
    p = params or KeypointParams.default_for(scene.width, scene.height)
    lo, hi = scene.floor_polygon.min(axis=0), scene.floor_polygon.max(axis=0)
    need = scene.clearance_radius + 0.05
    w, h = scene.width, scene.height
    bx, by = cfg.border * w, cfg.border * h

    def candidates(k: int) -> FloatArray:
        pts = rng.uniform(lo, hi, size=(k, 2))
        ok = scene.clearance(pts) >= need
        px = scene.to_image(pts)
        ok &= ((px[:, 0] > bx) & (px[:, 0] < w - 1 - bx) & (px[:, 1] > by)
               & (px[:, 1] < h - 1 - by))
        ok &= scene.floor_point_visible(pts)
        return pts[ok]

    for _ in range(cfg.attempts):
        robots = candidates(16)
        if not len(robots):
            continue
        robot = robots[0]
        goals = candidates(32)
        if not len(goals):
            continue
        far = np.linalg.norm(goals - robot, axis=1) >= cfg.min_goal_distance
        goals = goals[far]
        if not len(goals):
            continue
        cut = scene.segment_clearance(np.repeat(robot[None], len(goals), 0), goals)
        goals = goals[(cut < scene.clearance_radius) == blocked]
        if not len(goals):
            continue
        goal = goals[0]
        theta = float(rng.uniform(-math.pi, math.pi))
        pose = RobotPose(float(robot[0]), float(robot[1]), theta)
        state = scene.robot_state(pose)
        kps = p.compute(scene.floor_mask(), (state.x, state.y), homography=scene.image_to_floor)
        gt = plan_keypoint_path(scene, kps, robot, goal, neighbour_radius=1.5 * p.ring_spacing,
                                on_floor=p.on_floor)
        if gt.final_label is None or gt.goal_distance > cfg.goal_tolerance or len(gt.labels) < 2:
            continue
        frame = scene.render(pose, goal_floor=(float(goal[0]), float(goal[1])),
                             noise_seed=noise_seed)
        return dataclasses.replace(frame, keypoints=kps, keypoint_params=p, ground_truth=gt,
                                   frame_id=frame_id)
    raise RuntimeError(f"scene {scene.camera_id}: no valid robot/goal pair found "
                       f"in {cfg.attempts} attempts")


def generate_frames(n: int, seed: int, *, rooms: int = 1, cameras: int = 1, width: int = 640,
                    height: int = 480, blocked_fraction: float = 0.5,
                    params: KeypointParams | None = None) -> Iterator[TPVFrame]:
    """``n`` frames per (room, camera), room-major then camera then frame, with ground truth.

    A fraction ``blocked_fraction`` of frames (chosen per frame by the seeded draw) has an
    inflated obstacle across the straight line from robot to goal. Each frame depends only on
    (seed, room, camera, frame index), so asking for more frames or rooms extends, never
    changes, what was generated before.
    """
    if n < 1:
        raise ValueError(f"n: must be at least 1, got {n}")
    if not 0.0 <= blocked_fraction <= 1.0:
        raise ValueError(f"blocked_fraction: must be in [0, 1], got {blocked_fraction}")
    if rooms < 1 or cameras < 1:
        raise ValueError(f"rooms, cameras: must be at least 1, got {rooms}, {cameras}")
    for r in range(rooms):
        for c in range(cameras):
            yield from _scene_frames(generate_scene(seed, r, c, width=width, height=height),
                                     n, seed, r, c, blocked_fraction, params)


def _scene_frames(scene: TPVScene, n: int, seed: int, r: int, c: int, blocked_fraction: float,
                  params: KeypointParams | None) -> Iterator[TPVFrame]:
    for i in range(n):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 3, r, c, i])
        blocked = bool(rng.random() < blocked_fraction)
        yield sample_frame(scene, rng, blocked=blocked, params=params, noise_seed=i,
                           frame_id=f"{scene.camera_id}-{i:05d}")
