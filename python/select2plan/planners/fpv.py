"""FPV planners: Select2Plan with a VLM (``FPVPlanner``) and the privileged oracle
(``OracleFPVPlanner``, a non-VLM reference that follows the environment's shortest path).

Each decision maps the frame (annotated with the command semicircle and the compass inset) and
the episodic memory to one command number of the :class:`~select2plan.annotate.fpv.CommandSet`
(0 = DONE). A VLM answer that stays invalid after the client's repair turns is returned as a
failed decision (``command=None`` with the error), which the episode runner logs and skips.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from select2plan.envs.fpv_base import AgentState, FPVEnvironment, Observation
from select2plan.vlm.base import Usage, VLMError


@dataclass
class Decision:
    """One step's choice: the command (None when the planner failed), the objects it reports
    (name -> bearing, degrees, positive right), why, and its cost."""

    command: int | None
    objects: dict[str, float] = field(default_factory=dict)
    explanation: str = ""
    next_command: int | None = None
    usage: Usage = field(default_factory=Usage)
    latency_s: float = 0.0
    error: str | None = None
    transcript: dict[str, Any] | None = None


def _wrap180(a: float) -> float:
    w = (a + 180.0) % 360.0 - 180.0
    return 180.0 if w == -180.0 else w


def bearing_of(agent: AgentState, position: tuple[float, float, float]) -> float:
    """Bearing (degrees, positive = right) of a world point seen from the agent (AI2-THOR yaw:
    0 = +z, clockwise seen from above)."""
    dx = position[0] - agent.position[0]
    dz = position[2] - agent.position[2]
    azimuth = math.degrees(math.atan2(dx, dz))  # clockwise from +z
    return _wrap180(azimuth - agent.rotation)


def _same_pose(a: AgentState, b: AgentState) -> bool:
    """Same floor position (1 cm), yaw and camera horizon (0.5 degrees)."""
    return (math.dist((a.position[0], a.position[2]), (b.position[0], b.position[2])) <= 0.01
            and abs(_wrap180(a.rotation - b.rotation)) <= 0.5
            and abs(a.horizon - b.horizon) <= 0.5)


class OracleFPVPlanner:
    """The privileged reference (not a VLM, not Select2Plan): follows the environment's own
    shortest path when it offers one (``shortest_path_actions``: the command whose turn is
    nearest the path's next turn), else tries each movement command in the environment, keeps
    the one leaving the shortest geodesic distance to the target (``shortest_path_length``) and
    teleports back; DONE once the target is visible."""

    name = "oracle"

    def __init__(self, env: FPVEnvironment, commands: Any) -> None:
        self.env = env
        self.commands = commands

    def decide(self, obs: Observation, target: str, memory: Any, step: int) -> Decision:
        t0 = time.perf_counter()
        seen = {o.object_type: bearing_of(obs.agent, o.position)
                for o in obs.visible_objects(self.env.visibility_distance)}
        if target in seen:
            return Decision(0, seen, "oracle: the target is visible", latency_s=0.0)
        plan = getattr(self.env, "shortest_path_actions", None)
        if plan is not None:  # the environment's own shortest path: follow its next turn
            turn = 0.0
            for action, kw in plan(target):
                if action == "RotateRight":
                    turn += float(kw.get("degrees", 0))
                elif action == "RotateLeft":
                    turn -= float(kw.get("degrees", 0))
                else:
                    break
            turn = _wrap180(turn)
            want = max(-90.0, min(90.0, turn))
            cmd = min(self.commands.drawn,
                      key=lambda c: (abs(self.commands.turn(c) - want), abs(self.commands.turn(c))))
            return Decision(cmd, seen, f"oracle: the shortest path turns {turn:+.0f} degrees",
                            latency_s=time.perf_counter() - t0)
        best: tuple[float, int, tuple[float, bool, float]] | None = None
        here = obs.agent
        for cmd in self.commands.drawn:  # the movement commands (1..7 by default)
            # try the command for real, measure what is left, and go back (privileged)
            moved = False
            for action, kw in self.commands.actions(cmd):
                res = self.env.step(action, **kw)
                moved = moved or (action == "MoveAhead" and res.last_action_success)
            d = self.env.shortest_path_length(target, start=res.agent)
            back = self.env.step("Teleport", position=here.position, rotation=here.rotation,
                                 horizon=here.horizon)
            if not back.last_action_success or not _same_pose(back.agent, here):
                raise RuntimeError(f"oracle: teleport back to {here} failed "
                                   f"({back.error_message or back.agent})")
            # shortest remaining path first; then a command that moved; then the largest turn
            # (a blocked move still turns the agent: facing a wall, turning away is progress)
            key = (round(d, 9), not moved, -abs(self.commands.turn(cmd)))
            if math.isfinite(d) and (best is None or key < best[2]):
                best = (d, cmd, key)
        if best is None:
            return Decision(None, seen, error="oracle: no command leads toward the target",
                            latency_s=time.perf_counter() - t0)
        return Decision(best[1], seen, f"oracle: {best[0]:.2f} m left after command {best[1]}",
                        latency_s=time.perf_counter() - t0)


class FPVPlanner:
    """Select2Plan in the first-person setting: the annotated frame + compass + episodic
    memory + k retrieved FPV experiences as history, the VLM picks the command."""

    name = "select2plan"

    def __init__(self, vlm: Any, commands: Any, sampler: Any = None, *,
                 templates: Any = None) -> None:
        self.vlm = vlm
        self.commands = commands
        self.sampler = sampler
        self.templates = templates

    def _examples(self, frame: Any) -> list[Any]:
        from select2plan.memory import Filter
        from select2plan.prompts import Example, encode_png

        if self.sampler is None:
            return []
        picks = self.sampler.sample(frame, filter=Filter(setting="fpv"))
        mem = self.sampler.memory
        return [Example(image=encode_png(mem.image(p.record.annotated_image or p.record.image)),
                        answer=p.record.answer, room=p.record.room, source=p.record.source)
                for p in picks if p.record.answer is not None]

    def decide(self, obs: Observation, target: str, memory: Any, step: int) -> Decision:
        from select2plan.annotate.fpv import annotate_fpv
        from select2plan.planners.tpv import transcript_json
        from select2plan.prompts import encode_png
        from select2plan.prompts.fpv import build_fpv_conversation, fpv_answer_validator

        t0 = time.perf_counter()
        ann = annotate_fpv(obs.frame, self.commands, compass_inset=memory.compass.draw())
        conv = build_fpv_conversation(encode_png(ann.image), target, memory.text(),
                                      self._examples(obs.frame), templates=self.templates,
                                      commands=self.commands)
        try:
            reply = self.vlm.complete(conv, validate=fpv_answer_validator(self.commands))
        except VLMError as e:
            return Decision(None, error=f"{type(e).__name__}: {e}",
                            latency_s=time.perf_counter() - t0,
                            transcript=transcript_json(conv, getattr(e, "text", None)))
        d = reply.data
        objects = {str(o["name"]): float(o["bearing"]) for o in d.get("objects", [])}
        return Decision(int(d["current_command"]), objects, str(d.get("explanation", "")),
                        next_command=d.get("next_command"), usage=reply.usage,
                        latency_s=time.perf_counter() - t0,
                        transcript=transcript_json(conv, reply.text))
