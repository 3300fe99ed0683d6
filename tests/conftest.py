"""Shared test helpers: a float64 textbook MMR, data generators, the synthetic TPV world built
once per session (frames, a dataset, its memory, the memory's Qdrant export) and the CLI run in
process.

The session fixtures are shared by every module: a test that changes a dataset or a memory
copies it first (``shutil.copytree`` into ``tmp_path``); the frames' arrays are read-only.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pytest

if TYPE_CHECKING:
    from select2plan.envs.tpv.frame import TPVFrame


def reference_mmr(e, q, k, lambda_, candidates=None, metric="cosine"):
    """Textbook greedy MMR in float64: every step recomputes max over the picked set.

    Returns (picks, scores, score_table) where score_table[t] holds every candidate's score at
    step t (NaN for rows already picked or outside the candidates), for near-tie checks.
    """
    e = np.asarray(e, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if metric == "cosine":
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        q = q / np.linalg.norm(q)
    n = len(e)
    cands = np.arange(n) if candidates is None else np.asarray(candidates, dtype=np.int64)
    rel = e @ q
    picks, scores, table = [], [], []
    for _ in range(min(k, len(cands))):
        s = np.full(n, np.nan)
        for i in cands:
            if i in picks:
                continue
            red = max((float(e[i] @ e[j]) for j in picks), default=0.0)
            s[i] = lambda_ * rel[i] - (1.0 - lambda_) * red
        best = np.nanmax(s)
        i = int(np.flatnonzero(s == best)[0])  # ties to the lowest index
        picks.append(i)
        scores.append(best)
        table.append(s)
    return np.array(picks, dtype=np.int64), np.array(scores), table


def assert_same_mmr(got, want, *, tol=1e-5, score_tol=1e-4):
    """Same picks as the reference, except where the reference itself has a near-tie.

    At the first step where the picks differ, the reference must score our pick within `tol`
    of its own pick (a near-tie); after that the sequences may legitimately diverge.
    """
    idx, sc = got
    r_idx, r_sc, table = want
    assert idx.dtype == np.int64 and sc.dtype == np.float32
    assert len(idx) == len(r_idx), (idx, r_idx)
    for t, (a, b) in enumerate(zip(idx, r_idx, strict=True)):
        if a != b:
            ours = table[t][a]
            assert not np.isnan(ours), f"step {t}: picked {a}, which is not a valid candidate"
            assert abs(ours - r_sc[t]) < tol, (
                f"step {t}: picked {a} (ref score {ours:.8f}) over {b} ({r_sc[t]:.8f})")
            return
        assert abs(sc[t] - r_sc[t]) < score_tol, (t, sc[t], r_sc[t])


def clustered(rng, n, d, clusters, spread):
    """Rows around `clusters` random centres (not normalised)."""
    centres = rng.standard_normal((clusters, d))
    return (centres[rng.integers(0, clusters, n)] + spread * rng.standard_normal((n, d))).astype(
        np.float32)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ---- the synthetic TPV world, built once per session ---------------------------------------------

#: `select2plan synth tpv --frames 4 --rooms 2 --cameras 1` (seed 0): 8 frames, room-major
SYNTH_SEED, SYNTH_ROOMS, SYNTH_FRAMES = 0, 2, 4
SYNTH_N = SYNTH_ROOMS * SYNTH_FRAMES
SYNTH_ARGS = ["--frames", str(SYNTH_FRAMES), "--rooms", str(SYNTH_ROOMS), "--cameras", "1",
              "--seed", str(SYNTH_SEED)]


def _read_only(value: object) -> None:
    """Make the numpy arrays of a (frozen) dataclass and of its dataclass fields read-only."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            _read_only(getattr(value, f.name))


@pytest.fixture(scope="session")
def synthetic_frames() -> tuple[TPVFrame, ...]:
    """The frames of :func:`tpv_dataset_dir`: seed 0, 2 rooms x 1 camera x 4 frames, room-major
    (``[:4]`` room 0, ``[4:]`` room 1). A frame depends only on (seed, room, camera, index), so
    ``[:n]`` equals ``generate_frames(n, 0, rooms=1)``. Read-only: copy an array to change it."""
    from select2plan.envs import generate_frames

    frames = tuple(generate_frames(SYNTH_FRAMES, SYNTH_SEED, rooms=SYNTH_ROOMS, cameras=1))
    for f in frames:
        _read_only(f)
    return frames


def folder_digest(folder: Path) -> str:
    """A digest of every file under a folder (names and bytes), to prove it unchanged. SQLite's
    side files that a reader leaves (``-shm``, an empty ``-wal``) are no change; a ``-wal``
    holding pages is one."""
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*")):
        if not f.is_file() or f.name.endswith("-shm") or (
                f.name.endswith("-wal") and f.stat().st_size == 0):
            continue
        h.update(str(f.relative_to(folder)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def tpv_dataset_dir(tmp_path_factory) -> Path:
    """A TPV dataset written once by `select2plan synth tpv` (:data:`SYNTH_ARGS`, 8 frames).
    Shared: copy it before changing it; the session checks at its end that nothing did."""
    from select2plan.cli import main

    out = tmp_path_factory.mktemp("session-tpv") / "tpv"
    assert main(["synth", "tpv", *SYNTH_ARGS, "--out", str(out)]) == 0
    digest = folder_digest(out)
    yield out
    assert folder_digest(out) == digest, f"a test changed the shared dataset {out}"


@pytest.fixture(scope="session")
def tpv_memory_dir(tpv_dataset_dir, tmp_path_factory) -> Path:
    """The memory `select2plan memory build` makes of :func:`tpv_dataset_dir` (the classical
    embedder, its spec recorded; 8 records). Shared: copy it before adding to it."""
    from select2plan.cli import main

    out = tmp_path_factory.mktemp("session-mem") / "mem"
    assert main(["memory", "build", "--from-dataset", str(tpv_dataset_dir), "--embedder",
                 "classical", "--out", str(out)]) == 0
    digest = folder_digest(out)
    yield out
    assert folder_digest(out) == digest, f"a test changed the shared memory {out}"


@pytest.fixture(scope="session")
def tpv_qdrant(tpv_memory_dir, tmp_path_factory) -> str:
    """:func:`tpv_memory_dir` exported to a local Qdrant folder, as a ``--memory`` location
    (``qdrant:<folder>/tpv``). Open it only inside a ``with``: local mode locks the folder."""
    from select2plan.cli import main

    folder = tmp_path_factory.mktemp("session-qdrant") / "qd"
    assert main(["memory", "export-qdrant", str(tpv_memory_dir), "--path", str(folder),
                 "--collection", "tpv"]) == 0
    return f"qdrant:{folder}/tpv"


# ---- loopback VLMs (tests/stubs.py) --------------------------------------------------------------


@pytest.fixture
def vlm_stub():
    """Make :class:`stubs.VLMStub` servers (``vlm_stub(malformed=0, status=200)``); all are
    closed after the test."""
    from stubs import VLMStub

    made: list[VLMStub] = []

    def make(malformed: int = 0, status: int = 200) -> VLMStub:
        made.append(VLMStub(malformed, status))
        return made[-1]

    yield make
    for s in made:
        s.close()


# ---- the CLI in process --------------------------------------------------------------------------


class CLIResult(NamedTuple):
    """What a `select2plan` run gave: its exit code, stdout and stderr."""

    code: int
    out: str
    err: str


@pytest.fixture
def run_cli(capsys) -> Callable[..., CLIResult]:
    """``select2plan *args`` in this process, as a shell would see it: the exit code (argparse's
    SystemExit included), stdout and stderr. ``stdin`` is sys.stdin (monkeypatch it)."""
    from select2plan.cli import main

    def run(*args: str) -> CLIResult:
        capsys.readouterr()  # drop what came before
        try:
            code = main([str(a) for a in args])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        out, err = capsys.readouterr()
        return CLIResult(code, out, err)

    return run


def corridor_scene():  # -> select2plan.envs.tpv.TPVScene (imported lazily)
    """A 6 m x 4 m room with a long box across it; the only way round is along the top (the
    goal-behind-an-obstacle case of the ground-truth and closed-loop tests)."""
    from select2plan.envs import tpv as ts

    wall = ts.Cuboid((3.0, 1.3), (0.3, 2.6), 0.0, 1.0, 0.0, (100, 100, 100))
    obs = ts.Obstacle("box", wall.footprint(), 1.0, (wall,))
    cam = ts.PinholeCamera.look_at([3.0, -0.6, 4.0], [3.0, 2.2, 0.0], hfov_deg=85, width=640,
                                   height=480)
    room = np.array([[0, 0], [6, 0], [6, 4], [0, 4]], dtype=float)
    return ts.TPVScene(room, [obs], cam, room="corridor", camera_id="corridor-cam")
