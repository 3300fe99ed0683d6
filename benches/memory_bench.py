"""Experiential memory at scale: build, open time, sampler latency (k = 10).

    python benches/memory_bench.py [--n 100000] [--base 2000] [--seed 0] [--out /tmp/s2p-mem-bench]

Vectors are the offline embedder's (``ClassicalEmbedder``, the fallback descriptor, dim 426):
``--base`` synthetic CCTV frames (4 rooms) are embedded for real, each stored as its image, and
the memory's N records are those vectors plus small noise (re-normalised), each pointing at its
base frame's image (stored once by content hash). Open time is measured in a fresh process
(``ExperientialMemory.open`` + ``len`` + mapping the embeddings), best of 5.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from select2plan.embedders import ClassicalEmbedder
from select2plan.envs import generate_frames
from select2plan.memory import ExperientialMemory, QueryContext, Record, Sampler

OPEN = """
import sys, time
t = time.perf_counter()
from select2plan.memory.store import ExperientialMemory
t_import = time.perf_counter() - t
t = time.perf_counter()
m = ExperientialMemory.open(sys.argv[1])
n = len(m)
e = m.embeddings
x = float(e[n // 2, 0])
print(t_import, time.perf_counter() - t, n)
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100_000)
    p.add_argument("--base", type=int, default=400)
    p.add_argument("--out", type=Path, default=Path("/tmp/s2p-mem-bench"))
    p.add_argument("--queries", type=int, default=50)
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the base frames (scenes), the records' noise and the queries")
    a = p.parse_args()
    emb = ClassicalEmbedder()
    rng = np.random.default_rng(a.seed)

    t = time.perf_counter()
    per = max(1, a.base // 4)
    frames = [f for f in generate_frames(per, a.seed, rooms=4, cameras=1, width=320, height=240)]
    t_render = time.perf_counter() - t
    t = time.perf_counter()
    base = emb.embed([f.image for f in frames])
    t_embed = time.perf_counter() - t
    print(f"{len(frames)} base frames rendered in {t_render:.1f} s, embedded in {t_embed:.2f} s "
          f"({1e3 * t_embed / len(frames):.2f} ms/frame, offline fallback descriptor, dim "
          f"{emb.dim})")

    if a.out.exists():
        shutil.rmtree(a.out)
    t = time.perf_counter()
    with ExperientialMemory.create(a.out, emb, spec="classical") as mem:
        batch = 5000
        for start in range(0, a.n, batch):
            idx = np.arange(start, min(a.n, start + batch))
            src = idx % len(frames)
            vec = base[src] + rng.normal(0, 0.01, (len(idx), emb.dim)).astype(np.float32)
            vec /= np.linalg.norm(vec, axis=1, keepdims=True)
            recs = [Record(uid=f"bench/{i}", setting="tpv", image=frames[s].image,
                           room=frames[s].room, camera=frames[s].camera,
                           source=("robot", "human", "online")[i % 3], episode=f"ep{i // 25}",
                           step=i % 25, answer={"labels": [1, 2]}) for i, s in zip(idx, src,
                                                                                  strict=True)]
            mem.add(recs, vec)
        t_build = time.perf_counter() - t
        size = sum(f.stat().st_size for f in a.out.rglob("*") if f.is_file())
        print(f"built {len(mem)} records in {t_build:.1f} s ({len(mem) / t_build:,.0f} records/s, "
              f"batches of {batch}); {size / 2**20:.0f} MiB on disk, "
              f"{mem.info()['images']} images")

    opens = []
    for _ in range(5):
        r = subprocess.run([sys.executable, "-c", OPEN, str(a.out)], capture_output=True,
                           text=True, check=True)
        ti, to, n = r.stdout.split()
        opens.append((float(ti), float(to)))
    best = min(o for _, o in opens)
    print(f"open (fresh process, best of 5): {best * 1e3:.1f} ms "
          f"(+ {min(i for i, _ in opens) * 1e3:.0f} ms importing the module)")

    mem = ExperientialMemory.open(a.out)
    qs = [frames[int(rng.integers(len(frames)))] for _ in range(a.queries)]
    qv = emb.embed([f.image for f in qs])
    res = {}
    for index in (False, True):
        s = Sampler(mem, emb, k=10, lambda_=0.5, index=index)
        for scen in ("all", "D", "H"):
            ts = []
            for f, v in zip(qs, qv, strict=True):
                q = QueryContext(room=f.room)
                t = time.perf_counter()
                picks = s.sample(query_vector=v, scenario=scen, query=q)
                ts.append(time.perf_counter() - t)
                assert len(picks) == 10
            res[(index, scen)] = (np.median(ts), np.percentile(ts, 95))
    t = time.perf_counter()
    s = Sampler(mem, emb, k=10)
    for f in qs[:20]:
        s.sample(f.image)
    t_img = (time.perf_counter() - t) / 20
    print(f"\nsampler latency, k = 10, lambda 0.5, N = {len(mem)} (median / p95 over "
          f"{a.queries} queries, query vector given)")
    print("| scenario | `mmr` over the memory-mapped embeddings | with `index=True` "
          "(MemoryIndex) |")
    print("| --- | --- | --- |")
    for scen in ("all", "D", "H"):
        m0, p0 = res[(False, scen)]
        m1, p1 = res[(True, scen)]
        print(f"| {scen} | {m0 * 1e3:.1f} / {p0 * 1e3:.1f} ms | {m1 * 1e3:.1f} / "
              f"{p1 * 1e3:.1f} ms |")
    print(f"\nwhole sample() from a 320x240 image (embedding + scenario all + MMR + records): "
          f"{t_img * 1e3:.1f} ms")
    print(json.dumps({"n": len(mem), "open_ms": round(best * 1e3, 2)}))


if __name__ == "__main__":
    main()
