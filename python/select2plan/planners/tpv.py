"""TPV planners: the Select2Plan pipeline (``TPVPlanner``) and a geometric, non-VLM baseline
(``GeometricPlanner``) with the same input and output.

Pipeline (paper, Methodology): frame + robot + goal + floor mask -> concentric keypoints ->
annotated frame -> retrieval of k experiences (MMR) -> history-injection prompt -> VLM ->
validated :class:`Plan` (labels, pixel path, dangerous labels, explanation, usage).
"""

from __future__ import annotations

import json
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from select2plan.keypoints import KeypointParams, Keypoints, shortest_paths
from select2plan.planners.base import Plan, TPVInput, transcript_json
from select2plan.prompts.tpv import PromptTemplates
from select2plan.vlm.base import VLMClient, VLMError

if TYPE_CHECKING:
    from select2plan.memory.retriever import Retriever

KeypointSettings = KeypointParams
"""Deprecated alias: the planners' keypoint layout is :class:`select2plan.keypoints.KeypointParams`
(default :meth:`~select2plan.keypoints.KeypointParams.default`: rings 45 px apart, 6 px
clearance). Note ``ring_spacing`` has no default there (it had one here)."""

__all__ = ["GeometricPlanner", "KeypointSettings", "Plan", "TPVInput", "TPVPlanner",
           "transcript_json"]


def _keypoints_of(settings: KeypointParams, inp: TPVInput) -> Keypoints:
    """The keypoints a planner lays on a frame that came without them."""
    return settings.compute(inp.floor_mask, inp.robot_xy)


class GeometricPlanner:
    """The geometric fallback: the shortest safe path over the keypoints to the one nearest the
    goal, from the floor mask alone. A non-VLM baseline (and the zero-model reference), not
    Select2Plan: it knows only the mask, so obstacles the mask misses are invisible to it.

    A keypoint is dangerous when its exact distance to non-floor is below ``danger_px``; edges
    join keypoints (and the robot) closer than ``neighbour`` ring spacings whose straight
    segment keeps ``danger_px`` from non-floor at every pixel along it.
    """

    name = "geometric-fallback"

    def __init__(self, *, keypoints: KeypointParams | None = None, danger_px: float = 14.0,
                 neighbour: float = 1.6, horizon: int = 4) -> None:
        if not (danger_px >= 0 and neighbour > 0 and horizon >= 1):
            raise ValueError("danger_px >= 0, neighbour > 0 and horizon >= 1 are required")
        self.settings = keypoints or KeypointParams.default()
        self.danger_px = danger_px
        self.neighbour = neighbour
        self.horizon = horizon

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """The shortest safe keypoint path toward the goal (an error when none gets nearer)."""
        from select2plan import floor_clearance

        t0 = time.perf_counter()
        kp = keypoints if keypoints is not None else _keypoints_of(self.settings, inp)
        edt = floor_clearance(inp.floor_mask)
        h, w = edt.shape

        def clear_at(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            c = np.clip(np.floor(xy[:, 0] + 0.5).astype(int), 0, w - 1)
            r = np.clip(np.floor(xy[:, 1] + 0.5).astype(int), 0, h - 1)
            return edt[r, c]

        pts = np.vstack([np.asarray(inp.robot_xy, np.float64)[None],
                         kp.xy.astype(np.float64)])
        danger = clear_at(pts[1:]) < self.danger_px
        dangerous = [int(v) for v in kp.labels[danger]]
        node_ok = np.concatenate([[True], ~danger])
        n = len(pts)
        radius = self.neighbour * self.settings.ring_spacing
        adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        robot_clear = float(clear_at(pts[:1])[0])
        for i in range(n):
            if not node_ok[i]:
                continue
            d = np.hypot(*(pts[i + 1:] - pts[i]).T)
            for j in (np.flatnonzero((d <= radius) & node_ok[i + 1:]) + i + 1).tolist():
                seg_len = float(np.hypot(*(pts[j] - pts[i])))
                steps = max(2, int(seg_len) + 1)
                line = pts[i] + np.linspace(0, 1, steps)[:, None] * (pts[j] - pts[i])
                need = min(self.danger_px, robot_clear) if i == 0 else self.danger_px
                if (clear_at(line) >= need).all():
                    adj[i].append((j, seg_len))
                    adj[j].append((i, seg_len))
        dist, prev = shortest_paths(adj)
        gx, gy = inp.goal[0], inp.goal[1]
        reach = np.flatnonzero(np.isfinite(dist[1:])) + 1
        labels: list[int] = []
        error = None
        if len(reach):
            gd = np.hypot(pts[reach, 0] - gx, pts[reach, 1] - gy)
            robot_gd = math.hypot(pts[0, 0] - gx, pts[0, 1] - gy)
            best = int(reach[np.lexsort((reach, gd))[0]])
            if float(np.min(gd)) < robot_gd:
                chain = []
                v = best
                while v > 0:
                    chain.append(int(kp.labels[v - 1]))
                    v = int(prev[v])
                labels = chain[::-1][: self.horizon]
            else:
                error = "no reachable keypoint is nearer the goal than the robot"
        else:
            error = "no keypoint is reachable from the robot without passing near an obstacle"
        path = kp.path(labels) if labels else kp.path([])
        expl = ("Geometric fallback (no VLM): shortest path over keypoints that keep "
                f"{self.danger_px:g} px from non-floor, toward the keypoint nearest the goal.")
        return Plan(labels=labels, pixel_path=path, dangerous=dangerous, explanation=expl,
                    planner=self.name, keypoints=kp, latency_s=time.perf_counter() - t0,
                    error=error)


class TPVPlanner:
    """Select2Plan in the third-person setting: retrieve, inject history, ask the VLM.

    ``sampler`` (a :class:`~select2plan.memory.retriever.Retriever`: the store's
    :class:`~select2plan.memory.Sampler` or a Qdrant one; None for zero-shot) supplies the
    in-context examples; each needs an annotated image and a recorded answer. A VLM failure
    (bad answers after the repair turns, HTTP errors after the retries, timeouts) is returned
    as a failed :class:`Plan` with ``error`` set and no labels, never as a silent default.
    """

    name = "select2plan"

    def __init__(self, vlm: VLMClient, sampler: Retriever | None = None, *,
                 templates: PromptTemplates | None = None,
                 keypoints: KeypointParams | None = None, horizon: int = 4,
                 scenario: str = "all", crop: bool = False,
                 goal_description: str = "the red circle on the floor") -> None:
        if horizon < 1:
            raise ValueError(f"horizon: must be at least 1, got {horizon}")
        self.vlm = vlm
        self.sampler = sampler
        self.templates = templates or PromptTemplates.load()
        self.settings = keypoints or KeypointParams.default()
        self.horizon = horizon
        self.scenario = scenario
        self.crop = crop
        self.goal_description = goal_description

    def examples(self, inp: TPVInput) -> tuple[list[Any], list[dict[str, Any]]]:
        """The in-context examples for a frame, and their summaries."""
        from select2plan.memory import QueryContext
        from select2plan.prompts import Example, encode_png

        if self.sampler is None or self.scenario == "zero-shot":
            return [], []
        q = QueryContext(uid=inp.uid, room=inp.room, episode=inp.episode, setting="tpv")
        picks = self.sampler.sample(inp.image, scenario=self.scenario, query=q)
        out, info = [], []
        for p in picks:
            r = p.record
            if r.answer is None:
                continue  # an unlabelled experience cannot be an example
            ref = r.annotated_image or r.image
            out.append(Example(image=encode_png(self.sampler.image(ref)), answer=r.answer,
                               room=r.room, source=r.source))
            info.append({"uid": r.uid, "row": p.row, "score": round(p.score, 6),
                         "room": r.room, "source": r.source, "image": ref})
        return out, info

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """Annotate, retrieve, ask the VLM; a failed plan (``error`` set) on a VLM failure."""
        from select2plan.annotate import annotate_tpv
        from select2plan.prompts import build_tpv_conversation, encode_png, tpv_answer_validator

        t0 = time.perf_counter()
        kp = keypoints if keypoints is not None else _keypoints_of(self.settings, inp)
        ann = annotate_tpv(inp.image, kp, goal=inp.goal, crop=self.crop)
        examples, info = self.examples(inp)
        conv = build_tpv_conversation(encode_png(ann.image), kp.labels.tolist(), examples,
                                      templates=self.templates, horizon=self.horizon,
                                      goal_description=self.goal_description)
        base = Plan(labels=[], pixel_path=kp.path([]), dangerous=[], explanation="",
                    planner=f"{self.name}:{self.vlm.model}", keypoints=kp, retrieved=info,
                    annotated=ann.image)
        try:
            reply = self.vlm.complete(conv, validate=tpv_answer_validator(
                kp.labels.tolist(), horizon=self.horizon))
        except VLMError as e:
            base.error = f"{type(e).__name__}: {e}"
            base.transcript = transcript_json(conv, getattr(e, "text", None))
            base.latency_s = time.perf_counter() - t0
            return base
        data = reply.data
        base.labels = [int(v) for v in data["labels"]]
        base.dangerous = [int(v) for v in data.get("dangerous", [])]
        base.explanation = str(data.get("explanation", ""))
        base.pixel_path = kp.path(base.labels)
        base.usage = reply.usage
        base.transcript = transcript_json(conv, reply.text)
        base.transcript["reply_json"] = json.loads(json.dumps(data))
        base.latency_s = time.perf_counter() - t0
        return base
