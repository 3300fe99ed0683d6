"""The experiential memory over Qdrant, for memories that outgrow one machine.

:class:`QdrantMemory` keeps the embedded store's interface where it makes sense (``add``,
``len``, ``get``, ``check_embedder``, ``info``) over one Qdrant collection; retrieval uses
Qdrant's native MMR query. :func:`export_to_qdrant` copies an :class:`ExperientialMemory` into
a collection (idempotent: a re-run adds only what is missing).

A collection holds one point per record: the point id is ``uuid5(NAMESPACE, uid)``, so adding a
uid twice is a no-op; the vector is the record's embedding (cosine distance); the payload is the
record's metadata (uid, row, setting, room, camera, source, episode, step, goal, prompt, answer,
explanation, keypoints, labels, tags) and its **image references**: ``image`` and
``annotated_image`` are strings, never pixels. For an exported memory they are the embedded
store's content-hash names (``<sha256>.<ext>``): resolve them with
``ExperientialMemory.open(path).image(ref)``. For records added directly, an image given as a
path is kept as that path string, and one given as an array or bytes becomes the same content-hash
name (the pixels are not stored anywhere: keep them yourself). ``row`` is the record's row in the
embedded memory it was exported from (or its insertion order for direct adds, unique with one
writer at a time), so :class:`~select2plan.memory.filters.Filter`'s ``exclude_rows`` works too.
The embedder identity (id, dim, preprocessing) is kept in the collection's metadata (so the server
must be recent enough to keep collection metadata; the native MMR query itself needs Qdrant 1.15+)
and checked on open and on every query: a different one raises
:class:`~select2plan.memory.store.EmbedderMismatchError`.

**MMR differs from select2plan's.** :meth:`QdrantMemory.mmr` runs Qdrant's own MMR
(``NearestQuery(nearest=q, mmr=Mmr(diversity=1 - lambda_, candidates_limit=...))``): Qdrant's
``diversity`` is ``1 - lambda_``. Qdrant first takes the ``candidates_limit`` nearest neighbours
that pass the filter (default ``max(100, 10 * k)``) and re-ranks only that pool, whereas
:func:`select2plan.mmr` is exact over every candidate of the memory: with a pool smaller than the
filtered memory the picks can differ (measured with 2000 random 16-d unit vectors, k = 10, the
default pool of 100: the same picks as select2plan for ``lambda_`` 0.7 and 0.9 in 20/20 queries,
for 0.3 and 0.5 in 0/20, as low ``lambda_`` reaches beyond the 100 nearest). With a pool
covering the whole filtered memory the greedy rule is the same
(``lambda_ * rel - (1 - lambda_) * max sim to the picked``), except that Qdrant always takes the
most relevant point first (select2plan, at ``lambda_ = 0``, takes the lowest row, every score
being 0) and breaks exact ties differently. The returned scores are Qdrant's (qdrant-client 1.20
local mode: the cosine similarity of each pick to the query), not MMR scores.

qdrant-client is imported only when a function here is called (``pip install
"select2plan[qdrant]"``); ``import select2plan.memory`` does not need it.
"""

from __future__ import annotations

import hashlib
import json
import math
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from select2plan.memory.filters import Filter
from select2plan.memory.store import (
    SETTINGS,
    SOURCES,
    EmbedderInfo,
    ExperientialMemory,
    MemoryStoreError,
    Record,
    RecordError,
    StoredRecord,
    _encode_image,
    check_record_fields,
    require_same_embedder,
)

if TYPE_CHECKING:
    from qdrant_client import QdrantClient
    from qdrant_client.http import models as qm

#: Namespace of the point ids: ``uuid5(NAMESPACE, uid)``.
NAMESPACE = uuid.UUID("6f1c3b7e-2d4a-5e8f-9a0b-53e1ec7a2b90")
QDRANT_SCHEMA_VERSION = 1
_META_KEY = "select2plan"
#: Payload keys that get an index (the ones filters use).
KEYWORD_FIELDS = ("uid", "setting", "room", "camera", "source", "episode")
INTEGER_FIELDS = ("row",)
_HINT = 'the Qdrant backend needs qdrant-client: pip install "select2plan[qdrant]"'


def _qdrant() -> tuple[Any, Any]:
    """(QdrantClient, models), or an ImportError with the install hint."""
    try:
        from qdrant_client import QdrantClient
        from qdrant_client.http import models
    except ImportError as e:
        raise ImportError(f"{_HINT} ({e})") from e
    return QdrantClient, models


def point_id(uid: str) -> str:
    """The Qdrant point id of a record uid (deterministic, so re-runs are idempotent)."""
    return str(uuid.uuid5(NAMESPACE, uid))


def qdrant_client_for(target: Any, **client_kwargs: Any) -> QdrantClient:
    """A client for ``target``: an ``http(s)://`` URL (a server), ``":memory:"`` or a folder
    path (qdrant-client's local mode), or an existing ``QdrantClient`` (returned as is).

    ``client_kwargs`` go to ``QdrantClient`` (e.g. ``api_key``, ``timeout``,
    ``check_compatibility=False`` to skip the client's background version request).
    """
    client_cls, _ = _qdrant()
    if isinstance(target, client_cls):
        return target
    if isinstance(target, Path):
        target = str(target)
    if not isinstance(target, str) or not target:
        raise ValueError(f"target: expected a QdrantClient, a URL, ':memory:' or a path, got "
                         f"{target!r}")
    if target.startswith(("http://", "https://")):
        return client_cls(url=target, **client_kwargs)
    if target == ":memory:":
        return client_cls(location=":memory:", **client_kwargs)
    return client_cls(path=target, **client_kwargs)


def _is_local(client: Any) -> bool:
    return type(getattr(client, "_client", None)).__name__ in ("QdrantLocal",
                                                                  "AsyncQdrantLocal")


def _check_k_lambda(k: int, lambda_: float | None) -> None:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k: must be an integer >= 1, got {k!r}")
    if lambda_ is not None and not (isinstance(lambda_, (int, float, np.floating))
                                    and math.isfinite(lambda_) and 0.0 <= lambda_ <= 1.0):
        raise ValueError(f"lambda_: must be in [0, 1], got {lambda_!r}")


def _image_ref(img: Any, what: str) -> str:
    """A path stays a path string; pixels or bytes become the store's content-hash name."""
    if isinstance(img, (str, Path)):
        return str(img)
    data, ext = _encode_image(img, what)
    return f"{hashlib.sha256(data).hexdigest()}.{ext}"


def _payload_of_record(rec: Record, row: int) -> dict[str, Any]:
    """Validate one record like the embedded store and build its payload (no images)."""
    check_record_fields(rec)
    if rec.image is None:
        raise RecordError(f"record {rec.uid!r}: image is required")
    payload = {
        "uid": rec.uid, "row": int(row), "setting": rec.setting, "room": rec.room,
        "camera": rec.camera, "source": rec.source, "episode": rec.episode,
        "step": None if rec.step is None else int(rec.step),
        "image": _image_ref(rec.image, f"record {rec.uid!r}: image"),
        "annotated_image": None if rec.annotated_image is None else _image_ref(
            rec.annotated_image, f"record {rec.uid!r}: annotated_image"),
        "goal": rec.goal, "prompt": rec.prompt, "answer": rec.answer,
        "explanation": rec.explanation,
        "keypoints": None if rec.keypoints is None else dict(rec.keypoints),
        "labels": None if rec.labels is None else [int(v) for v in rec.labels],
        "tags": [str(t) for t in rec.tags]}
    try:
        return json.loads(json.dumps(payload, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise RecordError(f"record {rec.uid!r}: not JSON-serialisable ({e})") from None


def _payload_of_stored(r: StoredRecord) -> dict[str, Any]:
    return json.loads(json.dumps(r.to_json(), allow_nan=False))


def _record_of_payload(p: Mapping[str, Any]) -> StoredRecord:
    labels = p.get("labels")
    return StoredRecord(
        row=int(p.get("row", -1)), uid=p["uid"], setting=p["setting"], room=p.get("room", ""),
        camera=p.get("camera", ""), source=p["source"], episode=p.get("episode", ""),
        step=p.get("step"), image=p["image"], annotated_image=p.get("annotated_image"),
        goal=p.get("goal"), prompt=p.get("prompt"), answer=p.get("answer"),
        explanation=p.get("explanation"), keypoints=p.get("keypoints"),
        labels=None if labels is None else tuple(labels), tags=tuple(p.get("tags") or ()))


def to_qdrant_filter(f: Filter | None) -> qm.Filter | None:
    """A :class:`~select2plan.memory.filters.Filter` as a Qdrant payload filter.

    Same candidates as ``Filter.mask`` on the embedded store: ``setting`` / ``sources`` /
    ``rooms`` / ``cameras`` become ``must`` conditions (``MatchValue`` / ``MatchAny``);
    ``exclude_rooms`` / ``exclude_episodes`` / ``exclude_rows`` become ``must_not`` ``MatchAny``
    and ``exclude_uids`` a ``must_not`` ``HasIdCondition``. ``None`` when nothing is constrained.
    A filter that admits nothing (``none``, or an empty ``sources``/``rooms``/``cameras``)
    raises ``ValueError``: check :func:`admits_nothing` first.
    """
    if f is None:
        return None
    if admits_nothing(f):
        raise ValueError("filter: admits no record (none=True or an empty allow-list)")
    _, m = _qdrant()
    must: list[Any] = []
    must_not: list[Any] = []
    if f.setting is not None:
        must.append(m.FieldCondition(key="setting", match=m.MatchValue(value=f.setting)))
    for key, values in (("source", f.sources), ("room", f.rooms), ("camera", f.cameras)):
        if values is not None:
            must.append(m.FieldCondition(key=key, match=m.MatchAny(any=list(values))))
    if f.exclude_rooms:
        must_not.append(m.FieldCondition(key="room",
                                         match=m.MatchAny(any=list(f.exclude_rooms))))
    episodes = [e for e in f.exclude_episodes if e]
    if episodes:
        must_not.append(m.FieldCondition(key="episode", match=m.MatchAny(any=episodes)))
    if f.exclude_uids:
        must_not.append(m.HasIdCondition(has_id=[point_id(u) for u in f.exclude_uids]))
    rows = [int(r) for r in f.exclude_rows if int(r) >= 0]
    if rows:
        must_not.append(m.FieldCondition(key="row", match=m.MatchAny(any=rows)))
    if not must and not must_not:
        return None
    return m.Filter(must=must or None, must_not=must_not or None)


def admits_nothing(f: Filter | None) -> bool:
    """True when no record can pass ``f`` (zero-shot, or an empty allow-list)."""
    if f is None:
        return False
    return f.none or any(v is not None and len(v) == 0 for v in (f.sources, f.rooms, f.cameras))


class QdrantMemory:
    """An experiential memory in one Qdrant collection (see the module docs).

    ``target``: an existing ``QdrantClient``, an ``http(s)://`` URL, ``":memory:"`` or a folder
    for qdrant-client's local mode. ``embedder``: an :class:`EmbedderInfo` or an embedder object
    (``id``, ``dim``, ``preprocessing``): the one queries are embedded with. A missing collection
    is created (``create=True``: cosine distance, size ``dim``, payload indexes on the filter
    keys); an existing one must have been made for the same embedder.
    """

    def __init__(self, target: Any, collection: str, *, embedder: EmbedderInfo | Any,
                 create: bool = True, **client_kwargs: Any) -> None:
        _, m = _qdrant()
        if not isinstance(collection, str) or not collection:
            raise ValueError(f"collection: must be a non-empty string, got {collection!r}")
        info = embedder if isinstance(embedder, EmbedderInfo) else EmbedderInfo.of(embedder)
        if not info.id or info.dim < 1:
            raise ValueError(f"embedder: needs an id and a dim >= 1, got {info}")
        self.client = qdrant_client_for(target, **client_kwargs)
        self.collection = collection
        self.embedder = info
        self._target = target if isinstance(target, (str, Path)) else None
        try:
            exists = self.client.collection_exists(collection)
        except Exception as e:  # connection errors come in many types (httpx, grpc, ...)
            raise MemoryStoreError(f"{self._where()}: cannot reach Qdrant ({e})") from e
        if not exists:
            if not create:
                raise MemoryStoreError(f"{self._where()}: no collection {collection!r} "
                                       "(pass create=True to make it)")
            self.client.create_collection(
                collection,
                vectors_config=m.VectorParams(size=info.dim, distance=m.Distance.COSINE),
                metadata={_META_KEY: {"schema_version": QDRANT_SCHEMA_VERSION,
                                      "embedder": info.to_json()}})
            self._create_indexes()
        self._verify()

    # ---- identity --------------------------------------------------------------------------

    def _where(self) -> str:
        loc = self._target if self._target is not None else "Qdrant client"
        return f"{loc} collection {self.collection!r}"

    def _stored_embedder(self) -> EmbedderInfo:
        cinfo = self.client.get_collection(self.collection)
        meta = (cinfo.config.metadata or {}).get(_META_KEY)
        if not isinstance(meta, Mapping) or "embedder" not in meta:
            raise MemoryStoreError(
                f"{self._where()}: is not a select2plan memory (no {_META_KEY!r} collection "
                "metadata; or a Qdrant server too old to keep collection metadata)")
        version = int(meta.get("schema_version", 0))
        if version > QDRANT_SCHEMA_VERSION:
            raise MemoryStoreError(f"{self._where()}: schema version {version} is newer than "
                                   f"this select2plan reads ({QDRANT_SCHEMA_VERSION})")
        e = meta["embedder"]
        return EmbedderInfo(str(e["id"]), int(e["dim"]), dict(e.get("preprocessing") or {}))

    def _verify(self) -> None:
        """The collection's embedder must be ours (run on open and before every query)."""
        self._compare(self._stored_embedder(), self.embedder)

    def _compare(self, mine: EmbedderInfo, other: EmbedderInfo) -> None:
        require_same_embedder(mine, other, where=self._where(), what="collection")

    def check_embedder(self, embedder: EmbedderInfo | Any) -> None:
        """Raise :class:`EmbedderMismatchError` unless ``embedder`` is the collection's."""
        other = embedder if isinstance(embedder, EmbedderInfo) else EmbedderInfo.of(embedder)
        self._compare(self._stored_embedder(), other)

    def _create_indexes(self) -> None:
        _, m = _qdrant()
        with warnings.catch_warnings():
            # local mode warns that payload indexes have no effect there (they do on a server)
            warnings.filterwarnings("ignore", message="Payload indexes have no effect")
            for key in KEYWORD_FIELDS:
                self.client.create_payload_index(self.collection, key,
                                                 field_schema=m.PayloadSchemaType.KEYWORD)
            for key in INTEGER_FIELDS:
                self.client.create_payload_index(self.collection, key,
                                                 field_schema=m.PayloadSchemaType.INTEGER)

    # ---- records ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self.client.count(self.collection, exact=True).count)

    def __repr__(self) -> str:
        return (f"QdrantMemory({self._where()}, embedder {self.embedder.id!r}, "
                f"dim {self.embedder.dim})")

    def close(self) -> None:
        """Close the client (local mode releases its folder)."""
        self.client.close()

    def __enter__(self) -> QdrantMemory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _existing(self, ids: Sequence[str]) -> dict[str, int]:
        """point id -> stored row, for the ids already in the collection."""
        out: dict[str, int] = {}
        for start in range(0, len(ids), 1024):
            pts = self.client.retrieve(self.collection, ids=list(ids[start:start + 1024]),
                                       with_payload=["row"], with_vectors=False)
            for p in pts:
                out[str(p.id)] = int((p.payload or {}).get("row", -1))
        return out

    def __contains__(self, uid: object) -> bool:
        return isinstance(uid, str) and bool(self._existing([point_id(uid)]))

    def get(self, uid: str) -> StoredRecord:
        """The stored record of ``uid`` (``KeyError`` when absent)."""
        pts = self.client.retrieve(self.collection, ids=[point_id(uid)], with_payload=True)
        if not pts:
            raise KeyError(f"uid {uid!r} is not in {self._where()}")
        return _record_of_payload(pts[0].payload or {})

    def vector(self, uid: str) -> npt.NDArray[np.float32]:
        """The stored (unit-normalised, as Qdrant keeps cosine vectors) vector of ``uid``."""
        pts = self.client.retrieve(self.collection, ids=[point_id(uid)], with_payload=False,
                                   with_vectors=True)
        if not pts:
            raise KeyError(f"uid {uid!r} is not in {self._where()}")
        return np.asarray(pts[0].vector, dtype=np.float32)

    def _check_embeddings(self, embeddings: npt.ArrayLike,
                          uids: Sequence[str]) -> npt.NDArray[np.float32]:
        n = len(uids)
        emb = np.asarray(embeddings, dtype=np.float32)
        if emb.ndim == 1 and n == 1:
            emb = emb[None]
        d = self.embedder.dim
        if emb.shape != (n, d):
            raise RecordError(f"embeddings: expected shape ({n}, {d}), got {emb.shape}")
        bad = ~np.isfinite(emb).all(axis=1) | (np.linalg.norm(emb, axis=1) == 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RecordError(f"embeddings: row {i} (record {uids[i]!r}) is not finite or is "
                              "zero (cosine needs a direction)")
        return emb

    def add(self, records: Sequence[Record], embeddings: npt.ArrayLike, *,
            rows: Sequence[int] | None = None) -> list[int]:
        """Store ``records`` with their ``embeddings`` ([len(records), dim]); returns rows.

        Records whose uid is already stored are skipped (their stored row is returned), so a
        re-run adds only what is missing. ``rows`` (default: the current count onwards) is
        kept in each payload as ``row``. Everything is validated before anything is written;
        a bad record raises :class:`RecordError` naming it. Images are not uploaded: see the
        module docs for what ``image`` holds.
        """
        for i, rec in enumerate(records):
            if not isinstance(rec, Record):
                raise RecordError(f"records[{i}]: expected a Record, got {type(rec).__name__}")
            if not isinstance(rec.uid, str) or not rec.uid:
                raise RecordError(f"records[{i}]: uid must be a non-empty string")
        emb = self._check_embeddings(embeddings, [r.uid for r in records])
        if rows is not None and len(rows) != len(records):
            raise RecordError(f"rows: expected {len(records)} rows, got {len(rows)}")
        self._verify()
        ids = [point_id(r.uid) for r in records]
        existing = self._existing(ids)
        seen: set[str] = set()
        fresh: list[int] = []
        for i, rec in enumerate(records):
            if ids[i] in existing:
                continue
            if rec.uid in seen:
                raise RecordError(f"record {rec.uid!r}: appears twice in one add call")
            seen.add(rec.uid)
            fresh.append(i)
        out = [existing.get(pid, -1) for pid in ids]
        if not fresh:
            return out
        n0 = len(self) if rows is None else 0
        new_rows = {i: (n0 + j if rows is None else int(rows[i])) for j, i in enumerate(fresh)}
        payloads = [_payload_of_record(records[i], new_rows[i]) for i in fresh]
        self._upsert([ids[i] for i in fresh], emb[fresh], payloads)
        for i in fresh:
            out[i] = new_rows[i]
        return out

    def _upsert(self, ids: Sequence[str], vectors: npt.NDArray[np.float32],
                payloads: Sequence[Mapping[str, Any]]) -> None:
        _, m = _qdrant()
        self.client.upsert(self.collection, wait=True, points=m.Batch(
            ids=list(ids), vectors=vectors.astype(np.float32).tolist(),
            payloads=[dict(p) for p in payloads]))

    # ---- retrieval -------------------------------------------------------------------------

    def _query_vector(self, query_vector: npt.ArrayLike) -> list[float]:
        q = np.asarray(query_vector, dtype=np.float64)
        if q.ndim == 2 and q.shape[0] == 1:
            q = q[0]
        if q.shape != (self.embedder.dim,):
            raise ValueError(f"query_vector: expected shape ({self.embedder.dim},), got "
                             f"{q.shape}")
        if not np.isfinite(q).all():
            raise ValueError("query_vector: contains NaN or inf")
        norm = float(np.linalg.norm(q))
        if norm == 0.0:
            raise ValueError("query_vector: is zero (cosine needs a direction)")
        return (q / norm).astype(np.float32).tolist()

    def _run(self, query: Any, k: int, filter: Filter | None) -> list[tuple[StoredRecord, float]]:
        res = self.client.query_points(self.collection, query=query,
                                       query_filter=to_qdrant_filter(filter), limit=int(k),
                                       with_payload=True, with_vectors=False)
        return [(_record_of_payload(p.payload or {}), float(p.score)) for p in res.points]

    def search(self, query_vector: npt.ArrayLike, k: int, *,
               filter: Filter | None = None) -> list[tuple[StoredRecord, float]]:
        """Plain top-k by cosine similarity (Qdrant's nearest-neighbour query)."""
        _check_k_lambda(k, None)
        q = self._query_vector(query_vector)
        self._verify()
        if admits_nothing(filter):
            return []
        return self._run(q, k, filter)

    def mmr(self, query_vector: npt.ArrayLike, k: int, lambda_: float = 0.5, *,
            filter: Filter | None = None,
            candidates_limit: int | None = None) -> list[tuple[StoredRecord, float]]:
        """k diverse, relevant records by **Qdrant's native MMR**, in selection order.

        Sends ``NearestQuery(nearest=q, mmr=Mmr(diversity=1 - lambda_, candidates_limit=...))``:
        Qdrant's ``diversity`` is ``1 - lambda_`` (``lambda_`` as in :func:`select2plan.mmr`,
        1 = pure relevance). Qdrant re-ranks a pool of the ``candidates_limit`` nearest
        neighbours passing ``filter`` (default ``max(100, 10 * k)``), not the whole memory, so
        the picks can differ from select2plan's exact MMR; it also always picks the most
        relevant point first. The scores are Qdrant's (the picks' similarity to the query in
        qdrant-client's local mode), not MMR scores.
        """
        _check_k_lambda(k, lambda_)
        if candidates_limit is None:
            candidates_limit = max(100, 10 * int(k))
        if (isinstance(candidates_limit, bool) or not isinstance(candidates_limit,
                                                                 (int, np.integer))
                or candidates_limit < k):
            raise ValueError(f"candidates_limit: must be an integer >= k ({k}), got "
                             f"{candidates_limit!r}")
        q = self._query_vector(query_vector)
        self._verify()
        if admits_nothing(filter):
            return []
        _, m = _qdrant()
        query = m.NearestQuery(nearest=q, mmr=m.Mmr(diversity=1.0 - float(lambda_),
                                                    candidates_limit=int(candidates_limit)))
        return self._run(query, k, filter)

    # ---- summaries -------------------------------------------------------------------------

    def info(self) -> dict[str, Any]:
        """A JSON summary: backend, collection, records, embedder, dim, preprocessing, counts
        per setting and source."""
        self._verify()
        _, m = _qdrant()
        counts: dict[str, dict[str, int]] = {}
        for key, values in (("settings", SETTINGS), ("sources", SOURCES)):
            col = key[:-1]
            counts[key] = {}
            for v in values:
                n = self.client.count(self.collection, exact=True, count_filter=m.Filter(
                    must=[m.FieldCondition(key=col, match=m.MatchValue(value=v))])).count
                if n:
                    counts[key][v] = int(n)
        return {"backend": "qdrant", "local": _is_local(self.client),
                "location": None if self._target is None else str(self._target),
                "collection": self.collection, "schema_version": QDRANT_SCHEMA_VERSION,
                "records": len(self), "embedder": self.embedder.id, "dim": self.embedder.dim,
                "preprocessing": dict(self.embedder.preprocessing), **counts}


def export_to_qdrant(memory: ExperientialMemory, target: Any, collection: str, *,
                     batch_size: int = 1024,
                     progress: Callable[[int, int], None] | None = None,
                     **client_kwargs: Any) -> int:
    """Copy an embedded memory's records and vectors (not its images) into a collection.

    ``target`` as for :class:`QdrantMemory`; the collection is created for the memory's
    embedder if missing. Idempotent: records whose uid is already there are skipped, so a
    re-run (or a run after an interrupted one) adds only what is missing. Each payload keeps
    the record's row in ``memory`` and its image references (resolve them with
    ``memory.image(ref)``). ``progress(done, total)`` is called after each batch. Returns the
    number of records added.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: must be an integer >= 1, got {batch_size!r}")
    qm = QdrantMemory(target, collection, embedder=memory.embedder, **client_kwargs)
    try:
        total = len(memory)
        emb = memory.embeddings
        added = 0
        for start in range(0, total, batch_size):
            stop = min(start + batch_size, total)
            recs = list(memory.records(range(start, stop)))
            ids = [point_id(r.uid) for r in recs]
            have = qm._existing(ids)
            keep = [j for j, pid in enumerate(ids) if pid not in have]
            if keep:
                vecs = qm._check_embeddings(np.asarray(emb[start:stop])[keep],
                                            [recs[j].uid for j in keep])
                qm._upsert([ids[j] for j in keep], vecs,
                           [_payload_of_stored(recs[j]) for j in keep])
                added += len(keep)
            if progress is not None:
                progress(stop, total)
    finally:
        if isinstance(target, (str, Path)) and str(target) != ":memory:":
            qm.close()  # a client we made (a local folder is locked while open); not the caller's
    return added
