"""The Qdrant backend, in qdrant-client's local mode (no server, no network)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import select2plan
from select2plan.memory.filters import Filter, QueryContext, scenario_filter
from select2plan.memory.qdrant import (
    QdrantMemory,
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
