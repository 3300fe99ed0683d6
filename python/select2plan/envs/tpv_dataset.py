"""The TPV dataset format: annotated CCTV frames with keypoints and ground-truth label paths.

A dataset is a folder::

    dataset.json        {"format": "select2plan-tpv", "version": 1, "records": "records.jsonl"}
    records.jsonl       one record (JSON object) per line (or "records": [ ... ] inline)
    frames/<id>.png     the camera frames (PNG or JPEG, BGR when read with OpenCV)
    masks/<name>.png    floor masks (non-zero = traversable floor), usually one per camera

docs/tpv-dataset.md describes every field. :func:`load_tpv_dataset` validates a dataset
completely (files, image sizes, labels, sources, version) and raises :class:`TPVDatasetError`,
a ``ValueError`` naming the record id and the field; images are read lazily.
:class:`TPVDatasetWriter` writes one, validating each record as it is added.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from select2plan._geometry import Keypoints

if TYPE_CHECKING:
    from select2plan.envs.tpv_synth import TPVFrame

FORMAT_NAME = "select2plan-tpv"
FORMAT_VERSION = 1
SOURCES = ("robot", "human", "online")
_RECORD_FIELDS = {"id", "frame", "floor_mask", "obstacle_mask", "image_size", "robot", "goal",
                  "keypoint_params", "keypoints", "ground_truth", "dangerous", "room", "camera",
                  "source", "homography", "episode", "step", "floor", "extra"}


class TPVDatasetError(ValueError):
    """A problem with a TPV dataset; ``record_id`` and ``field`` say where (None: dataset-wide).

    The message reads ``<where>: record '<id>': field '<field>': <what is wrong>``.
    """

    def __init__(self, message: str, *, record_id: str | None = None, field: str | None = None,
                 where: str | None = None) -> None:
        self.reason = message
        self.record_id = record_id
        self.field = field
        self.where = where
        parts = [p for p in (where, None if record_id is None else f"record {record_id!r}",
                             None if field is None else f"field {field!r}") if p]
        super().__init__(": ".join([*parts, message]))


# --------------------------------------------------------------------------------------------
# keypoint parameters


@dataclass(frozen=True)
class KeypointParams:
    """Parameters of :func:`select2plan.concentric_keypoints` for one frame.

    Pixels by default; with ``on_floor`` the rings are laid on the floor plane through the
    record's homography and ``ring_spacing``, ``point_spacing``, ``max_radius`` are metres
    (``clearance`` stays in pixels).
    """

    ring_spacing: float
    point_spacing: float | None = None
    max_radius: float | None = None
    clearance: float = 0.0
    start_angle: float = 0.0
    on_floor: bool = False

    def __post_init__(self) -> None:
        def positive(name: str, v: float | None, optional: bool) -> None:
            if v is None and optional:
                return
            if (v is None or isinstance(v, bool) or not isinstance(v, int | float)
                    or not math.isfinite(v) or v <= 0):
                raise ValueError(f"{name}: must be a positive number, got {v!r}")

        positive("ring_spacing", self.ring_spacing, False)
        positive("point_spacing", self.point_spacing, True)
        positive("max_radius", self.max_radius, True)
        for name in ("clearance", "start_angle"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: must be a finite number, got {v!r}")
        if self.clearance < 0:
            raise ValueError(f"clearance: must be >= 0, got {self.clearance!r}")
        if not isinstance(self.on_floor, bool):
            raise ValueError(f"on_floor: must be true or false, got {self.on_floor!r}")

    @classmethod
    def default_for(cls, width: int, height: int) -> KeypointParams:
        """The synthetic dataset's choice: rings 45 px apart at 640 px width, 6 px clearance."""
        s = width / 640.0
        return cls(ring_spacing=round(45.0 * s, 3), point_spacing=round(45.0 * s, 3),
                   clearance=round(6.0 * s, 3))

    def to_json(self) -> dict[str, Any]:
        return {"ring_spacing": self.ring_spacing, "point_spacing": self.point_spacing,
                "max_radius": self.max_radius, "clearance": self.clearance,
                "start_angle": self.start_angle, "on_floor": self.on_floor}

    @classmethod
    def from_json(cls, d: Any) -> KeypointParams:
        """Inverse of :meth:`to_json`; ValueError naming the bad key."""
        if not isinstance(d, Mapping):
            raise ValueError(f"must be an object, got {type(d).__name__}")
        unknown = set(d) - {"ring_spacing", "point_spacing", "max_radius", "clearance",
                            "start_angle", "on_floor"}
        if unknown:
            raise ValueError(f"unknown key {sorted(unknown)[0]!r}")
        if "ring_spacing" not in d:
            raise ValueError("ring_spacing: missing")
        return cls(ring_spacing=d["ring_spacing"], point_spacing=d.get("point_spacing"),
                   max_radius=d.get("max_radius"), clearance=d.get("clearance", 0.0),
                   start_angle=d.get("start_angle", 0.0), on_floor=d.get("on_floor", False))

    def compute(self, floor_mask: npt.ArrayLike, center: Sequence[float], *,
                homography: npt.ArrayLike | None = None) -> Keypoints:
        """Keypoints of one frame (``homography``: image -> floor, needed with ``on_floor``)."""
        from select2plan._geometry import concentric_keypoints

        mask = np.ascontiguousarray(np.asarray(floor_mask) != 0, dtype=np.uint8)
        if self.on_floor and homography is None:
            raise ValueError("on_floor: the rings are laid on the floor but there is no "
                             "homography")
        H = np.asarray(homography, dtype=np.float64) if self.on_floor else None
        return concentric_keypoints(
            mask, (float(center[0]), float(center[1])), ring_spacing=float(self.ring_spacing),
            point_spacing=None if self.point_spacing is None else float(self.point_spacing),
            max_radius=None if self.max_radius is None else float(self.max_radius),
            clearance=float(self.clearance), start_angle=float(self.start_angle),
            floor_homography=H)


# --------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True)
class TPVRobot:
    """Robot in the image: pixel (x = column, y = row) and heading (rad, atan2(d_row, d_col)),
    None when unknown (e.g. a detector without orientation)."""

    x: float
    y: float
    heading: float | None = None


@dataclass(frozen=True)
class TPVGoal:
    """Goal in the image: pixel centre and radius in pixels (0 for a point goal)."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True, eq=False)
class TPVRecord:
    """One annotated frame. Paths are relative to the dataset root (as stored)."""

    id: str
    frame: str
    floor_mask: str
    robot: TPVRobot
    goal: TPVGoal
    keypoint_params: KeypointParams
    ground_truth: tuple[int, ...]
    room: str
    camera: str
    source: str
    dangerous: tuple[int, ...] = ()
    keypoints: Keypoints | None = None
    homography: npt.NDArray[np.float64] | None = None  # image pixel -> floor
    obstacle_mask: str | None = None
    image_size: tuple[int, int] | None = None  # (width, height)
    episode: str | None = None
    step: int | None = None
    floor: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The record as stored in ``records.jsonl``."""
        d: dict[str, Any] = {
            "id": self.id, "frame": self.frame, "floor_mask": self.floor_mask}
        if self.obstacle_mask is not None:
            d["obstacle_mask"] = self.obstacle_mask
        if self.image_size is not None:
            d["image_size"] = list(self.image_size)
        d["robot"] = {"x": self.robot.x, "y": self.robot.y, "heading": self.robot.heading}
        d["goal"] = {"x": self.goal.x, "y": self.goal.y, "radius": self.goal.radius}
        d["keypoint_params"] = self.keypoint_params.to_json()
        d["keypoints"] = None if self.keypoints is None else self.keypoints.to_json()
        d["ground_truth"] = list(self.ground_truth)
        d["dangerous"] = list(self.dangerous)
        d["room"], d["camera"], d["source"] = self.room, self.camera, self.source
        d["homography"] = None if self.homography is None else self.homography.tolist()
        d["episode"], d["step"] = self.episode, self.step
        if self.floor is not None:
            d["floor"] = self.floor
        if self.extra:
            d["extra"] = self.extra
        return d


def _num(v: Any, name: str, *, finite: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{name}: must be a number, got {v!r}")
    if finite and not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return float(v)


def _labels(v: Any) -> tuple[int, ...]:
    if not isinstance(v, list):
        raise ValueError(f"must be a list of integer labels, got {type(v).__name__}")
    for x in v:
        if isinstance(x, bool) or not isinstance(x, int):
            raise ValueError(f"must be a list of integer labels, got {x!r}")
    return tuple(int(x) for x in v)


def _keypoints(v: Any) -> Keypoints:
    if not isinstance(v, Mapping):
        raise ValueError(f"must be an object (Keypoints.to_json()), got {type(v).__name__}")
    return Keypoints.from_json(dict(v))


def _text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError(f"must be a non-empty string, got {v!r}")
    return v


def parse_record(d: Any, *, where: str | None = None, index: int | None = None) -> TPVRecord:
    """Structural validation of one stored record (no file access); TPVDatasetError."""
    rid = None
    if isinstance(d, Mapping):
        raw = d.get("id")
        rid = raw if isinstance(raw, str) and raw else None
    label = rid if rid is not None else (f"#{index}" if index is not None else None)

    def fail(fld: str | None, msg: str) -> TPVDatasetError:
        return TPVDatasetError(msg, record_id=label, field=fld, where=where)

    if not isinstance(d, Mapping):
        raise fail(None, f"a record must be a JSON object, got {type(d).__name__}")
    unknown = set(d) - _RECORD_FIELDS
    if unknown:
        raise fail(sorted(unknown)[0], "unknown field (custom data goes under 'extra')")
    for req in ("id", "frame", "floor_mask", "robot", "goal", "keypoint_params",
                "ground_truth", "room", "camera", "source"):
        if req not in d:
            raise fail(req, "missing")

    def get(fld: str, fn: Any) -> Any:
        try:
            return fn(d[fld])
        except (ValueError, TypeError, KeyError) as e:
            msg = str(e) if not isinstance(e, KeyError) else f"missing key {e.args[0]!r}"
            msg = msg.removeprefix(f"{fld}: ") if fld == "keypoints" else msg
            sub = msg.split(":", 1)
            if (len(sub) == 2 and re.fullmatch(r"[a-z_]+", sub[0])
                    and not isinstance(e, KeyError) and fld != "keypoints"):
                raise fail(f"{fld}.{sub[0]}", sub[1].strip()) from None
            raise fail(fld, msg) from None

    rec_id = get("id", _text)
    frame = get("frame", _text)
    mask = get("floor_mask", _text)
    obstacle = get("obstacle_mask", _text) if d.get("obstacle_mask") is not None else None

    def size(v: Any) -> tuple[int, int]:
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)):
            raise ValueError(f"must be [width, height] in pixels, got {v!r}")
        return (int(v[0]), int(v[1]))

    image_size = get("image_size", size) if d.get("image_size") is not None else None

    def robot(v: Any) -> TPVRobot:
        if not isinstance(v, Mapping):
            raise ValueError(f"must be an object {{x, y, heading}}, got {v!r}")
        h = v.get("heading")
        return TPVRobot(_num(v["x"], "x"), _num(v["y"], "y"),
                        None if h is None else _num(h, "heading"))

    def goal(v: Any) -> TPVGoal:
        if not isinstance(v, Mapping):
            raise ValueError(f"must be an object {{x, y, radius}}, got {v!r}")
        r = _num(v["radius"], "radius")
        if r < 0:
            raise ValueError(f"radius: must be >= 0, got {r}")
        return TPVGoal(_num(v["x"], "x"), _num(v["y"], "y"), r)

    rob = get("robot", robot)
    gl = get("goal", goal)
    params = get("keypoint_params", KeypointParams.from_json)
    kps = None
    if d.get("keypoints") is not None:
        kps = get("keypoints", _keypoints)
    gt = get("ground_truth", _labels)
    dangerous = get("dangerous", _labels) if d.get("dangerous") is not None else ()
    room = get("room", _text)
    camera = get("camera", _text)

    def source(v: Any) -> str:
        if v not in SOURCES:
            raise ValueError(f"{v!r} is not one of {', '.join(SOURCES)}")
        return str(v)

    src = get("source", source)

    def homography(v: Any) -> npt.NDArray[np.float64]:
        try:
            H = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError("must be a 3x3 matrix of numbers") from None
        if H.shape != (3, 3) or not np.isfinite(H).all():
            raise ValueError(f"must be a finite 3x3 matrix, got shape {H.shape}")
        if abs(np.linalg.det(H)) < 1e-15:
            raise ValueError("is singular")
        return H

    H = get("homography", homography) if d.get("homography") is not None else None
    episode = get("episode", _text) if d.get("episode") is not None else None

    def step(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"must be an integer >= 0, got {v!r}")
        return int(v)

    st = get("step", step) if d.get("step") is not None else None

    def obj(v: Any) -> dict[str, Any]:
        if not isinstance(v, Mapping):
            raise ValueError(f"must be an object, got {type(v).__name__}")
        return dict(v)

    floor = get("floor", obj) if d.get("floor") is not None else None
    extra = get("extra", obj) if d.get("extra") is not None else {}
    return TPVRecord(id=rec_id, frame=frame, floor_mask=mask, robot=rob, goal=gl,
                     keypoint_params=params, ground_truth=gt, room=room, camera=camera,
                     source=src, dangerous=dangerous, keypoints=kps, homography=H,
                     obstacle_mask=obstacle, image_size=image_size, episode=episode, step=st,
                     floor=floor, extra=extra)


def check_record(rec: TPVRecord, size: tuple[int, int], *, where: str | None = None) -> None:
    """Semantic checks of a parsed record against its image size (width, height)."""

    def fail(fld: str, msg: str) -> TPVDatasetError:
        return TPVDatasetError(msg, record_id=rec.id, field=fld, where=where)

    w, h = size
    if rec.image_size is not None and tuple(rec.image_size) != (w, h):
        raise fail("image_size", f"says {rec.image_size[0]}x{rec.image_size[1]} but the frame "
                   f"is {w}x{h}")
    if not (0 <= rec.robot.x <= w - 1 and 0 <= rec.robot.y <= h - 1):
        raise fail("robot", f"pixel ({rec.robot.x:g}, {rec.robot.y:g}) is outside the "
                   f"{w}x{h} frame")
    if not (0 <= rec.goal.x <= w - 1 and 0 <= rec.goal.y <= h - 1):
        raise fail("goal", f"pixel ({rec.goal.x:g}, {rec.goal.y:g}) is outside the "
                   f"{w}x{h} frame")
    if rec.keypoint_params.on_floor and rec.homography is None:
        raise fail("keypoint_params.on_floor", "rings on the floor need a 'homography'")
    if rec.keypoints is None:
        return
    kp = rec.keypoints
    if math.hypot(kp.center[0] - rec.robot.x, kp.center[1] - rec.robot.y) > 1.0:
        raise fail("keypoints.center", f"({kp.center[0]:g}, {kp.center[1]:g}) is not the robot "
                   f"pixel ({rec.robot.x:g}, {rec.robot.y:g})")
    if len(kp) and ((kp.xy[:, 0] < -0.5).any() or (kp.xy[:, 0] > w - 0.5).any()
                    or (kp.xy[:, 1] < -0.5).any() or (kp.xy[:, 1] > h - 0.5).any()):
        raise fail("keypoints.xy", f"a keypoint lies outside the {w}x{h} frame")
    known = set(kp.labels.tolist())
    for name, labels in (("ground_truth", rec.ground_truth), ("dangerous", rec.dangerous)):
        for lab in labels:
            if lab == 0 and name == "ground_truth":
                raise fail(name, "label 0 is the robot itself, not a point to go to")
            if lab not in known:
                top = max(known) if known else 0
                raise fail(name, f"label {lab} is not a keypoint of this frame "
                           f"(labels are 1..{top})")
    bad = sorted(set(rec.ground_truth) & set(rec.dangerous))
    if bad:
        raise fail("ground_truth", f"label {bad[0]} is also marked dangerous")


# --------------------------------------------------------------------------------------------
# image headers (sizes without decoding)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG from its header; other formats are decoded."""
    with open(path, "rb") as f:
        head = f.read(32)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if head[:2] == b"\xff\xd8":
            f.seek(2)
            while True:
                b = f.read(1)
                while b and b != b"\xff":
                    b = f.read(1)
                while b == b"\xff":
                    b = f.read(1)
                if not b:
                    break
                marker = b[0]
                if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                    continue
                seg = f.read(2)
                if len(seg) < 2:
                    break
                (length,) = struct.unpack(">H", seg)
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                    data = f.read(5)
                    h, w = struct.unpack(">HH", data[1:5])
                    return int(w), int(h)
                f.seek(length - 2, 1)
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("is not an image OpenCV can read")
    return int(img.shape[1]), int(img.shape[0])


def read_mask(path: Path) -> npt.NDArray[np.bool_] | None:
    """A mask file as bool [H, W] (non-zero in any colour channel = set); None if unreadable.

    Read unchanged, so 16-bit masks and masks with small values (1 rather than 255) keep every
    non-zero pixel (a grey-scale read would scale or round them to 0); alpha is ignored.
    """
    import cv2

    m: Any = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        return None
    if m.ndim == 3:
        m = m[:, :, :3].any(axis=2) if m.shape[2] > 1 else m[:, :, 0]
    return np.asarray(m) != 0


# --------------------------------------------------------------------------------------------
# the dataset


class TPVDataset(Sequence[TPVRecord]):
    """A loaded, validated TPV dataset: records in memory, images read on demand.

    Index by position or by record id. Every record has keypoints (computed at load time from
    its parameters when the file gives none).
    """

    def __init__(self, root: Path, records: Sequence[TPVRecord], *, version: int,
                 meta: dict[str, Any] | None = None) -> None:
        self.root = root
        self.version = version
        self.meta = dict(meta or {})
        self.records: tuple[TPVRecord, ...] = tuple(records)
        self._by_id = {r.id: i for i, r in enumerate(self.records)}
        self._masks: dict[Path, npt.NDArray[np.bool_]] = {}
        #: records left out by ``load_tpv_dataset(..., on_error="skip")``, with their errors
        self.skipped: list[TPVDatasetError] = []

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, key: int | str | slice) -> Any:  # type: ignore[override]
        if isinstance(key, str):
            return self.records[self.index(key)]
        return self.records[key]

    def __iter__(self) -> Iterator[TPVRecord]:
        return iter(self.records)

    def __repr__(self) -> str:
        return f"TPVDataset({str(self.root)!r}, {len(self)} records)"

    def index(self, record_id: str, *_: Any) -> int:  # type: ignore[override]
        """Position of a record id; KeyError if absent."""
        try:
            return self._by_id[record_id]
        except KeyError:
            raise KeyError(f"no record {record_id!r} in {self.root}") from None

    def _rec(self, key: int | str | TPVRecord) -> TPVRecord:
        return key if isinstance(key, TPVRecord) else self[key]

    def path(self, relative: str) -> Path:
        """A stored path resolved against the dataset root."""
        return _resolve(self.root, relative)

    def image(self, key: int | str | TPVRecord) -> npt.NDArray[np.uint8]:
        """The frame as BGR uint8 [H, W, 3] (read from disk on each call)."""
        import cv2

        rec = self._rec(key)
        img = cv2.imread(str(self.path(rec.frame)), cv2.IMREAD_COLOR)
        if img is None:
            raise TPVDatasetError("cannot be read", record_id=rec.id, field="frame")
        return img

    def _mask(self, rec: TPVRecord, rel: str, fld: str) -> npt.NDArray[np.bool_]:
        p = self.path(rel)
        if p not in self._masks:
            arr = read_mask(p)
            if arr is None:
                raise TPVDatasetError("cannot be read", record_id=rec.id, field=fld)
            arr.setflags(write=False)
            if len(self._masks) > 64:
                self._masks.clear()
            self._masks[p] = arr
        return self._masks[p]

    def floor_mask(self, key: int | str | TPVRecord) -> npt.NDArray[np.bool_]:
        """The floor mask as bool [H, W] (cached: masks are shared by a camera's frames)."""
        rec = self._rec(key)
        return self._mask(rec, rec.floor_mask, "floor_mask")

    def obstacle_mask(self, key: int | str | TPVRecord) -> npt.NDArray[np.bool_] | None:
        """The obstacle mask as bool [H, W], or None when the record has none."""
        rec = self._rec(key)
        return None if rec.obstacle_mask is None else self._mask(rec, rec.obstacle_mask,
                                                                 "obstacle_mask")

    def select(self, *, room: str | None = None, camera: str | None = None,
               source: str | None = None, exclude_room: str | None = None,
               exclude_ids: Sequence[str] = ()) -> list[TPVRecord]:
        """Records matching the filters (e.g. the paper's D: ``exclude_room=query.room``)."""
        skip = set(exclude_ids)
        return [r for r in self.records
                if (room is None or r.room == room) and (camera is None or r.camera == camera)
                and (source is None or r.source == source)
                and (exclude_room is None or r.room != exclude_room) and r.id not in skip]


def _resolve(root: Path, relative: str) -> Path:
    p = Path(relative)
    return p if p.is_absolute() else root / p


def _read_records(root: Path, meta: Mapping[str, Any], where: str) -> list[tuple[Any, str]]:
    recs = meta.get("records")
    if isinstance(recs, list):
        return [(r, f"{where} (records[{i}])") for i, r in enumerate(recs)]
    if not isinstance(recs, str):
        raise TPVDatasetError("must be a list of records or the name of a JSONL file",
                              field="records", where=where)
    path = _resolve(root, recs)
    if not path.is_file():
        raise TPVDatasetError(f"file {str(path)!r} does not exist", field="records",
                              where=where)
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            loc = f"{path}:{n}"
            try:
                out.append((json.loads(line), loc))
            except json.JSONDecodeError as e:
                raise TPVDatasetError(f"is not valid JSON ({e.msg})", where=loc) from None
    return out


def load_tpv_dataset(path: str | Path, *, on_error: str = "raise") -> TPVDataset:
    """Load and validate a TPV dataset (the folder or its ``dataset.json``).

    Checks: format name and version; every record's fields and types; unique ids; frame and
    mask files exist and masks have the frame's size; robot and goal inside the frame; every
    ground-truth and dangerous label is a keypoint; no ground-truth label is dangerous; source
    is robot, human or online. Records that give only ``keypoint_params`` get their keypoints
    computed here (on their floor mask, centred on the robot). Raises TPVDatasetError; with
    ``on_error="skip"`` a bad record is left out instead and its error kept in
    ``dataset.skipped`` (dataset-wide problems still raise).
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: must be 'raise' or 'skip', got {on_error!r}")
    p = Path(path)
    meta_path = p / "dataset.json" if p.is_dir() else p
    root = meta_path.parent
    where = str(meta_path)
    if not meta_path.is_file():
        raise TPVDatasetError("not found (a TPV dataset is a folder with a dataset.json)",
                              where=where)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise TPVDatasetError(f"is not valid JSON ({e.msg})", where=where) from None
    if not isinstance(meta, dict):
        raise TPVDatasetError("must hold a JSON object", where=where)
    if meta.get("format") != FORMAT_NAME:
        raise TPVDatasetError(f"is {meta.get('format')!r}, expected {FORMAT_NAME!r}",
                              field="format", where=where)
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise TPVDatasetError(f"must be an integer, got {version!r}", field="version",
                              where=where)
    if version != FORMAT_VERSION:
        raise TPVDatasetError(f"{version} is not supported (this select2plan reads version "
                              f"{FORMAT_VERSION})", field="version", where=where)
    raw = _read_records(root, meta, where)
    if "count" in meta and meta["count"] != len(raw):
        raise TPVDatasetError(f"says {meta['count']!r} but there are {len(raw)} records",
                              field="count", where=where)

    sizes: dict[Path, tuple[int, int]] = {}
    records: list[TPVRecord] = []
    seen: set[str] = set()
    masks: dict[Path, npt.NDArray[np.bool_]] = {}
    skipped: list[TPVDatasetError] = []

    def load_one(i: int, d: Any, loc: str) -> TPVRecord:
        rec = parse_record(d, where=loc, index=i)

        def fail(fld: str, msg: str, rec: TPVRecord = rec, loc: str = loc) -> TPVDatasetError:
            return TPVDatasetError(msg, record_id=rec.id, field=fld, where=loc)

        if rec.id in seen:
            raise fail("id", "is used by an earlier record")

        def size_of(fld: str, rel: str, rec: TPVRecord = rec) -> tuple[int, int]:
            fp = _resolve(root, rel)
            if fp not in sizes:
                if not fp.is_file():
                    raise fail(fld, f"file {rel!r} does not exist", rec)
                try:
                    sizes[fp] = image_size(fp)
                except (OSError, ValueError, struct.error) as e:
                    raise fail(fld, f"file {rel!r}: {e}", rec) from None
            return sizes[fp]

        size = size_of("frame", rec.frame)
        for fld, rel in (("floor_mask", rec.floor_mask), ("obstacle_mask", rec.obstacle_mask)):
            if rel is None:
                continue
            ms = size_of(fld, rel)
            if ms != size:
                raise fail(fld, f"is {ms[0]}x{ms[1]} but the frame is {size[0]}x{size[1]}")
        check_record(rec, size, where=loc)
        if rec.keypoints is None:
            mp = _resolve(root, rec.floor_mask)
            if mp not in masks:
                m = read_mask(mp)
                if m is None:
                    raise fail("floor_mask", f"file {rec.floor_mask!r} cannot be read")
                masks[mp] = m
            try:
                kps = rec.keypoint_params.compute(masks[mp], (rec.robot.x, rec.robot.y),
                                                  homography=rec.homography)
            except ValueError as e:
                raise fail("keypoint_params", f"cannot compute keypoints: {e}") from None
            rec = _replace(rec, keypoints=kps)
            check_record(rec, size, where=loc)
        return rec

    for i, (d, loc) in enumerate(raw):
        try:
            rec = load_one(i, d, loc)
        except TPVDatasetError as e:
            if on_error == "raise":
                raise
            skipped.append(e)
            continue
        seen.add(rec.id)
        records.append(rec)
    extra_meta = {k: v for k, v in meta.items() if k not in ("format", "version", "records")}
    ds = TPVDataset(root, records, version=version, meta=extra_meta)
    ds.skipped = skipped
    return ds


def _replace(rec: TPVRecord, **changes: Any) -> TPVRecord:
    import dataclasses

    return dataclasses.replace(rec, **changes)


# --------------------------------------------------------------------------------------------
# the writer


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "item"


def _holds_dataset(root: Path) -> bool:
    """Whether ``root`` holds a TPV dataset this writer may replace: a ``dataset.json`` of this
    format, or a ``records.jsonl`` without one (a write that was interrupted)."""
    meta = root / "dataset.json"
    if meta.is_file():
        try:
            d = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return False
        return isinstance(d, dict) and d.get("format") == FORMAT_NAME
    return (root / "records.jsonl").is_file()


def _check_json(value: Any, name: str, record_id: str | None = None) -> None:
    try:
        json.dumps(value)
    except (TypeError, ValueError) as e:
        msg = f"must be JSON-serialisable ({e})"
        if record_id is None:
            raise ValueError(f"{name}: {msg}") from None
        raise TPVDatasetError(msg, record_id=record_id, field=name) from None


def _label_list(v: Any, name: str, record_id: str) -> list[int]:
    def bad(what: str) -> TPVDatasetError:
        return TPVDatasetError(f"must be a sequence of integer labels, got {what}",
                               record_id=record_id, field=name)

    if isinstance(v, str | bytes | Mapping) or not isinstance(v, Sequence | np.ndarray):
        raise bad(repr(v))
    out = []
    for x in v:
        if isinstance(x, bool | np.bool_):
            raise bad(repr(x))
        if isinstance(x, int | np.integer):
            out.append(int(x))
        elif isinstance(x, float | np.floating) and float(x).is_integer():
            out.append(int(x))
        else:
            raise bad(repr(x))
    return out


@dataclass
class _Image:
    """An image to store: an array to encode, or an existing file to copy; its size (w, h)."""

    array: npt.NDArray[np.uint8] | None
    source: Path | None
    size: tuple[int, int]


class TPVDatasetWriter:
    """Writes a TPV dataset folder record by record (use as a context manager).

    Each :meth:`add` validates the record completely (with the keypoints the loader would
    compute when none are given) before it writes the frame (and the masks, deduplicated by
    content, so a camera's shared floor mask is stored once); :meth:`close` writes
    ``dataset.json``. A folder that is not empty is refused unless ``overwrite``, which removes
    only what a dataset consists of (dataset.json, records.jsonl, frames/, masks/), and only
    when the folder holds a TPV dataset (never a ``frames/`` or ``masks/`` of your own).
    """

    def __init__(self, root: str | Path, *, overwrite: bool = False,
                 meta: Mapping[str, Any] | None = None) -> None:
        self.root = Path(root)
        self.meta = dict(meta or {})
        _check_json(self.meta, "meta")
        if self.root.exists() and not self.root.is_dir():
            raise ValueError(f"out: {str(self.root)!r} exists and is not a folder")
        if self.root.is_dir() and any(self.root.iterdir()):
            if not overwrite:
                raise ValueError(f"out: {str(self.root)!r} is not empty (use --overwrite, "
                                 "or overwrite=True, to replace a dataset there)")
            if not _holds_dataset(self.root):
                for name in ("dataset.json", "records.jsonl", "frames", "masks"):
                    if (self.root / name).exists():
                        raise ValueError(
                            f"out: {str(self.root)!r} has a {name!r} but holds no "
                            f"{FORMAT_NAME} dataset; overwrite refuses to delete it (choose "
                            "another folder)")
            for name in ("dataset.json", "records.jsonl"):
                (self.root / name).unlink(missing_ok=True)
            for name in ("frames", "masks"):
                if (self.root / name).is_dir():
                    shutil.rmtree(self.root / name)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        (self.root / "masks").mkdir(parents=True, exist_ok=True)
        self._records = open(self.root / "records.jsonl", "w", encoding="utf-8")  # noqa: SIM115
        self._ids: set[str] = set()
        self._names: set[str] = set()  # lower-cased: unique on case-insensitive file systems
        self._masks: dict[str, str] = {}
        self.count = 0
        self._closed = False

    def __enter__(self) -> TPVDatasetWriter:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self._records.close()
            self._closed = True

    def _unique(self, stem: str, suffix: str) -> str:
        name, k = f"{stem}{suffix}", 1
        while name.lower() in self._names:
            name, k = f"{stem}-{k}{suffix}", k + 1
        self._names.add(name.lower())
        return name

    @staticmethod
    def _prepare(image: npt.ArrayLike | str | Path, field: str, record_id: str) -> _Image:
        """Check an image or mask argument without writing anything."""

        def fail(msg: str) -> TPVDatasetError:
            return TPVDatasetError(msg, record_id=record_id, field=field)

        if isinstance(image, str | Path):
            src = Path(image)
            if not src.is_file():
                raise fail(f"file {str(src)!r} does not exist")
            try:
                return _Image(None, src, image_size(src))
            except (OSError, ValueError, struct.error) as e:
                raise fail(f"file {str(src)!r}: {e}") from None
        arr = np.asarray(image)
        if arr.dtype == np.bool_:
            arr = arr.astype(np.uint8) * 255
        if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3
                                                               and arr.shape[2] not in (1, 3)):
            raise ValueError(f"{field}: expected uint8 [H, W] or [H, W, 3] (or bool), got "
                             f"{arr.dtype} {arr.shape}")
        if arr.shape[0] < 1 or arr.shape[1] < 1:
            raise fail(f"is empty (shape {arr.shape})")
        return _Image(np.ascontiguousarray(arr), None, (int(arr.shape[1]), int(arr.shape[0])))

    def _store(self, img: _Image, folder: str, stem: str, *, dedupe: bool) -> str:
        import cv2

        if img.source is not None:
            src = img.source
            key = f"path:{src.resolve()}"
            if dedupe and key in self._masks:
                return self._masks[key]
            rel = f"{folder}/{self._unique(_safe_name(stem), src.suffix.lower() or '.png')}"
            shutil.copyfile(src, self.root / rel)
        else:
            arr = img.array
            assert arr is not None
            key = hashlib.sha1(repr(arr.shape).encode() + arr.tobytes()).hexdigest()
            if dedupe and key in self._masks:
                return self._masks[key]
            rel = f"{folder}/{self._unique(_safe_name(stem), '.png')}"
            if not cv2.imwrite(str(self.root / rel), arr):
                raise ValueError(f"{folder}: OpenCV could not write {rel!r}")
        if dedupe:
            self._masks[key] = rel
        return rel

    def add(self, *, id: str, image: npt.ArrayLike | str | Path,
            floor_mask: npt.ArrayLike | str | Path, robot: TPVRobot | Sequence[Any],
            goal: TPVGoal | Sequence[float], keypoint_params: KeypointParams | Mapping[str, Any],
            ground_truth: Sequence[int], room: str, camera: str, source: str = "robot",
            dangerous: Sequence[int] = (), keypoints: Keypoints | None = None,
            homography: npt.ArrayLike | None = None,
            obstacle_mask: npt.ArrayLike | str | Path | None = None,
            episode: str | None = None, step: int | None = None,
            floor: Mapping[str, Any] | None = None, mask_name: str | None = None,
            extra: Mapping[str, Any] | None = None) -> TPVRecord:
        """Write one record. ``image``/masks: arrays (BGR / bool or uint8) or existing files.

        ``robot`` is (x, y, heading or None) in pixels, ``goal`` (x, y, radius) in pixels.
        Without ``keypoints`` only the parameters are stored and the loader computes them (the
        writer computes them too, to check the labels). Nothing is written for a record that
        fails a check.
        """
        if self._closed:
            raise ValueError("writer: already closed")
        if not isinstance(id, str) or not id:
            raise ValueError(f"id: must be a non-empty string, got {id!r}")
        if id in self._ids:
            raise TPVDatasetError("is used by an earlier record", record_id=id, field="id")
        try:
            params = (keypoint_params if isinstance(keypoint_params, KeypointParams)
                      else KeypointParams.from_json(keypoint_params))
        except ValueError as e:
            raise TPVDatasetError(str(e), record_id=id, field="keypoint_params") from None
        try:
            rb = robot if isinstance(robot, TPVRobot) else TPVRobot(*robot)
        except TypeError:
            raise TPVDatasetError(f"expected (x, y) or (x, y, heading), got {robot!r}",
                                  record_id=id, field="robot") from None
        try:
            gl = goal if isinstance(goal, TPVGoal) else TPVGoal(*goal)
        except TypeError:
            raise TPVDatasetError(f"expected (x, y, radius), got {goal!r}", record_id=id,
                                  field="goal") from None
        try:
            H = None if homography is None else np.asarray(homography, dtype=np.float64)
        except (TypeError, ValueError):
            raise TPVDatasetError("must be a 3x3 matrix of numbers", record_id=id,
                                  field="homography") from None
        if isinstance(step, np.integer):
            step = int(step)
        try:
            robot_json = {"x": _plain(rb.x), "y": _plain(rb.y), "heading": _plain(rb.heading)}
        except (TypeError, ValueError) as e:
            raise TPVDatasetError(f"must hold numbers ({e})", record_id=id,
                                  field="robot") from None
        try:
            goal_json = {"x": _plain(gl.x), "y": _plain(gl.y), "radius": _plain(gl.radius)}
        except (TypeError, ValueError) as e:
            raise TPVDatasetError(f"must hold numbers ({e})", record_id=id,
                                  field="goal") from None
        d: dict[str, Any] = {
            "id": id, "frame": "frames/pending.png", "floor_mask": "masks/pending.png",
            "robot": robot_json, "goal": goal_json,
            "keypoint_params": params.to_json(),
            "keypoints": None if keypoints is None else keypoints.to_json(),
            "ground_truth": _label_list(ground_truth, "ground_truth", id),
            "dangerous": _label_list(dangerous, "dangerous", id),
            "room": room, "camera": camera, "source": source,
            "homography": None if H is None else H.tolist(),
            "episode": episode, "step": step}
        if floor is not None:
            d["floor"] = dict(floor)
            _check_json(d["floor"], "floor", id)
        if extra:
            d["extra"] = dict(extra)
            _check_json(d["extra"], "extra", id)
        rec = parse_record(d)  # structure first

        # Check every file argument and the record against the frame before writing anything.
        frame_img = self._prepare(image, "frame", id)
        mask_img = self._prepare(floor_mask, "floor_mask", id)
        size = frame_img.size
        if mask_img.size != size:
            raise TPVDatasetError(f"is {mask_img.size[0]}x{mask_img.size[1]} but the frame is "
                                  f"{size[0]}x{size[1]}", record_id=id, field="floor_mask")
        obst_img = None
        if obstacle_mask is not None:
            obst_img = self._prepare(obstacle_mask, "obstacle_mask", id)
            if obst_img.size != size:
                raise TPVDatasetError(f"is {obst_img.size[0]}x{obst_img.size[1]} but the frame "
                                      f"is {size[0]}x{size[1]}", record_id=id,
                                      field="obstacle_mask")
        check_record(rec, size)
        if keypoints is None:
            if mask_img.array is not None:
                mask_px: Any = mask_img.array if mask_img.array.ndim == 2 else \
                    mask_img.array.any(axis=2)
            else:
                assert mask_img.source is not None
                mask_px = read_mask(mask_img.source)
                if mask_px is None:
                    raise TPVDatasetError(f"file {str(mask_img.source)!r} cannot be read",
                                          record_id=id, field="floor_mask")
            try:
                kps = params.compute(mask_px, (rb.x, rb.y), homography=H)
            except ValueError as e:
                raise TPVDatasetError(f"cannot compute keypoints: {e}", record_id=id,
                                      field="keypoint_params") from None
            check_record(_replace(rec, keypoints=kps), size)

        frame_rel = self._store(frame_img, "frames", id, dedupe=False)
        mstem = mask_name or f"{camera}-floor"
        d["frame"] = frame_rel
        d["floor_mask"] = self._store(mask_img, "masks", mstem, dedupe=True)
        if obst_img is not None:
            d["obstacle_mask"] = self._store(obst_img, "masks", f"{camera}-obstacles",
                                             dedupe=True)
        d["image_size"] = list(size)
        order = ["id", "frame", "floor_mask", "obstacle_mask", "image_size"]
        d = {k: d[k] for k in order if k in d} | {k: v for k, v in d.items() if k not in order}
        rec = parse_record(d)
        self._records.write(json.dumps(d, separators=(",", ":")) + "\n")
        self._ids.add(id)
        self.count += 1
        return rec

    def add_frame(self, frame: TPVFrame) -> TPVRecord:
        """Write a synthetic frame (from :mod:`select2plan.envs.tpv_synth`) with its truth."""
        if frame.ground_truth is None or frame.keypoint_params is None or frame.goal is None:
            raise ValueError("frame: has no ground truth (use TPVScene.ground_truth first)")
        rid = frame.frame_id or f"{frame.camera}-{self.count:05d}"
        r, g = frame.robot, frame.goal
        floor = {"robot": {"x": round(r.floor.x, 6), "y": round(r.floor.y, 6),
                           "theta": round(r.floor.theta, 6)},
                 "goal": {"x": round(g.floor_x, 6), "y": round(g.floor_y, 6),
                          "radius": g.floor_radius},
                 "clearance": frame.ground_truth.clearance,
                 "path_length": round(frame.ground_truth.path_length, 4),
                 "goal_distance": round(frame.ground_truth.goal_distance, 4),
                 "blocked": frame.ground_truth.blocked}
        return self.add(
            id=rid, image=frame.image, floor_mask=frame.floor_mask,
            obstacle_mask=frame.obstacle_mask,
            robot=TPVRobot(r.x, r.y, round(r.heading, 6)),
            goal=TPVGoal(round(g.x, 3), round(g.y, 3), round(g.radius, 3)),
            keypoint_params=frame.keypoint_params, keypoints=frame.keypoints,
            ground_truth=frame.ground_truth.labels, dangerous=frame.ground_truth.dangerous,
            room=frame.room, camera=frame.camera, source=frame.source,
            homography=frame.image_to_floor, episode=frame.episode, step=frame.step,
            floor=floor, mask_name=f"{frame.camera}-floor")

    def close(self) -> Path:
        """Write ``dataset.json``; returns its path."""
        if not self._closed:
            self._records.close()
            self._closed = True
        meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "records": "records.jsonl",
                "count": self.count} | {k: v for k, v in self.meta.items()
                                        if k not in ("format", "version", "records", "count")}
        out = self.root / "dataset.json"
        body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v, separators=(', ', ': '))}"
                          for k, v in meta.items())
        tmp = out.with_name(".dataset.json.tmp")  # renamed into place: never half a header
        tmp.write_text("{\n" + body + "\n}\n", encoding="utf-8")
        os.replace(tmp, out)
        return out


def _plain(v: Any) -> Any:
    if v is None:
        return None
    return float(v)


def write_tpv_dataset(root: str | Path, frames: Iterator[TPVFrame] | Sequence[TPVFrame], *,
                      overwrite: bool = False, meta: Mapping[str, Any] | None = None) -> Path:
    """Write synthetic frames (with ground truth) as a TPV dataset; returns dataset.json."""
    with TPVDatasetWriter(root, overwrite=overwrite, meta=meta) as w:
        for fr in frames:
            w.add_frame(fr)
    return w.root / "dataset.json"
