"""`select2plan retrieval-demo`: why the sampler uses MMR, and how fast it is.

A synthetic experiential memory stands in for embedded camera frames: rooms, episodes in each
room, and frames along each episode that drift slowly, as consecutive video frames do. Plain
top-k retrieval returns near-duplicate frames of one episode; MMR returns diverse, still
relevant experiences, which is what in-context examples need. No VLM and no images are involved:
this demo exercises the retrieval engine only. Its prose (tables, timings) goes to stderr; the
command prints the result JSON on stdout.
"""

from __future__ import annotations

import html
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

import select2plan
from select2plan._mmr_numpy import mmr_numpy


@dataclass(frozen=True)
class SyntheticMemory:
    """Embeddings with the room / episode / frame each row came from."""

    embeddings: npt.NDArray[np.float32]
    room: npt.NDArray[np.int32]
    episode: npt.NDArray[np.int32]
    frame: npt.NDArray[np.int32]


def synthetic_memory(
    n: int, dim: int, *, rooms: int = 8, frames_per_episode: int = 100, seed: int = 0
) -> SyntheticMemory:
    """Unit vectors: room centre + episode offset + a slow random walk along each episode."""
    rng = np.random.default_rng(seed)
    episodes = max(1, n // frames_per_episode)
    room_c = rng.standard_normal((rooms, dim)).astype(np.float32)
    ep_room = rng.integers(0, rooms, episodes).astype(np.int32)
    ep_c = room_c[ep_room] + 0.8 * rng.standard_normal((episodes, dim)).astype(np.float32)
    ep = np.minimum(np.arange(n) // frames_per_episode, episodes - 1).astype(np.int32)
    frame = (np.arange(n) - ep * frames_per_episode).astype(np.int32)
    steps = 0.05 * rng.standard_normal((n, dim)).astype(np.float32)
    # The walk restarts at each episode: cumulative sum within episodes.
    walk = np.cumsum(steps, axis=0)
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    walk -= np.repeat(walk[starts] - steps[starts], np.diff(np.r_[starts, n]), axis=0)
    e = ep_c[ep] + walk
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    return SyntheticMemory(e.astype(np.float32), ep_room[ep], ep, frame)


def _say(text: str = "") -> None:
    """Prose on stderr (stdout carries the command's JSON)."""
    print(text, file=sys.stderr, flush=True)


def _best_time(fn: Callable[[], object], repeat: int) -> float:
    """The best wall time of ``repeat`` calls (a timing for the demo's table, not a test)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def _svg(mem: SyntheticMemory, query, topk, picks, path: Path) -> None:
    """A 2-D PCA picture of the memory with the query, the top-k and the MMR picks."""
    e = mem.embeddings
    rng = np.random.default_rng(1)
    shown = rng.choice(len(e), size=min(3000, len(e)), replace=False)
    sample = np.concatenate([e[shown], e[topk], e[picks], query[None]])
    centred = sample - sample.mean(axis=0)
    _, _, vt = np.linalg.svd(centred[: len(shown)], full_matrices=False)
    xy = centred @ vt[:2].T
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    w, h, pad = 720, 540, 40
    px = pad + (xy - lo) / np.maximum(hi - lo, 1e-9) * np.array([w - 2 * pad, h - 2 * pad])
    palette = ["#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948", "#b07aa1",
               "#9c755f"]
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h + 60}" '
           'font-family="sans-serif" font-size="13">',
           f'<rect width="{w}" height="{h + 60}" fill="white"/>']
    for i, (x, y) in zip(shown, px[: len(shown)], strict=True):
        c = palette[int(mem.room[i]) % len(palette)]
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="1.6" fill="{c}" opacity="0.35"/>')
    base = len(shown)
    for x, y in px[base: base + len(topk)]:
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="7" fill="none" stroke="black" '
                   'stroke-width="2"/>')
    for x, y in px[base + len(topk): base + len(topk) + len(picks)]:
        out.append(f'<rect x="{x - 6:.1f}" y="{y - 6:.1f}" width="12" height="12" fill="none" '
                   'stroke="#d62728" stroke-width="2.5"/>')
    qx, qy = px[-1]
    out.append(f'<text x="{qx:.1f}" y="{qy + 6:.1f}" text-anchor="middle" font-size="22">★</text>')
    out.append(f'<text x="20" y="{h + 22}">★ query frame   ○ plain top-k ({len(topk)}, '
               'near-duplicates)   <tspan fill="#d62728">□ MMR picks '
               f'({len(picks)})</tspan></text>')
    out.append(f'<text x="20" y="{h + 44}" fill="#555">dots: memory frames coloured by room; '
               'axes: the first two principal components of the embeddings</text>')
    out.append("</svg>")
    path.write_text("\n".join(out))


def run(out: Path, *, n: int, dim: int, k: int, lambda_: float, seed: int) -> dict:
    """Builds the memory, retrieves, times the contenders, writes the picture and a JSON."""
    out.mkdir(parents=True, exist_ok=True)
    _say("select2plan retrieval-demo: retrieval over a synthetic memory (no VLM, no images): "
         "plain top-k vs exact MMR, the sampler of Select2Plan.")
    mem = synthetic_memory(n, dim, seed=seed)
    e = mem.embeddings
    rng = np.random.default_rng(seed + 1)
    anchor = int(rng.integers(0, n))
    noise = rng.standard_normal(dim).astype(np.float32)
    query = e[anchor] + np.float32(0.3 / np.sqrt(dim)) * noise
    # A new visit: retrieve from the other episodes (from all frames if there is only one).
    others = np.flatnonzero(mem.episode != mem.episode[anchor])
    if len(others) == 0:
        others = np.arange(n)
    _say(f"memory: {n} frames x {dim} dims ({e.nbytes / 2**20:.0f} MiB), "
         f"{len(np.unique(mem.episode))} episodes in {len(np.unique(mem.room))} rooms; "
         f"query: a new frame near room {mem.room[anchor]}")

    topk, topk_s = select2plan.mmr(e, query, k, 1.0, candidates=others)
    picks, scores = select2plan.mmr(e, query, k, lambda_, candidates=others)
    _say(f"\n{'':>4} {'plain top-k':^28} | {'MMR, lambda=' + str(lambda_):^28}")
    _say(f"{'#':>4} {'room':>5} {'episode':>8} {'frame':>6} {'rel':>6} | "
         f"{'room':>5} {'episode':>8} {'frame':>6} {'score':>7}")
    for t in range(len(picks)):
        a, b = topk[t], picks[t]
        _say(f"{t + 1:>4} {mem.room[a]:>5} {mem.episode[a]:>8} {mem.frame[a]:>6} "
             f"{topk_s[t]:>6.3f} | {mem.room[b]:>5} {mem.episode[b]:>8} {mem.frame[b]:>6} "
             f"{scores[t]:>7.3f}")
    distinct_top = len(set(mem.episode[topk].tolist()))
    distinct_mmr = len(set(mem.episode[picks].tolist()))
    _say(f"\ndistinct episodes among the picks: top-k {distinct_top}, MMR {distinct_mmr}")

    repeat = 3
    floor = _best_time(lambda: e @ query, repeat)
    t_np = _best_time(lambda: mmr_numpy(e, query, k, lambda_), repeat)
    t_fn = _best_time(lambda: select2plan.mmr(e, query, k, lambda_), repeat)
    t0 = time.perf_counter()
    idx32 = select2plan.MemoryIndex(e)
    idx16 = select2plan.MemoryIndex(e, dtype="float16")
    t_build = time.perf_counter() - t0
    t_32 = _best_time(lambda: idx32.mmr(query, k, lambda_), repeat)
    t_16 = _best_time(lambda: idx16.mmr(query, k, lambda_), repeat)
    timings = {
        "floor_matvec_s": floor, "numpy_incremental_s": t_np, "select2plan_mmr_s": t_fn,
        "memory_index_f32_s": t_32, "memory_index_f16_s": t_16, "index_build_s": t_build,
    }
    _say(f"\nexact MMR over the whole memory, k={k} (best of {repeat}; 'passes' = time / one "
         "`embeddings @ query`):")
    for name, secs in [("embeddings @ query (floor)", floor), ("numpy incremental MMR", t_np),
                       ("select2plan.mmr", t_fn), ("MemoryIndex float32", t_32),
                       ("MemoryIndex float16", t_16)]:
        _say(f"  {name:<28} {secs * 1e3:8.1f} ms  {secs / floor:5.2f} passes  "
             f"{t_np / secs:6.1f}x vs numpy")
    _say(f"  (both indexes built in {t_build:.2f} s, once)")

    _svg(mem, query, topk, picks, out / "retrieval.svg")
    result = {
        "memory": {"frames": n, "dim": dim},
        "query_room": int(mem.room[anchor]), "k": k, "lambda": lambda_,
        "topk": [{"row": int(i), "room": int(mem.room[i]), "episode": int(mem.episode[i]),
                  "frame": int(mem.frame[i]), "score": float(s)} for i, s in zip(topk, topk_s,
                                                                                 strict=True)],
        "mmr": [{"row": int(i), "room": int(mem.room[i]), "episode": int(mem.episode[i]),
                 "frame": int(mem.frame[i]), "score": float(s)} for i, s in zip(picks, scores,
                                                                                strict=True)],
        "distinct_episodes": {"topk": distinct_top, "mmr": distinct_mmr},
        "timings": timings,
        "version": select2plan.__version__,
    }
    (out / "retrieval.json").write_text(json.dumps(result, indent=2))
    (out / "index.html").write_text(
        "<!doctype html><meta charset='utf-8'><title>select2plan retrieval demo</title>"
        "<h1>select2plan retrieval demo</h1><p>Plain top-k vs exact MMR over a synthetic "
        f"memory of {n} frames. Distinct episodes: top-k {distinct_top}, MMR {distinct_mmr}."
        "</p><img src='retrieval.svg'><pre>"
        + html.escape(json.dumps(result["timings"], indent=2)) + "</pre>")
    _say(f"\nwrote {out / 'retrieval.svg'}, {out / 'retrieval.json'}, {out / 'index.html'}")
    return result


__all__ = ["SyntheticMemory", "run", "synthetic_memory"]
