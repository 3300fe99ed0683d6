"""Reading a TPV dataset: :func:`load_tpv_dataset` validates a folder completely and returns a
:class:`TPVDataset` (records in memory, images read on demand)."""

from __future__ import annotations

import dataclasses
import json
import struct
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.datasets.tpv.images import image_size, read_mask
from select2plan.datasets.tpv.schema import (
    FORMAT_NAME,
    READABLE_VERSIONS,
    TPVDatasetError,
    TPVRecord,
    check_record,
    parse_record,
)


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

    def __getitem__(self, key: int | str | slice) -> Any:
        if isinstance(key, str):
            return self.records[self.index(key)]
        return self.records[key]

    def __iter__(self) -> Iterator[TPVRecord]:
        return iter(self.records)

    def __repr__(self) -> str:
        return f"TPVDataset({str(self.root)!r}, {len(self)} records)"

    def index(self, record_id: str, *_: Any) -> int:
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
        cv2 = cv2_module()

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
    if version not in READABLE_VERSIONS:
        raise TPVDatasetError(f"{version} is not supported (this select2plan reads versions "
                              f"{', '.join(map(str, READABLE_VERSIONS))})", field="version",
                              where=where)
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
    return dataclasses.replace(rec, **changes)


__all__ = ["TPVDataset", "load_tpv_dataset"]
