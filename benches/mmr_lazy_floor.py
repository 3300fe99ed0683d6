"""How many rows any exact lazy greedy MMR must bring up to date after its second pick.

After the first two steps (`mmr`'s two passes, or a `MemoryIndex`'s sketch passes) every row has
a key no lower than its exact score with the first pick. At step t (the picks so far 0 .. t-1,
the pick's score s_t), a row whose key is still its score with pick 0 alone and reaches s_t
cannot be ruled out by that key: it needs at least one update (a read of the row, or a bound of
its group) before step t ends. This script counts, from the exact scores (numpy, the picks of
`select2plan.mmr`):

- `rows`: the rows that need at least one update after pick 1 (a lower bound for any exact lazy
  greedy: each of them is touched at least once, however it is bounded);
- `updates`: the updates of the "ideal" lazy greedy that brings each such row to its exact score
  at the first step that needs it (and again whenever its exact score reaches a later step's).

Both grow with k much faster than the picks: on the 1M episodic memories nearly every row is
touched at k = 50, about 3-8 % at k = 10 (benches/README.md, "Where k = 50's work comes from").

    python benches/mmr_lazy_floor.py --n 1000000 --k 10 50 --memory episodes-0.03 episodes-0.01
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import select2plan

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmr_side_by_side import MEMORIES  # noqa: E402


def pick_scores(rel: np.ndarray, sims: np.ndarray, picks: np.ndarray, lam: float) -> np.ndarray:
    """Each pick's score when picked, from these arrays (`sims[:, j]`: every row's similarity
    to pick j), so that the counts compare numbers rounded alike."""
    s = [lam * rel[picks[0]]]
    for t in range(1, len(picks)):
        s.append(lam * rel[picks[t]] - (1 - lam) * sims[picks[t], :t].max())
    return np.asarray(s, dtype=rel.dtype)


def lazy_floor(e: np.ndarray, q: np.ndarray, k: int, lam: float) -> tuple[int, int]:
    """`(rows, updates)` of the module docstring for one call `mmr(e, q, k, lam)`."""
    picks = np.asarray(select2plan.mmr(e, q, k, lam)[0])
    rel = e @ q
    sims = e @ e[picks].T  # n x k
    scores = pick_scores(rel, sims, picks, lam)
    n = len(e)
    maxsim = sims[:, 0].copy()
    key = lam * rel - (1 - lam) * maxsim
    covered = np.ones(n, np.int64)  # picks each key is exact for
    key[picks[0]] = -np.inf
    touched = np.zeros(n, bool)
    updates = 0
    for t in range(1, len(picks)):
        need = (key >= scores[t]) & (covered < t)
        rows = np.nonzero(need)[0]
        updates += len(rows)
        touched[rows] = True
        maxsim[rows] = sims[rows, :t].max(axis=1)
        key[rows] = lam * rel[rows] - (1 - lam) * maxsim[rows]
        covered[rows] = t
        key[picks[t]] = -np.inf
        covered[picks[t]] = np.iinfo(np.int64).max
    return int(touched.sum()), updates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="rows (default 1M)")
    ap.add_argument("--d", type=int, default=768, help="dimension (default 768)")
    ap.add_argument("--k", type=int, nargs="+", default=[10, 50], help="picks (default 10 50)")
    ap.add_argument("--lam", type=float, default=0.5, help="MMR lambda (default 0.5)")
    ap.add_argument("--memory", nargs="+", choices=list(MEMORIES),
                    default=["episodes-0.03", "episodes-0.01"], help="memories (default episodic)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the memories and queries")
    a = ap.parse_args()
    if a.n < 2 or min(a.k) < 2:
        ap.error("--n and every --k must be at least 2")
    print(f"{'memory':>14} {'N':>9} {'k':>4} | {'rows touched after pick 1':>26} | "
          f"{'ideal updates':>14} | s")
    for memory in a.memory:
        e, q = MEMORIES[memory](a.n, a.d, a.seed)
        for k in a.k:
            t0 = time.perf_counter()
            rows, updates = lazy_floor(e, q, k, a.lam)
            share = 100 * rows / a.n
            print(f"{memory:>14} {a.n:>9} {k:>4} | {rows:>17} ({share:5.1f} %) | {updates:>14} | "
                  f"{time.perf_counter() - t0:.0f}")


if __name__ == "__main__":
    main()
