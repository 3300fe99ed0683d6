"""The planner seams: what a planner takes and returns, and the two protocols every planner
implements.

- TPV (third person): a :class:`TPVPlannerProtocol` maps a :class:`TPVInput` (frame, robot,
  goal, floor mask; optionally the frame's keypoints) to a :class:`Plan` (keypoint labels and
  their pixel path). Select2Plan (:class:`~select2plan.planners.tpv.TPVPlanner`), the geometric
  fallback and the synthetic world's oracle all implement it, and the closed loop
  (:func:`select2plan.envs.run_closed_loop`) and the TPV evaluation take any of them.
- FPV (first person): an :class:`FPVPolicy` maps an observation, the target and the episodic
  memory to a :class:`Decision` (one command number).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from select2plan.camera_model import CameraModel
from select2plan.envs.fpv.base import Observation
from select2plan.keypoints import Keypoints
from select2plan.memory.episodic import EpisodicMemory
from select2plan.vlm.base import Conversation, Exchange, Usage


@dataclass(frozen=True)
class TPVInput:
    """One frame to plan for: BGR image, robot pixel (x, y), goal (x, y, radius) in pixels,
    floor mask (True = floor). ``room`` / ``episode`` / ``uid`` feed the retrieval scenarios;
    ``floor_homography`` (3x3 image pixel -> floor plane, when known) lets geometric planners
    measure clearance and cost-to-go in floor units; ``camera_model`` (the frame's camera, when
    known: synthetic frames, dataset v3 records) lets the geometric fallback tell floor hidden
    behind furniture from furniture (None: the mask alone)."""

    image: npt.NDArray[np.uint8]
    robot_xy: tuple[float, float]
    goal: tuple[float, float, float]
    floor_mask: npt.NDArray[np.bool_]
    room: str | None = None
    episode: str | None = None
    uid: str | None = None
    floor_homography: npt.NDArray[np.float64] | None = None
    camera_model: CameraModel | None = None


@dataclass
class Plan:
    """A plan: keypoint labels to drive through (0 = the robot, not included) and their pixel
    path from the robot; the labels judged dangerous; why; cost; what was retrieved; the
    transcript of the exchange (images replaced by their sha256)."""

    labels: list[int]
    pixel_path: npt.NDArray[np.float32]
    dangerous: list[int]
    explanation: str
    planner: str
    keypoints: Keypoints
    usage: Usage = field(default_factory=Usage)
    latency_s: float = 0.0
    retrieved: list[dict[str, Any]] = field(default_factory=list)
    transcript: dict[str, Any] | None = None
    annotated: npt.NDArray[np.uint8] | None = None  # the image the model saw (budget size)
    error: str | None = None
    request: dict[str, Any] | None = None  # size, image budget, fit steps, token estimate
    timings: dict[str, float] = field(default_factory=dict)  # seconds per planning stage
    #: per label, the pixel points (float [m, 2]) driven through before reaching it: the
    #: geometric fallback's bent first edge along the shown floor; empty: straight edges
    via_px: list[npt.NDArray[np.float64]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when the planner gave labels and no error."""
        return self.error is None and bool(self.labels)

    def waypoints_px(self) -> npt.NDArray[np.float64]:
        """The pixel points to drive through, robot excluded (float64 [n, 2]): each label's
        via points (:attr:`via_px`), then the label's keypoint. What the closed loop and the
        ROS node track."""
        self._check_via()
        pts: list[npt.NDArray[np.float64]] = []
        for i, lab in enumerate(self.labels):
            if self.via_px:
                pts.extend(np.asarray(self.via_px[i], dtype=np.float64).reshape(-1, 2))
            pts.append(np.asarray(self.keypoints.point(int(lab)), dtype=np.float64))
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2)

    def points_before_replan(self, replan_after: int, total: int) -> int:
        """How many points of the drive path (:meth:`waypoints_px`, then maybe the goal) to
        reach before re-planning: up to and including the ``replan_after``-th label (its via
        points count), or all ``total`` when the plan has fewer labels."""
        self._check_via()
        if len(self.labels) < replan_after:
            return total
        return replan_after + sum(len(np.asarray(v).reshape(-1, 2))
                                  for v in self.via_px[:replan_after])

    def _check_via(self) -> None:
        """ValueError unless :attr:`via_px` is empty or one finite [m, 2] array per label."""
        if self.via_px and len(self.via_px) != len(self.labels):
            raise ValueError(f"plan: via_px has {len(self.via_px)} entries for "
                             f"{len(self.labels)} labels")
        for i, v in enumerate(self.via_px):
            if not np.isfinite(np.asarray(v, dtype=np.float64)).all():
                raise ValueError(f"plan: via_px[{i}] is not finite")

    def to_json(self) -> dict[str, Any]:
        """The plan as JSON (labels, path, dangers, explanation, cost, retrieval, error)."""
        return {"planner": self.planner, "labels": self.labels,
                "pixel_path": np.round(self.pixel_path.astype(np.float64), 2).tolist(),
                "dangerous": self.dangerous, "explanation": self.explanation,
                "usage": self.usage.to_json(), "latency_s": round(self.latency_s, 4),
                "retrieved": self.retrieved, "error": self.error, "request": self.request,
                "via_px": [np.round(np.asarray(v, np.float64), 2).tolist() for v in self.via_px],
                "timings": {k: round(v, 5) for k, v in self.timings.items()}}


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
    request: dict[str, Any] | None = None  # size, image budget, fit steps


@runtime_checkable
class TPVPlannerProtocol(Protocol):
    """A third-person planner: a frame in, keypoint labels out.

    ``keypoints``, when given, are the frame's keypoints (e.g. a dataset's or the synthetic
    world's); otherwise the planner lays its own. A failure is a :class:`Plan` with ``error``
    set and no labels, never an exception for a bad answer.
    """

    name: str

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        """Plan one frame."""
        ...


@runtime_checkable
class FPVPolicy(Protocol):
    """A first-person policy: the observation at ``step`` of an episode looking for
    ``target`` (with the episodic memory, None for a policy that needs none) -> a command."""

    name: str

    def decide(self, obs: Observation, target: str, memory: EpisodicMemory | None,
               step: int) -> Decision:
        """Choose the next command."""
        ...


def _turns_json(conv: Conversation) -> list[dict[str, Any]]:
    return [{"role": t.role, "text": t.text,
             "images": [hashlib.sha256(i.data).hexdigest() for i in t.images]}
            for t in conv.turns]


def transcript_json(conv: Conversation, reply_text: str | None,
                    exchanges: Sequence[Exchange] = ()) -> dict[str, Any]:
    """The whole exchange as JSON, images as their sha256 (the cache key's view of them): the
    first request (``system``, ``turns``), the final ``reply``, and ``exchanges``: every request
    sent and the answer it got, rejected answers and repair turns included (each request's
    turns after the first request's are listed as ``added_turns``)."""
    first = len(conv.turns)
    return {"vlm_used": True, "system": conv.system, "turns": _turns_json(conv),
            "response_schema": dict(conv.response_schema), "reply": reply_text,
            "exchanges": [{"request": i + 1, "added_turns": _turns_json(e.request)[first:],
                           "answer": e.answer, "accepted": e.problem is None,
                           "problem": e.problem, "cached": e.cached}
                          for i, e in enumerate(exchanges)]}


def no_vlm_transcript(planner: str) -> dict[str, Any]:
    """What ``transcript.json`` holds when no VLM was asked (a fallback or an oracle planned):
    says so, instead of an empty list that reads like a lost transcript."""
    return {"vlm_used": False, "planner": planner,
            "note": f"no VLM was used: {planner} planned without a model, so there is no "
                    "request or answer to record"}


__all__ = ["Decision", "FPVPolicy", "Plan", "TPVInput", "TPVPlannerProtocol", "no_vlm_transcript",
           "transcript_json"]
