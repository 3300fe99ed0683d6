"""select2plan.mmr and MemoryIndex against the float64 textbook MMR (conftest.reference_mmr)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import select2plan
from conftest import assert_same_mmr, clustered, reference_mmr

LAMBDAS = [0.0, 0.3, 0.5, 1.0]


@st.composite
def memories(draw):
    """Random, clustered, duplicated and sign-mixed memories, with a query and a subset."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(1, 40))
    d = draw(st.integers(1, 12))
    kind = draw(st.sampled_from(["random", "clustered", "duplicates", "negative"]))
    if kind == "random":
        e = rng.standard_normal((n, d)).astype(np.float32)
    elif kind == "clustered":
        e = clustered(rng, n, d, clusters=max(1, n // 8), spread=0.05)
    elif kind == "duplicates":
        base = rng.standard_normal((max(1, n // 4), d)).astype(np.float32)
        e = base[rng.integers(0, len(base), n)]
    else:  # rows and their negatives: similarities near -1
        half = rng.standard_normal(((n + 1) // 2, d)).astype(np.float32)
        e = np.concatenate([half, -half])[:n]
    # Cosine needs non-zero rows.
    zero = np.linalg.norm(e, axis=1) == 0
    e[zero, 0] = 1.0
    q = rng.standard_normal(d).astype(np.float32)
    if not np.any(q):
        q[0] = 1.0
    subset = rng.permutation(n)[: draw(st.integers(0, n))]
    return e, q, subset


@settings(max_examples=150, deadline=None)
@given(memories(), st.sampled_from(LAMBDAS), st.sampled_from(["1", "5", "N", "N+3"]))
def test_mmr_matches_reference(mem, lambda_, k_name):
    e, q, subset = mem
    n = len(e)
    k = {"1": 1, "5": 5, "N": n, "N+3": n + 3}[k_name]
    want = reference_mmr(e, q, k, lambda_)
    assert_same_mmr(select2plan.mmr(e, q, k, lambda_), want)
    assert_same_mmr(select2plan.MemoryIndex(e).mmr(q, k, lambda_), want)
    # Candidate subsets (metadata filters pass them).
    want = reference_mmr(e, q, k, lambda_, candidates=subset)
    assert_same_mmr(select2plan.mmr(e, q, k, lambda_, candidates=subset), want)
    assert_same_mmr(select2plan.MemoryIndex(e).mmr(q, k, lambda_, candidates=subset), want)


@settings(max_examples=60, deadline=None)
@given(memories(), st.sampled_from(LAMBDAS))
def test_dot_metric_matches_reference(mem, lambda_):
    e, q, _ = mem
    want = reference_mmr(e, q, 5, lambda_, metric="dot")
    tol = 1e-5 * max(1.0, float(np.abs(want[1]).max()))
    got = select2plan.mmr(e, q, 5, lambda_, metric="dot")
    assert_same_mmr(got, want, tol=tol, score_tol=10 * tol)
    got = select2plan.MemoryIndex(e, metric="dot").mmr(q, 5, lambda_)
    assert_same_mmr(got, want, tol=tol, score_tol=10 * tol)


@pytest.mark.parametrize("lambda_", [0.1, 0.5, 0.9])
@pytest.mark.parametrize("k", [1, 10, 40])
def test_larger_clustered_memory(rng, lambda_, k):
    """Enough rows for the lazy evaluation, the sketches and the frontier tiers to matter."""
    e = clustered(rng, 12_000, 48, clusters=30, spread=0.4)
    q = e[7] + 0.1 * rng.standard_normal(48).astype(np.float32)
    want = reference_incremental(e, q, k, lambda_)
    for got in (select2plan.mmr(e, q, k, lambda_),
                select2plan.MemoryIndex(e).mmr(q, k, lambda_)):
        assert_same_mmr(got, want)


@st.composite
def episodic_memories(draw):
    """A robot's memory: episodes of consecutive rows drifting by a random walk (near-duplicate
    frames), some rows exact repeats of the previous one (the robot stood still), episodes in a
    few rooms; the query a new frame near a stored one; and a room mask (scenario D)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    d = draw(st.integers(2, 24))
    frames = draw(st.integers(1, 300))
    episodes = draw(st.integers(1, 12))
    rooms = draw(st.integers(1, 4))
    step = draw(st.sampled_from([0.0, 1e-3, 0.01, 0.03, 0.1]))
    room_c = rng.standard_normal((rooms, d))
    ep_room = rng.integers(0, rooms, episodes)
    walk = step * rng.standard_normal((episodes, frames, d))
    still = rng.random((episodes, frames)) < draw(st.sampled_from([0.0, 0.3, 0.9]))
    walk[still] = 0.0
    walk[:, 0] = 0.0
    e = room_c[ep_room][:, None, :] + 0.8 * rng.standard_normal((episodes, 1, d)) + np.cumsum(
        walk, axis=1)
    e = e.reshape(-1, d).astype(np.float32)
    e[np.linalg.norm(e, axis=1) == 0, 0] = 1.0
    room = np.repeat(ep_room, frames)
    anchor = int(rng.integers(0, len(e)))
    q = (e[anchor] + 0.05 * rng.standard_normal(d)).astype(np.float32)
    if not np.any(q):
        q[0] = 1.0
    mask = room != room[anchor]
    return e, q, mask


@settings(max_examples=60, deadline=None)
@given(episodic_memories(), st.sampled_from([0.3, 0.5, 0.7]), st.sampled_from([1, 10, 50]))
def test_episodic_memories_match_reference(mem, lambda_, k):
    """Drifting runs with exact duplicates, whole memory and scenario D's mask: the block
    bounds and sweeps give the textbook greedy's picks."""
    e, q, mask = mem
    want = reference_incremental(e, q, k, lambda_)
    idx32, idx16 = select2plan.MemoryIndex(e), select2plan.MemoryIndex(e, dtype="float16")
    assert_same_mmr(select2plan.mmr(e, q, k, lambda_), want)
    assert_same_mmr(idx32.mmr(q, k, lambda_), want)
    cand = np.flatnonzero(mask)
    if len(cand):
        want = reference_incremental(e, q, k, lambda_, candidates=cand)
        assert_same_mmr(select2plan.mmr(e, q, k, lambda_, candidates=mask), want)
        assert_same_mmr(idx32.mmr(q, k, lambda_, candidates=mask), want)
    # float16: exact for its stored (rounded) rows.
    stored = (e.astype(np.float64) / np.linalg.norm(e.astype(np.float64), axis=1, keepdims=True))
    stored = stored.astype(np.float32).astype(np.float16).astype(np.float32)
    qn = (q.astype(np.float64) / np.linalg.norm(q.astype(np.float64))).astype(np.float32)
    want = reference_incremental(stored, qn, k, lambda_, normalise=False)
    assert_same_mmr(idx16.mmr(q, k, lambda_), want)


def test_episodic_memory_at_scale(rng):
    """Enough rows (40 episodes x 500 frames) for many sweeps and bounded rows per step."""
    d, frames = 48, 500
    room_c = rng.standard_normal((5, d))
    starts = room_c[rng.integers(0, 5, 40)] + 0.8 * rng.standard_normal((40, d))
    e = (starts[:, None, :] + np.cumsum(0.01 * rng.standard_normal((40, frames, d)), axis=1))
    e = e.reshape(-1, d).astype(np.float32)
    e[5::9] = e[4::9][: len(e[5::9])]  # exact duplicates
    q = (e[7000] + 0.05 * rng.standard_normal(d)).astype(np.float32)
    mask = np.repeat(np.arange(40) % 5 != 2, frames)
    stored = (e.astype(np.float64) / np.linalg.norm(e.astype(np.float64), axis=1, keepdims=True))
    stored = stored.astype(np.float32).astype(np.float16).astype(np.float32)
    qn = (q.astype(np.float64) / np.linalg.norm(q.astype(np.float64))).astype(np.float32)
    idx32, idx16 = select2plan.MemoryIndex(e), select2plan.MemoryIndex(e, dtype="float16")
    for lambda_ in (0.3, 0.5):
        for k in (10, 50):
            want = reference_incremental(e, q, k, lambda_)
            assert_same_mmr(select2plan.mmr(e, q, k, lambda_), want)
            assert_same_mmr(idx32.mmr(q, k, lambda_), want)
            want = reference_incremental(e, q, k, lambda_, candidates=np.flatnonzero(mask))
            assert_same_mmr(select2plan.mmr(e, q, k, lambda_, candidates=mask), want)
            assert_same_mmr(idx32.mmr(q, k, lambda_, candidates=mask), want)
            want = reference_incremental(stored, qn, k, lambda_, candidates=np.flatnonzero(mask),
                                         normalise=False)
            assert_same_mmr(idx16.mmr(q, k, lambda_, candidates=mask), want)


def reference_incremental(e, q, k, lambda_, candidates=None, normalise=True):
    """float64 vectorised reference for bigger memories (same output as reference_mmr);
    `candidates`: row indices; `normalise=False`: the dot metric."""
    e = e.astype(np.float64)
    q = q.astype(np.float64)
    if normalise:
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        q = q / np.linalg.norm(q)
    rel = e @ q
    maxsim = np.full(len(e), -np.inf)
    picked = np.ones(len(e), dtype=bool)
    picked[np.arange(len(e)) if candidates is None else np.asarray(candidates)] = False
    picks, scores, table = [], [], []
    for t in range(min(k, int((~picked).sum()))):
        s = lambda_ * rel if t == 0 else lambda_ * rel - (1 - lambda_) * maxsim
        s = np.where(picked, np.nan, s)
        j = int(np.nanargmax(s))
        picks.append(j)
        scores.append(s[j])
        table.append(s)
        picked[j] = True
        maxsim = np.maximum(maxsim, e @ e[j])
    return np.array(picks), np.array(scores), table


def test_float16_index_is_exact_for_its_stored_rows(rng):
    """float16 storage changes the rows, not the algorithm: exact on the rounded rows."""
    e = clustered(rng, 3000, 40, clusters=12, spread=0.3)
    q = rng.standard_normal(40).astype(np.float32)
    stored = (e.astype(np.float64) / np.linalg.norm(e.astype(np.float64), axis=1, keepdims=True))
    stored = stored.astype(np.float32).astype(np.float16).astype(np.float32)
    qn = (q.astype(np.float64) / np.linalg.norm(q.astype(np.float64))).astype(np.float32)
    idx = select2plan.MemoryIndex(e, dtype="float16")
    assert idx.dtype == "float16" and idx.nbytes < select2plan.MemoryIndex(e).nbytes
    for lambda_ in (0.2, 0.5, 1.0):
        want = reference_mmr(stored, qn, 10, lambda_, metric="dot")
        assert_same_mmr(idx.mmr(q, 10, lambda_), want)


def test_float32_index_beyond_float16_range(rng):
    """Dot-metric rows too large for the f32 index's f16 copy are still answered exactly."""
    e = (rng.standard_normal((5000, 16)) * 1e5).astype(np.float32)
    e[::7] /= 1e5  # a mix of representable and non-representable rows
    q = e[3] / 1e5
    for lambda_ in (0.3, 0.5, 0.9):
        want = select2plan.mmr(e, q, 8, lambda_, metric="dot")
        got = select2plan.MemoryIndex(e, metric="dot").mmr(q, 8, lambda_)
        assert np.array_equal(got[0], want[0])
        np.testing.assert_allclose(got[1], want[1], rtol=1e-5)


def test_lambda_one_is_stable_top_k(rng):
    base = rng.standard_normal((7, 16)).astype(np.float32)
    e = np.tile(base, (6, 1))  # every row appears 6 times: exact ties
    q = base[3] + 0.01 * rng.standard_normal(16).astype(np.float32)
    rel = (e / np.linalg.norm(e, axis=1, keepdims=True)) @ (q / np.linalg.norm(q))
    want = np.argsort(-rel.astype(np.float32), kind="stable")[:10]
    got, scores = select2plan.mmr(e, q, 10, 1.0)
    assert list(got[:6]) == [3, 10, 17, 24, 31, 38]  # the duplicates, lowest index first
    assert np.array_equal(got, want)
    assert np.array_equal(select2plan.MemoryIndex(e).search(q, 10)[0], want)
    assert np.all(np.diff(scores) <= 0)


def test_batch_equals_single_queries(rng):
    e = clustered(rng, 5000, 32, clusters=10, spread=0.3)
    qs = rng.standard_normal((9, 32)).astype(np.float32)
    idx = select2plan.MemoryIndex(e)
    b_idx, b_sc = idx.mmr_batch(qs, 7, 0.4)
    assert b_idx.shape == (9, 7) and b_sc.shape == (9, 7)
    for i, q in enumerate(qs):
        s_idx, s_sc = idx.mmr(q, 7, 0.4)
        assert np.array_equal(b_idx[i], s_idx) and np.array_equal(b_sc[i], s_sc)


def test_input_forms_give_the_same_answer(rng):
    e64 = rng.standard_normal((300, 24))
    e32 = e64.astype(np.float32)
    q = e32[5] + 0.1
    want = select2plan.mmr(e32, q, 6)
    same = [
        select2plan.mmr(e64, q, 6),  # float64 is converted to float32
        select2plan.mmr(e32.tolist(), q.tolist(), 6),  # lists
        select2plan.mmr(np.asfortranarray(e32), q, 6),  # non-contiguous
    ]
    for got in same:
        assert np.array_equal(got[0], want[0])
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-6)
    wide = np.zeros((300, 48), dtype=np.float32)
    wide[:, ::2] = e32
    assert np.array_equal(select2plan.mmr(wide[:, ::2], q, 6)[0], want[0])  # strided view


def test_candidates_forms(rng):
    e = rng.standard_normal((50, 8)).astype(np.float32)
    q = e[0]
    mask = np.zeros(50, dtype=bool)
    mask[10:30] = True
    a = select2plan.mmr(e, q, 5, candidates=mask)
    b = select2plan.mmr(e, q, 5, candidates=np.arange(10, 30, dtype=np.int32))
    c = select2plan.mmr(e, q, 5, candidates=list(range(29, 9, -1)))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[0], c[0])
    assert set(a[0].tolist()) <= set(range(10, 30))
    empty = select2plan.mmr(e, q, 5, candidates=[])
    assert len(empty[0]) == 0 and empty[0].dtype == np.int64


def test_concurrent_calls_agree(rng):
    """Calls from many threads (the GIL is released) share the buffer pool safely."""
    from concurrent.futures import ThreadPoolExecutor

    e = clustered(rng, 20_000, 32, clusters=20, spread=0.3)
    qs = rng.standard_normal((16, 32)).astype(np.float32)
    idx = select2plan.MemoryIndex(e)
    want = [select2plan.mmr(e, q, 8)[0] for q in qs]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda q: select2plan.mmr(e, q, 8)[0], qs))
        got_idx = list(pool.map(lambda q: idx.mmr(q, 8)[0], qs))
    for w, g, h in zip(want, got, got_idx, strict=True):
        assert np.array_equal(w, g) and np.array_equal(w, h)


def test_index_properties(rng):
    e = rng.standard_normal((100, 12)).astype(np.float32)
    idx = select2plan.MemoryIndex(e, metric="dot", dtype="float16")
    assert len(idx) == 100 and idx.dim == 12 and idx.metric == "dot" and idx.dtype == "float16"
    assert "rows=100" in repr(idx)


def test_lazy_floor_counts_the_rows_the_first_pick_cannot_rule_out(monkeypatch):
    """benches/mmr_lazy_floor.py's lower bound: the rows it counts as touched after pick 1 are
    exactly those whose score with the first pick reaches some later pick's score (counted
    directly here), and its ideal lazy greedy updates each of them at least once."""
    import importlib.util
    import sys
    from pathlib import Path

    benches = Path(__file__).resolve().parents[1] / "benches"
    monkeypatch.syspath_prepend(str(benches))
    spec = importlib.util.spec_from_file_location("mmr_lazy_floor", benches / "mmr_lazy_floor.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, bench)
    spec.loader.exec_module(bench)
    e, q = bench.MEMORIES["episodes-0.03"](4000, 48, 3)
    lam = 0.5
    for k in (2, 8, 30):
        rows, updates = bench.lazy_floor(e, q, k, lam)
        idx = np.asarray(select2plan.mmr(e, q, k, lam)[0])
        rel, sims = e @ q, e @ e[idx].T
        sc = bench.pick_scores(rel, sims, idx, lam)
        # Keys are exact after the second pass: the rows to count are those whose score with
        # pick 0 reaches the score of some pick from the third on (the first two excluded).
        first = lam * rel - (1 - lam) * sims[:, 0]
        first[idx[:2]] = -np.inf
        want = int(np.sum(first >= np.min(sc[2:]))) if k > 2 else 0
        assert rows == want
        # The ideal greedy's updates, row by row: a row's key is exact when last updated, and
        # it is updated at every step whose pick's score its key reaches, until it is picked.
        when = {int(p): t for t, p in enumerate(idx)}
        exact = lam * rel[:, None] - (1 - lam) * np.maximum.accumulate(sims, axis=1)
        n_updates = 0
        for x in range(len(e)):
            key = exact[x, 0]
            for t in range(2, min(k, when.get(x, k) + 1)):
                if key >= sc[t]:
                    n_updates += 1
                    key = exact[x, t - 1]
        assert updates == n_updates
        assert rows <= updates <= rows * (k - 2)
    # More picks, lower scores to rule out against: never fewer rows.
    assert bench.lazy_floor(e, q, 30, lam)[0] >= bench.lazy_floor(e, q, 8, lam)[0]
