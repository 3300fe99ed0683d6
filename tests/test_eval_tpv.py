"""TPV evaluation: the metrics on hand-computed cases, and the harness for real."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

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
def dataset(tmp_path_factory):
    from select2plan.cli import main

    out = tmp_path_factory.mktemp("eval") / "tpv"
    assert main(["synth", "tpv", "--frames", "4", "--rooms", "2", "--cameras", "1",
                 "--out", str(out)]) == 0
    return out


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "select2plan.cli", *args], capture_output=True,
                          text=True, **kw)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_eval_geometric_writes_the_contract(dataset, tmp_path):
    out = tmp_path / "run"
    r = cli("eval", "tpv", str(dataset), "--runs", "2", "--out", str(out), "--scenario", "A")
    assert r.returncode == 0, r.stderr
    assert "geometric fallback" in r.stderr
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
    assert summary["runs"] == 2 and summary["n"] == 8
    for k in range(2):
        assert summary["ts_total"][k] == pytest.approx(
            sum(float(x["ts"]) for x in rows if x["run"] == str(k)))
        assert summary["d_total"][k] == sum(int(x["d"]) for x in rows if x["run"] == str(k))
    m = json.loads((out / "manifest.json").read_text())
    for key in ("package_version", "git_commit", "model", "prompt_hash", "memory_hash",
                "scenario", "seeds", "lambda_", "k", "run_id"):
        assert key in m
    report = (out / "report.html").read_text()
    assert report.count('<div class="c">') == 8 and "Green: ground truth" in report
    assert len(list((out / "frames").glob("*.jpg"))) == 8
    table = cli("eval", "compare", str(out), str(out), "--html", str(tmp_path / "cmp.html"))
    assert table.returncode == 0 and table.stdout.count("| A | geometric-fallback |") == 2
    assert (tmp_path / "cmp.html").read_text().count('<div class="r">') == 2
    assert cli("eval", "compare", str(tmp_path)).returncode == 2  # not a run folder
    # the same folder refuses another configuration and changes nothing
    before = (out / "frames.csv").read_text()
    r = cli("eval", "tpv", str(dataset), "--runs", "3", "--out", str(out))
    assert r.returncode == 2 and "another configuration" in r.stderr
    assert (out / "frames.csv").read_text() == before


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
    os.close(ev._prepare_folder())  # as a first, killed attempt would have (lock released)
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
    out = tmp_path / "run"
    r = cli("eval", "tpv", str(bad), "--runs", "1", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for rec in recs[:3]:
        assert f"record {rec['id']!r}" in r.stderr
    rows = read_csv(out / "frames.csv")
    assert len(rows) == 5 and not {x["frame_id"] for x in rows} & {x["id"] for x in recs[:3]}
    assert len(json.loads((out / "manifest.json").read_text())["skipped_records"]) == 3
    r = cli("eval", "tpv", str(bad), "--runs", "1", "--out", str(tmp_path / "r2"),
            "--on-bad-record", "refuse")
    assert r.returncode == 2 and f"record {recs[0]['id']!r}" in r.stderr


def test_eval_with_a_vlm_uses_leave_one_out_retrieval(dataset, tmp_path):
    """Scenario D through the real OpenAI-compatible client against a loopback stub: the
    examples never come from the frame's own room, and never are the frame itself."""
    from test_planner_tpv import VLMStub

    mem = tmp_path / "mem"
    assert cli("memory", "build", "--from-dataset", str(dataset), "--embedder", "classical",
               "--out", str(mem)).returncode == 0
    stub = VLMStub()
    try:
        out = tmp_path / "run"
        r = cli("eval", "tpv", str(dataset), "--memory", str(mem), "--scenario", "D", "--runs",
                "1", "--vlm", "openai", "--model", "m", "--base-url", stub.url + "/v1", "--k",
                "3", "--out", str(out), "--cache", str(tmp_path / "cache"))
        assert r.returncode == 0, r.stderr
    finally:
        stub.close()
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
    assert all(not r["error"] for r in rows)
