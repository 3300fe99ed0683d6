"""Incremental greedy MMR in numpy: the baseline the native core is measured against.

This is the usual vectorised algorithm (one ``E @ e_j`` pass per pick, a running max of the
similarities), as fast as numpy gets for exact MMR. It is used by ``select2plan demo`` and the
benchmarks; the library itself always uses :func:`select2plan.mmr`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def mmr_numpy(
    embeddings: npt.NDArray[np.float32],
    query: npt.NDArray[np.float32],
    k: int,
    lambda_: float = 0.5,
    *,
    normalised: bool = False,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """Cosine MMR with the same definition and tie rule as :func:`select2plan.mmr`.

    With ``normalised=True`` the rows are taken as unit vectors (no norm pass).
    """
    e = embeddings
    q = query / np.linalg.norm(query)
    if normalised:
        inv = None
        rel = e @ q
    else:
        inv = 1.0 / np.linalg.norm(e, axis=1)
        rel = (e @ q) * inv
    n = e.shape[0]
    k = min(k, n)
    maxsim = np.full(n, -np.inf, dtype=np.float32)
    chosen = np.zeros(n, dtype=bool)
    picks = np.empty(k, dtype=np.int64)
    scores = np.empty(k, dtype=np.float32)
    for t in range(k):
        if t == 0:
            s = lambda_ * rel
        else:
            s = lambda_ * rel - (1.0 - lambda_) * maxsim
        s = np.where(chosen, -np.inf, s)
        j = int(np.argmax(s))  # first maximum: ties to the lowest index
        picks[t], scores[t] = j, s[j]
        chosen[j] = True
        if t + 1 < k:
            sim = e @ e[j]
            sim = sim * inv * inv[j] if inv is not None else sim
            np.maximum(maxsim, sim, out=maxsim)
    return picks, scores
