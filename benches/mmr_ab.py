"""Two builds of `select2plan.mmr` side by side in one process: this tree's and another build's
`_core` extension (`--old PATH`, e.g. a copy of main's `_core.cpython-*.so`), called alternately
on the same memories, so a loaded machine slows both alike; LangChain's
`maximal_marginal_relevance` once per memory for the ratio. Checks that both builds return the
same indices and scores, bit for bit.

    python benches/mmr_ab.py --old /tmp/old/_core.cpython-311-x86_64-linux-gnu.so --repeat 25
"""

from __future__ import annotations

import argparse
import functools
import importlib.machinery
import importlib.util
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import select2plan

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mmr_side_by_side import MEMORIES, langchain_mmr  # noqa: E402


def load_build(path: Path) -> ModuleType:
    """Another build of the `_core` extension, loaded under a name of its own."""
    loader = importlib.machinery.ExtensionFileLoader("other_build._core", str(path))
    spec = importlib.util.spec_from_file_location("other_build._core", path, loader=loader)
    if spec is None:
        sys.exit(f"{path}: not a loadable extension module")
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def timed(f: Any) -> float:
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", type=Path, required=True, help="the other build's _core .so")
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--d", type=int, default=768)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--lam", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=25, help="alternating calls per build")
    ap.add_argument("--seed", type=int, default=0, help="seed of the memories and queries")
    ap.add_argument("--no-langchain", action="store_true")
    a = ap.parse_args()
    old = load_build(a.old)
    lc = None if a.no_langchain else langchain_mmr()
    memories = {name: MEMORIES[name](a.n, a.d, a.seed)
                for name in ("clustered", "episodes-0.03", "episodes-0.01")}
    print(f"N = {a.n}, d = {a.d}, k = {a.k}, lambda = {a.lam}; best and median of {a.repeat} "
          "alternating calls")
    for name, (e, q) in memories.items():
        mine, theirs = select2plan.mmr(e, q, a.k, a.lam), old.mmr(e, q, a.k, a.lam)
        same = all(x.tobytes() == y.tobytes() for x, y in zip(mine, theirs, strict=True))
        t_old: list[float] = []
        t_new: list[float] = []
        for _ in range(a.repeat):
            t_old.append(timed(functools.partial(old.mmr, e, q, a.k, a.lam)))
            t_new.append(timed(functools.partial(select2plan.mmr, e, q, a.k, a.lam)))
        line = (f"{name:14s} old {min(t_old) * 1e3:6.2f} (median "
                f"{statistics.median(t_old) * 1e3:6.2f}) ms  new {min(t_new) * 1e3:6.2f} "
                f"(median {statistics.median(t_new) * 1e3:6.2f}) ms  new/old "
                f"{min(t_new) / min(t_old):4.2f}  identical: {'yes' if same else 'NO'}")
        if lc is not None:
            rows = list(e)
            call = functools.partial(lc, q, rows, lambda_mult=a.lam, k=a.k)
            t_lc = min(timed(call) for _ in range(3))
            line += (f"  LangChain {t_lc * 1e3:7.1f} ms: old {t_lc / min(t_old):4.0f}x, new "
                     f"{t_lc / min(t_new):4.0f}x")
        print(line, flush=True)


if __name__ == "__main__":
    main()
