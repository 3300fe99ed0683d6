"""`eval fpv --workers N`: episodes side by side (offline: worker processes), written by the
parent in episode order, so the run folder equals the sequential run's; a killed or interrupted
parallel run resumes without a lost or repeated episode; failures reach the caller."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import select2plan
from select2plan.config import FPVEvalSettings, RetrievalConfig, VLMConfig
from select2plan.envs.fpv import TEST_OBJECTS, CommandSet, OfflineFPVEnv
from select2plan.errors import InputError
from select2plan.eval.fpv import FPVEvaluation, FPVWorker, WorkerError
from select2plan.factory import FPVWorkerSpec
from select2plan.planners.oracles import OracleFPVPlanner

COMMANDS = CommandSet.default()
SPEC = FPVWorkerSpec("offline", 0, 1.5, None, VLMConfig(kind="oracle"), RetrievalConfig(),
                     COMMANDS, 25)
CONFIG = {"env": "offline", "planner": "oracle", "seed": 0, "commands": COMMANDS.to_json()}
OUTPUTS = ("results.jsonl", "episodes.csv", "summary.json", "report.html")


def episodes(n: int = 3) -> list[Any]:
    """``n`` oracle episodes per scene type in two scene types of the offline environment."""
    return OfflineFPVEnv(seed=0).episodes(scene_types=["kitchen", "bedroom"],
                                          objects=TEST_OBJECTS, scenes="novel", n=n, seed=0)


def evaluate(out: Path, eps: list[Any], factory: Any = SPEC, *, parent: Any = None,
             **kw: Any) -> dict[str, Any]:
    """One evaluation of ``eps`` into ``out`` with the workers ``factory`` builds; the
    parent's own env and planner come from ``parent`` (default: ``factory``, as worker -1)."""
    here = (parent or factory)(-1)
    try:
        return FPVEvaluation(here.env, here.planner, COMMANDS, eps, out, CONFIG,
                             make_worker=factory, **kw).run()
    finally:
        here.close()


def files(out: Path) -> dict[str, bytes]:
    return {name: (out / name).read_bytes() for name in OUTPUTS if (out / name).exists()}


def frames(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.jpg"))}


class _Broken:
    """An offline environment that fails at the reset of one episode: ``raise`` a RuntimeError
    (the simulator failed: not a select2plan error, so the run stops) or ``exit`` the worker
    process (a crash)."""

    def __init__(self, env: OfflineFPVEnv, episode: str, how: str) -> None:
        self._env, self._episode, self._how = env, episode, how

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def reset(self, spec: Any) -> Any:
        if spec.episode_id == self._episode:
            if self._how == "exit":
                os._exit(3)
            raise RuntimeError(f"the simulator fell over at {spec.episode_id}")
        return self._env.reset(spec)


@dataclasses.dataclass(frozen=True)
class BrokenAt:
    """A picklable worker factory whose environment breaks at ``episode`` (see _Broken)."""

    episode: str
    how: str = "raise"

    def __call__(self, index: int) -> FPVWorker:
        env = _Broken(OfflineFPVEnv(seed=0, visibility_distance=1.5), self.episode, self.how)
        return FPVWorker(env, OracleFPVPlanner(env, COMMANDS))  # type: ignore[arg-type]


class _Meeting(OracleFPVPlanner):
    """The oracle, whose first decision in each worker waits (bounded) until every worker has
    begun an episode, and which records the process that decided each episode."""

    def __init__(self, env: Any, log: Path, workers: int) -> None:
        super().__init__(env, COMMANDS)
        self.log, self.workers, self.met = log, workers, False

    def decide(self, obs: Any, target: str, memory: Any, step: int) -> Any:
        if step == 0:
            with open(self.log / f"{os.getpid()}.txt", "a") as f:
                f.write(f"{target}\n")
        deadline = time.monotonic() + 60
        while not self.met and time.monotonic() < deadline:
            self.met = len(list(self.log.glob("*.txt"))) >= self.workers
            time.sleep(0.01)
        return super().decide(obs, target, memory, step)


@dataclasses.dataclass(frozen=True)
class Meeting:
    """A picklable worker factory of :class:`_Meeting` oracles."""

    log: Path
    workers: int

    def __call__(self, index: int) -> FPVWorker:
        env = OfflineFPVEnv(seed=0, visibility_distance=1.5)
        if index < 0:  # the parent's own planner does not take part
            return FPVWorker(env, OracleFPVPlanner(env, COMMANDS))
        return FPVWorker(env, _Meeting(env, self.log, self.workers))


def test_two_worker_processes_write_what_the_sequential_run_writes(tmp_path):
    """The oracle on the offline environment: results.jsonl, episodes.csv, summary.json,
    report.html and the frames are byte for byte the sequential run's, while the episodes ran
    in two worker processes (none in the parent)."""
    eps = episodes()
    seq = evaluate(tmp_path / "seq", eps)
    (tmp_path / "log").mkdir()
    par = evaluate(tmp_path / "par", eps, Meeting(tmp_path / "log", 2), workers=2)
    assert par == seq and seq["episodes"] == len(eps) == 6 and seq["sr"] > 0
    assert files(tmp_path / "par") == files(tmp_path / "seq")
    assert frames(tmp_path / "par") == frames(tmp_path / "seq")
    rows = [json.loads(line) for line in (tmp_path / "par" / "results.jsonl").open()]
    assert [r["episode"] for r in rows] == [e.episode_id for e in eps]
    logs = {p.stem: p.read_text().split() for p in (tmp_path / "log").glob("*.txt")}
    assert len(logs) == 2 and str(os.getpid()) not in logs
    assert sorted(t for ts in logs.values() for t in ts) == sorted(e.target for e in eps)


def test_a_failing_episode_stops_the_run_as_the_sequential_run_does(tmp_path):
    """An environment that raises at the 4th episode's reset: the sequential and the parallel
    run raise the same error and leave the same three rows; a resume completes the run."""
    eps = episodes()
    broken = BrokenAt(eps[3].episode_id)
    with pytest.raises(RuntimeError, match="fell over at") as seq_err:
        evaluate(tmp_path / "seq", eps, broken)
    with pytest.raises(RuntimeError, match="fell over at") as par_err:
        evaluate(tmp_path / "par", eps, broken, workers=2)
    assert str(par_err.value) == str(seq_err.value)
    assert any("FPV worker" in note for note in getattr(par_err.value, "__notes__", []))
    seq = (tmp_path / "seq" / "results.jsonl").read_bytes()
    assert seq.count(b"\n") == 3 and (tmp_path / "par" / "results.jsonl").read_bytes() == seq
    evaluate(tmp_path / "par", eps, workers=2)
    evaluate(tmp_path / "full", eps)
    assert files(tmp_path / "par") == files(tmp_path / "full")


def test_a_worker_that_dies_is_an_error_naming_it_and_the_rows_before_stay(tmp_path):
    eps = episodes()
    evaluate(tmp_path / "full", eps)
    with pytest.raises(WorkerError, match=f"died .*running episode {eps[2].episode_id}"):
        evaluate(tmp_path / "run", eps, BrokenAt(eps[2].episode_id, "exit"), workers=2)
    full = (tmp_path / "full" / "results.jsonl").read_bytes().splitlines(keepends=True)
    assert (tmp_path / "run" / "results.jsonl").read_bytes() == b"".join(full[:2])


def test_a_worker_that_cannot_build_its_environment_raises_that_error(tmp_path):
    """The factory fails inside the worker process (an unknown environment): its InputError
    reaches the caller and nothing is recorded."""
    bad = dataclasses.replace(SPEC, env="nowhere")
    with pytest.raises(InputError, match="env: must be 'offline' or 'ai2thor', got 'nowhere'"):
        evaluate(tmp_path / "run", episodes(1), bad, parent=SPEC, workers=2)
    assert _lines(tmp_path / "run" / "results.jsonl") == 0


def test_bad_worker_counts_are_refused(tmp_path, run_cli):
    for bad in ("0", "-2", "two"):
        r = run_cli("eval", "fpv", "--workers", bad, "--out", str(tmp_path / "x"))
        assert r.code == 2 and "--workers" in r.err, r.err
    assert not (tmp_path / "x").exists()
    with pytest.raises(InputError, match="workers: must be at least 1, got 0"):
        FPVEvalSettings(workers=0)
    here = SPEC(0)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InputError, match="workers"):
            FPVEvaluation(here.env, here.planner, COMMANDS, [], tmp_path / "y", CONFIG,
                          workers=bad)
    with pytest.raises(InputError, match="make_worker"):
        FPVEvaluation(here.env, here.planner, COMMANDS, [], tmp_path / "y", CONFIG, workers=2)
    with pytest.raises(InputError, match="local Qdrant folder"):
        dataclasses.replace(SPEC, vlm=VLMConfig(kind="openai", model="m",
                                                base_url="http://127.0.0.1:9/v1"),
                            retrieval=RetrievalConfig(memory=f"qdrant:{tmp_path}/c"))


# ---- the CLI, killed and interrupted ------------------------------------------------------------


def _cli(out: Path, *extra: str, episodes: int = 3) -> list[str]:
    return [sys.executable, "-m", "select2plan.cli", "eval", "fpv", "--env", "offline",
            "--episodes", str(episodes), "--vlm", "oracle", "--out", str(out), *extra]


def _env() -> dict[str, str]:
    pkg = str(Path(select2plan.__file__).resolve().parents[1])
    return {**os.environ, "PYTHONPATH": os.pathsep.join(
        [pkg, *filter(None, [os.environ.get("PYTHONPATH")])])}


def _lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def _children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _default_sigint() -> None:
    """In the child before exec: SIGINT handled as a shell starts a command (the test
    process may have inherited it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_and_wait_for_rows(out: Path, rows: int, episodes: int = 3
                             ) -> tuple[subprocess.Popen[bytes], set[int]]:
    """Start a 2-worker CLI run (``episodes`` per scene type, 4 types) in its own session and
    return once it has recorded ``rows`` episodes, with its child processes."""
    p = subprocess.Popen(_cli(out, "--workers", "2", episodes=episodes), env=_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         start_new_session=True, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 120
    while _lines(out / "results.jsonl") < rows:
        assert p.poll() is None, p.stderr.read().decode() if p.stderr else ""
        assert time.monotonic() < deadline, "no rows within 120 s"
        time.sleep(0.005)
    return p, _children(p.pid)


def _gone(pids: set[int], within: float = 20.0) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        if not any(Path(f"/proc/{pid}").exists() and "(Z)" not in _state(pid) for pid in pids):
            return True
        time.sleep(0.05)
    return False


def _state(pid: int) -> str:
    try:
        return "(" + Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] + ")"
    except (OSError, IndexError):
        return "(gone)"


def test_a_killed_parallel_run_resumes_to_the_sequential_results(tmp_path, run_cli):
    """SIGKILL of the parent after two rows: its workers end by themselves, the folder holds a
    prefix of the episodes, and a resumed 2-worker run writes what one sequential run writes
    (no episode lost, none twice)."""
    out = tmp_path / "run"
    p, kids = _start_and_wait_for_rows(out, 2)
    assert len(kids) >= 2  # the two workers (and multiprocessing's resource tracker)
    p.kill()
    p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    assert _gone(kids), "worker processes outlived their killed parent"
    killed = [json.loads(line) for line in (out / "results.jsonl").read_bytes().splitlines()
              if line.endswith(b"}")]
    r = run_cli(*_cli(out, "--workers", "2")[3:])
    assert r.code == 0, r.err
    seq = run_cli(*_cli(tmp_path / "seq")[3:])
    assert seq.code == 0, seq.err
    assert 2 <= len(killed) < 12
    assert files(out) == files(tmp_path / "seq")
    rows = [json.loads(line) for line in (out / "results.jsonl").open()]
    assert len(rows) == len({r["episode"] for r in rows}) == 12
    assert rows[:len(killed)] == killed


def test_ctrl_c_stops_a_parallel_run_with_130_and_its_workers(tmp_path, run_cli):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it): the parent exits
    130 with nothing torn, the workers are gone, and the run resumes."""
    out = tmp_path / "run"
    # 100 episodes: the run is still going when the signal comes (an exit 0 would mean the
    # interrupt was ignored, not that it came too late)
    p, kids = _start_and_wait_for_rows(out, 1, episodes=25)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err.decode()
    assert "interrupted" in err.decode()
    assert _gone(kids, within=10), "worker processes outlived the interrupted run"
    assert (out / "results.jsonl").read_bytes().endswith(b"\n")
    assert _lines(out / "results.jsonl") < 100
    r = run_cli(*_cli(out, "--workers", "2", episodes=25)[3:])
    assert r.code == 0, r.err
    assert json.loads(r.out)["episodes"] == 100
