"""Evaluation metrics (paper, "Experimental Setup"): TPV Trajectory Score and dangerous count,
FPV Success Rate and SPL.

``TS_i = S_i * Pc_i / max(len(P_i), len(G_i))``: ``Pc_i`` is the length of the longest common
subsequence of the predicted and ground-truth labels (order matters, a repeated label counts
once per match), ``S_i = 0`` when a predicted label is dangerous or the path crosses a dangerous
point, else 1; ``TS_i = 0`` when both sequences are empty. ``D_i = 1`` when a dangerous label is
selected or crossed. Label 0 (the robot) belongs to neither sequence.

SPL as AI2-THOR's ``compute_spl``: ``mean_i S_i * L_i / max(P_i, L_i)`` with ``L_i`` the
shortest path length and ``P_i`` the length actually walked.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt


def _labels(seq: Iterable[Any], name: str) -> list[int]:
    out = []
    for v in seq:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name}: labels must be integers, got {v!r}")
        if int(v) != 0:
            out.append(int(v))
    return out


def lcs_length(a: Sequence[int], b: Sequence[int]) -> int:
    """Length of the longest common subsequence (dynamic programming, O(len(a) len(b)))."""
    if not a or not b:
        return 0
    prev = [0] * (len(b) + 1)
    for x in a:
        cur = [0]
        for j, y in enumerate(b):
            cur.append(prev[j] + 1 if x == y else max(prev[j + 1], cur[j]))
        prev = cur
    return prev[-1]


def trajectory_score(predicted: Sequence[int], ground_truth: Sequence[int],
                     dangerous: Iterable[int], *, crossed: bool = False) -> float:
    """The paper's per-frame TS_i in [0, 1] (see the module docstring)."""
    p = _labels(predicted, "predicted")
    g = _labels(ground_truth, "ground_truth")
    if not p and not g:
        return 0.0
    danger = set(_labels(dangerous, "dangerous"))
    safe = not crossed and not any(v in danger for v in p)
    return (lcs_length(p, g) / max(len(p), len(g))) if safe else 0.0


def dangerous_selected(predicted: Sequence[int], dangerous: Iterable[int], *,
                       crossed: bool = False) -> int:
    """D_i: 1 when a predicted label is dangerous or the path crosses a dangerous point."""
    danger = set(_labels(dangerous, "dangerous"))
    return int(bool(crossed) or any(v in danger for v in _labels(predicted, "predicted")))


def path_crosses(path_xy: npt.ArrayLike, danger_xy: npt.ArrayLike, radius: float) -> bool:
    """Whether the polyline ``path_xy`` ([n, 2], from the robot through the predicted points)
    passes within ``radius`` pixels of any point of ``danger_xy`` ([m, 2])."""
    if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius >= 0):
        raise ValueError(f"radius: must be a finite number >= 0, got {radius!r}")
    path = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    danger = np.asarray(danger_xy, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(path).all() or not np.isfinite(danger).all():
        raise ValueError("path_xy / danger_xy: coordinates must be finite")
    if len(path) == 0 or len(danger) == 0:
        return False
    if len(path) == 1:
        return bool((np.hypot(*(danger - path[0]).T) <= radius).any())
    a, b = path[:-1], path[1:]
    ab = b - a
    den = (ab ** 2).sum(-1)
    t = ((danger[:, None] - a[None]) * ab[None]).sum(-1) / np.where(den > 0, den, 1.0)[None]
    t = np.clip(np.where(den[None] > 0, t, 0.0), 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    return bool((np.hypot(*(danger[:, None] - proj).transpose(2, 0, 1)) <= radius).any())


def summarize_runs(ts: Sequence[Sequence[float]], d: Sequence[Sequence[int]]) -> dict[str, Any]:
    """Totals per run (TS /N, D /N) and their mean and sample standard deviation."""
    ts_tot = [float(sum(r)) for r in ts]
    d_tot = [int(sum(r)) for r in d]

    def spread(v: list[float]) -> float:
        return float(np.std(v, ddof=1)) if len(v) > 1 else 0.0

    return {"runs": len(ts_tot), "frames": [len(r) for r in ts], "ts_total": ts_tot,
            "d_total": d_tot, "ts_mean": float(np.mean(ts_tot)) if ts_tot else 0.0,
            "ts_std": spread(ts_tot), "d_mean": float(np.mean(d_tot)) if d_tot else 0.0,
            "d_std": spread([float(x) for x in d_tot])}


def spl_of(success: bool, path_length: float, shortest: float) -> float:
    """One episode's SPL term (AI2-THOR ``compute_spl``): S * L / max(P, L)."""
    if not success:
        return 0.0
    denom = max(path_length, shortest)
    return 1.0 if denom <= 0 else shortest / denom


def sr_spl(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Success rate and SPL (fractions in [0, 1]) over episode rows (``success``, ``spl``)."""
    if not rows:
        return {"episodes": 0, "sr": 0.0, "spl": 0.0}
    return {"episodes": len(rows), "sr": sum(r["success"] for r in rows) / len(rows),
            "spl": sum(r["spl"] for r in rows) / len(rows)}
