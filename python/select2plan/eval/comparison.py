"""Compare finished evaluations (``eval compare``): the paper's tables as markdown and as an HTML
page (a real table and a bar chart), for TPV runs (TS / D) and for FPV runs (SR / SPL)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from select2plan.eval import report
from select2plan.eval.runfolder import EvalError


@dataclass(frozen=True)
class RunSummary:
    """One run folder's ``summary.json`` and what kind of evaluation wrote it."""

    folder: Path
    kind: str  # "tpv" or "fpv"
    data: dict[str, Any]

    @property
    def name(self) -> str:
        return self.folder.name or str(self.folder)


def load_summary(folder: str | Path) -> RunSummary:
    """Read a run folder's summary (EvalError when it is not an evaluation folder)."""
    f = Path(folder) / "summary.json"
    if not f.is_file():
        raise EvalError(f"{folder}: has no summary.json (is it an evaluation folder?)")
    try:
        data = json.loads(f.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise EvalError(f"{f}: unreadable ({e})") from None
    if not isinstance(data, dict):
        raise EvalError(f"{f}: not a JSON object")
    kind = data.get("kind") or ("fpv" if "sr" in data else "tpv")
    return RunSummary(Path(folder), str(kind), data)


def load_summaries(dirs: Sequence[str | Path]) -> tuple[str, list[RunSummary]]:
    """All summaries and their common kind; EvalError for none, or for TPV and FPV mixed."""
    if not dirs:
        raise EvalError("eval compare: give at least one run folder")
    runs = [load_summary(d) for d in dirs]
    kinds = {r.kind for r in runs}
    if len(kinds) > 1:
        raise EvalError("eval compare: give TPV runs or FPV runs, not both ("
                        + ", ".join(f"{r.name}: {r.kind}" for r in runs) + ")")
    return kinds.pop(), runs


def _failed(s: dict[str, Any]) -> str:
    rows = s.get("rows")
    return "?" if rows is None else f"{s.get('failed_rows', 0)} / {rows}"


# ---- TPV ------------------------------------------------------------------------------------


def compare(dirs: Sequence[str | Path]) -> str:
    """A markdown table like the paper's: scenario, planner, TS mean +- std / N, D mean / N,
    with the number of runs, frames per run and failed rows."""
    lines = ["| run | scenario | planner | model | TS / N | D / N | runs | frames | failed |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in (load_summary(d) for d in dirs):
        s = r.data
        if r.kind != "tpv":
            raise EvalError(f"{r.folder}: an FPV run; compare FPV runs with fpv_table")
        lines.append(f"| {r.name} | {s['scenario']} | {s['planner']} | "
                     f"{s.get('model') or ''} | {s['ts_mean']:.2f} +- {s['ts_std']:.2f} / "
                     f"{s['n']} | {s['d_mean']:.2f} / {s['n']} | {s['runs']} | {s['n']} | "
                     f"{_failed(s)} |")
    return "\n".join(lines)


def _tpv_body(runs: list[RunSummary]) -> list[str]:
    rows = []
    labels, ts, ts_err, d = [], [], [], []
    for r in runs:
        s = r.data
        n = max(1, int(s["n"]))
        rows.append([r.name, s["scenario"], s["planner"], s.get("model") or "", s["runs"],
                     s["n"], round(s["ts_mean"], 3), round(s["ts_std"], 3),
                     f"{100 * s['ts_mean'] / n:.1f} %", round(s["d_mean"], 3), _failed(s),
                     s.get("status", "")])
        labels.append(f"{r.name}: {s['scenario']} / {s['planner']}")
        ts.append(s["ts_mean"] / n)
        ts_err.append(s["ts_std"] / n)
        d.append(s["d_mean"] / n)
    body: list[str] = [report.Markup("<h1>TPV evaluation: comparison</h1>")]
    body += [report.warning(f"{r.name}: {r.data['warning']}") for r in runs
             if r.data.get("warning")]
    body.append(report.table(
        ["run", "scenario", "planner", "model", "runs", "frames (N)", "TS mean", "TS std",
         "TS / N", "D mean", "failed rows", "status"], rows,
        caption="Trajectory Score and dangerous count per run folder (mean over runs)"))
    body.append(report.bar_chart(labels, {"TS / N": ts, "D / N": d}, errors={"TS / N": ts_err},
                                 title="Trajectory Score and dangerous count, as a share of N",
                                 y_label="share of N", y_max=1.0))
    return body


# ---- FPV ------------------------------------------------------------------------------------


def _scene_types(runs: list[RunSummary]) -> list[str]:
    types: list[str] = []
    for r in runs:
        types += [t for t in r.data.get("per_scene_type", {}) if t not in types]
    return types


def fpv_table(dirs: Sequence[str | Path]) -> str:
    """SR / SPL (percent) per scene type for several FPV runs (e.g. the 4 evaluation sets),
    like the paper, with the planner and the number of episodes."""
    runs = [load_summary(d) for d in dirs]
    for r in runs:
        if r.kind != "fpv":
            raise EvalError(f"{r.folder}: a TPV run; compare TPV runs with compare")
    types = _scene_types(runs)
    head = ("| run | planner | episodes | " + "".join(f"{t} SR / SPL | " for t in types)
            + "all SR / SPL | failed |")
    lines = [head, "|" + " --- |" * (len(types) + 5)]
    for r in runs:
        s = r.data
        per = s.get("per_scene_type", {})
        cells = [f"{per[t]['sr'] * 100:.2f} / {per[t]['spl'] * 100:.2f}" if t in per else "-"
                 for t in types]
        lines.append(f"| {r.name} | {s.get('planner')} | {s['episodes']} | "
                     + "".join(f"{c} | " for c in cells)
                     + f"{s['sr'] * 100:.2f} / {s['spl'] * 100:.2f} | {_failed(s)} |")
    return "\n".join(lines)


def _fpv_body(runs: list[RunSummary]) -> list[str]:
    types = _scene_types(runs)
    rows = []
    for r in runs:
        s = r.data
        per = s.get("per_scene_type", {})
        rows.append([r.name, s.get("env") or "", s.get("planner") or "", s.get("model") or "",
                     s["episodes"], round(s["sr"], 3), round(s["spl"], 3),
                     *[f"{per[t]['sr']:.3f} / {per[t]['spl']:.3f} ({per[t]['episodes']})"
                       if t in per else "-" for t in types],
                     _failed(s), s.get("status", "")])
    body: list[str] = [report.Markup("<h1>FPV ObjectNav: comparison</h1>")]
    body += [report.warning(f"{r.name}: {r.data['warning']}") for r in runs
             if r.data.get("warning")]
    body.append(report.table(
        ["run", "env", "planner", "model", "episodes", "SR", "SPL",
         *[f"{t} SR / SPL (episodes)" for t in types], "failed episodes", "status"], rows,
        caption="Success rate and SPL per run folder (fractions in [0, 1])"))
    body.append(report.bar_chart(
        [f"{r.name}: {r.data.get('planner')}" for r in runs],
        {"SR": [r.data["sr"] for r in runs], "SPL": [r.data["spl"] for r in runs]},
        title="Success rate and SPL", y_label="fraction of episodes", y_max=1.0))
    return body


# ---- either -----------------------------------------------------------------------------------


def compare_table(dirs: Sequence[str | Path]) -> str:
    """The markdown table for TPV runs (:func:`compare`) or FPV runs (:func:`fpv_table`)."""
    kind, _ = load_summaries(dirs)
    return fpv_table(dirs) if kind == "fpv" else compare(dirs)


def compare_html(dirs: Sequence[str | Path], out: str | Path) -> Path:
    """An HTML page comparing TPV runs (TS / D) or FPV runs (SR / SPL): a table with the
    planner, the run and episode / frame counts as columns, and a bar chart with axes."""
    kind, runs = load_summaries(dirs)
    body = _fpv_body(runs) if kind == "fpv" else _tpv_body(runs)
    title = "FPV evaluation: comparison" if kind == "fpv" else "TPV evaluation: comparison"
    return report.write_page(out, title, body)


__all__ = ["RunSummary", "compare", "compare_html", "compare_table", "fpv_table",
           "load_summaries", "load_summary"]
