"""The experiential memory: store, filters, sampler, importers, CLI, crash safety."""

from __future__ import annotations

import gc
import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import select2plan
from select2plan.embedders import get_embedder
from select2plan.memory import (
    EmbedderInfo,
    EmbedderMismatchError,
    ExperientialMemory,
    Filter,
    MemorySchemaError,
    MemoryStoreError,
    QueryContext,
    Record,
    RecordError,
    Sampler,
    importers,
    scenario_filter,
)

INFO = EmbedderInfo("test-emb", 8, {"size": 8})


def rec(i: int, **kw) -> Record:
    img = np.full((12, 16, 3), i % 256, np.uint8)
    img[0, 0] = (i // 256) % 256
    base = dict(uid=f"r{i}", setting="tpv", image=img, room=f"room{i % 3}", camera="cam",
                source=("robot", "human", "online")[i % 3], episode=f"ep{i // 4}", step=i % 4,
                labels=[1, 2], keypoints={"labels": [1, 2, 3]}, answer={"labels": [1, 2]})
    base.update(kw)
    return Record(**base)


@pytest.fixture
def mem(tmp_path):
    m = ExperientialMemory.create(tmp_path / "m", INFO)
    rng = np.random.default_rng(0)
    m.add([rec(i) for i in range(24)], rng.standard_normal((24, 8)))
    yield m
    m.close()


def test_store_round_trip(mem, tmp_path):
    assert len(mem) == 24
    r = mem.get(5)
    assert (r.uid, r.room, r.source, r.episode, r.step, r.labels) == ("r5", "room2", "online",
                                                                     "ep1", 1, (1, 2))
    img = mem.image(r.image)
    assert img.shape == (12, 16, 3) and (img[1:] == 5).all() and (img[0, 0] == 0).all()
    assert [x.uid for x in mem.records([3, 1])] == ["r3", "r1"]
    assert [x.row for x in mem.records()] == list(range(24))
    e = mem.embeddings
    assert isinstance(e, np.memmap) and e.shape == (24, 8) and e.dtype == np.float32
    h = mem.content_hash()
    mem.close()
    again = ExperientialMemory.open(tmp_path / "m")
    assert len(again) == 24 and again.content_hash() == h
    np.testing.assert_array_equal(again.embeddings, e)
    info = again.info()
    assert info["records"] == 24 and info["embedder"] == "test-emb" and info["dim"] == 8
    assert info["sources"] == {"robot": 8, "human": 8, "online": 8}
    again.close()


def test_re_adding_a_uid_is_a_no_op(mem):
    before = mem.content_hash()
    rows = mem.add([rec(3), rec(100)], np.ones((2, 8)))
    assert rows == [3, 24] and len(mem) == 25
    assert mem.add([rec(100)], np.zeros((1, 8))) == [24]
    assert len(mem) == 25 and mem.content_hash() != before


def test_identical_images_are_stored_once(tmp_path):
    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        img = np.zeros((5, 5, 3), np.uint8)
        m.add([rec(1, image=img), rec(2, image=img.copy(), annotated_image=img)], np.ones((2, 8)))
        files = list((tmp_path / "m" / "images").glob("*/*"))
        assert len(files) == 1 and m.info()["images"] == 1


def test_filters_and_scenarios(mem):
    rows = list(mem.records())
    room = np.array([r.room for r in rows])
    src = np.array([r.source for r in rows])
    ep = np.array([r.episode for r in rows])
    uid = np.array([r.uid for r in rows])
    q = QueryContext(uid="r5", room="room2", episode="ep1")
    # the paper's A: unrestricted but for the query frame; its episode only with the option
    np.testing.assert_array_equal(scenario_filter("A", q).mask(mem), uid != "r5")
    strict = QueryContext(uid="r5", room="room2", episode="ep1", leave_episode_out=True)
    np.testing.assert_array_equal(scenario_filter("A", strict).mask(mem),
                                  (ep != "ep1") & (uid != "r5"))
    np.testing.assert_array_equal(scenario_filter("D", q).mask(mem), room != "room2")
    np.testing.assert_array_equal(scenario_filter("H", q).mask(mem), (src == "human") &
                                  (uid != "r5"))
    np.testing.assert_array_equal(scenario_filter("O", q).mask(mem), (src == "online") &
                                  (uid != "r5"))
    assert not scenario_filter("zero-shot", q).mask(mem).any()
    np.testing.assert_array_equal(scenario_filter("all", q).mask(mem), uid != "r5")
    f = Filter(rooms=("room0", "nowhere"), exclude_rows=(0,))
    np.testing.assert_array_equal(f.mask(mem), (room == "room0") & (np.arange(24) != 0))
    with pytest.raises(ValueError, match="^scenario: D"):
        scenario_filter("D", QueryContext())
    with pytest.raises(ValueError, match="^scenario:"):
        scenario_filter("B", q)


class FixedEmbedder:
    """A deterministic embedder for the tests: the image's mean colour, tiled."""

    id, dim, preprocessing = "test-emb", 8, {"size": 8}

    def embed(self, images):
        return np.asarray([np.tile(np.asarray(im, np.float32).reshape(-1, 3).mean(0) + 1, 3)[:8]
                           for im in images], np.float32)


def test_sampler_is_exact_mmr_over_the_filtered_memory(mem):
    s = Sampler(mem, FixedEmbedder(), k=5, lambda_=0.4)
    q = QueryContext(uid="r5", room="room2", episode="ep1")
    picks = s.sample(np.full((12, 16, 3), 7, np.uint8), scenario="D", query=q)
    mask = scenario_filter("D", q).mask(mem)
    qv = FixedEmbedder().embed([np.full((12, 16, 3), 7, np.uint8)])[0]
    rows, scores = select2plan.mmr(np.asarray(mem.embeddings), qv, 5, 0.4, candidates=mask)
    assert [p.row for p in picks] == rows.tolist()
    np.testing.assert_allclose([p.score for p in picks], scores, rtol=1e-6)
    assert all(p.record.room != "room2" for p in picks)
    indexed = Sampler(mem, FixedEmbedder(), k=5, lambda_=0.4, index=True)
    assert [p.row for p in indexed.sample(query_vector=qv, scenario="D", query=q)] == \
        rows.tolist()
    assert s.sample(query_vector=qv, scenario="zero-shot") == []
    with pytest.raises(ValueError, match="^k:"):
        Sampler(mem, FixedEmbedder(), k=0)
    with pytest.raises(ValueError, match="^lambda_:"):
        Sampler(mem, FixedEmbedder(), lambda_=1.5)


def test_embedder_mismatch_is_refused(mem):
    class Other(FixedEmbedder):
        id = "another-model"

    with pytest.raises(EmbedderMismatchError, match="another-model"):
        Sampler(mem, Other())

    class OtherDim(FixedEmbedder):
        dim = 9

    with pytest.raises(EmbedderMismatchError, match="dim 9 != 8"):
        mem.check_embedder(OtherDim())

    class OtherPrep(FixedEmbedder):
        preprocessing = {"size": 16}

    with pytest.raises(EmbedderMismatchError, match="preprocessing"):
        mem.check_embedder(OtherPrep())


def store_files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file() and p.name != "lock" and not p.name.endswith(("-wal", "-shm"))}


def test_bad_records_store_nothing(mem, tmp_path):
    mem.close()
    m = ExperientialMemory.open(tmp_path / "m", mode="a")
    before = m.content_hash()
    n_images = len(list((tmp_path / "m" / "images").glob("*/*")))
    bad_file = tmp_path / "broken.png"
    bad_file.write_bytes(b"not an image")
    cases = [
        (rec(200, image=tmp_path / "missing.png"), "missing.png"),
        (rec(201, image=bad_file), "broken.png"),
        (rec(202, labels=[1, 9]), r"labels \[9\] are not in its keypoints"),
        (rec(203, source="robots"), "source"),
        (rec(204, setting="3d"), "setting"),
        (rec(205, image=np.zeros((4, 4), np.float32)), "uint8"),
        (rec(206, answer={"x": float("nan")}), "JSON"),
    ]
    for bad, match in cases:
        with pytest.raises(RecordError, match=match):
            m.add([rec(300), bad], np.ones((2, 8)))  # a good record with it: neither is stored
        assert len(m) == 24
    with pytest.raises(RecordError, match="embeddings: expected shape"):
        m.add([rec(300)], np.ones((1, 7)))
    with pytest.raises(RecordError, match="not finite"):
        m.add([rec(300)], np.full((1, 8), np.nan))
    with pytest.raises(RecordError, match="twice"):
        m.add([rec(300), rec(300)], np.ones((2, 8)))
    assert m.content_hash() == before and "r300" not in m
    assert len(list((tmp_path / "m" / "images").glob("*/*"))) == n_images
    m.close()


def test_opening_errors(tmp_path, mem):
    path = tmp_path / "m"
    with pytest.raises(MemoryStoreError, match="another process is writing"):
        ExperientialMemory.open(path, mode="a")  # the fixture holds the writer lock
    ro = ExperientialMemory.open(path)
    with pytest.raises(MemoryStoreError, match="read-only"):
        ro.add([rec(500)], np.ones((1, 8)))
    ro.close()
    mem.close()
    with pytest.raises(MemoryStoreError, match="is not an experiential memory"):
        ExperientialMemory.open(tmp_path)
    with pytest.raises(MemoryStoreError, match="not an empty folder"):
        ExperientialMemory.create(path, INFO)
    with pytest.raises(EmbedderMismatchError):
        ExperientialMemory.open_or_create(path, EmbedderInfo("x", 8))
    db = sqlite3.connect(path / "memory.sqlite")
    db.execute("UPDATE info SET value = '2' WHERE key = 'schema_version'")
    db.commit()
    db.close()
    before = store_files(path)
    for mode in ("r", "a"):
        with pytest.raises(MemorySchemaError, match=r"memory.sqlite: schema version 2 is newer"):
            ExperientialMemory.open(path, mode=mode)
    assert store_files(path) == before


def test_an_interrupted_append_leaves_the_committed_store(tmp_path, mem):
    """Bytes past the committed count (an append killed before its commit) are ignored by
    readers and dropped by the next writer."""
    h = mem.content_hash()
    mem.close()
    path = tmp_path / "m"
    with open(path / "embeddings.f32", "ab") as f:
        f.write(np.ones(8 * 3, np.float32).tobytes())
    with open(path / "columns.i32", "ab") as f:
        f.write(b"\x07" * 13)
    r = ExperientialMemory.open(path)
    assert len(r) == 24 and r.content_hash() == h
    r.close()
    stale = path / "images" / "ab" / ".abc.png.123.tmp"
    stale.parent.mkdir(exist_ok=True)
    stale.write_bytes(b"half an image")
    w = ExperientialMemory.open(path, mode="a")
    assert (path / "embeddings.f32").stat().st_size == 24 * 8 * 4
    assert not stale.exists()  # the killed writer's temp image is removed
    w.add([rec(99)], np.ones((1, 8)))
    assert len(w) == 25 and w.get(24).uid == "r99"
    np.testing.assert_array_equal(w.embeddings[24], np.ones(8))
    assert w.column("room")[24] == w.codes("room")["room0"]
    w.close()


# ---- importers and the CLI -------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tpv_dataset_dir):
    """The session's dataset: `synth tpv --frames 4 --rooms 2 --cameras 1`, 8 frames."""
    return tpv_dataset_dir


def test_import_tpv_dataset(dataset, tmp_path):
    from select2plan.envs import load_tpv_dataset

    ds = load_tpv_dataset(dataset)
    emb = get_embedder("classical")
    with ExperientialMemory.create(tmp_path / "m", emb) as m:
        rep = importers.build_memory(m, importers.records_from_tpv_dataset(dataset), emb)
        assert (rep.added, rep.skipped, len(m)) == (len(ds), 0, len(ds))
        for stored, src in zip(m.records(), ds, strict=True):
            assert stored.answer["labels"] == list(src.ground_truth)
            assert stored.labels == tuple(src.ground_truth)
            assert stored.room == src.room and stored.source == src.source
            assert stored.annotated_image and stored.annotated_image != stored.image
        np.testing.assert_array_equal(m.image(m.get(0).image), ds.image(0))
        np.testing.assert_allclose(m.embeddings[2], emb.embed([ds.image(2)])[0], atol=1e-6)
        rep = importers.build_memory(m, importers.records_from_tpv_dataset(dataset), emb)
        assert (rep.added, rep.skipped) == (0, len(ds))


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def test_import_video_and_episodes(tmp_path, dataset):
    from select2plan.envs import load_tpv_dataset

    ds = load_tpv_dataset(dataset)
    frames = [ds.image(i % len(ds)) for i in range(30)]
    video = tmp_path / "clip.avi"
    write_video(video, frames, fps=10)
    kp10 = ds[10 % len(ds)].keypoints.to_json()
    (tmp_path / "labels.json").write_text(json.dumps({"frames": {"10": {
        "labels": [1, 2], "explanation": "go", "keypoints": kp10}}}))
    recs = list(importers.records_from_video(video, every=0.5, labels=tmp_path / "labels.json",
                                             room="web"))
    assert [r.step for r in recs] == [0, 5, 10, 15, 20, 25]
    assert recs[2].answer["labels"] == [1, 2] and recs[0].answer is None
    assert recs[2].annotated_image is not None and recs[0].annotated_image is None
    assert "unlabelled" in recs[0].tags and recs[0].source == "online"
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    with pytest.raises(importers.ImportError_, match="bad.mp4"):
        list(importers.records_from_video(bad))
    with pytest.raises(importers.ImportError_, match="nothere.mp4"):
        list(importers.records_from_video(tmp_path / "nothere.mp4"))

    ep = tmp_path / "episodes" / "run1"
    ep.mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(ep / f"{i}.png"), frames[i])
    kp = ds[0].keypoints.to_json() if ds[0].keypoints else None
    (ep / "episode.json").write_text(json.dumps({
        "setting": "tpv", "room": "lab", "source": "robot",
        "steps": [{"frame": f"{i}.png", "labels": [1], "keypoints": kp, "explanation": "e"}
                  for i in range(3)]}))
    recs = list(importers.records_from_episodes(tmp_path / "episodes"))
    assert [r.uid for r in recs] == ["episode:run1/0", "episode:run1/1", "episode:run1/2"]
    emb = get_embedder("classical")
    with ExperientialMemory.create(tmp_path / "m", emb) as m:
        importers.build_memory(m, recs, emb)
        assert len(m) == 3 and m.get(1).answer["labels"] == [1]
        np.testing.assert_array_equal(m.image(m.get(2).image), frames[2])  # PNG bytes kept
    (ep / "1.png").write_bytes(b"garbage")
    with ExperientialMemory.create(tmp_path / "m2", emb) as m:
        with pytest.raises(RecordError, match="1.png"):
            importers.build_memory(m, importers.records_from_episodes(tmp_path / "episodes"),
                                   emb, batch_size=1)
        assert len(m) == 1  # the step before the bad one is kept, nothing half-stored


def test_import_human_traversal(tmp_path, dataset):
    from select2plan.envs import load_tpv_dataset

    ds = load_tpv_dataset(dataset)
    r0 = ds[0]
    frames = [ds.image(0)] * 40
    video = tmp_path / "walk.avi"
    write_video(video, frames, fps=10)
    mask_file = dataset / r0.floor_mask
    kp = r0.keypoints
    # the person walks from the robot's spot through two keypoints of the first rings
    a = np.array([r0.robot.x, r0.robot.y])
    b, c = kp.xy[kp.ring == 1][0], kp.xy[kp.ring == 2][0]
    pts = [a + (b - a) * s for s in np.linspace(0, 1, 10)] + \
          [b + (c - b) * s for s in np.linspace(0, 1, 10)[1:]]
    with open(tmp_path / "track.csv", "w") as f:
        f.write("t,x,y\n")
        for i, p in enumerate(pts):
            f.write(f"{i * 0.2},{p[0]},{p[1]}\n")
    recs = list(importers.records_from_human_traversal(video, tmp_path / "track.csv", mask_file,
                                                       ring_spacing=45, clearance=6, every=1.0))
    assert recs and recs[0].source == "human"
    first = recs[0]
    assert first.labels[:2] == [int(kp.labels[kp.ring == 1][0]), int(kp.labels[kp.ring == 2][0])]
    with pytest.raises(importers.ImportError_, match="track.csv"):
        (tmp_path / "track.csv").write_text("a,b\n1,2\n")
        list(importers.records_from_human_traversal(video, tmp_path / "track.csv", mask_file))


def test_cli_build_info_query(dataset, tmp_path, run_cli):
    out = tmp_path / "mem"
    r = run_cli("memory", "build", "--from-dataset", str(dataset), "--embedder", "classical",
                "--out", str(out))
    assert r.code == 0, r.err
    assert "offline fallback" in r.err
    assert json.loads(r.out)["added"] == 8
    r = run_cli("memory", "build", "--from-dataset", str(dataset), "--embedder", "classical",
                "--out", str(out))
    assert json.loads(r.out) == {"added": 0, "skipped": 8, "records": 8, "memory": str(out)}
    info = json.loads(run_cli("memory", "info", str(out)).out)
    assert info["records"] == 8 and info["dim"] > 0 and "offline-fallback" in info["embedder"]
    frame = next((dataset / "frames").iterdir())
    sheet = tmp_path / "sheet.png"
    r = run_cli("memory", "query", str(out), str(frame), "--k", "4", "--scenario", "D",
                "--room", "synth0-room00", "--sheet", str(sheet))
    assert r.code == 0, r.err
    picks = json.loads(r.out)["picks"]
    assert all(p["room"] != "synth0-room00" for p in picks)
    # the query frame itself is left out (by its image content): 4 picks, or 3 when the frame
    # is one of the other rooms' records
    query = cv2.imread(str(frame))
    with ExperientialMemory.open(out) as m:
        assert not any(np.array_equal(m.image(p["image"]), query) for p in picks)
    assert len(picks) in (3, 4)
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[1] >= 4 * 200
    # bad input exits 3 (a usage error 2) with a message naming the problem
    r = run_cli("memory", "info", str(tmp_path))
    assert r.code == 3 and "is not an experiential memory" in r.err
    r = run_cli("memory", "query", str(out), str(tmp_path / "none.png"))
    assert r.code == 3 and "none.png" in r.err
    r = run_cli("memory", "build", "--out", str(out), "--embedder", "classical")
    assert r.code == 2 and "exactly one of" in r.err


def test_killing_a_build_never_corrupts_the_memory(dataset, tmp_path):
    """kill -9 a `memory build` at random moments: the store always reopens, `info` works,
    and re-running completes it with every record exactly once."""
    from select2plan.envs import load_tpv_dataset

    n = len(load_tpv_dataset(dataset))
    out = tmp_path / "mem"
    cmd = [sys.executable, "-m", "select2plan.cli", "memory", "build", "--from-dataset",
           str(dataset), "--embedder", "classical", "--out", str(out), "--batch-size", "1"]
    rng = np.random.default_rng(7)
    counts = []

    def committed() -> int:
        """Records committed so far, read by a concurrent reader (0 before the memory exists)."""
        if not (out / "memory.sqlite").exists():
            return 0
        with ExperientialMemory.open(out) as m:
            return len(m)

    # Kills are placed by progress, not by wall-clock time, so they land mid-build on a fast
    # machine as on a loaded one: the first at a random moment of start-up / creation, then each
    # after one or two more records were committed (a reader polling while the writer appends).
    for it in range(8):
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            if it == 0:
                time.sleep(float(rng.uniform(0.0, 0.5)))
            else:
                target = min(n - 1, (counts[-1] if counts else 0) + int(rng.integers(1, 3)))
                deadline = time.monotonic() + 120
                while p.poll() is None and committed() < target:
                    assert time.monotonic() < deadline, "the build made no progress in 120 s"
                    time.sleep(0.005)
                time.sleep(float(rng.uniform(0.0, 0.03)))  # somewhere inside the next append
        finally:
            p.kill()
            p.wait(timeout=60)
        if (out / "memory.sqlite").exists():
            with ExperientialMemory.open(out) as m:
                info = m.info()
                counts.append(info["records"])
                uids = [r.uid for r in m.records()]
                assert len(uids) == len(set(uids)) == info["records"] <= n
                assert m.embeddings.shape == (info["records"], info["dim"])
    assert counts and any(c < n for c in counts), f"no kill interrupted the build: {counts}"
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    emb = get_embedder("classical")
    with ExperientialMemory.open(out) as m:
        uids = [r.uid for r in m.records()]
        assert len(uids) == n == len(set(uids))
        ds = load_tpv_dataset(dataset)
        by_uid = {f"tpv-dataset:{dataset.name}/{rec.id}": i for i, rec in enumerate(ds)}
        for row, uid in enumerate(uids):  # every vector belongs to its record
            np.testing.assert_allclose(m.embeddings[row], emb.embed([ds.image(by_uid[uid])])[0],
                                       atol=1e-5)
    assert os.path.exists(out / "lock")


def test_cli_export_qdrant(tmp_path):
    from select2plan.cli import main
    from select2plan.memory import QdrantMemory

    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        m.add([rec(i) for i in range(6)], np.random.default_rng(1).standard_normal((6, 8)))
    args = ["memory", "export-qdrant", str(tmp_path / "m"), "--path", str(tmp_path / "q"),
            "--collection", "c"]
    assert main(args) == 0 and main(args) == 0  # the second run adds nothing
    with QdrantMemory(str(tmp_path / "q"), "c", embedder=INFO, create=False) as q:
        assert len(q) == 6 and q.get("r4").room == "room1"
    assert main(["memory", "export-qdrant", str(tmp_path / "m")]) == 2


# ---- review regressions: crash windows, odd paths, bad input ---------------------------------


def test_add_puts_every_row_of_a_batch_in_its_place(tmp_path):
    rng = np.random.default_rng(3)
    e = rng.standard_normal((10, 8)).astype(np.float32)
    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        m.add([rec(0)], e[0])
        rows = m.add([rec(i) for i in range(10)], e)  # r0 stored already: skipped
        assert rows == list(range(10))
        np.testing.assert_array_equal(m.embeddings, e)
        rooms = {v: k for k, v in m.codes("room").items()}
        assert [rooms[int(c)] for c in m.column("room")] == [f"room{i % 3}" for i in range(10)]


class _CommitThenInterrupt:
    """A connection whose COMMIT succeeds and is then interrupted (Ctrl-C right after it)."""

    def __init__(self, db):
        self.db = db

    def execute(self, sql, *a):
        out = self.db.execute(sql, *a)
        if sql == "COMMIT":
            raise KeyboardInterrupt
        return out

    def __getattr__(self, name):
        return getattr(self.db, name)


def test_an_interrupt_after_the_commit_never_overwrites_committed_rows(tmp_path):
    m = ExperientialMemory.create(tmp_path / "m", INFO)
    m.add([rec(0)], np.full(8, 1.0))
    real = m._db
    m._db = _CommitThenInterrupt(real)
    with pytest.raises(KeyboardInterrupt):
        m.add([rec(1)], np.full(8, 2.0))
    m._db = real
    assert len(m) == 2 and "r1" in m  # it was committed
    assert m.add([rec(2, room="new-room")], np.full(8, 3.0)) == [2]
    np.testing.assert_array_equal(m.embeddings[:, 0], [1.0, 2.0, 3.0])
    assert m.column("room")[2] == m.codes("room")["new-room"]
    m.close()
    with ExperientialMemory.open(tmp_path / "m") as r:
        np.testing.assert_array_equal(r.embeddings[:, 0], [1.0, 2.0, 3.0])
        assert [x.uid for x in r.records()] == ["r0", "r1", "r2"]


def test_a_create_killed_half_way_can_be_created_again(tmp_path):
    p = tmp_path / "m"
    p.mkdir()
    half = sqlite3.connect(p / "memory.sqlite.tmp")
    half.execute("CREATE TABLE info (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    half.commit()
    half.close()
    (p / "embeddings.f32").touch()
    (p / "lock").touch()
    with ExperientialMemory.open_or_create(p, INFO) as m:
        m.add([rec(1)], np.ones(8))
    with ExperientialMemory.open(p) as m:
        assert len(m) == 1
    q = tmp_path / "other"
    q.mkdir()
    (q / "notes.txt").write_text("mine")
    with pytest.raises(MemoryStoreError, match="not an empty folder"):
        ExperientialMemory.create(q, INFO)


@pytest.mark.parametrize("name", ["a#1", "b%41c", "what?", "sp ace"])
def test_memory_folders_with_uri_characters(tmp_path, name):
    with ExperientialMemory.create(tmp_path / name, INFO) as m:
        m.add([rec(1)], np.ones(8))
    with ExperientialMemory.open(tmp_path / name) as m:
        assert len(m) == 1 and m.get(0).uid == "r1"
    assert sorted(x.name for x in tmp_path.iterdir()) == [name]


def test_a_zero_embedding_is_refused(tmp_path):
    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        with pytest.raises(RecordError, match=r"row 1 \(record 'r2'\) is a zero vector"):
            m.add([rec(1), rec(2)], np.array([[1.0] * 8, [0.0] * 8]))
        assert len(m) == 0
        with pytest.raises(RecordError, match=r"records\[0\]: expected a Record"):
            m.add([object()], np.full((1, 8), np.nan))


def test_a_failing_migration_leaves_the_old_version(tmp_path, monkeypatch):
    from select2plan.memory import store

    with ExperientialMemory.create(tmp_path / "m", INFO):
        pass
    db = sqlite3.connect(tmp_path / "m" / "memory.sqlite")
    db.execute("UPDATE info SET value = '0' WHERE key = 'schema_version'")
    db.commit()
    db.close()

    def half_done(conn):
        conn.execute("CREATE TABLE extra (x)")
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(store._MIGRATIONS, 0, half_done)
    with pytest.raises(RuntimeError, match="disk on fire"):
        ExperientialMemory.open(tmp_path / "m", mode="a")
    db = sqlite3.connect(tmp_path / "m" / "memory.sqlite")
    assert db.execute("SELECT value FROM info WHERE key = 'schema_version'").fetchone() == ("0",)
    assert db.execute("SELECT name FROM sqlite_master WHERE name = 'extra'").fetchone() is None
    db.close()


def test_durable_image_writes_sync_their_folder(tmp_path, monkeypatch):
    from select2plan.memory import store

    synced = []
    real = store._fsync_dir
    monkeypatch.setattr(store, "_fsync_dir", lambda p: (synced.append(Path(p)), real(p)))
    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        m.add([rec(1)], np.ones(8))
        img = m.image_path(m.get(0).image)
    assert img.parent in synced and img.parent.parent in synced


def test_read_only_media(tmp_path):
    """A memory on read-only media (no -shm can be created) opens for reading. As root (CI) the
    medium is a tmpfs remounted read-only; otherwise a folder without write permission."""
    import shutil
    import stat

    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        m.add([rec(1), rec(2)], np.ones((2, 8)))
    mnt = tmp_path / "ro"
    mnt.mkdir()
    as_root = os.geteuid() == 0
    if as_root:
        subprocess.run(["mount", "-t", "tmpfs", "tmpfs", str(mnt)], check=True,
                       capture_output=True)
    try:
        shutil.copytree(tmp_path / "m", mnt / "m")
        assert not (mnt / "m" / "memory.sqlite-shm").exists()
        if as_root:
            subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        else:
            os.chmod(mnt / "m", stat.S_IRUSR | stat.S_IXUSR)
        assert not os.access(mnt / "m", os.W_OK)
        with ExperientialMemory.open(mnt / "m") as r:
            assert len(r) == 2 and [x.uid for x in r.records()] == ["r1", "r2"]
            np.testing.assert_array_equal(np.array(r.embeddings), np.ones((2, 8)))
        del r
        gc.collect()  # drop the memory maps before unmounting
    finally:
        if as_root:
            subprocess.run(["umount", "-l", str(mnt)], check=False)
        else:
            os.chmod(mnt / "m", stat.S_IRWXU)


def test_filter_values_given_as_one_string(mem):
    rooms = np.array([r.room for r in mem.records()])
    np.testing.assert_array_equal(Filter(exclude_rooms="room2").mask(mem), rooms != "room2")
    np.testing.assert_array_equal(Filter(rooms="room1").mask(mem), rooms == "room1")
    np.testing.assert_array_equal(Filter(exclude_rows=3).mask(mem), np.arange(24) != 3)
    with pytest.raises(ValueError, match="^filter: sources"):
        Filter(sources=5.0)


def test_filter_masks_for_any_number_of_values(mem):
    # A few values are compared one by one, more go through np.isin: the same masks either way.
    recs = list(mem.records())
    rooms = np.array([r.room for r in recs])
    episodes = np.array([r.episode for r in recs])
    names = [f"ep{i}" for i in range(6)] + ["nowhere"]
    for n in range(len(names) + 1):
        chosen = tuple(names[:n][::-1])
        np.testing.assert_array_equal(Filter(exclude_episodes=chosen).mask(mem),
                                      ~np.isin(episodes, chosen), err_msg=str(chosen))
    for chosen in [("room1",), ("room0", "room2"), ("room2", "nowhere", "room0", "room1")]:
        np.testing.assert_array_equal(Filter(rooms=chosen).mask(mem), np.isin(rooms, chosen))
        np.testing.assert_array_equal(Filter(exclude_rooms=chosen).mask(mem),
                                      ~np.isin(rooms, chosen))


def test_sampler_edge_cases(tmp_path, mem):
    s = Sampler(mem, FixedEmbedder(), k=30, lambda_=0.5)
    qv = np.arange(1, 9, dtype=np.float32)
    picks = s.sample(query_vector=qv)  # k > candidates: every record, in MMR order
    rows, _ = select2plan.mmr(np.asarray(mem.embeddings), qv, 30, 0.5)
    assert [p.row for p in picks] == rows.tolist() and len(picks) == 24
    assert s.sample(query_vector=qv, filter=Filter(rooms=("nowhere",))) == []
    with ExperientialMemory.create(tmp_path / "empty", INFO) as empty:
        assert Sampler(empty, FixedEmbedder(), index=True).sample(query_vector=qv) == []


def test_importers_refuse_malformed_labels_clearly(tmp_path):
    ep = tmp_path / "eps" / "run1"
    ep.mkdir(parents=True)
    cv2.imwrite(str(ep / "0.png"), np.zeros((8, 8, 3), np.uint8))
    for bad in ({"labels": 3}, {"labels": ["a"]}, {"labels": [1], "dangerous": 5}):
        (ep / "episode.json").write_text(json.dumps({"steps": [{"frame": "0.png", **bad}]}))
        with pytest.raises(importers.ImportError_, match=r"episode.json: step 0: "):
            list(importers.records_from_episodes(tmp_path / "eps"))
    (ep / "episode.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(importers.ImportError_, match="episode.json"):
        list(importers.records_from_episodes(tmp_path / "eps"))
    labels = tmp_path / "labels.json"
    for bad in ({"3": [1, 2]}, {"3": {"labels": 4}}):
        labels.write_text(json.dumps({"frames": bad}))
        with pytest.raises(importers.ImportError_, match="labels.json: frame 3"):
            importers._labels_file(labels)
    track = tmp_path / "track.csv"
    track.write_bytes(b"t,x,y\n0,1,\x002\n")
    with pytest.raises(importers.ImportError_, match="track.csv"):
        importers.read_track(track)


def test_labels_along_track_refuses_a_zero_ring_spacing():
    kp = select2plan.concentric_keypoints(np.ones((50, 50), np.uint8), (25, 25), ring_spacing=10)
    track = np.array([[25.0, 25.0], [40.0, 25.0]])
    with pytest.raises(ValueError, match="^ring_spacing"):
        importers.labels_along_track(kp, track, ring_spacing=0)  # used to loop forever


def test_video_labels_off_the_sampling_grid_are_kept(tmp_path):
    frames = [np.full((16, 16, 3), 10 * i, np.uint8) for i in range(12)]
    video = tmp_path / "clip.avi"
    write_video(video, frames, fps=10)
    labels = tmp_path / "labels.json"
    kp = {"center": [8, 14], "labels": [1, 2], "xy": [[4, 4], [11, 6]], "ring": [1, 1],
          "angle": [0, 1]}
    labels.write_text(json.dumps({"frames": {"7": {"labels": [1], "keypoints": kp},
                                             "40": {"labels": [2], "keypoints": kp}}}))
    with pytest.warns(UserWarning, match=r"frames \[40\] were not imported"):
        recs = list(importers.records_from_video(video, every=0.5, labels=labels))
    assert [r.step for r in recs] == [0, 5, 7, 10] and recs[2].labels == [1]


def test_build_counts_a_repeated_uid_as_skipped(tmp_path):
    with ExperientialMemory.create(tmp_path / "m", INFO) as m:
        rep = importers.build_memory(m, [rec(1), rec(2), rec(1)], FixedEmbedder(), batch_size=8)
        assert (rep.added, rep.skipped, len(m)) == (2, 1, 2)


# ---- the error hierarchy and the Retriever seam (folder side) --------------------------------


def test_memory_errors_are_input_errors(mem, tmp_path):
    from select2plan.errors import InputError, Select2PlanError
    from select2plan.memory import MemorySpecError, RecordImportError

    for cls in (MemoryStoreError, MemorySchemaError, EmbedderMismatchError, RecordError,
                RecordImportError, MemorySpecError):
        assert issubclass(cls, InputError) and issubclass(cls, ValueError)
        assert issubclass(cls, Select2PlanError)
    assert importers.ImportError_ is RecordImportError  # the old name still catches
    with pytest.raises(RecordImportError, match="nothere.mp4"):
        list(importers.video_frames(tmp_path / "nothere.mp4"))
    with pytest.raises(InputError, match="^scenario: must be one of"):
        scenario_filter("B")
    with pytest.raises(InputError, match="^filter: sources"):
        Filter(sources=5.0)
    with pytest.raises(InputError, match="^k:"):
        Sampler(mem, FixedEmbedder(), k=2.5)
    with pytest.raises(InputError, match="^ring_spacing"):
        importers.labels_along_track(None, np.zeros((2, 2)), ring_spacing=0.0)


def test_sampler_is_a_retriever(mem, tmp_path):
    from select2plan.memory import Retriever, contact_sheet, open_retriever

    s = Sampler(mem, FixedEmbedder(), k=3)
    assert isinstance(s, Retriever) and len(s) == 24
    assert (s.k, s.lambda_, s.embedder.id) == (3, 0.5, "test-emb")
    assert s.describe() == str(mem.path) and s.content_hash() == mem.content_hash()
    picks = s.sample(query_vector=np.arange(1, 9, dtype=np.float32))
    r = picks[0].record
    np.testing.assert_array_equal(s.image(r.image), mem.image(r.image))
    # a contact sheet takes the retriever (anything with image(ref)) or the memory
    frame = np.zeros((30, 40, 3), np.uint8)
    np.testing.assert_array_equal(contact_sheet(frame, s, picks), contact_sheet(frame, mem, picks))
    mem.close()
    with ExperientialMemory.open(tmp_path / "m") as m:
        spec_less = Sampler(m, FixedEmbedder())
        spec_less.close()  # closes the memory
        with pytest.raises(sqlite3.ProgrammingError):
            m.get(0)
    # a memory that records its embedder spec opens from its folder alone
    emb = get_embedder("classical")
    with ExperientialMemory.create(tmp_path / "c", emb, spec="classical") as m:
        importers.build_memory(m, [rec(i, uid=f"c{i}") for i in range(5)], emb)
    with open_retriever(tmp_path / "c", k=2, lambda_=0.3) as r:
        assert isinstance(r, Sampler) and (r.k, r.lambda_, len(r)) == (2, 0.3, 5)
        assert r.embedder.id == emb.id
        assert [p.row for p in r.sample(np.full((12, 16, 3), 3, np.uint8))] == \
            [p.row for p in Sampler(r.memory, emb, k=2, lambda_=0.3).sample(
                np.full((12, 16, 3), 3, np.uint8))]
