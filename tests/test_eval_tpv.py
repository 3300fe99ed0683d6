"""TPV evaluation: the metrics on hand-computed cases, and the harness for real."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from html.parser import HTMLParser

import pytest

from select2plan.eval import (
    dangerous_selected,
    lcs_length,
    path_crosses,
    summarize_runs,
    trajectory_score,
)


def test_trajectory_score_hand_computed():
    assert trajectory_score([], [], []) == 0.0  # both empty
    assert trajectory_score([], [3, 4], []) == 0.0
    assert trajectory_score([3, 4], [], []) == 0.0
    assert trajectory_score([3, 4, 5], [3, 4, 5], []) == 1.0
    assert trajectory_score([3, 5], [3, 4, 5], []) == pytest.approx(2 / 3)
    assert trajectory_score([5, 3], [3, 5], []) == pytest.approx(1 / 2)  # order matters
    # a repeated label counts once per match
    assert trajectory_score([3, 3, 4], [3, 4], []) == pytest.approx(2 / 3)
    assert trajectory_score([3, 3, 4], [3, 3, 4], []) == 1.0
    assert trajectory_score([3, 4, 3], [3, 3, 4], []) == pytest.approx(2 / 3)
    # a dangerous label anywhere, the last position included, zeroes the score
    assert trajectory_score([3, 4, 9], [3, 4, 5], [9]) == 0.0
    assert trajectory_score([3, 4, 5], [3, 4, 5], [9]) == 1.0
    assert trajectory_score([3, 4, 5], [3, 4, 5], [], crossed=True) == 0.0
    # 0 is the robot: part of neither sequence
    assert trajectory_score([0, 3, 4], [3, 4], []) == 1.0
    assert lcs_length([1, 2, 3, 4], [2, 4, 1, 3]) == 2
    with pytest.raises(ValueError, match="^predicted:"):
        trajectory_score(["3"], [3], [])
    with pytest.raises(ValueError, match="^ground_truth:"):
        trajectory_score([3], [True], [])


def test_dangerous_count():
    assert dangerous_selected([3, 9], [9]) == 1
    assert dangerous_selected([3, 4], [9]) == 0
    assert dangerous_selected([3, 4], [9], crossed=True) == 1
    assert dangerous_selected([], [9]) == 0


def test_path_crosses_grazing():
    path = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    assert path_crosses(path, [(5.0, 3.0)], 3.0)  # exactly at the radius: it grazes
    assert not path_crosses(path, [(5.0, 3.01)], 3.0)
    assert path_crosses(path, [(13.0, 5.0)], 3.0)  # second segment
    assert not path_crosses(path, [(13.0, -3.0)], 3.0)  # beyond the corner: 4.24 px away
    assert path_crosses([(1.0, 1.0)], [(1.0, 2.0)], 1.0)  # a one-point path
    assert not path_crosses(path, [], 3.0)
    assert path_crosses([(0, 0), (0, 0), (4, 0)], [(2, 1)], 1.0)  # zero-length segment
    with pytest.raises(ValueError, match="^radius:"):
        path_crosses(path, [(0, 0)], -1)
    with pytest.raises(ValueError, match="finite"):
        path_crosses([(0, float("nan"))], [(0, 0)], 1)


def test_summary_mean_and_spread():
    s = summarize_runs([[1.0, 0.5], [0.5, 0.5], [1.0, 1.0]], [[0, 1], [0, 0], [1, 1]])
    assert s["ts_total"] == [1.5, 1.0, 2.0] and s["d_total"] == [1, 0, 2]
    assert s["ts_mean"] == pytest.approx(1.5) and s["ts_std"] == pytest.approx(0.5)
    assert s["d_mean"] == pytest.approx(1.0)


# ---- the harness -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset(tpv_dataset_dir):
    """The session's dataset: `synth tpv --frames 4 --rooms 2 --cameras 1`, 8 frames."""
    return tpv_dataset_dir


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class _Tables(HTMLParser):
    """Collect every <table> of a page: its header cells and its body rows (cell texts)."""

    def __init__(self):
        super().__init__()
        self.tables, self._row, self._cell = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append({"head": [], "rows": []})
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(("".join(self._cell).strip(), tag))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            t = self.tables[-1]
            if all(kind == "th" for _, kind in self._row):
                t["head"] = [text for text, _ in self._row]
            else:
                t["rows"].append([text for text, _ in self._row])
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def html_tables(text):
    """The tables of an HTML page, as dicts {"head": [...], "rows": [[...], ...]}."""
    p = _Tables()
    p.feed(text)
    return p.tables


def snapshot(folder):
    """Every file under a folder with its bytes (to check that nothing changed)."""
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*"))
            if f.is_file()}


def make_config(dataset, **over):
    from select2plan.eval.tpv import EvalConfig, dataset_hash

    kw = dict(dataset=str(dataset), dataset_hash=dataset_hash(dataset), scenario="A", runs=2,
              planner="geometric-fallback", model=None, memory=None, memory_hash=None, k=10,
              lambda_=0.5, horizon=4, cross_radius=10.0, prompt_hash=None, limit=None)
    kw.update(over)
    return EvalConfig(**kw)


def geometric(run):
    from select2plan.planners import GeometricPlanner

    return GeometricPlanner()


def test_eval_geometric_writes_the_contract(dataset, tmp_path, run_cli):
    from select2plan.eval import EvalError, compare, compare_html

    out = tmp_path / "run"
    r = run_cli("eval", "tpv", str(dataset), "--runs", "2", "--out", str(out), "--scenario", "A")
    assert r.code == 0, r.err
    assert "geometric fallback" in r.err
    rows = read_csv(out / "frames.csv")
    assert len(rows) == 2 * 8
    for col in ("run", "frame_id", "predicted", "ground_truth", "dangerous_labels", "crossed",
                "ts", "d"):
        assert col in rows[0]
    for row in rows:  # every row's score is the metric of its own columns
        pred = [int(v) for v in row["predicted"].split()]
        gt = [int(v) for v in row["ground_truth"].split()]
        dang = [int(v) for v in row["dangerous_labels"].split()]
        assert float(row["ts"]) == pytest.approx(
            trajectory_score(pred, gt, dang, crossed=row["crossed"] == "1"))
        assert int(row["d"]) == dangerous_selected(pred, dang, crossed=row["crossed"] == "1")
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(r.out) == summary  # stdout: the one JSON document
    assert summary["runs"] == 2 and summary["n"] == 8
    for k in range(2):
        assert summary["ts_total"][k] == pytest.approx(
            sum(float(x["ts"]) for x in rows if x["run"] == str(k)))
        assert summary["d_total"][k] == sum(int(x["d"]) for x in rows if x["run"] == str(k))
    failed = sum(1 for x in rows if x["error"] or not x["predicted"])
    assert summary["rows"] == 16 and summary["failed_rows"] == failed
    m = json.loads((out / "manifest.json").read_text())
    for key in ("package_version", "git_commit", "model", "prompt_hash", "memory_hash",
                "scenario", "seeds", "lambda_", "k", "run_id"):
        assert key in m
    # the report shows every run: a totals row, a chart bar and a card per (run, frame)
    report = (out / "report.html").read_text()
    assert report.count('<div class="c">') == 16 and "Green: ground truth" in report
    assert "<h2>Run 0 (seed 0)</h2>" in report and "<h2>Run 1 (seed 1)</h2>" in report
    totals, frames = html_tables(report)
    assert [r[0] for r in totals["rows"]] == ["0", "1"] and "TS total" in totals["head"]
    assert float(totals["rows"][1][3]) == pytest.approx(summary["ts_total"][1], abs=1e-3)
    assert len(frames["rows"]) == 16
    assert report.count('class="bar"') == 4  # TS and D for each of the 2 runs
    for src in {x.split('"')[0] for x in report.split('<img src="')[1:]}:
        assert (out / src).is_file()
    # compare: markdown and a real HTML table, planner and counts as columns
    assert compare([out, out]).count("| A | geometric-fallback |") == 2
    compare_html([out, out], tmp_path / "cmp.html")
    (table,) = html_tables((tmp_path / "cmp.html").read_text())
    for col in ("run", "scenario", "planner", "runs", "frames (N)", "TS mean", "failed rows"):
        assert col in table["head"]
    assert len(table["rows"]) == 2
    row = dict(zip(table["head"], table["rows"][0], strict=True))
    assert row["planner"] == "geometric-fallback" and row["frames (N)"] == "8"
    assert row["runs"] == "2" and float(row["TS mean"]) == pytest.approx(
        summary["ts_mean"], abs=1e-3)
    with pytest.raises(EvalError, match="has no summary.json"):
        compare([tmp_path])  # not a run folder


def test_another_configuration_is_refused_naming_the_differences(dataset, tmp_path):
    """A folder with results refuses another configuration, names each differing setting with
    its old and new value, and changes nothing (not even a byte)."""
    from select2plan.errors import InputError
    from select2plan.eval import EvalError
    from select2plan.eval.tpv import TPVEvaluation

    out = tmp_path / "run"
    TPVEvaluation(dataset, out, make_config(dataset, limit=2), geometric).run()
    before = snapshot(out)
    with pytest.raises(EvalError) as e:
        TPVEvaluation(dataset, out, make_config(dataset, limit=2, runs=3, k=6), geometric).run()
    assert isinstance(e.value, InputError) and isinstance(e.value, ValueError)
    msg = str(e.value)
    assert "another configuration" in msg
    assert "runs: 2 in the folder, 3 now" in msg and "k: 10 in the folder, 6 now" in msg
    assert "lambda_" not in msg and "scenario" not in msg  # only what differs
    assert snapshot(out) == before
    # the same configuration still resumes there
    assert TPVEvaluation(dataset, out, make_config(dataset, limit=2), geometric).run()["rows"] == 4


def test_a_manifest_without_results_accepts_a_new_configuration(dataset, tmp_path):
    """A run that failed before its first result (here: no API key) must not block the
    folder: the next configuration replaces its manifest, and a torn first line is cut."""
    from select2plan.eval.tpv import TPVEvaluation

    def no_key(run):
        raise ValueError("GEMINI_API_KEY: not set")

    out = tmp_path / "run"
    first = make_config(dataset, planner="gemini", model="m", limit=2)
    with pytest.raises(ValueError, match="GEMINI_API_KEY"):
        TPVEvaluation(dataset, out, first, no_key).run()
    assert json.loads((out / "manifest.json").read_text())["run_id"] == first.run_id()
    assert not (out / "results.jsonl").exists()
    (out / "results.jsonl").write_text('{"run": 0, "frame_id": "x", "ts"')  # torn, no newline
    second = make_config(dataset, limit=2)
    summary = TPVEvaluation(dataset, out, second, geometric).run()
    m = json.loads((out / "manifest.json").read_text())
    assert m["run_id"] == second.run_id() and m["planner"] == "geometric-fallback"
    assert summary["rows"] == 4
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4 and all(json.loads(x)["frame_id"] != "x" for x in lines)


def test_the_manifest_is_written_atomically(dataset, tmp_path, monkeypatch):
    """The manifest goes to a temp file that is fsynced, then renamed over the old one: a
    crash before the rename leaves the old manifest intact and no torn file."""
    from select2plan.eval.runfolder import MANIFEST
    from select2plan.eval.tpv import TPVEvaluation

    out = tmp_path / "run"
    with TPVEvaluation(dataset, out, make_config(dataset, limit=1), geometric).folder:
        pass  # a run killed before its first result: a manifest, no results
    old = (out / MANIFEST).read_bytes()
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def crash(src, dst):
        events.append(("replace", str(src), str(dst)))
        raise OSError("killed before the rename")

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", crash)
    new = TPVEvaluation(dataset, out, make_config(dataset, limit=1, k=3), geometric)
    with pytest.raises(OSError, match="killed before the rename"):
        new.run()
    tmp = str(out / f".{MANIFEST}.tmp")
    assert ("fsync", tmp) in events and events.index(("fsync", tmp)) < events.index(
        ("replace", tmp, str(out / MANIFEST)))
    assert (out / MANIFEST).read_bytes() == old and not os.path.exists(tmp)
    monkeypatch.setattr(os, "replace", real_replace)
    new.run()
    assert json.loads((out / MANIFEST).read_text())["k"] == 3


def test_failed_rows_are_counted_and_decide_the_exit_status(dataset, tmp_path):
    """Every frame failed: the summary and the report say so, and the exit status is 1; some
    failed: 0, or 1 with strict."""
    from select2plan.eval import exit_status
    from select2plan.eval.tpv import TPVEvaluation
    from select2plan.planners import GeometricPlanner

    class Broken:
        def plan(self, inp, keypoints=None):
            raise ConnectionError("no route to the VLM")

    out = tmp_path / "all"
    s = TPVEvaluation(dataset, out, make_config(dataset, runs=1, limit=3),
                      lambda r: Broken()).run()
    assert s["rows"] == 3 and s["failed_rows"] == 3 and s["status"] == "every row failed"
    assert "no route to the VLM" in s["first_error"] and "not a result" in s["warning"]
    assert exit_status(s, strict=False) == 1 and exit_status(s, strict=True) == 1
    assert json.loads((out / "summary.json").read_text())["failed_rows"] == 3
    report = (out / "report.html").read_text()
    assert 'class="warn"' in report and "every frame failed" in report

    geo = GeometricPlanner()
    first = []

    class OneFails:
        def plan(self, inp, keypoints=None):
            if not first:
                first.append(inp.uid)
                raise RuntimeError("boom")
            return geo.plan(inp, keypoints=keypoints)

    s = TPVEvaluation(dataset, tmp_path / "some", make_config(dataset, runs=1, limit=3),
                      lambda r: OneFails(), concurrency=1).run()
    assert s["rows"] == 3 and s["failed_rows"] >= 1 and s["status"] == "some rows failed"
    assert exit_status(s, strict=False) == 0 and exit_status(s, strict=True) == 1
    assert 'class="warn"' not in (tmp_path / "some" / "report.html").read_text()


def test_exit_status_cases():
    from select2plan.eval import exit_status

    assert exit_status({"rows": 4, "failed_rows": 0}) == 0
    assert exit_status({"rows": 4, "failed_rows": 0}, strict=True) == 0
    assert exit_status({"rows": 4, "failed_rows": 1}) == 0
    assert exit_status({"rows": 4, "failed_rows": 1}, strict=True) == 1
    assert exit_status({"rows": 4, "failed_rows": 4}) == 1
    assert exit_status({"rows": 0, "failed_rows": 0}, strict=True) == 0  # nothing to run
    assert exit_status({}) == 0  # a summary from before the accounting


def test_report_helpers_escape_and_draw_axes():
    from select2plan.eval import report

    t = report.table(["a<b", "n"], [["<script>", 1.5], [report.Markup("<i>x</i>"), 2]])
    assert "<th>a&lt;b</th>" in t and "&lt;script&gt;" in t and "<i>x</i>" in t
    assert '<td class="num">1.500</td>' in t and t.count("<tr>") == 3
    assert report.nice_ticks(8) == [0, 2, 4, 6, 8] and report.nice_ticks(0.93)[-1] == 1.0
    svg = report.bar_chart(["run 0", "run 1"], {"TS": [3.25, 6.0]}, title="TS", y_label="TS",
                           y_max=8)
    assert svg.count('class="bar"') == 2 and svg.count('class="axis"') == 2
    ticks = [x.split(">")[1].split("<")[0] for x in svg.split('class="tick"')[1:]]
    assert ticks == ["0", "2", "4", "6", "8"]
    values = [x.split(">")[1].split("<")[0] for x in svg.split('class="value"')[1:]]
    assert values == ["3.25", "6.00"]
    with pytest.raises(ValueError, match="series 'TS'"):
        report.bar_chart(["a"], {"TS": [1.0, 2.0]}, title="t", y_label="y")
    page = report.page("a & b", [report.Markup("<p>ok</p>"), "<raw>"])
    assert "<title>a &amp; b</title>" in page and "<p>ok</p>" in page and "&lt;raw&gt;" in page
    img = report.image_data(b"\x89PNG", alt="x")
    assert img.startswith('<img src="data:image/png;base64,iVBORw==" alt="x"')


def test_eval_resumes_without_recomputing(dataset, tmp_path):
    """A killed evaluation (results.jsonl partly written, a torn last line) continues: the
    missing (run, frame) pairs are computed once, nothing else."""
    from select2plan.eval.tpv import EvalConfig, TPVEvaluation, dataset_hash
    from select2plan.planners import GeometricPlanner

    calls = []

    class Counting(GeometricPlanner):
        def plan(self, inp, keypoints=None):
            calls.append(inp.uid)
            return super().plan(inp, keypoints=keypoints)

    cfg = EvalConfig(dataset=str(dataset), dataset_hash=dataset_hash(dataset), scenario="A",
                     runs=2, planner="geometric-fallback", model=None, memory=None,
                     memory_hash=None, k=10, lambda_=0.5, horizon=4, cross_radius=10.0,
                     prompt_hash=None, limit=None)
    out = tmp_path / "run"
    full = TPVEvaluation(dataset, tmp_path / "ref", cfg, lambda r: Counting()).run()
    calls.clear()
    ev = TPVEvaluation(dataset, out, cfg, lambda r: Counting())
    with ev.folder:  # as a first, killed attempt would have (the lock is released)
        pass
    ref_lines = (tmp_path / "ref" / "results.jsonl").read_text().splitlines()
    (out / "results.jsonl").write_text("\n".join(ref_lines[:5]) + "\n" + ref_lines[5][:30])
    summary = TPVEvaluation(dataset, out, cfg, lambda r: Counting()).run()
    assert len(calls) == 16 - 5
    lines = (out / "results.jsonl").read_text().splitlines()
    keys = [(json.loads(x)["run"], json.loads(x)["frame_id"]) for x in lines]  # all parse
    assert len(keys) == len(set(keys)) == 16
    assert summary["ts_total"] == full["ts_total"] and summary["d_total"] == full["d_total"]


def test_killed_eval_run_finishes_on_rerun(dataset, tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "select2plan.cli", "eval", "tpv", str(dataset), "--runs", "3",
           "--concurrency", "1", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    results = out / "results.jsonl"
    while time.time() < deadline and p.poll() is None:
        if results.exists() and results.read_text().count("\n") >= 3:
            break
        time.sleep(0.02)
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = read_csv(out / "frames.csv")
    assert len(rows) == 24 and len({(x["run"], x["frame_id"]) for x in rows}) == 24


def test_bad_records_are_skipped_by_name_or_refused(dataset, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad)
    recs = [json.loads(x) for x in (bad / "records.jsonl").read_text().splitlines()]
    os.remove(bad / recs[0]["frame"])                        # a missing file
    recs[1]["ground_truth"] = [9999]                         # a label not in its keypoints
    recs[2]["goal"] = {"x": -50.0, "y": 10.0, "radius": 5}   # a goal off the image
    (bad / "records.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
    from select2plan.eval.tpv import TPVEvaluation

    out = tmp_path / "run"
    ev = TPVEvaluation(bad, out, make_config(bad, runs=1), geometric)
    skipped = " ".join(str(e) for e in ev.dataset.skipped)
    for rec in recs[:3]:
        assert f"record {rec['id']!r}" in skipped
    assert ev.run()["rows"] == 5
    rows = read_csv(out / "frames.csv")
    assert len(rows) == 5 and not {x["frame_id"] for x in rows} & {x["id"] for x in recs[:3]}
    assert len(json.loads((out / "manifest.json").read_text())["skipped_records"]) == 3
    with pytest.raises(ValueError, match=f"record {recs[0]['id']!r}"):
        TPVEvaluation(bad, tmp_path / "r2", make_config(bad, runs=1), geometric,
                      on_bad_record="refuse")


def test_eval_with_a_vlm_uses_leave_one_out_retrieval(dataset, tpv_memory_dir, tmp_path,
                                                       run_cli):
    """Scenario D through the real OpenAI-compatible client against a loopback stub: the
    examples never come from the frame's own room, and never are the frame itself."""
    from stubs import VLMStub

    mem = tpv_memory_dir  # `memory build --from-dataset` of this dataset, classical
    out = tmp_path / "run"
    with VLMStub() as stub:
        r = run_cli("eval", "tpv", str(dataset), "--memory", str(mem), "--scenario", "D",
                    "--runs", "1", "--vlm", "openai", "--model", "m", "--base-url",
                    stub.url + "/v1", "--k", "3", "--out", str(out), "--cache",
                    str(tmp_path / "cache"))
        assert r.code == 0, r.err
        assert len(stub.requests) == 8 and all(q.path == "/v1/chat/completions"
                                               for q in stub.requests)
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 8 and all(x["predicted"] == [1] for x in rows)
    for x in rows:
        assert x["retrieved"] and all(x["room"] not in u for u in x["retrieved"])
        assert all(not u.endswith("/" + x["frame_id"]) for u in x["retrieved"])
    assert json.loads((out / "summary.json").read_text())["input_tokens"] == 800


def test_finished_frames_are_recorded_while_an_earlier_one_is_still_running(dataset, tmp_path):
    """Rows are appended as frames finish, not in submission order: a slow (here: dying)
    first frame must not hold back, or lose, the frames finished after it."""
    from select2plan.eval.tpv import EvalConfig, TPVEvaluation, dataset_hash
    from select2plan.planners import GeometricPlanner

    out = tmp_path / "run"
    results = out / "results.jsonl"
    geo = GeometricPlanner()

    from select2plan.envs.tpv_dataset import load_tpv_dataset

    first = load_tpv_dataset(dataset)[0].id

    class SlowFirst:
        def plan(self, inp, keypoints=None):
            if inp.uid.endswith(f"/{first}"):
                deadline = time.monotonic() + 10
                while time.monotonic() < deadline:  # wait until the others are on disk
                    if results.exists() and len(results.read_text().splitlines()) >= 3:
                        break
                    time.sleep(0.02)
                raise SystemExit("killed")  # not an Exception: ends the run like a kill
            return geo.plan(inp, keypoints=keypoints)

    cfg = EvalConfig(dataset=str(dataset), dataset_hash=dataset_hash(dataset), scenario="A",
                     runs=1, planner="test", model=None, memory=None, memory_hash=None, k=6,
                     lambda_=0.5, horizon=4, cross_radius=8.0, prompt_hash=None, limit=None)
    planner = SlowFirst()
    ev = TPVEvaluation(dataset, out, cfg, lambda r: planner, concurrency=2)
    with pytest.raises(SystemExit):
        ev.run()
    rows = [json.loads(line) for line in results.read_text().splitlines()]
    # at least the 3 the slow frame waited for (the other worker may finish one more before
    # the pool stops); never the slow frame itself, each frame once
    ids = [r["frame_id"] for r in rows]
    assert len(ids) >= 3 and first not in ids and len(set(ids)) == len(ids)
    # every recorded row is the fallback's own answer (it may find no chain on a frame: its
    # "no ... keypoint ..." error, a finished row, never the kill)
    assert all(r["error"] is None or r["error"].startswith("no ") for r in rows)


def test_public_eval_names_stay_functions_after_the_harnesses_load():
    """`select2plan.eval.compare` is the function (the module is `comparison`), whichever of
    the harnesses was imported first; the old paths re-export the moved names."""
    import select2plan.eval.fpv
    import select2plan.eval.tpv
    from select2plan.eval import EvalError, compare, compare_html, fpv_table, runfolder

    assert callable(compare) and callable(compare_html) and callable(fpv_table)
    assert select2plan.eval.tpv.compare is compare and select2plan.eval.fpv.fpv_table is fpv_table
    assert select2plan.eval.tpv.EvalError is EvalError is runfolder.EvalError
