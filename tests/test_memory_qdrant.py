"""The Qdrant backend and the Retriever seam, in qdrant-client's local mode (no server)."""

from __future__ import annotations

import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

import select2plan
from select2plan.errors import InputError, MissingDependencyError, Select2PlanError
from select2plan.memory import (
    MemorySpecError,
    Retriever,
    Sampler,
    open_retriever,
    parse_memory_spec,
)
from select2plan.memory.filters import Filter, QueryContext, scenario_filter
from select2plan.memory.qdrant import (
    QdrantMemory,
    QdrantRetriever,
    export_to_qdrant,
    point_id,
    qdrant_client_for,
    to_qdrant_filter,
)
from select2plan.memory.store import (
    EmbedderInfo,
    EmbedderMismatchError,
    ExperientialMemory,
    MemoryStoreError,
    Record,
    RecordError,
)

# open_retriever's server client checks the server's version in a thread; unreachable, it warns
pytestmark = pytest.mark.filterwarnings("ignore:Failed to obtain server version")

N, DIM = 90, 16
INFO = EmbedderInfo("test-emb", DIM, {})
SOURCES = ("robot", "human", "online")


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    e = rng.standard_normal((n, DIM)).astype(np.float32)
    return e / np.linalg.norm(e, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def embedded(tmp_path_factory):
    """An embedded memory: varied rooms / sources / episodes / settings, tiny images."""
    rng = np.random.default_rng(7)
    mem = ExperientialMemory.create(tmp_path_factory.mktemp("emb") / "mem", INFO, durable=False)
    recs = [Record(uid=f"ds/{i}", setting="fpv" if i % 10 == 9 else "tpv",
                   image=np.full((4, 5, 3), i, np.uint8), room=f"room{i % 4}",
                   camera=f"cam{i % 2}", source=SOURCES[i % 3], episode=f"ep{i // 9}", step=i % 9,
                   goal={"xy": [i, i + 1]}, prompt="go", answer={"labels": [1, 2]},
                   explanation=f"because {i}", keypoints={"labels": [1, 2, 3]}, labels=[1, 2],
                   tags=("t",)) for i in range(N)]
    mem.add(recs, _unit(rng, N))
    yield mem
    mem.close()


@pytest.fixture(scope="module")
def qmem(embedded, tmp_path_factory):
    """The embedded memory exported to a local-mode collection on disk."""
    path = tmp_path_factory.mktemp("qdrant") / "db"
    calls = []
    assert export_to_qdrant(embedded, path, "mem", batch_size=32,
                            progress=lambda done, total: calls.append((done, total))) == N
    assert calls == [(32, N), (64, N), (N, N)]
    assert export_to_qdrant(embedded, path, "mem") == 0  # idempotent re-run
    q = QdrantMemory(path, "mem", embedder=INFO, create=False)
    yield q
    q.close()


def _rows(hits) -> list[int]:
    return [r.row for r, _ in hits]


def test_export_counts_payload_and_vectors(embedded, qmem):
    assert len(qmem) == N
    for row in (0, 9, N - 1):
        want = embedded.get(row)
        got = qmem.get(want.uid)
        assert got == want  # every metadata field, image references included
        assert len(got.image) == 64 + 4 and got.image.endswith(".png")  # a hash, no pixels
        np.testing.assert_allclose(qmem.vector(want.uid), embedded.embeddings[row], atol=1e-6)
    assert "ds/3" in qmem and "nope" not in qmem
    with pytest.raises(KeyError, match="nope"):
        qmem.get("nope")
    info = qmem.info()
    assert info["backend"] == "qdrant" and info["local"] is True
    assert (info["records"], info["embedder"], info["dim"]) == (N, "test-emb", DIM)
    assert info["sources"] == {s: N // 3 for s in SOURCES}
    assert info["settings"] == {"tpv": N - N // 10, "fpv": N // 10}
    # payload indexes (KEYWORD_FIELDS + row) are created too, but local mode keeps no payload
    # schema to look at (a server lists them in get_collection().payload_schema)


def test_reexport_after_partial_adds_only_missing(embedded):
    client = qdrant_client_for(":memory:")
    part = QdrantMemory(client, "c", embedder=INFO)
    recs = [Record(uid=r.uid, setting=r.setting, image=r.image, room=r.room, source=r.source)
            for r in embedded.records(range(10))]
    assert part.add(recs, embedded.embeddings[:10], rows=list(range(10))) == list(range(10))
    assert export_to_qdrant(embedded, client, "c") == N - 10
    assert export_to_qdrant(embedded, client, "c") == 0
    assert len(part) == N


@pytest.mark.parametrize("scenario", ["A", "D", "H", "O", "all", "zero-shot"])
def test_scenario_filters_match_the_embedded_mask(embedded, qmem, scenario):
    live = embedded.get(40)
    ctx = QueryContext(uid=live.uid, room=live.room, episode=live.episode, setting="tpv")
    f = scenario_filter(scenario, ctx)
    allowed = set(np.flatnonzero(f.mask(embedded)).tolist())
    q = embedded.embeddings[40]
    assert set(_rows(qmem.search(q, N, filter=f))) == allowed
    picks = _rows(qmem.mmr(q, 10, 0.5, filter=f))
    assert len(picks) == min(10, len(allowed)) and set(picks) <= allowed


@pytest.mark.parametrize("f", [
    Filter(rooms=("room1", "room2"), cameras=("cam0",)),
    Filter(setting="fpv", exclude_rows=(9, 19)),
    Filter(sources=("human", "online"), exclude_rooms=("room0",), exclude_episodes=("ep1", "")),
    Filter(sources=()),
    Filter(sources="human", exclude_rooms="room0"),  # one value as a bare string
])
def test_other_filters_match_the_embedded_mask(embedded, qmem, f):
    allowed = set(np.flatnonzero(f.mask(embedded)).tolist())
    assert set(_rows(qmem.search(embedded.embeddings[0], N, filter=f))) == allowed


def test_filter_translation_uses_must_and_must_not():
    qf = to_qdrant_filter(Filter(setting="tpv", sources=("human",), exclude_rooms=("a",),
                                 exclude_uids=("u",)))
    assert [c.key for c in qf.must] == ["setting", "source"]
    assert qf.must_not[0].key == "room" and qf.must_not[1].has_id == [point_id("u")]
    assert to_qdrant_filter(Filter()) is None and to_qdrant_filter(None) is None


def test_lambda_one_is_exact_top_k(embedded, qmem):
    rng = np.random.default_rng(1)
    emb = np.asarray(embedded.embeddings)
    for q in rng.standard_normal((5, DIM)).astype(np.float32):
        idx, _ = select2plan.mmr(emb, q, 10, lambda_=1.0)
        hits = qmem.mmr(q, 10, 1.0)
        assert _rows(hits) == idx.tolist()
        # Qdrant's scores: the cosine similarity of each pick to the query
        cos = emb[idx] @ (q / np.linalg.norm(q))
        np.testing.assert_allclose([s for _, s in hits], cos, atol=1e-5)


def test_full_pool_agrees_with_exact_mmr_for_lambda_above_zero(embedded, qmem):
    """With candidates_limit >= N Qdrant's MMR re-ranks the whole (filtered) memory and picks
    exactly what select2plan.mmr picks (random data: no exact ties)."""
    rng = np.random.default_rng(2)
    emb = np.asarray(embedded.embeddings)
    f = scenario_filter("D", QueryContext(room="room1"))
    cand = np.flatnonzero(f.mask(embedded))
    for q in rng.standard_normal((3, DIM)).astype(np.float32):
        for lam in (0.2, 0.5, 0.8):
            idx, _ = select2plan.mmr(emb, q, 8, lam)
            assert _rows(qmem.mmr(q, 8, lam, candidates_limit=N)) == idx.tolist(), lam
            idx, _ = select2plan.mmr(emb, q, 8, lam, candidates=cand)
            assert _rows(qmem.mmr(q, 8, lam, filter=f, candidates_limit=N)) == idx.tolist()


def test_lambda_zero_qdrant_starts_from_the_most_relevant(embedded, qmem):
    """At lambda_=0 every first-step score is 0: select2plan takes the lowest row, Qdrant the
    most relevant point; after that both minimise the max similarity to the picked set."""
    emb = np.asarray(embedded.embeddings, dtype=np.float64)
    q = np.random.default_rng(3).standard_normal(DIM)
    q /= np.linalg.norm(q)
    idx, _ = select2plan.mmr(np.asarray(embedded.embeddings), q.astype(np.float32), 6, 0.0)
    assert idx[0] == 0
    picks = [int(np.argmax(emb @ q))]
    while len(picks) < 6:
        red = (emb @ emb[picks].T).max(axis=1)
        red[picks] = np.inf
        picks.append(int(np.argmin(red)))
    assert _rows(qmem.mmr(q, 6, 0.0, candidates_limit=N)) == picks


def test_small_pool_only_reranks_the_nearest(embedded, qmem):
    emb = np.asarray(embedded.embeddings)
    q = embedded.embeddings[5]
    nearest = np.argsort(-(emb @ q), kind="stable")[:12].tolist()
    picks = _rows(qmem.mmr(q, 6, 0.3, candidates_limit=12))
    assert len(picks) == 6 and set(picks) <= set(nearest)
    # a pool of exactly k leaves MMR nothing to choose: it only reorders the k nearest
    assert set(_rows(qmem.mmr(q, 6, 0.3, candidates_limit=6))) == set(nearest[:6])


def test_add_directly_is_idempotent_and_keeps_references(tmp_path):
    mem = QdrantMemory(":memory:", "direct", embedder=INFO)
    rng = np.random.default_rng(4)
    img = np.zeros((3, 3, 3), np.uint8)
    recs = [Record(uid="a", setting="tpv", image=tmp_path / "frame.jpg", room="r"),
            Record(uid="b", setting="fpv", image=img, source="human")]
    assert mem.add(recs, _unit(rng, 2)) == [0, 1]
    assert mem.add([recs[1], Record(uid="c", setting="tpv", image="x.png")],
                   _unit(rng, 2)) == [1, 2]
    assert len(mem) == 3
    assert mem.get("a").image == str(tmp_path / "frame.jpg")
    assert mem.get("b").image.endswith(".png") and mem.get("b").source == "human"
    with pytest.raises(RecordError, match="embeddings"):
        mem.add([Record(uid="d", setting="tpv", image="x.png")], np.ones((1, DIM + 1)))
    with pytest.raises(RecordError, match="twice"):
        mem.add([Record(uid="d", setting="tpv", image="x.png")] * 2, _unit(rng, 2))
    with pytest.raises(RecordError, match="source"):
        mem.add([Record(uid="e", setting="tpv", image="x.png", source="robots")], _unit(rng, 1))
    assert len(mem) == 3


def test_embedder_mismatch_raises(embedded, tmp_path):
    client = qdrant_client_for(":memory:")
    export_to_qdrant(embedded, client, "m")
    for other in (EmbedderInfo("other", DIM, {}), EmbedderInfo("test-emb", 8, {}),
                  EmbedderInfo("test-emb", DIM, {"size": 224})):
        with pytest.raises(EmbedderMismatchError, match="test-emb"):
            QdrantMemory(client, "m", embedder=other)
    mem = QdrantMemory(client, "m", embedder=INFO)
    mem.check_embedder(INFO)
    with pytest.raises(EmbedderMismatchError):
        mem.check_embedder(EmbedderInfo("other", DIM, {}))
    # checked on every query: the collection re-labelled behind our back is refused
    client.update_collection("m", metadata={"select2plan": {"schema_version": 1, "embedder":
                                            {"id": "other", "dim": DIM, "preprocessing": {}}}})
    with pytest.raises(EmbedderMismatchError, match="other"):
        mem.mmr(embedded.embeddings[0], 3, 0.5)
    client.create_collection("plain")
    with pytest.raises(MemoryStoreError, match="not a select2plan memory"):
        QdrantMemory(client, "plain", embedder=INFO)
    with pytest.raises(MemoryStoreError, match="create=True"):
        QdrantMemory(client, "missing", embedder=INFO, create=False)


def test_local_folder_persists(embedded, tmp_path):
    export_to_qdrant(embedded, tmp_path / "db", "m", batch_size=50)
    with QdrantMemory(str(tmp_path / "db"), "m", embedder=INFO) as mem:
        assert len(mem) == N and mem.get("ds/7") == embedded.get(7)


def test_url_makes_a_remote_client_without_connecting():
    client = qdrant_client_for("http://127.0.0.1:1", check_compatibility=False)
    assert type(client._client).__name__ == "QdrantRemote"
    client.close()
    # opening the collection does connect: port 1 on 127.0.0.1 refuses at once
    with pytest.raises(MemoryStoreError, match="cannot reach Qdrant"):
        QdrantMemory("http://127.0.0.1:1", "m", embedder=INFO, check_compatibility=False,
                     timeout=2)


def test_bad_arguments_name_themselves(qmem):
    q = np.ones(DIM, np.float32)
    for kwargs, name in [({"k": 0}, "k"), ({"k": 2.5}, "k"), ({"lambda_": -0.1}, "lambda_"),
                         ({"lambda_": 1.5}, "lambda_"), ({"lambda_": float("nan")}, "lambda_"),
                         ({"candidates_limit": 2}, "candidates_limit")]:
        args = {"k": 5, "lambda_": 0.5, **kwargs}
        with pytest.raises(ValueError, match=name):
            qmem.mmr(q, args.pop("k"), args.pop("lambda_"), **args)
    with pytest.raises(ValueError, match="k"):
        qmem.search(q, 0)
    with pytest.raises(ValueError, match="query_vector"):
        qmem.mmr(np.ones(DIM + 1), 3)
    with pytest.raises(ValueError, match="query_vector"):
        qmem.mmr(np.zeros(DIM), 3)
    with pytest.raises(ValueError, match="target"):
        qdrant_client_for(42)
    with pytest.raises(ValueError, match="batch_size"):
        export_to_qdrant(None, ":memory:", "m", batch_size=0)  # type: ignore[arg-type]


def test_qdrant_client_is_imported_lazily_with_a_hint(monkeypatch):
    code = ("import sys, select2plan.memory, select2plan.memory.qdrant; "
            "assert 'qdrant_client' not in sys.modules, 'imported eagerly'")
    subprocess.run([sys.executable, "-c", code], check=True)
    monkeypatch.setitem(sys.modules, "qdrant_client", None)
    with pytest.raises(ImportError, match=r'pip install "select2plan\[qdrant\]"'):
        qdrant_client_for(":memory:")


# ---- the Retriever seam: the store's Sampler and the Qdrant retriever pick the same ----------


class ProjEmbedder:
    """A deterministic test embedder with the fixture memory's identity (test-emb, dim 16)."""

    id, dim, preprocessing = "test-emb", DIM, {}
    _w = np.random.default_rng(11).standard_normal((3 * 20, DIM)).astype(np.float32)

    def embed(self, images):
        out = [np.resize(np.asarray(im, np.float32).ravel(), 60) / 255.0 + 0.01 for im in images]
        return np.asarray(out, np.float32).reshape(len(out), 60) @ self._w


def _picks(hits):
    return [(h.row, h.record.uid) for h in hits]


@pytest.fixture(scope="module")
def pair(embedded, qmem):
    """The store's Sampler and the Qdrant retriever over the exported collection."""
    return Sampler(embedded, ProjEmbedder(), k=8), qmem.retriever(ProjEmbedder(), k=8)


@pytest.mark.parametrize("scenario", ["A", "D", "H", "O", "all", "zero-shot"])
def test_qdrant_retriever_picks_equal_the_samplers(pair, embedded, scenario):
    sampler, retriever = pair
    live = embedded.get(40)
    ctx = QueryContext(uid=live.uid, room=live.room, episode=live.episode, setting="tpv")
    rng = np.random.default_rng(5)
    for q in rng.standard_normal((3, DIM)).astype(np.float32):
        for lam in (0.0, 0.2, 0.5, 0.8, 1.0):
            want = sampler.sample(query_vector=q, scenario=scenario, query=ctx, lambda_=lam)
            got = retriever.sample(query_vector=q, scenario=scenario, query=ctx, lambda_=lam)
            assert _picks(got) == _picks(want), (scenario, lam)
            assert [g.record for g in got] == [w.record for w in want]  # the same record type
            np.testing.assert_allclose([g.score for g in got], [w.score for w in want],
                                       atol=1e-5)  # MMR scores, not Qdrant similarities
            if scenario == "zero-shot":
                assert got == []
            else:
                assert len(got) == 8
    # images through the frame: embedded by each retriever's own embedder
    frame = np.random.default_rng(6).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    assert _picks(retriever.sample(frame, scenario=scenario, query=ctx)) == \
        _picks(sampler.sample(frame, scenario=scenario, query=ctx))


def test_lambda_zero_ties_go_to_the_lowest_row_in_both(pair, embedded):
    """At lambda_=0 every first score is 0 (a tie): the store takes the lowest row; so does the
    Qdrant retriever, which re-ranks on the client in row order (Qdrant's native MMR would take
    the most relevant point, see test_lambda_zero_qdrant_starts_from_the_most_relevant)."""
    sampler, retriever = pair
    q = np.random.default_rng(3).standard_normal(DIM).astype(np.float32)
    f = Filter(exclude_rows=(0, 1))
    got = retriever.sample(query_vector=q, lambda_=0.0, filter=f)
    assert got[0].row == 2 and got[0].score == 0.0
    assert _picks(got) == _picks(sampler.sample(query_vector=q, lambda_=0.0, filter=f))
    native = QdrantRetriever(retriever.memory, ProjEmbedder(), k=8, native=True)
    first = native.sample(query_vector=q, lambda_=0.0, filter=f)[0].row
    emb = np.asarray(embedded.embeddings)
    sims = emb @ q / np.linalg.norm(emb, axis=1)
    sims[[0, 1]] = -np.inf
    assert first == int(np.argmax(sims)) != 2


def test_native_mmr_and_a_small_pool(pair, embedded):
    sampler, retriever = pair
    emb = np.asarray(embedded.embeddings)
    native = QdrantRetriever(retriever.memory, ProjEmbedder(), k=8, native=True)
    q = np.random.default_rng(8).standard_normal(DIM).astype(np.float32)
    for lam in (0.3, 0.7):  # a full pool: Qdrant's own MMR agrees for lambda_ > 0
        assert [h.row for h in native.sample(query_vector=q, lambda_=lam)] == \
            [h.row for h in sampler.sample(query_vector=q, lambda_=lam)]
    # a pool of 20: exact MMR over the 20 nearest (a subset of what the store considers)
    small = QdrantRetriever(retriever.memory, ProjEmbedder(), k=8, candidates_limit=20)
    nearest = np.argsort(-(emb @ q / np.linalg.norm(emb, axis=1)), kind="stable")[:20]
    pool = np.sort(nearest)
    idx, _ = select2plan.mmr(emb[pool], q, 8, 0.3)
    assert [h.row for h in small.sample(query_vector=q, lambda_=0.3)] == pool[idx].tolist()
    with pytest.raises(InputError, match="candidates_limit"):
        QdrantRetriever(retriever.memory, ProjEmbedder(), candidates_limit=0)
    for kw, name in [({"k": 0}, "k"), ({"lambda_": 2.0}, "lambda_"),
                     ({"lambda_": float("nan")}, "lambda_")]:
        with pytest.raises(InputError, match=f"^{name}:"):
            retriever.sample(query_vector=q, **kw)
    with pytest.raises(InputError, match="exactly one"):
        retriever.sample()


def test_retriever_protocol_members(pair, embedded, qmem):
    sampler, retriever = pair
    for r in pair:
        assert isinstance(r, Retriever)
        assert (r.k, r.lambda_, len(r)) == (8, 0.5, N)
        assert r.embedder.id == "test-emb"
    row = embedded.get(17)
    np.testing.assert_array_equal(retriever.image(row.image), sampler.image(row.image))
    np.testing.assert_array_equal(retriever.image(row.image), embedded.image(row.image))
    assert sampler.describe() == str(embedded.path)
    assert retriever.describe() == f"qdrant:{qmem._target}/mem"
    assert parse_memory_spec(retriever.describe()).collection == "mem"
    assert sampler.content_hash() == embedded.content_hash()
    h = retriever.content_hash()
    assert len(h) == 64 and h == qmem.content_hash()
    with pytest.raises(MemoryStoreError, match="no record refers to image"):
        retriever.image("0" * 64 + ".png")
    # the embedder is checked when the retriever is made
    class Other(ProjEmbedder):
        id = "other"

    with pytest.raises(EmbedderMismatchError, match="other"):
        qmem.retriever(Other())


def test_content_hash_follows_the_records(embedded, tmp_path):
    client = qdrant_client_for(":memory:")
    export_to_qdrant(embedded, client, "a")
    export_to_qdrant(embedded, client, "b")
    a, b = QdrantMemory(client, "a", embedder=INFO), QdrantMemory(client, "b", embedder=INFO)
    assert a.content_hash() == b.content_hash()
    b.add([Record(uid="extra", setting="tpv", image=np.zeros((3, 3, 3), np.uint8))],
          _unit(np.random.default_rng(0), 1))
    assert a.content_hash() != b.content_hash()


def test_images_travel_in_the_payload(embedded, tmp_path):
    """An exported collection decodes its images without the memory folder; queries do not
    fetch the bytes; a collection exported without them is completed by a re-export."""
    client = qdrant_client_for(":memory:")
    assert export_to_qdrant(embedded, client, "bare", images=False) == N
    bare = QdrantMemory(client, "bare", embedder=INFO)
    ref = embedded.get(3).image
    with pytest.raises(MemoryStoreError, match="export"):
        bare.image(ref)
    assert export_to_qdrant(embedded, client, "bare", batch_size=40) == 0  # adds the bytes
    np.testing.assert_array_equal(bare.image(ref), embedded.image(ref))
    pts = client.query_points("bare", query=embedded.embeddings[0].tolist(), limit=3,
                              with_payload=True).points
    assert all("media" in p.payload for p in pts)  # stored...
    assert bare.search(embedded.embeddings[0], 3)[0][0] == embedded.get(0)  # ...not returned
    # a direct add keeps the bytes of an array image; a path reference is read from its file
    mem = QdrantMemory(client, "direct", embedder=INFO)
    img = np.random.default_rng(1).integers(0, 255, (6, 7, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "f.png"), img)
    mem.add([Record(uid="a", setting="tpv", image=img, annotated_image=tmp_path / "f.png")],
            _unit(np.random.default_rng(2), 1))
    rec = mem.get("a")
    np.testing.assert_array_equal(mem.image(rec.image), img)
    np.testing.assert_array_equal(mem.image(rec.annotated_image), img)


def test_a_large_export_is_split_into_bounded_requests(embedded, monkeypatch):
    import select2plan.memory.qdrant as Q

    monkeypatch.setattr(Q, "_MAX_REQUEST_BYTES", 5000)  # ~2 payloads a request
    client = qdrant_client_for(":memory:")
    sizes = []
    real = client.upsert
    monkeypatch.setattr(client, "upsert", lambda *a, **kw: (sizes.append(len(kw["points"].ids)),
                                                            real(*a, **kw))[1])
    assert export_to_qdrant(embedded, client, "c", batch_size=30) == N
    assert sum(sizes) == N and max(sizes) <= 3 and len(sizes) >= N // 3
    assert len(QdrantMemory(client, "c", embedder=INFO)) == N


# ---- open_retriever: one string for a folder or a collection ---------------------------------


@pytest.fixture(scope="module")
def tpv_memory(tpv_memory_dir, tpv_qdrant):
    """The session's memory of a small synthetic TPV dataset (classical embedder, spec
    recorded; 8 records) and its local Qdrant export: (folder, qdrant spec, live frames of
    another seed, so never in the memory)."""
    from select2plan.envs import generate_frames

    with ExperientialMemory.open(tpv_memory_dir) as m:
        assert len(m) == 8 and m.info()["embedder_spec"] == "classical"
    live = list(generate_frames(2, 99, rooms=1, cameras=1))
    return str(tpv_memory_dir), tpv_qdrant, live


def _inp(f):
    from select2plan.planners import TPVInput

    return TPVInput(image=f.image, robot_xy=(f.robot.x, f.robot.y),
                    goal=(f.goal.x, f.goal.y, f.goal.radius), floor_mask=f.floor_mask,
                    room=f.room)


def test_open_retriever_on_a_folder_and_on_qdrant_picks_the_same(tpv_memory):
    folder, spec, live = tpv_memory
    with open_retriever(folder, k=5) as s, open_retriever(spec, k=5) as q:
        assert isinstance(s, Sampler) and isinstance(q, QdrantRetriever)
        assert q.embedder.id == s.embedder.id  # the recorded spec, rebuilt
        assert q.describe() == spec and s.describe() == folder
        rooms = sorted({r.room for r in s.memory.records()})
        for f in live:
            for scenario, ctx in [("all", None), ("A", QueryContext(room=f.room)),
                                  ("D", QueryContext(room=rooms[0])), ("H", None),
                                  ("O", None), ("zero-shot", None)]:
                for lam in (0.0, 0.5, 1.0):
                    a = s.sample(f.image, scenario=scenario, query=ctx, lambda_=lam)
                    b = q.sample(f.image, scenario=scenario, query=ctx, lambda_=lam)
                    assert [x.record for x in b] == [x.record for x in a], (scenario, lam)
            assert len(s.sample(f.image)) == 5
    # closed: the local folder is free again for the next client
    with open_retriever(spec, embedder="classical", k=3, lambda_=0.9) as q:
        assert (q.k, q.lambda_) == (3, 0.9)


def test_planner_examples_through_qdrant_equal_the_stores(tpv_memory):
    from select2plan.planners import TPVPlanner
    from select2plan.vlm import OpenAICompatClient

    folder, spec, live = tpv_memory
    vlm = OpenAICompatClient("m", base_url="http://127.0.0.1:9/v1")  # examples() sends nothing
    with open_retriever(folder, k=4) as s, open_retriever(spec, k=4) as q:
        for scenario in ("all", "A", "H"):
            for f in live:
                inp = _inp(f)
                ex_s, info_s = TPVPlanner(vlm, s, scenario=scenario).examples(inp)
                ex_q, info_q = TPVPlanner(vlm, q, scenario=scenario).examples(inp)
                assert len(ex_s) == (4 if scenario != "H" else 0)
                # The same picks; the MMR scores agree to float32 rounding only, as they are
                # computed on Qdrant's normalised copy of the vectors, not the store's raw ones
                # (with qdrant-client 1.21.0 one 6-decimal score differs in its last digit; with
                # 1.20.1 none did).
                strip = [{k: v for k, v in d.items() if k != "score"} for d in info_s]
                assert [{k: v for k, v in d.items() if k != "score"} for d in info_q] == strip
                np.testing.assert_allclose([d["score"] for d in info_q],
                                           [d["score"] for d in info_s], rtol=0, atol=2e-6)
                assert ex_q == ex_s  # the same annotated images (PNG bytes) and answers


def test_fpv_planner_examples_through_qdrant_equal_the_stores(pair):
    from select2plan.envs.fpv.commands import CommandSet
    from select2plan.planners.fpv import FPVPlanner
    from select2plan.vlm import OpenAICompatClient

    vlm = OpenAICompatClient("m", base_url="http://127.0.0.1:9/v1")
    frame = np.random.default_rng(9).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    got = [FPVPlanner(vlm, CommandSet.default(), r).examples(frame) for r in pair]
    assert got[0] == got[1] and len(got[0]) == 8  # k of the 9 FPV records


def test_open_retriever_refuses_bad_specs(tpv_memory, tmp_path):
    folder, spec, _ = tpv_memory
    qfolder = spec[len("qdrant:"):].rpartition("/")[0]
    for bad, match in [("", "memory"), ("qdrant:", "qdrant:<url or path>/<collection>"),
                       ("qdrant:tpv", "'qdrant:tpv'"), (f"qdrant:{qfolder}/", "collection"),
                       ("s3://bucket/mem", "unknown scheme 's3'"),
                       ("qdrant:grpc://localhost:6334/tpv", "unknown Qdrant scheme 'grpc'"),
                       (str(tmp_path / "nowhere"), "no such memory folder"),
                       (f"qdrant:{tmp_path / 'noq'}/tpv", "no such Qdrant folder")]:
        with pytest.raises(MemorySpecError, match=re.escape(match)) as e:
            open_retriever(bad)
        assert isinstance(e.value, InputError) and isinstance(e.value, ValueError)
        assert repr(bad)[1:-1] in str(e.value)  # names the spec
    assert not (tmp_path / "noq").exists()  # local mode did not create it
    (tmp_path / "plain").mkdir()
    with pytest.raises(MemoryStoreError, match="not an experiential memory"):
        open_retriever(str(tmp_path / "plain"))
    with pytest.raises(MemoryStoreError, match=r"no collection 'other' \(collections there: tpv"):
        open_retriever(f"qdrant:{qfolder}/other")
    with pytest.raises(MemorySpecError, match="candidates_limit"):
        open_retriever(folder, candidates_limit=5)
    from select2plan.embedders import ClassicalEmbedder

    for s in (folder, spec):  # a different embedder than the memory's is refused
        with pytest.raises(EmbedderMismatchError):
            open_retriever(s, embedder=ClassicalEmbedder(grid=2))
        with pytest.raises(InputError, match="unknown embedder"):
            open_retriever(s, embedder="nope")
    # a memory without a recorded embedder spec needs one
    with ExperientialMemory.create(tmp_path / "nospec", INFO) as m:
        m.add([Record(uid="a", setting="tpv", image=np.zeros((3, 3, 3), np.uint8))],
              _unit(np.random.default_rng(0), 1))
        export_to_qdrant(m, tmp_path / "q2", "c")
    for s in (str(tmp_path / "nospec"), f"qdrant:{tmp_path / 'q2'}/c"):
        with pytest.raises(MemorySpecError, match="records no embedder spec"):
            open_retriever(s)
        with open_retriever(s, embedder=ProjEmbedder()) as r:
            assert len(r) == 1
    # the folder is free again after every refusal (nothing left open)
    with open_retriever(spec) as q:
        assert len(q) == 8


def test_open_retriever_on_an_unreachable_server():
    with pytest.raises(MemoryStoreError, match=r"qdrant:http://127.0.0.1:1/tpv: cannot reach"):
        open_retriever("qdrant:http://127.0.0.1:1/tpv")


def test_a_locked_local_folder_is_an_input_error(tpv_memory):
    _, spec, _ = tpv_memory
    with open_retriever(spec):
        with pytest.raises(MemoryStoreError, match="cannot open the local Qdrant folder"):
            open_retriever(spec)


def test_missing_qdrant_client_is_a_missing_dependency(monkeypatch, tmp_path):
    (tmp_path / "q").mkdir()
    monkeypatch.setitem(sys.modules, "qdrant_client", None)  # as if not installed
    with pytest.raises(MissingDependencyError) as e:
        open_retriever(f"qdrant:{tmp_path / 'q'}/tpv")
    err = e.value
    assert isinstance(err, ImportError) and isinstance(err, Select2PlanError)
    assert (err.module, err.extra) == ("qdrant_client", "qdrant")
    assert 'pip install "select2plan[qdrant]"' in str(err) and "memory folder" in str(err)
    with pytest.raises(MissingDependencyError):
        qdrant_client_for(":memory:")
