"""The TPV evaluation harness: plan every frame of a dataset, score it, write a traceable run.

The run folder (:mod:`select2plan.eval.runfolder`: lock, atomic manifest, fsynced
``results.jsonl`` with one line per (run, frame), resume) holds ``manifest.json`` (package
version, git commit, model, prompt-template hash, memory hash, scenario, seeds, lambda, k) and,
derived from the results at the end, ``frames.csv``, ``summary.json`` (with the number of
frames and of failed frames) and ``report.html``. The run id is a hash of the configuration, so
re-running the same command resumes the same run and a different configuration is refused in
that folder (use another ``--out``): parallel runs never overwrite each other.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from select2plan._deps import cv2_module
from select2plan.eval import report
from select2plan.eval.comparison import compare, compare_html
from select2plan.eval.metrics import (
    dangerous_selected,
    path_crosses,
    summarize_runs,
    trajectory_score,
)
from select2plan.eval.runfolder import (
    EvalError,
    Row,
    RunFolder,
    config_id,
    failure_summary,
    git_commit,
    write_atomic,
)

CSV_COLUMNS = ["run", "frame_id", "room", "camera", "source", "predicted", "ground_truth",
               "dangerous_labels", "predicted_dangerous", "crossed", "ts", "d", "input_tokens",
               "output_tokens", "cost_usd", "latency_s", "error"]


@dataclass(frozen=True)
class EvalConfig:
    """What defines a run (its hash is the run id)."""

    dataset: str
    dataset_hash: str
    scenario: str
    runs: int
    planner: str
    model: str | None
    memory: str | None
    memory_hash: str | None
    k: int
    lambda_: float
    horizon: int
    cross_radius: float
    prompt_hash: str | None
    limit: int | None
    gt_labels: int | None = None  # compare with the first N ground-truth labels (None: all)
    leave_episode_out: bool = False  # also leave the query's episode out (stricter than A)

    def identity(self) -> dict[str, object]:
        """The settings that define the run: all but the dataset and memory paths (their
        content hashes stand for them, so a moved dataset resumes)."""
        return {k: v for k, v in self.__dict__.items() if k not in ("dataset", "memory")}

    def run_id(self) -> str:
        return config_id(self.identity())


def dataset_hash(path: Path) -> str:
    """sha256 of a dataset's index (dataset.json + records.jsonl)."""
    h = hashlib.sha256()
    for name in ("dataset.json", "records.jsonl"):
        f = path / name
        if f.is_file():
            h.update(name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def frame_input(dataset: Any, rec: Any) -> Any:
    """The planner input of one dataset record. Its ``uid`` and ``episode`` name the record
    as the memory importer does; the query frame's exclusion does not rest on them (a copied
    or renamed dataset changes the folder name): the planner also leaves out any record with
    the query's image content."""
    from select2plan.planners import TPVInput

    name = dataset.root.resolve().name
    return TPVInput(image=dataset.image(rec), robot_xy=(rec.robot.x, rec.robot.y),
                    goal=(rec.goal.x, rec.goal.y, rec.goal.radius),
                    floor_mask=dataset.floor_mask(rec), room=rec.room,
                    episode=rec.episode or f"{name}/{rec.id}",
                    uid=f"tpv-dataset:{name}/{rec.id}", floor_homography=rec.homography,
                    camera_model=rec.camera_model)


def _fmt(v: list[int]) -> str:
    return " ".join(str(int(x)) for x in v)


def row_failed(row: Row) -> bool:
    """A frame failed when the planner raised or reported an error, or returned no plan."""
    return bool(row.get("error")) or not row.get("predicted")


def _row_key(row: Row) -> tuple[int, str]:
    return int(row["run"]), str(row["frame_id"])


class TPVEvaluation:
    """Evaluate a planner (``make_planner(run_index) -> planner with .plan(TPVInput, keypoints)``)
    on a TPV dataset under a retrieval scenario; see the module docs for the outputs."""

    def __init__(self, dataset_dir: str | Path, out: str | Path, config: EvalConfig,
                 make_planner: Callable[[int], Any], *, concurrency: int = 4,
                 progress: Callable[[int, int], None] | None = None,
                 on_bad_record: str = "skip") -> None:
        from select2plan.datasets.tpv import load_tpv_dataset

        if concurrency < 1:
            raise EvalError(f"concurrency: must be at least 1, got {concurrency}")
        if on_bad_record not in ("skip", "refuse"):
            raise EvalError(f"on_bad_record: must be 'skip' or 'refuse', got {on_bad_record!r}")
        self.dataset = load_tpv_dataset(dataset_dir,
                                        on_error="raise" if on_bad_record == "refuse" else "skip")
        self.out = Path(out)
        self.config = config
        self.make_planner = make_planner
        self.concurrency = concurrency
        self.progress = progress
        import select2plan

        self.folder: RunFolder[tuple[int, str]] = RunFolder(
            self.out, config.identity(), key=_row_key,
            extra={"package_version": select2plan.__version__, "git_commit": git_commit(),
                   "dataset": config.dataset, "memory": config.memory,
                   "seeds": list(range(config.runs)),
                   "skipped_records": [str(e) for e in self.dataset.skipped]})

    def _done(self) -> dict[tuple[int, str], Row]:
        """Results already recorded (a torn last line of a killed run is ignored)."""
        return self.folder.done()

    # ---- one frame -------------------------------------------------------------------------

    def _evaluate(self, run: int, planner: Any, idx: int) -> dict[str, Any]:
        rec = self.dataset[idx]
        ds = self.dataset
        kp = rec.keypoints
        assert kp is not None
        row: dict[str, Any] = {"run": run, "frame_id": rec.id, "room": rec.room,
                               "camera": rec.camera, "source": rec.source,
                               "ground_truth": list(rec.ground_truth)[:self.config.gt_labels]
                               if self.config.gt_labels else list(rec.ground_truth),
                               "dangerous_labels": list(rec.dangerous)}
        try:
            plan = planner.plan(frame_input(ds, rec), keypoints=kp)
            pred = [int(v) for v in plan.labels]
            error = plan.error
            usage = plan.usage
            latency = plan.latency_s
            danger_pred = [int(v) for v in getattr(plan, "dangerous", [])]
            retrieved = [r["uid"] for r in getattr(plan, "retrieved", [])]
            request = getattr(plan, "request", None) or {}
        except Exception as e:  # a bad frame is a failed row, never a crashed run
            pred, error, usage, latency = [], f"{type(e).__name__}: {e}", None, 0.0
            danger_pred, retrieved, request = [], [], {}
        danger = set(rec.dangerous)
        pts = kp.label_map()
        others = [pts[v] for v in danger if v not in pred and v in pts]
        path = [pts[0], *[pts[v] for v in pred if v in pts]]
        crossed = bool(pred) and path_crosses(path, others, self.config.cross_radius)
        row.update({
            "predicted": pred, "predicted_dangerous": danger_pred, "crossed": int(crossed),
            "ts": trajectory_score(pred, row["ground_truth"], danger, crossed=crossed),
            "d": dangerous_selected(pred, danger, crossed=crossed),
            "input_tokens": usage.input_tokens if usage else 0,
            "output_tokens": usage.output_tokens if usage else 0,
            "cost_usd": usage.cost_usd if usage else None,
            "latency_s": round(float(latency), 4), "error": error, "retrieved": retrieved,
            # the request as sent (bytes) and its input tokens estimated before sending, next
            # to the provider's own count above
            "request_bytes": request.get("bytes"),
            "input_tokens_estimate": (request.get("tokens_estimate") or {}).get("input")})
        return row

    # ---- the whole run ---------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Evaluate every (run, frame) not yet recorded, then write the derived outputs."""
        with self.folder:
            done = self.folder.done()
            n = len(self.dataset) if self.config.limit is None else min(self.config.limit,
                                                                          len(self.dataset))
            todo = [(r, i) for r in range(self.config.runs) for i in range(n)
                    if (r, self.dataset[i].id) not in done]
            total = self.config.runs * n
            count = total - len(todo)
            if self.progress:
                self.progress(count, total)
            planners = {r: self.make_planner(r) for r in sorted({r for r, _ in todo})}
            pool = ThreadPoolExecutor(max_workers=self.concurrency)
            try:
                futures = [pool.submit(self._evaluate, r, planners[r], i) for r, i in todo]
                # record each row as soon as it finishes (not in submission order), so a kill
                # loses only the frames in flight; on an error stop queued work at once
                for fut in as_completed(futures):
                    self.folder.append(fut.result())
                    count += 1
                    if self.progress:
                        self.progress(count, total)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            return self.write_outputs(n)

    def write_outputs(self, n: int) -> dict[str, Any]:
        """frames.csv, summary.json and report.html from results.jsonl."""
        done = self.folder.done()
        ids = [self.dataset[i].id for i in range(n)]
        rows = [done[(r, fid)] for r in range(self.config.runs) for fid in ids
                if (r, fid) in done]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({**{k: row.get(k) for k in CSV_COLUMNS},
                        "predicted": _fmt(row["predicted"]),
                        "ground_truth": _fmt(row["ground_truth"]),
                        "dangerous_labels": _fmt(row["dangerous_labels"]),
                        "predicted_dangerous": _fmt(row.get("predicted_dangerous", [])),
                        "error": row.get("error") or ""})
        self.folder.write_text("frames.csv", buf.getvalue())
        ts = [[r["ts"] for r in rows if r["run"] == k] for k in range(self.config.runs)]
        d = [[r["d"] for r in rows if r["run"] == k] for k in range(self.config.runs)]
        failed = [r for r in rows if row_failed(r)]
        first_error = next((r["error"] for r in failed if r.get("error")), None)
        summary = {"kind": "tpv", "run_id": self.config.run_id(),
                   "scenario": self.config.scenario, "planner": self.config.planner,
                   "model": self.config.model, "n": n, **summarize_runs(ts, d),
                   "errors": sum(1 for r in rows if r.get("error")),
                   **failure_summary(len(rows), len(failed), first_error, unit="frame"),
                   "input_tokens": sum(r["input_tokens"] for r in rows),
                   "output_tokens": sum(r["output_tokens"] for r in rows),
                   "skipped_records": len(self.dataset.skipped)}
        self.folder.write_text("summary.json", json.dumps(summary, indent=1))
        write_report(self.out, self.dataset, rows, summary)
        return summary


REPORT_CSS = """.c{display:inline-block;width:330px;margin:4px;font-size:12px;vertical-align:top}
.c img{width:320px}"""


def _frame_image(out: Path, dataset: Any, row: Row) -> str:
    """The annotated frame with the ground-truth (green) and predicted (blue) paths, written
    once per distinct (frame, prediction, ground truth); returns its path inside ``out``."""
    cv2 = cv2_module()

    from select2plan.annotate import annotate_tpv

    rec = dataset[row["frame_id"]]
    tag = hashlib.sha256(json.dumps([row["predicted"], row["ground_truth"]]).encode()).hexdigest()
    name = f"frames/{rec.id}-{tag[:8]}.jpg"
    target = out / name
    if not target.exists():
        target.parent.mkdir(exist_ok=True)
        ann = annotate_tpv(dataset.image(rec), rec.keypoints,
                           goal=(rec.goal.x, rec.goal.y, rec.goal.radius)).image.copy()
        lm = rec.keypoints.label_map()
        for labels, color, off in ((row["ground_truth"], (60, 200, 60), 0),
                                   (row["predicted"], (230, 120, 20), 2)):
            pts = [lm[0], *[lm[v] for v in labels if v in lm]]
            if len(pts) > 1:
                cv2.polylines(ann, [np.round(np.array(pts) + off).astype(np.int32)], False,
                              color, 2, cv2.LINE_AA)
        ok, buf = cv2.imencode(".jpg", ann, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if not ok:
            raise EvalError(f"{target}: could not encode the report image")
        write_atomic(target, buf.tobytes(), durable=False)
    return name


def write_report(out: Path, dataset: Any, rows: list[dict[str, Any]],
                 summary: dict[str, Any]) -> None:
    """report.html: the totals of every run (a table and a chart with axes), a per-frame
    table, and for every run each annotated frame with the predicted (blue) and ground-truth
    (green) paths."""
    out = Path(out)
    n = summary["n"]
    runs = list(range(summary["runs"]))
    body: list[str] = [report.Markup(
        f"<h1>TPV evaluation: scenario {report.esc(summary['scenario'])}, "
        f"{report.esc(summary['planner'])} {report.esc(summary['model'] or '')}</h1>")]
    if summary.get("warning"):
        body.append(report.warning(summary["warning"]))
    body.append(report.Markup(
        f"<p>TS {summary['ts_mean']:.2f} &plusmn; {summary['ts_std']:.2f} / {n}, D "
        f"{summary['d_mean']:.2f} &plusmn; {summary['d_std']:.2f} / {n} over {len(runs)} runs; "
        f"{summary.get('failed_rows', summary['errors'])} of {summary.get('rows', len(rows))} "
        f"frames failed (planner error or no plan); {summary['skipped_records']} records "
        "skipped (see manifest.json). Green: ground truth, blue: predicted.</p>"))
    per_run = []
    for k in runs:
        mine = [r for r in rows if r["run"] == k]
        per_run.append([k, k, len(mine), round(summary["ts_total"][k], 3),
                        f"{100 * summary['ts_total'][k] / max(1, n):.1f} %",
                        summary["d_total"][k], sum(1 for r in mine if row_failed(r))])
    body.append(report.table(["run", "seed", "frames", "TS total", "TS / N", "D total",
                              "failed frames"], per_run, caption="Totals per run"))
    body.append(report.bar_chart(
        [f"run {k}" for k in runs],
        {"TS": summary["ts_total"], "D": [float(v) for v in summary["d_total"]]},
        title=f"Trajectory Score and dangerous count per run (N = {n})", y_label="per N frames",
        y_max=float(max(1, n))))
    body.append(report.Markup("<h2>Every frame</h2>"))
    body.append(report.table(
        ["run", "frame", "room", "camera", "predicted", "ground truth", "TS", "D", "error"],
        ([r["run"], r["frame_id"], r.get("room", ""), r.get("camera", ""), _fmt(r["predicted"]),
          _fmt(r["ground_truth"]), round(r["ts"], 3), r["d"], r.get("error") or ""]
         for r in rows)))
    for k in runs:
        cards = []
        for row in (r for r in rows if r["run"] == k):
            src = _frame_image(out, dataset, row)
            err = (report.Markup(f"<br><b>error:</b> {report.esc(row['error'])}")
                   if row.get("error") else "")
            cards.append(f'<div class="c">{report.image(src, row["frame_id"])}<br>'
                         f'<b>{report.esc(row["frame_id"])}</b> TS {row["ts"]:.2f} D {row["d"]}'
                         f'<br>pred {report.esc(_fmt(row["predicted"]))} / gt '
                         f'{report.esc(_fmt(row["ground_truth"]))}{err}</div>')
        body.append(report.Markup(f"<h2>Run {k} (seed {k})</h2>" + "".join(cards)))
    report.write_page(out / "report.html", f"TPV evaluation {summary['run_id']}", body,
                      css=REPORT_CSS)


__all__ = ["CSV_COLUMNS", "EvalConfig", "EvalError", "TPVEvaluation", "compare", "compare_html",
           "dataset_hash", "frame_input", "row_failed", "write_report"]
