"""Exact MMR contenders side by side, in one process, on the same memories.

Memories (`--memory`, default all): `clustered` (unit vectors around random centres),
`episodes-0.03` and `episodes-0.01` (a robot's memory: episodes of slowly drifting consecutive
frames, `episodic_unit_vectors`, random-walk step 0.03 / 0.01) and `retrieval-demo` (the memory
of `select2plan retrieval-demo`, `select2plan.cli._retrieval_demo.synthetic_memory`).

Every time is also printed in "passes": time / time of one `embeddings @ query` (numpy matvec,
the memory-bandwidth floor: reading the memory once). Contenders run interleaved, best of R.

    python benches/mmr_side_by_side.py                      # the full grid (tens of minutes)
    python benches/mmr_side_by_side.py --quick              # a small grid (a minute)
    python benches/mmr_side_by_side.py --n 1000000 --d 768 --k 10 --lam 0.5
    python benches/mmr_side_by_side.py --n 1000000 --k 10 50 --lam 0.5 --memory episodes-0.01

LangChain's `maximal_marginal_relevance` is a contender (up to N = 10k, as it is O(k * N * |C|)):
it needs `pip install "select2plan[bench]"`, or pass --no-langchain to leave it out.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import select2plan
from select2plan._deps import require
from select2plan._mmr_numpy import mmr_numpy
from select2plan.errors import MissingDependencyError

#: LangChain's MMR, ``(query, embeddings list, lambda_mult=, k=) -> indices``.
LangChainMMR = Callable[..., list[int]]


def langchain_mmr() -> LangChainMMR:
    """LangChain's ``maximal_marginal_relevance``; exits with one line when it is missing."""
    try:
        utils = require("langchain_core.vectorstores.utils", "the LangChain contender")
    except MissingDependencyError as e:
        sys.exit(f"{Path(__file__).name}: {e} (or pass --no-langchain to leave it out)")
    return utils.maximal_marginal_relevance


def clustered_unit_vectors(n: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`n` unit rows around n/1000 (at least 16) random centres, within-cluster cosine ~0.7, and
    a query near one of the rows (a new frame close to a stored one)."""
    rng = np.random.default_rng(seed)
    clusters = max(16, n // 1000)
    centres = rng.standard_normal((clusters, d), dtype=np.float32)
    e = np.empty((n, d), dtype=np.float32)
    step = 65536
    for s in range(0, n, step):
        m = min(step, n - s)
        block = centres[rng.integers(0, clusters, m)]
        block += 0.65 * rng.standard_normal((m, d), dtype=np.float32)
        block /= np.linalg.norm(block, axis=1, keepdims=True)
        e[s:s + m] = block
    q = e[n // 3] + (0.5 / np.sqrt(d)) * rng.standard_normal(d, dtype=np.float32)
    return e, (q / np.linalg.norm(q)).astype(np.float32)


def episodic_unit_vectors(n: int, d: int, *, step: float = 0.01, frames_per_episode: int = 500,
                          rooms: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A memory shaped like a robot's: episodes of consecutive, slowly drifting video frames.

    Recipe (the one of `select2plan retrieval-demo`, with these parameters): `rooms` random
    centres `R ~ N(0, I_d)`; each episode (`frames_per_episode` consecutive rows, the last one
    may be shorter) is assigned a random room and starts at `R + 0.8 * N(0, I_d)` (episodes of one
    room: cosine ~0.6); frame t of an episode is its start plus a random walk of t steps, each
    `step * N(0, I_d)` (step 0.01: neighbouring frames at cosine ~0.99995, an episode drifts
    ~0.17 rad end to end; step 0.03: ~0.5 rad); rows are normalised. Stored episode by episode,
    as a memory records them. The query is a new frame near row n/3 (as for the clustered data).
    Generated in blocks of whole episodes (no n x d temporaries).
    """
    rng = np.random.default_rng(seed)
    episodes = -(-n // frames_per_episode)
    room_c = rng.standard_normal((rooms, d), dtype=np.float32)
    ep_room = rng.integers(0, rooms, episodes)
    e = np.empty((n, d), dtype=np.float32)
    block = max(1, 65536 // frames_per_episode)
    for first in range(0, episodes, block):
        eps = np.arange(first, min(episodes, first + block))
        start = room_c[ep_room[eps]] + 0.8 * rng.standard_normal((len(eps), d), dtype=np.float32)
        walk = step * rng.standard_normal((len(eps), frames_per_episode, d), dtype=np.float32)
        walk[:, 0] = 0.0
        np.cumsum(walk, axis=1, out=walk)
        walk += start[:, None, :]
        walk /= np.linalg.norm(walk, axis=2, keepdims=True)
        lo = first * frames_per_episode
        hi = min(n, lo + len(eps) * frames_per_episode)
        e[lo:hi] = walk.reshape(-1, d)[: hi - lo]
    q = e[n // 3] + (0.5 / np.sqrt(d)) * rng.standard_normal(d, dtype=np.float32)
    return e, (q / np.linalg.norm(q)).astype(np.float32)


def retrieval_demo_memory(n: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The memory and query of `select2plan retrieval-demo` (8 rooms, episodes of 100 frames,
    walk step 0.05; the query a new frame near a random row)."""
    from select2plan.cli._retrieval_demo import synthetic_memory

    e = synthetic_memory(n, d, seed=seed).embeddings
    rng = np.random.default_rng(seed + 1)
    anchor = int(rng.integers(0, n))
    q = e[anchor] + np.float32(0.3 / np.sqrt(d)) * rng.standard_normal(d).astype(np.float32)
    return e, (q / np.linalg.norm(q)).astype(np.float32)


#: The memories the bench knows, by name: (n, d, seed) -> (embeddings, query).
MEMORIES: dict[str, Callable[[int, int, int], tuple[np.ndarray, np.ndarray]]] = {
    "clustered": clustered_unit_vectors,
    "episodes-0.03": lambda n, d, seed: episodic_unit_vectors(n, d, step=0.03, seed=seed),
    "episodes-0.01": lambda n, d, seed: episodic_unit_vectors(n, d, step=0.01, seed=seed),
    "retrieval-demo": retrieval_demo_memory,
}


def best_of(fns: dict, repeat: int) -> dict[str, float]:
    """Runs the contenders round-robin `repeat` times; best time of each."""
    best = {name: float("inf") for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def contenders(e, q, k, lam, idx32, idx16, e_list, lc_mmr: LangChainMMR | None,
               with_numpy: bool = True) -> dict:
    """The functions to time for one (memory, k, lambda) point."""
    fns = {
        "floor": lambda: e @ q,
        "s2p_mmr": lambda: select2plan.mmr(e, q, k, lam),
        "idx_f16": lambda: idx16.mmr(q, k, lam),
    }
    if with_numpy:
        fns["numpy"] = lambda: mmr_numpy(e, q, k, lam, normalised=False)
    if idx32 is not None:
        fns["idx_f32"] = lambda: idx32.mmr(q, k, lam)
    if e_list is not None and lc_mmr is not None:
        fns["langchain"] = lambda: lc_mmr(q, e_list, lambda_mult=lam, k=k)
    return fns


def run_grid(memories, ns, ds, ks, lams, repeat_small: int, repeat_large: int, out_rows: list,
             skip_f32_index_above: int, lc_mmr: LangChainMMR | None, with_numpy: bool = True,
             seed: int = 0):
    print(f"{'memory':>14} {'N':>8} {'d':>5} {'k':>3} {'lam':>4} | {'floor ms':>8} | passes: "
          f"{'numpy':>7} {'langch':>7} {'s2p.mmr':>7} {'idx f32':>7} {'idx f16':>7} | "
          f"speed-up vs numpy: {'mmr':>6} {'f32':>6} {'f16':>6} {'vs LC':>7}", flush=True)
    for memory, d, n in ((m, d, n) for m in memories for d in ds for n in ns):
        e, q = MEMORIES[memory](n, d, seed)
        idx32 = select2plan.MemoryIndex(e) if n <= skip_f32_index_above else None
        idx16 = select2plan.MemoryIndex(e, dtype="float16")
        e_list = list(e) if (lc_mmr is not None and n <= 10_000) else None
        repeat = repeat_small if n <= 100_000 else repeat_large
        for k in ks:
            for lam in lams:
                fns = contenders(e, q, k, lam, idx32, idx16, e_list, lc_mmr, with_numpy)
                t = best_of(fns, repeat)
                # Same answer check (exactness is tested in tests/; this guards the bench).
                ref = select2plan.mmr(e, q, k, lam)[0]
                agree_np = not with_numpy or bool(
                    np.array_equal(mmr_numpy(e, q, k, lam)[0], ref))
                agree_32 = idx32 is None or bool(np.array_equal(idx32.mmr(q, k, lam)[0], ref))
                row = {"memory": memory, "n": n, "d": d, "k": k, "lambda": lam, "times_s": t,
                       "passes": {c: t[c] / t["floor"] for c in t},
                       "agree_numpy": agree_np, "agree_index_f32": agree_32}
                out_rows.append(row)
                p = row["passes"]

                def fmt(c, p=p):
                    return f"{p[c]:7.2f}" if c in p else f"{'-':>7}"

                lc = (f"{t['langchain'] / t['s2p_mmr']:6.0f}x" if "langchain" in t
                      else f"{'-':>7}")

                def speed_up(c, t=t):
                    return (f"{t['numpy'] / t[c]:6.1f}" if c in t and "numpy" in t
                            else f"{'-':>6}")
                print(f"{memory:>14} {n:>8} {d:>5} {k:>3} {lam:>4} | "
                      f"{t['floor'] * 1e3:8.2f} | passes: "
                      f"{fmt('numpy')} {fmt('langchain')} {fmt('s2p_mmr')} {fmt('idx_f32')} "
                      f"{fmt('idx_f16')} | speed-up vs numpy: "
                      f"{speed_up('s2p_mmr')} {speed_up('idx_f32')} "
                      f"{speed_up('idx_f16')} {lc}"
                      + ("" if agree_np and agree_32 else "  (picks differ: near-tie)"),
                      flush=True)
        e = q = idx32 = idx16 = e_list = None
        gc.collect()


def reset_peak_rss() -> None:
    """Resets this process's RSS high-water mark (Linux: clear_refs 5)."""
    Path("/proc/self/clear_refs").write_text("5")


def peak_rss_kib() -> int:
    """This process's RSS high-water mark (VmHWM), KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc/self/status")


def peak_memory_check(n: int, d: int) -> dict:
    """In a fresh process: the RSS high-water mark added by one `mmr` call on an n x d memory."""
    code = textwrap.dedent(f"""
        import json, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from mmr_side_by_side import clustered_unit_vectors, peak_rss_kib, reset_peak_rss
        import select2plan
        e, q = clustered_unit_vectors({n}, {d})
        select2plan.mmr(e[:100], q, 2)
        reset_peak_rss()
        before = peak_rss_kib()
        select2plan.mmr(e, q, 10, 0.5)
        after = peak_rss_kib()
        print(json.dumps({{"array_mib": e.nbytes / 2**20,
                          "peak_added_mib": (after - before) / 1024}}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="N up to 100k, d = 768, k = 10")
    ap.add_argument("--n", type=int, nargs="*", help="memory sizes")
    ap.add_argument("--d", type=int, nargs="*", help="dimensions")
    ap.add_argument("--k", type=int, nargs="*", help="picks")
    ap.add_argument("--lam", type=float, nargs="*", help="lambdas")
    ap.add_argument("--memory", nargs="*", choices=list(MEMORIES), default=list(MEMORIES),
                    help="memories to run (default: all)")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the memories and queries (0: the one of every figure in "
                         "benches/README.md unless it says otherwise)")
    ap.add_argument("--repeat", type=int, default=5, help="repeats for N <= 100k")
    ap.add_argument("--repeat-large", type=int, default=3, help="repeats for N > 100k")
    ap.add_argument("--json", type=Path, help="write every measurement to this file")
    ap.add_argument("--no-memory-check", action="store_true")
    ap.add_argument("--no-langchain", action="store_true",
                    help="leave out the LangChain contender (no bench extra needed)")
    ap.add_argument("--no-numpy", action="store_true",
                    help="leave out the numpy incremental contender and its agreement check "
                         "(at 1M it takes most of the run's time)")
    a = ap.parse_args()
    lc_mmr = None if a.no_langchain else langchain_mmr()
    if a.quick:
        ns, ds, ks, lams = [1_000, 10_000, 100_000], [768], [10], [0.5]
    else:
        ns, ds, ks, lams = [1_000, 10_000, 100_000, 1_000_000], [768, 1024], [5, 10, 50], [
            0.1, 0.5, 0.9]
    ns, ds, ks, lams = a.n or ns, a.d or ds, a.k or ks, a.lam or lams
    threads = os.environ.get("RAYON_NUM_THREADS", str(os.cpu_count()))
    print(f"select2plan {select2plan.__version__}, numpy {np.__version__}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores "
          f"(rayon threads {threads}), seed {a.seed}, langchain-core "
          f"{'yes' if lc_mmr is not None else 'left out (--no-langchain)'}")
    rows: list = []
    run_grid(a.memory, ns, ds, ks, lams, a.repeat, a.repeat_large, rows,
             skip_f32_index_above=1_000_000, lc_mmr=lc_mmr, with_numpy=not a.no_numpy,
             seed=a.seed)
    result = {"rows": rows}
    if not a.no_memory_check:
        n = max(ns)
        result["peak_memory"] = peak_memory_check(n, 768)
        pm = result["peak_memory"]
        print(f"\npeak memory added by one mmr call, N = {n}, d = 768: "
              f"{pm['peak_added_mib']:.1f} MiB = "
              f"{100 * pm['peak_added_mib'] / pm['array_mib']:.2f}% of the {pm['array_mib']:.0f} "
              "MiB memory")
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
