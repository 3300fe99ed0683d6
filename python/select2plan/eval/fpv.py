"""FPV ObjectNav evaluation: the episode runner, SR and SPL, and the run folder (manifest,
``episodes.csv``, ``summary.json``, ``report.html``, per-step frames with the overlay and
compass). Resumable like the TPV harness: finished episodes are kept in ``results.jsonl``.

Rules (paper, FPV setting): at most 25 steps; DONE (command 0) ends the episode; success when
an object of the target type is visible within the visibility distance when DONE is issued.
SPL as AI2-THOR's ``compute_spl``: ``mean_i S_i * L_i / max(P_i, L_i)`` with ``L_i`` the
shortest path length and ``P_i`` the length actually walked.
"""

from __future__ import annotations

import csv
import hashlib
import html
import io
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from select2plan.envs.fpv_base import EpisodeSpec, FPVEnvironment

EPISODE_COLUMNS = ["episode", "scene", "scene_type", "target", "success", "steps",
                   "path_length", "shortest_path_length", "spl", "done_issued", "failed_steps",
                   "input_tokens", "output_tokens", "error"]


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

    @property
    def spl(self) -> float:
        return spl_of(self.success, self.path_length, self.shortest_path_length)

    def row(self) -> dict[str, Any]:
        errors = [s.error for s in self.log if s.error]
        return {"episode": self.spec.episode_id, "scene": self.spec.scene,
                "scene_type": self.spec.scene_type, "target": self.spec.target,
                "success": int(self.success), "steps": self.steps,
                "path_length": round(self.path_length, 4),
                "shortest_path_length": round(self.shortest_path_length, 4),
                "spl": round(self.spl, 6), "done_issued": int(self.done_issued),
                "failed_steps": len(errors), "input_tokens": self.input_tokens,
                "output_tokens": self.output_tokens, "error": errors[0] if errors else "",
                "log": [s.__dict__ for s in self.log]}


def spl_of(success: bool, path_length: float, shortest: float) -> float:
    """One episode's SPL term (AI2-THOR ``compute_spl``): S * L / max(P, L)."""
    if not success:
        return 0.0
    denom = max(path_length, shortest)
    return 1.0 if denom <= 0 else shortest / denom


def sr_spl(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Success rate and SPL (fractions in [0, 1]) over episodes."""
    if not rows:
        return {"episodes": 0, "sr": 0.0, "spl": 0.0}
    return {"episodes": len(rows), "sr": sum(r["success"] for r in rows) / len(rows),
            "spl": sum(r["spl"] for r in rows) / len(rows)}


def run_episode(env: FPVEnvironment, planner: Any, spec: EpisodeSpec, commands: Any, *,
                max_steps: int = 25, grid_size: float = 0.25,
                frame_sink: Callable[[int, Any, Any], str | None] | None = None
                ) -> EpisodeResult:
    """One ObjectNav episode; a failed or unknown answer is logged as a failed step (no action),
    never raised."""
    from select2plan.memory.episodic import EpisodicMemory

    obs = env.reset(spec)
    shortest = env.shortest_path_length(spec.target)
    memory = EpisodicMemory(commands=commands, horizon=float(obs.agent.horizon))
    res = EpisodeResult(spec, False, 0, 0.0, shortest, False)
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
            res.success = any(o.object_type == spec.target
                              for o in obs.visible_objects(env.visibility_distance))
            res.log.append(StepLog(t, cmd, ["Done"], True, dec.objects, dec.explanation, None,
                                   frame_ref))
            break
        names, ok = [], True
        for action, kw in actions:
            before = obs.agent.position
            obs = env.step(action, **kw)
            names.append(action)
            ok = ok and obs.last_action_success
            if action == "MoveAhead" and obs.last_action_success:  # the distance walked
                res.path_length += math.dist((before[0], before[2]),
                                             (obs.agent.position[0], obs.agent.position[2]))
        memory.update(cmd, actions, dec.objects)
        memory.horizon = float(obs.agent.horizon)  # the real tilt (a LookUp can fail)
        res.log.append(StepLog(t, cmd, names, ok, dec.objects, dec.explanation,
                               None if ok else obs.error_message or "action failed", frame_ref))
    return res


class FPVEvaluation:
    """Run episodes into a run folder (resumable; one line per finished episode)."""

    def __init__(self, env: FPVEnvironment, planner: Any, commands: Any,
                 episodes: Sequence[EpisodeSpec], out: str | Path, config: dict[str, Any], *,
                 max_steps: int = 25, grid_size: float = 0.25,
                 progress: Callable[[int, int], None] | None = None) -> None:
        self.env, self.planner, self.commands = env, planner, commands
        self.episodes = list(episodes)
        self.out = Path(out)
        self.config = dict(config)
        self.max_steps, self.grid_size, self.progress = max_steps, grid_size, progress
        self.run_id = hashlib.sha256(json.dumps(self.config, sort_keys=True).encode()
                                     ).hexdigest()[:16]

    def _frames(self, episode: str) -> Callable[[int, Any, Any], str | None]:
        import cv2

        from select2plan.annotate.fpv import annotate_fpv

        d = self.out / "frames" / episode
        d.mkdir(parents=True, exist_ok=True)

        def sink(t: int, obs: Any, memory: Any) -> str | None:
            ann = annotate_fpv(obs.frame, self.commands, compass_inset=memory.compass.draw())
            name = f"frames/{episode}/{t:02d}.jpg"
            cv2.imwrite(str(self.out / name), ann.image, [cv2.IMWRITE_JPEG_QUALITY, 80])
            return name

        return sink

    def run(self) -> dict[str, Any]:
        import select2plan

        self.out.mkdir(parents=True, exist_ok=True)
        manifest = self.out / "manifest.json"
        if manifest.exists():
            old = json.loads(manifest.read_text())
            if old.get("run_id") != self.run_id:
                raise ValueError(f"{self.out}: holds run {old.get('run_id')} with another "
                                 "configuration; use a new --out (nothing was changed)")
        else:
            manifest.write_text(json.dumps({"run_id": self.run_id,
                                            "package_version": select2plan.__version__,
                                            **self.config, "max_steps": self.max_steps,
                                            "episodes": [e.episode_id for e in self.episodes]},
                                           indent=1))
        results = self.out / "results.jsonl"
        done: dict[str, dict[str, Any]] = {}
        if results.exists():
            data = results.read_bytes()
            if data and not data.endswith(b"\n"):
                os.truncate(results, data.rfind(b"\n") + 1)
            for line in results.read_text().splitlines():
                try:
                    r = json.loads(line)
                    done[r["episode"]] = r
                except (json.JSONDecodeError, KeyError):
                    continue
        for i, spec in enumerate(self.episodes):
            if spec.episode_id in done:
                continue
            res = run_episode(self.env, self.planner, spec, self.commands,
                              max_steps=self.max_steps, grid_size=self.grid_size,
                              frame_sink=self._frames(spec.episode_id))
            row = res.row()
            with open(results, "a") as f:
                f.write(json.dumps(row) + "\n")
                f.flush()
                os.fsync(f.fileno())
            done[spec.episode_id] = row
            if self.progress:
                self.progress(i + 1, len(self.episodes))
        rows = [done[e.episode_id] for e in self.episodes if e.episode_id in done]
        return self.write_outputs(rows)

    def write_outputs(self, rows: list[dict[str, Any]]) -> dict[str, Any]:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=EPISODE_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
        (self.out / "episodes.csv").write_text(buf.getvalue())
        per_type = {t: sr_spl([r for r in rows if r["scene_type"] == t])
                    for t in sorted({r["scene_type"] for r in rows})}
        summary = {"run_id": self.run_id, **{k: self.config.get(k) for k in
                                             ("env", "planner", "model", "objects", "scenes")},
                   **sr_spl(rows), "per_scene_type": per_type,
                   "failed_steps": sum(r["failed_steps"] for r in rows),
                   "input_tokens": sum(r["input_tokens"] for r in rows)}
        (self.out / "summary.json").write_text(json.dumps(summary, indent=1))
        self._report(rows, summary)
        return summary

    def _report(self, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
        cards = []
        for r in rows:
            steps = "".join(
                f'<div class="s"><img src="{html.escape(s["frame"] or "")}"><br>{s["step"]}: '
                f'cmd {s["command"]} {html.escape(" ".join(s["actions"]))}'
                f'{" <b>" + html.escape(s["error"]) + "</b>" if s["error"] else ""}</div>'
                for s in r["log"])
            cards.append(f'<h3>{html.escape(r["episode"])}: find {html.escape(r["target"])} in '
                         f'{html.escape(r["scene"])} ({html.escape(r["scene_type"])}) - '
                         f'{"success" if r["success"] else "failure"}, {r["steps"]} steps, '
                         f'SPL {r["spl"]:.2f}</h3>{steps}')
        table = "".join(f"<tr><td>{html.escape(t)}</td><td>{v['sr']:.3f}</td>"
                        f"<td>{v['spl']:.3f}</td><td>{v['episodes']}</td></tr>"
                        for t, v in summary["per_scene_type"].items())
        (self.out / "report.html").write_text(f"""<!doctype html><html><head><meta charset="utf-8">
<title>FPV evaluation {summary['run_id']}</title><style>body{{font-family:sans-serif}}
.s{{display:inline-block;width:170px;font-size:11px;vertical-align:top;margin:2px}}
.s img{{width:160px}}td{{padding:2px 10px}}</style></head><body>
<h1>FPV ObjectNav: {html.escape(str(summary.get('planner')))} on
{html.escape(str(summary.get('env')))}</h1>
<p>SR {summary['sr']:.3f}, SPL {summary['spl']:.3f} over {summary['episodes']} episodes;
{summary['failed_steps']} failed steps. Frames show the command overlay and the compass.</p>
<table><tr><th>scene type</th><th>SR</th><th>SPL</th><th>episodes</th></tr>{table}</table>
{''.join(cards)}</body></html>""")


def fpv_table(dirs: Sequence[str | Path]) -> str:
    """SR / SPL per scene type for several runs (e.g. the 4 evaluation sets), like the paper."""
    types: list[str] = []
    runs = []
    for d in dirs:
        s = json.loads((Path(d) / "summary.json").read_text())
        runs.append((Path(d).name, s))
        types += [t for t in s["per_scene_type"] if t not in types]
    head = "| run | " + " | ".join(f"{t} SR / SPL" for t in types) + " | all SR / SPL |"
    lines = [head, "|" + " --- |" * (len(types) + 2)]
    for name, s in runs:
        per = s["per_scene_type"]
        cells = [f"{per[t]['sr'] * 100:.2f} / {per[t]['spl'] * 100:.2f}" if t in per else "-"
                 for t in types]
        lines.append(f"| {name} | " + " | ".join(cells) +
                     f" | {s['sr'] * 100:.2f} / {s['spl'] * 100:.2f} |")
    return "\n".join(lines)

