"""FPV ObjectNav evaluation: the episode runner and the run folder (manifest, ``episodes.csv``,
``summary.json`` with the number of episodes and of failed ones, ``report.html``, per-step frames
with the overlay and compass). The folder is the shared core (:mod:`select2plan.eval.runfolder`:
locked, resumable, one line per finished episode); SR and SPL live in
:mod:`select2plan.eval.metrics` (``spl_of`` and ``sr_spl`` stay importable from here).

Rules (paper, FPV setting): at most 25 steps; DONE (command 0) ends the episode; success when
an object of the target type is ``visible`` when DONE is issued (AI2-THOR's flag, which already
means "in view, unoccluded, within ``visibilityDistance``"). An episode whose setup or a step
fails in the environment is an error row (``env_error``; it counts as a failure) and the run
goes on.
SPL as AI2-THOR's ``compute_spl``: ``mean_i S_i * L_i / max(P_i, L_i)`` with ``L_i`` the
shortest path length and ``P_i`` the length actually walked.

Workers (``eval fpv --workers N``): N environments run episodes side by side, each with its own
environment and policy built by a worker factory (:class:`FPVWorker`): processes for the offline
environment (its raycaster is Python, so one process per core), threads for AI2-THOR (one
Controller each; the simulation runs in that Controller's Unity process). The parent is the one
writer of the run folder: it hands out episodes in order and appends the rows in episode order,
holding a row that finished early until the ones before it are written, so ``results.jsonl`` is
at every moment what the sequential run would have written (a prefix of the episode list), a
killed run resumes as a sequential one does, and the outputs equal the sequential run's
wherever the episodes do not depend on time (the oracle). A row held back when the run is
killed is not recorded (at most ``2 N - 1`` of them; its episode runs again on resume).
"""

from __future__ import annotations

import csv
import io
import json
import math
import multiprocessing
import pickle
import signal
import threading
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from select2plan._deps import cv2_module
from select2plan.envs.fpv.base import EpisodeSpec, FPVEnvironment
from select2plan.errors import InputError, Select2PlanError
from select2plan.eval import report
from select2plan.eval.comparison import fpv_table
from select2plan.eval.metrics import spl_of, sr_spl
from select2plan.eval.runfolder import Row, RunFolder, failure_summary, git_commit

EPISODE_COLUMNS = ["episode", "scene", "scene_type", "target", "success", "steps",
                   "path_length", "shortest_path_length", "spl", "done_issued", "failed_steps",
                   "planner_failed_steps", "input_tokens", "output_tokens", "error", "env_error"]


@dataclass
class StepLog:
    """One step of an episode (what the report shows)."""

    step: int
    command: int | None
    actions: list[str]
    success: bool
    objects: dict[str, float]
    explanation: str
    error: str | None = None
    frame: str | None = None
    next_command: int | None = None  # the answer's plan for the step after (paper: current + next)


@dataclass
class EpisodeResult:
    """The outcome of one episode."""

    spec: EpisodeSpec
    success: bool
    steps: int
    path_length: float
    shortest_path_length: float
    done_issued: bool
    log: list[StepLog] = field(default_factory=list)
    input_tokens: int = 0
    output_tokens: int = 0
    env_error: str = ""  # the environment failed (setup or a step raised): an error row

    @property
    def spl(self) -> float:
        return spl_of(self.success, self.path_length, self.shortest_path_length)

    def row(self) -> dict[str, Any]:
        errors = [s.error for s in self.log if s.error]
        planner_failed = sum(1 for s in self.log if s.command is None)
        return {"episode": self.spec.episode_id, "scene": self.spec.scene,
                "scene_type": self.spec.scene_type, "target": self.spec.target,
                "success": int(self.success), "steps": self.steps,
                "path_length": round(self.path_length, 4),
                "shortest_path_length": round(self.shortest_path_length, 4),
                "spl": round(self.spl, 6), "done_issued": int(self.done_issued),
                "failed_steps": len(errors), "planner_failed_steps": planner_failed,
                "input_tokens": self.input_tokens,
                "output_tokens": self.output_tokens,
                "error": self.env_error or (errors[0] if errors else ""),
                "env_error": self.env_error, "log": [s.__dict__ for s in self.log]}


def planner_failed_steps(row: Row) -> int:
    """Steps of an episode row where the planner gave no usable command (it raised, reported
    an error, or answered an unknown command); a blocked move is not a planner failure."""
    if "planner_failed_steps" in row:
        return int(row["planner_failed_steps"])
    return sum(1 for s in row.get("log", []) if s.get("command") is None)


def episode_failed(row: Row) -> bool:
    """An episode failed when the planner failed at any of its steps or the environment
    failed (an error row)."""
    return planner_failed_steps(row) > 0 or bool(row.get("env_error"))


def _row_error(row: Row) -> str | None:
    """The error that made an episode row fail: the environment's, else the first planner
    failure's."""
    if row.get("env_error"):
        return str(row["env_error"])
    return next((s["error"] for s in row.get("log", [])
                 if s.get("command") is None and s.get("error")), None)


def run_episode(env: FPVEnvironment, planner: Any, spec: EpisodeSpec, commands: Any, *,
                max_steps: int = 25, grid_size: float = 0.25,
                frame_sink: Callable[[int, Any, Any], str | None] | None = None
                ) -> EpisodeResult:
    """One ObjectNav episode; a failed or unknown answer is logged as a failed step (no action),
    never raised. An environment that cannot set the episode up (a refused start, no shortest
    path) or a step that raises ends the episode as an error row (``env_error``); only an
    environment that fails with something other than a select2plan error at reset (the
    simulator did not start) raises."""
    from select2plan.memory.episodic import EpisodicMemory

    res = EpisodeResult(spec, False, 0, 0.0, 0.0, False)
    try:
        obs = env.reset(spec)
    except Select2PlanError as e:
        res.env_error = f"reset: {type(e).__name__}: {e}"
        return res
    try:
        res.shortest_path_length = float(env.shortest_path_length(spec.target))
    except Exception as e:  # no path from this start: an error row, the run goes on
        res.env_error = f"shortest path: {type(e).__name__}: {e}"
        return res
    memory = EpisodicMemory(commands=commands, horizon=float(obs.agent.horizon))
    for t in range(max_steps):
        try:
            dec = planner.decide(obs, spec.target, memory, t)
        except Exception as e:  # a broken planner step must not end the evaluation
            dec = None
            err = f"{type(e).__name__}: {e}"
        else:
            err = dec.error
        frame_ref = frame_sink(t, obs, memory) if frame_sink else None
        if dec is not None:
            res.input_tokens += dec.usage.input_tokens
            res.output_tokens += dec.usage.output_tokens
        cmd = None if dec is None else dec.command
        if cmd is not None:
            try:
                actions = commands.actions(cmd)
            except ValueError as e:
                err, cmd = f"unknown command {cmd}: {e}", None
        res.steps = t + 1
        if cmd is None:
            res.log.append(StepLog(t, None, [], False, {} if dec is None else dec.objects,
                                   "" if dec is None else dec.explanation, err, frame_ref))
            continue
        if commands.is_done(cmd):
            res.done_issued = True
            res.success = obs.sees(spec.target)
            res.log.append(StepLog(t, cmd, ["Done"], True, dec.objects, dec.explanation, None,
                                   frame_ref, dec.next_command))
            break
        names, ok = [], True
        try:
            for action, kw in actions:
                before = obs.agent.position
                obs = env.step(action, **kw)
                names.append(action)
                ok = ok and obs.last_action_success
                if obs.last_action_success:  # the distance walked (continuous moves too)
                    res.path_length += math.dist((before[0], before[2]),
                                                 (obs.agent.position[0], obs.agent.position[2]))
        except Exception as e:  # the simulator raised: this episode ends as an error row
            res.env_error = f"step {t} ({' '.join(names + [action])}): {type(e).__name__}: {e}"
            res.log.append(StepLog(t, cmd, names, False, dec.objects, dec.explanation,
                                   res.env_error, frame_ref, dec.next_command))
            break
        memory.update(cmd, actions, dec.objects, next_command=dec.next_command)
        memory.horizon = float(obs.agent.horizon)  # the real tilt (a LookUp can fail)
        res.log.append(StepLog(t, cmd, names, ok, dec.objects, dec.explanation,
                               None if ok else obs.error_message or "action failed", frame_ref,
                               dec.next_command))
    return res


# ---- workers ----------------------------------------------------------------------------------

Parallel = Literal["process", "thread"]


class WorkerError(Select2PlanError, RuntimeError):
    """An FPV worker process died (a crash, a kill) or what it raised cannot travel to the
    parent; the rows written so far stay valid and a re-run resumes."""


def _nothing() -> None:
    return None


@dataclass
class FPVWorker:
    """One worker's environment and policy (its own simulator: an offline environment, an
    AI2-THOR Controller) and what releases them when the worker ends."""

    env: FPVEnvironment
    planner: Any
    close: Callable[[], None] = _nothing


WorkerFactory = Callable[[int], FPVWorker]
"""Builds worker ``i``'s :class:`FPVWorker`. For ``parallel="process"`` it must be picklable
(a module-level function, a dataclass such as :class:`select2plan.factory.FPVWorkerSpec`): each
worker process calls it for itself."""


@dataclass(frozen=True)
class FrameWriter:
    """Writes the annotated frame of each step to ``frames/<episode>/<step>.jpg`` under
    ``out`` (overlay and compass); picklable, so a worker process writes its own episodes'."""

    out: Path
    commands: Any
    hfov: float

    def sink(self, episode: str) -> Callable[[int, Any, Any], str | None]:
        """The ``frame_sink`` of :func:`run_episode` for one episode."""
        cv2 = cv2_module()

        from select2plan.annotate.fpv import annotate_fpv

        d = self.out / "frames" / episode
        d.mkdir(parents=True, exist_ok=True)

        def sink(t: int, obs: Any, memory: Any) -> str | None:
            ann = annotate_fpv(obs.frame, self.commands,
                               compass_inset=memory.compass.draw(fov=self.hfov))
            name = f"frames/{episode}/{t:02d}.jpg"
            cv2.imwrite(str(self.out / name), ann.image, [cv2.IMWRITE_JPEG_QUALITY, 80])
            return name

        return sink


@dataclass(frozen=True)
class EpisodeJob:
    """What every episode of a run shares (sent once to each worker)."""

    commands: Any
    frames: FrameWriter
    max_steps: int
    grid_size: float

    def run(self, worker: FPVWorker, spec: EpisodeSpec) -> Row:
        """One episode on ``worker``: its row, as the sequential loop records it."""
        return run_episode(worker.env, worker.planner, spec, self.commands,
                           max_steps=self.max_steps, grid_size=self.grid_size,
                           frame_sink=self.frames.sink(spec.episode_id)).row()


def _portable(e: BaseException, where: str) -> BaseException:
    """``e`` with the worker's traceback as a note, or, when it cannot be pickled (it travels
    to the parent through a pipe), a :class:`WorkerError` that says what it was."""
    e.add_note(f"in {where}:\n{''.join(traceback.format_exception(e)).rstrip()}")
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:
        return WorkerError(f"{where}: {type(e).__name__}: {e}")
    return e


def _serve(index: int, worker: FPVWorker | WorkerFactory, job: EpisodeJob, conn: Any) -> None:
    """A worker's loop on its pipe to the parent: say ``("ready", -1, None)`` (or
    ``("failed", -1, error)``), then for each ``(position, episode)`` received answer
    ``("row", position, row)`` or ``("failed", position, error)`` and stop; ``None`` or a
    closed pipe (the parent is gone) ends it. Each message is written before the next step,
    so a worker that crashes loses nothing it said. ``worker`` is a factory in a worker
    process (built and closed here, SIGINT ignored: the parent handles it) or, in a thread,
    a worker the parent built and closes."""
    in_process = not isinstance(worker, FPVWorker)
    if in_process:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    where = f"FPV worker {index}"
    try:
        try:
            w = worker if isinstance(worker, FPVWorker) else worker(index)
        except BaseException as e:
            conn.send(("failed", -1, _portable(e, where)))
            return
        try:
            conn.send(("ready", -1, None))
            while (item := conn.recv()) is not None:
                pos, spec = item
                try:
                    row = job.run(w, spec)
                except BaseException as e:
                    conn.send(("failed", pos, _portable(e, f"{where}, episode "
                                                         f"{spec.episode_id}")))
                    return
                conn.send(("row", pos, row))
        finally:
            if w is not worker:
                try:
                    w.close()
                except Exception:  # a worker that cannot release its simulator still ends
                    pass
    except (EOFError, OSError):  # the parent closed the pipe or is gone
        return
    finally:
        conn.close()


class _Pool:
    """N workers (processes or threads), each on its own pipe to the parent."""

    def __init__(self, n: int, parallel: Parallel, make_worker: WorkerFactory,
                 job: EpisodeJob, first: FPVWorker | None) -> None:
        self.built: list[FPVWorker] = []  # thread workers the parent built (and closes)
        self.procs: list[Any] = []
        self.threads: list[threading.Thread] = []
        self.conns: list[Any] = []
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        try:
            for i in range(n):
                here, there = ctx.Pipe()
                self.conns.append(here)
                if parallel == "process":
                    p = ctx.Process(target=_serve, name=f"select2plan-fpv-worker-{i}",
                                    args=(i, make_worker, job, there), daemon=True)
                    with _sigint_ignored():  # inherited: a Ctrl-C reaches the parent only
                        p.start()
                    self.procs.append(p)
                    there.close()
                    continue
                w = first if i == 0 and first is not None else make_worker(i)
                if w is not first:
                    self.built.append(w)
                t = threading.Thread(target=_serve, name=f"select2plan-fpv-worker-{i}",
                                     args=(i, w, job, there), daemon=True)
                t.start()
                self.threads.append(t)
        except BaseException:
            self.close(graceful=False)
            raise

    def exit_code(self, i: int) -> int | None:
        """Worker ``i``'s exit code (processes; None for a thread or one still running)."""
        if i >= len(self.procs):
            return None
        self.procs[i].join(timeout=5)
        return self.procs[i].exitcode

    def close(self, *, graceful: bool) -> None:
        """End the workers: ``graceful`` asks each to stop and waits; otherwise processes are
        terminated and threads abandoned (daemons, their pipes closed). The simulators of
        the thread workers the parent built are closed in both cases."""
        for c in self.conns:
            try:
                if graceful:
                    c.send(None)
            except OSError:
                pass
        for t in self.threads:
            t.join(timeout=60 if graceful else 0)
        for p in self.procs:
            if graceful:
                p.join(timeout=30)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join()
        for c in self.conns:
            c.close()
        for w in self.built:
            try:
                w.close()
            except Exception:
                pass


class _sigint_ignored:
    """SIGINT ignored inside the block (in the main thread; elsewhere a no-op), so the worker
    process started in it ignores it from its first instruction (an ignored signal survives
    exec, and Python then installs no KeyboardInterrupt handler)."""

    def __enter__(self) -> None:
        self._old: Any = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, signal.SIG_IGN)

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def run_parallel(todo: Sequence[tuple[int, EpisodeSpec]], commit: Callable[[int, Row], None],
                 *, workers: int, parallel: Parallel, make_worker: WorkerFactory,
                 job: EpisodeJob, first: FPVWorker | None = None) -> None:
    """Run the episodes ``todo`` (``(index, spec)`` in order) on ``workers`` workers and call
    ``commit(index, row)`` in the order of ``todo`` (a row that finished early waits for the
    ones before it; at most ``2 * workers`` episodes are out at once). The first failure
    (an episode that raised, a worker that could not start or died) stops the hand-out; the
    episodes before it finish and are committed, then it is raised.
    ``first``: a worker the caller already has (thread workers only: worker 0)."""
    from multiprocessing.connection import wait

    if not todo:
        return
    n = min(workers, len(todo))
    window = 2 * n
    pool = _Pool(n, parallel, make_worker, job, first)
    graceful = False
    try:
        sent = committed = 0
        held: dict[int, Row] = {}
        idle: list[int] = []  # workers that said "ready" and run nothing
        running: dict[int, int] = {}  # worker -> position
        live = set(range(n))
        failure: tuple[int, BaseException] | None = None

        def fail(at: int, e: BaseException) -> None:
            nonlocal failure
            if failure is None or at < failure[0]:
                failure = (at, e)

        while committed < len(todo):
            while failure is None and idle and sent < len(todo) and sent - committed < window:
                w = idle.pop(0)
                pool.conns[w].send((sent, todo[sent][1]))
                running[w] = sent
                sent += 1
            if failure is not None and (committed >= failure[0] or not running or not live):
                break  # nothing before the failure is still to come
            if not live:
                raise WorkerError("every FPV worker ended before the episodes were done")
            for ready in wait([pool.conns[i] for i in sorted(live)]):
                w = pool.conns.index(ready)
                try:
                    message: tuple[str, int, Any] = pool.conns[w].recv()
                    kind, pos, payload = message
                except (EOFError, OSError):
                    live.discard(w)
                    at = running.pop(w, None)
                    what = (f"while running episode {todo[at][1].episode_id}"
                            if at is not None else "before its first episode")
                    fail(committed if at is None else at, WorkerError(
                        f"FPV worker {w} died (exit code {pool.exit_code(w)}) {what}; the "
                        "episodes recorded so far are kept, re-run to resume"))
                    continue
                running.pop(w, None)
                if kind == "ready":
                    idle.append(w)
                elif kind == "row":
                    idle.append(w)
                    held[pos] = payload
                    while committed in held:
                        commit(todo[committed][0], held.pop(committed))
                        committed += 1
                else:  # "failed": the worker has ended
                    live.discard(w)
                    fail(pos if pos >= 0 else len(todo), payload)
        if failure is not None:
            raise failure[1]
        graceful = True
    finally:
        pool.close(graceful=graceful)


class FPVEvaluation:
    """Run episodes into a run folder (:mod:`select2plan.eval.runfolder`: locked, atomic
    manifest, resumable with one line per finished episode).

    ``workers`` > 1 runs that many episodes side by side (see the module docs): each worker
    gets its own environment and policy from ``make_worker`` (required then), in worker
    processes (``parallel="process"``) or threads (``"thread"``; worker 0 is ``env`` and
    ``planner``). The number of workers is not part of the run's identity: a run resumes
    with any number of them."""

    def __init__(self, env: FPVEnvironment, planner: Any, commands: Any,
                 episodes: Sequence[EpisodeSpec], out: str | Path, config: dict[str, Any], *,
                 max_steps: int = 25, grid_size: float = 0.25,
                 progress: Callable[[int, int], None] | None = None, workers: int = 1,
                 make_worker: WorkerFactory | None = None,
                 parallel: Parallel = "process") -> None:
        import select2plan

        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers: must be an integer of at least 1, got {workers!r}")
        if workers > 1 and make_worker is None:
            raise InputError(f"workers: {workers} workers need make_worker (each builds its "
                             "own environment and policy)")
        if parallel not in ("process", "thread"):
            raise InputError(f"parallel: must be 'process' or 'thread', got {parallel!r}")
        self.env, self.planner, self.commands = env, planner, commands
        self.episodes = list(episodes)
        self.out = Path(out)
        self.config = dict(config)
        self.max_steps, self.grid_size, self.progress = max_steps, grid_size, progress
        self.workers, self.make_worker, self.parallel = workers, make_worker, parallel
        self.folder: RunFolder[str] = RunFolder(
            self.out, {**self.config, "max_steps": max_steps},
            key=lambda r: str(r["episode"]),
            extra={"package_version": select2plan.__version__, "git_commit": git_commit(),
                   "episodes": [e.episode_id for e in self.episodes]})
        self.run_id = self.folder.run_id

    @property
    def hfov(self) -> float:
        """The environment's horizontal field of view in degrees, for the compass (AI2-THOR's
        ``fieldOfView`` is vertical: the adapter converts it)."""
        from select2plan.envs.fpv.base import horizontal_fov_of

        return horizontal_fov_of(self.env)

    def run(self) -> dict[str, Any]:
        """Run every episode not yet recorded (in order; on ``workers`` workers side by side),
        then write the derived outputs."""
        with self.folder:
            done = self.folder.done()
            todo = [(i, spec) for i, spec in enumerate(self.episodes)
                    if spec.episode_id not in done]
            job = EpisodeJob(self.commands, FrameWriter(self.out, self.commands, self.hfov),
                       self.max_steps, self.grid_size)

            def commit(i: int, row: Row) -> None:
                self.folder.append(row)
                done[self.episodes[i].episode_id] = row
                if self.progress:
                    self.progress(i + 1, len(self.episodes))

            if self.workers == 1 or len(todo) <= 1:
                here = FPVWorker(self.env, self.planner)
                for i, spec in todo:
                    commit(i, job.run(here, spec))
            else:
                assert self.make_worker is not None
                run_parallel(todo, commit, workers=self.workers, parallel=self.parallel,
                             make_worker=self.make_worker, job=job,
                             first=FPVWorker(self.env, self.planner)
                             if self.parallel == "thread" else None)
            rows = [done[e.episode_id] for e in self.episodes if e.episode_id in done]
            return self.write_outputs(rows)

    def write_outputs(self, rows: list[dict[str, Any]]) -> dict[str, Any]:
        """episodes.csv, summary.json and report.html from the episode rows."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=EPISODE_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({**r, "planner_failed_steps": planner_failed_steps(r)})
        self.folder.write_text("episodes.csv", buf.getvalue())
        per_type = {t: sr_spl([r for r in rows if r["scene_type"] == t])
                    for t in sorted({r["scene_type"] for r in rows})}
        failed = [r for r in rows if episode_failed(r)]
        first_error = next((e for e in map(_row_error, failed) if e), None)
        summary = {"kind": "fpv", "run_id": self.run_id,
                   **{k: self.config.get(k) for k in
                      ("env", "planner", "model", "objects", "scenes")},
                   **sr_spl(rows), "per_scene_type": per_type,
                   "failed_steps": sum(r["failed_steps"] for r in rows),
                   "env_errors": sum(1 for r in rows if r.get("env_error")),
                   **failure_summary(len(rows), len(failed), first_error, unit="episode"),
                   "input_tokens": sum(r["input_tokens"] for r in rows)}
        self.folder.write_text("summary.json", json.dumps(summary, indent=1))
        self._report(rows, summary)
        return summary

    def _report(self, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        esc = report.esc
        body: list[str] = [report.Markup(
            f"<h1>FPV ObjectNav: {esc(summary.get('planner'))} on {esc(summary.get('env'))}"
            "</h1>")]
        if summary.get("warning"):
            body.append(report.warning(summary["warning"]))
        body.append(report.Markup(
            f"<p>SR {summary['sr']:.3f}, SPL {summary['spl']:.3f} over {summary['episodes']} "
            f"episodes; {summary['failed_rows']} episodes with a planner failure, "
            f"{summary['failed_steps']} failed steps. Frames show the command overlay and "
            "the compass.</p>"))
        per = summary["per_scene_type"]
        body.append(report.table(
            ["scene type", "SR", "SPL", "episodes"],
            [[t, v["sr"], v["spl"], v["episodes"]] for t, v in per.items()],
            caption="Success rate and SPL per scene type"))
        if per:
            body.append(report.bar_chart(
                list(per), {"SR": [v["sr"] for v in per.values()],
                            "SPL": [v["spl"] for v in per.values()]},
                title="Success rate and SPL per scene type", y_label="fraction of episodes",
                y_max=1.0))
        body.append(report.table(
            ["episode", "scene", "scene type", "target", "success", "steps", "path (m)",
             "shortest (m)", "SPL", "planner failures", "error"],
            ([r["episode"], r["scene"], r["scene_type"], r["target"],
              "yes" if r["success"] else "no", r["steps"], r["path_length"],
              r["shortest_path_length"], r["spl"], planner_failed_steps(r), r.get("error") or ""]
             for r in rows), caption="Every episode"))
        for r in rows:
            steps = "".join(
                f'<div class="s">{report.image(s["frame"] or "", "step " + str(s["step"]))}<br>'
                f'{s["step"]}: cmd {s["command"]} {esc(" ".join(s["actions"]))}'
                f'{" <b>" + esc(s["error"]) + "</b>" if s["error"] else ""}</div>'
                for s in r["log"])
            body.append(report.Markup(
                f'<h3>{esc(r["episode"])}: find {esc(r["target"])} in {esc(r["scene"])} '
                f'({esc(r["scene_type"])}) - {"success" if r["success"] else "failure"}, '
                f'{r["steps"]} steps, SPL {r["spl"]:.2f}</h3>{steps}'))
        report.write_page(self.out / "report.html", f"FPV evaluation {summary['run_id']}", body,
                          css=".s{display:inline-block;width:170px;font-size:11px;"
                              "vertical-align:top;margin:2px}.s img{width:160px}")


__all__ = ["EPISODE_COLUMNS", "EpisodeJob", "EpisodeResult", "FPVEvaluation", "FPVWorker",
           "FrameWriter", "Parallel", "StepLog", "WorkerError", "WorkerFactory", "episode_failed",
           "fpv_table", "planner_failed_steps", "run_episode", "run_parallel", "spl_of",
           "sr_spl"]
