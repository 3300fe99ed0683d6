"""Shared test helpers: a float64 textbook MMR and data generators."""

from __future__ import annotations

import numpy as np
import pytest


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
