"""The TPV evaluation harness: plan every frame of a dataset, score it, write a traceable run.

A run folder holds ``manifest.json`` (what was run: package version, git commit, model,
prompt-template hash, memory hash, scenario, seeds, lambda, k), ``results.jsonl`` (one line per
(run, frame), appended and fsynced as each finishes: a killed evaluation resumes where it
stopped and recomputes nothing), and, derived from it at the end, ``frames.csv``,
``summary.json`` and ``report.html``. The run id is a hash of the configuration, so re-running
the same command resumes the same run and a different configuration is refused in that
folder (use another ``--out``): parallel runs never overwrite each other.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import html
import io
import json
import os
import subprocess
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from select2plan.eval.metrics import (
    dangerous_selected,
    path_crosses,
    summarize_runs,
    trajectory_score,
)

CSV_COLUMNS = ["run", "frame_id", "room", "camera", "source", "predicted", "ground_truth",
               "dangerous_labels", "predicted_dangerous", "crossed", "ts", "d", "input_tokens",
               "output_tokens", "cost_usd", "latency_s", "error"]


class EvalError(ValueError):
    """A configuration or run-folder problem (names the file or option)."""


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

    def run_id(self) -> str:
        d = {k: v for k, v in self.__dict__.items() if k not in ("dataset", "memory")}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                           text=True, timeout=5)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def dataset_hash(path: Path) -> str:
    """sha256 of a dataset's index (dataset.json + records.jsonl)."""
    h = hashlib.sha256()
    for name in ("dataset.json", "records.jsonl"):
        f = path / name
        if f.is_file():
            h.update(name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _ints(s: str) -> list[int]:
    return [int(v) for v in s.split()] if s.strip() else []


def _fmt(v: list[int]) -> str:
    return " ".join(str(int(x)) for x in v)


class TPVEvaluation:
    """Evaluate a planner (``make_planner(run_index) -> planner with .plan(TPVInput, keypoints)``)
    on a TPV dataset under a retrieval scenario; see the module docs for the outputs."""

    def __init__(self, dataset_dir: str | Path, out: str | Path, config: EvalConfig,
                 make_planner: Callable[[int], Any], *, concurrency: int = 4,
                 progress: Callable[[int, int], None] | None = None,
                 on_bad_record: str = "skip") -> None:
        from select2plan.envs.tpv_dataset import load_tpv_dataset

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
        self._lock = threading.Lock()

    # ---- the run folder --------------------------------------------------------------------

    def _prepare_folder(self) -> int:
        """Create or reopen the run folder; returns the lock fd (held for the whole run)."""
        self.out.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise EvalError(f"{self.out}: another evaluation is running in this folder") from None
        manifest = self.out / "manifest.json"
        run_id = self.config.run_id()
        if manifest.exists():
            old = json.loads(manifest.read_text())
            if old.get("run_id") != run_id:
                os.close(fd)
                raise EvalError(f"{self.out}: holds run {old.get('run_id')} with another "
                                "configuration; use a new --out (nothing was changed)")
        else:
            import select2plan

            m = {"run_id": run_id, "package_version": select2plan.__version__,
                 "git_commit": _git_commit(), **self.config.__dict__,
                 "seeds": list(range(self.config.runs)),
                 "skipped_records": [str(e) for e in self.dataset.skipped]}
            tmp = manifest.with_suffix(".tmp")
            tmp.write_text(json.dumps(m, indent=1))
            os.replace(tmp, manifest)
        return fd

    def _drop_torn_tail(self) -> None:
        """Cut a last line without its newline (a write killed half-way) before appending."""
        f = self.out / "results.jsonl"
        if not f.exists():
            return
        data = f.read_bytes()
        if data and not data.endswith(b"\n"):
            os.truncate(f, data.rfind(b"\n") + 1)

    def _done(self) -> dict[tuple[int, str], dict[str, Any]]:
        """Results already recorded (a torn last line of a killed run is ignored)."""
        f = self.out / "results.jsonl"
        done: dict[tuple[int, str], dict[str, Any]] = {}
        if not f.exists():
            return done
        for line in f.read_text().splitlines():
            try:
                r = json.loads(line)
                done[(int(r["run"]), str(r["frame_id"]))] = r
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                continue
        return done

    def _append(self, row: dict[str, Any]) -> None:
        with self._lock:
            with open(self.out / "results.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
                f.flush()
                os.fsync(f.fileno())

    # ---- one frame -------------------------------------------------------------------------

    def _evaluate(self, run: int, planner: Any, idx: int) -> dict[str, Any]:
        from select2plan.planners import TPVInput

        rec = self.dataset[idx]
        ds = self.dataset
        name = ds.root.resolve().name
        kp = rec.keypoints
        assert kp is not None
        row: dict[str, Any] = {"run": run, "frame_id": rec.id, "room": rec.room,
                               "camera": rec.camera, "source": rec.source,
                               "ground_truth": list(rec.ground_truth)[:self.config.gt_labels]
                               if self.config.gt_labels else list(rec.ground_truth),
                               "dangerous_labels": list(rec.dangerous)}
        try:
            inp = TPVInput(image=ds.image(rec), robot_xy=(rec.robot.x, rec.robot.y),
                           goal=(rec.goal.x, rec.goal.y, rec.goal.radius),
                           floor_mask=ds.floor_mask(rec), room=rec.room,
                           episode=rec.episode or f"{name}/{rec.id}",
                           uid=f"tpv-dataset:{name}/{rec.id}")
            plan = planner.plan(inp, keypoints=kp)
            pred = [int(v) for v in plan.labels]
            error = plan.error
            usage = plan.usage
            latency = plan.latency_s
            danger_pred = [int(v) for v in getattr(plan, "dangerous", [])]
            retrieved = [r["uid"] for r in getattr(plan, "retrieved", [])]
        except Exception as e:  # a bad frame is a failed row, never a crashed run
            pred, error, usage, latency = [], f"{type(e).__name__}: {e}", None, 0.0
            danger_pred, retrieved = [], []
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
            "latency_s": round(float(latency), 4), "error": error, "retrieved": retrieved})
        return row

    # ---- the whole run ---------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Evaluate every (run, frame) not yet recorded, then write the derived outputs."""
        fd = self._prepare_folder()
        try:
            self._drop_torn_tail()
            done = self._done()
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
                    row = fut.result()
                    self._append(row)
                    count += 1
                    if self.progress:
                        self.progress(count, total)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            return self.write_outputs(n)
        finally:
            os.close(fd)

    def write_outputs(self, n: int) -> dict[str, Any]:
        """frames.csv, summary.json and report.html from results.jsonl."""
        done = self._done()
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
        _atomic(self.out / "frames.csv", buf.getvalue())
        ts = [[r["ts"] for r in rows if r["run"] == k] for k in range(self.config.runs)]
        d = [[r["d"] for r in rows if r["run"] == k] for k in range(self.config.runs)]
        summary = {"run_id": self.config.run_id(), "scenario": self.config.scenario,
                   "planner": self.config.planner, "model": self.config.model, "n": n,
                   **summarize_runs(ts, d),
                   "errors": sum(1 for r in rows if r.get("error")),
                   "input_tokens": sum(r["input_tokens"] for r in rows),
                   "output_tokens": sum(r["output_tokens"] for r in rows),
                   "skipped_records": len(self.dataset.skipped)}
        _atomic(self.out / "summary.json", json.dumps(summary, indent=1))
        write_report(self.out, self.dataset, rows, summary)
        return summary


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_report(out: Path, dataset: Any, rows: list[dict[str, Any]],
                 summary: dict[str, Any]) -> None:
    """report.html: per frame of run 0 the annotated frame with the predicted (blue) and
    ground-truth (green) paths; the TS totals per run as a bar chart."""
    import cv2

    from select2plan.annotate import annotate_tpv

    img_dir = out / "frames"
    img_dir.mkdir(exist_ok=True)
    cards = []
    for row in [r for r in rows if r["run"] == 0]:
        rec = dataset[row["frame_id"]]
        name = f"{rec.id}.jpg"
        target = img_dir / name
        if not target.exists():
            ann = annotate_tpv(dataset.image(rec), rec.keypoints,
                               goal=(rec.goal.x, rec.goal.y, rec.goal.radius)).image.copy()
            lm = rec.keypoints.label_map()
            for labels, color, off in ((row["ground_truth"], (60, 200, 60), 0),
                                       (row["predicted"], (230, 120, 20), 2)):
                pts = [lm[0], *[lm[v] for v in labels if v in lm]]
                if len(pts) > 1:
                    cv2.polylines(ann, [np.round(np.array(pts) + off).astype(np.int32)], False,
                                  color, 2, cv2.LINE_AA)
            cv2.imwrite(str(target), ann, [cv2.IMWRITE_JPEG_QUALITY, 80])
        err = f"<br><b>error:</b> {html.escape(row['error'])}" if row.get("error") else ""
        cards.append(f'<div class="c"><img src="frames/{html.escape(name)}"><br>'
                     f'<b>{html.escape(rec.id)}</b> TS {row["ts"]:.2f} D {row["d"]}<br>'
                     f'pred {html.escape(_fmt(row["predicted"]))} / gt '
                     f'{html.escape(_fmt(row["ground_truth"]))}{err}</div>')
    bars = "".join(
        f'<div class="b" style="height:{200 * t / max(1, summary["n"]):.0f}px" '
        f'title="run {i}: {t:.2f}"></div>' for i, t in enumerate(summary["ts_total"]))
    (out / "report.html").write_text(f"""<!doctype html><html><head><meta charset="utf-8">
<title>TPV evaluation {summary['run_id']}</title><style>
body{{font-family:sans-serif;margin:1.5em}}.c{{display:inline-block;width:330px;margin:4px;
font-size:12px;vertical-align:top}}.c img{{width:320px}}.b{{display:inline-block;width:40px;
margin:2px;background:#3a7;vertical-align:bottom}}</style></head><body>
<h1>TPV evaluation: scenario {html.escape(summary['scenario'])}, {html.escape(summary['planner'])}
{html.escape(summary['model'] or '')}</h1>
<p>TS {summary['ts_mean']:.2f} &plusmn; {summary['ts_std']:.2f} / {summary['n']}, D
{summary['d_mean']:.2f} &plusmn; {summary['d_std']:.2f} / {summary['n']} over {summary['runs']}
runs; {summary['errors']} failed steps; {summary['skipped_records']} records skipped (see
manifest.json). Green: ground truth, blue: predicted.</p>
<p>TS total per run (bar height = TS / N):</p><div style="height:210px">{bars}</div>
{''.join(cards)}</body></html>""")


def compare_html(dirs: list[str | Path], out: str | Path) -> None:
    """A page with the TS (mean +- std, as a share of N) and D of each run folder as bars:
    the paper's TPV table as a picture, one bar per scenario / planner."""
    items = []
    for d in dirs:
        s = json.loads((Path(d) / "summary.json").read_text())
        items.append((f"{s['scenario']} / {s['planner']} {s.get('model') or ''}".strip(), s))
    bars = []
    for label, s in items:
        frac = s["ts_mean"] / max(1, s["n"])
        err = s["ts_std"] / max(1, s["n"])
        bars.append(
            f'<div class="r"><span class="l">{html.escape(label)}</span>'
            f'<span class="b" style="width:{400 * frac:.0f}px"></span>'
            f'<span class="e" style="width:{400 * err:.0f}px"></span> TS {s["ts_mean"]:.2f}'
            f' +- {s["ts_std"]:.2f} / {s["n"]}, D {s["d_mean"]:.2f} / {s["n"]}</div>')
    Path(out).write_text(f"""<!doctype html><html><head><meta charset="utf-8">
<title>TPV evaluation: comparison</title><style>body{{font-family:sans-serif}}
.r{{margin:6px 0}}.l{{display:inline-block;width:260px}}.b{{display:inline-block;height:14px;
background:#3a7}}.e{{display:inline-block;height:14px;background:#9d9}}</style></head><body>
<h1>Trajectory Score per scenario</h1>{''.join(bars)}<pre>{html.escape(compare(dirs))}</pre>
</body></html>""")


def compare(dirs: list[str | Path]) -> str:
    """A markdown table like the paper's: scenario, planner, TS mean +- std / N, D mean / N."""
    lines = ["| run | scenario | planner | model | TS / N | D / N | runs |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for d in dirs:
        f = Path(d) / "summary.json"
        if not f.is_file():
            raise EvalError(f"{d}: has no summary.json (is it an evaluation folder?)")
        s = json.loads(f.read_text())
        lines.append(f"| {Path(d).name} | {s['scenario']} | {s['planner']} | "
                     f"{s.get('model') or ''} | {s['ts_mean']:.2f} +- {s['ts_std']:.2f} / "
                     f"{s['n']} | {s['d_mean']:.2f} / {s['n']} | {s['runs']} |")
    return "\n".join(lines)
