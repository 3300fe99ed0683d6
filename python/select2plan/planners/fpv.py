"""The FPV planner: Select2Plan with a VLM (``FPVPlanner``), an
:class:`~select2plan.planners.base.FPVPolicy`. The privileged oracle moved to
:mod:`select2plan.planners.oracles.fpv` (``OracleFPVPlanner``, re-exported here, as are
``Decision`` and ``bearing_of``).

Each decision maps the frame (annotated with the command semicircle and the compass inset) and
the episodic memory to one command number of the
:class:`~select2plan.envs.fpv.commands.CommandSet`
(0 = DONE). A VLM answer that stays invalid after the client's repair turns is returned as a
failed decision (``command=None`` with the error), which the episode runner logs and skips.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from select2plan.envs.fpv.base import Observation
from select2plan.envs.fpv.commands import CommandSet
from select2plan.errors import InputError
from select2plan.memory.episodic import EpisodicMemory
from select2plan.planners.base import Decision, transcript_json
from select2plan.planners.oracles.fpv import OracleFPVPlanner, bearing_of
from select2plan.prompts.fpv import FPVExample, FPVPromptTemplates, fpv_example_of
from select2plan.vlm.base import VLMClient, VLMError
from select2plan.vlm.images import (
    EncodedImages,
    ImageBudget,
    client_image_budget,
    client_request_limit,
    encode_image,
    fit_request,
    request_record,
    resize_to_budget,
)

if TYPE_CHECKING:
    from select2plan.memory.retriever import Retriever

__all__ = ["Decision", "FPVPlanner", "OracleFPVPlanner", "bearing_of"]


class FPVPlanner:
    """Select2Plan in the first-person setting: the annotated frame + compass + episodic
    memory + k retrieved FPV experiences as history, the VLM picks the command.

    Images are sized as for TPV (:mod:`select2plan.vlm.images`): the frame is resized to the
    client's image budget before the overlay is drawn, stored examples are encoded once per
    budget, and a request over the provider's limit is fitted (quality, size, then fewer
    examples) or refused before it is sent; ``Decision.request`` records how."""

    name = "select2plan"

    def __init__(self, vlm: VLMClient, commands: CommandSet, sampler: Retriever | None = None,
                 *, templates: FPVPromptTemplates | None = None, max_steps: int = 25,
                 hfov: float = 90.0, image_budget: ImageBudget | None = None) -> None:
        if max_steps < 1:
            raise InputError(f"max_steps: must be at least 1, got {max_steps}")
        self.vlm = vlm
        self.commands = commands
        self.sampler = sampler
        self.templates = templates
        self.max_steps = max_steps
        if not 0 < hfov < 180:
            raise InputError(f"hfov: must be in (0, 180) degrees, got {hfov}")
        self.hfov = float(hfov)  # horizontal field of view of the frames: the compass's wedge
        self.image_budget = image_budget or client_image_budget(vlm)
        self.encoded = EncodedImages()  # stored examples, encoded once per budget

    def _picks(self, frame: Any) -> list[Any]:
        from select2plan.memory import Filter

        if self.sampler is None:
            return []
        picks = self.sampler.sample(frame, filter=Filter(setting="fpv", answered=True))
        return [p for p in picks if p.record.answer is not None]

    def _example(self, pick: Any, budget: ImageBudget) -> FPVExample:
        assert self.sampler is not None
        sampler = self.sampler
        ref = pick.record.annotated_image or pick.record.image
        return fpv_example_of(pick.record, self.encoded.get(ref, budget,
                                                            lambda: sampler.image(ref)))

    def examples(self, frame: Any, budget: ImageBudget | None = None) -> list[FPVExample]:
        """The retrieved FPV experiences (only records with an answer are candidates), each
        with its own target and the episodic memory text recorded at that step; images at
        ``budget`` (default the planner's)."""
        b = budget or self.image_budget
        return [self._example(p, b) for p in self._picks(frame)]

    def decide(self, obs: Observation, target: str, memory: EpisodicMemory | None,
               step: int) -> Decision:
        """One command for ``obs`` at ``step`` (0-based, as the episode runner counts; the
        prompt says "Step step+1 of at most max_steps"); ``memory``: the episode's episodic
        memory, required."""
        from select2plan.annotate.fpv import annotate_fpv
        from select2plan.prompts.fpv import build_fpv_conversation, fpv_answer_validator

        if memory is None:
            raise InputError("memory: FPVPlanner needs the episode's EpisodicMemory")
        t0 = time.perf_counter()
        picks = self._picks(obs.frame)
        inset = memory.compass.draw(fov=self.hfov)
        history = memory.text()

        def build(budget: ImageBudget, n: int) -> tuple[Any, None]:
            small, _, _ = resize_to_budget(obs.frame, budget)
            ann = annotate_fpv(small, self.commands, compass_inset=inset)
            conv = build_fpv_conversation(encode_image(ann.image, budget), target, history,
                                          [self._example(p, budget) for p in picks[:n]],
                                          templates=self.templates, commands=self.commands,
                                          step=int(step) + 1,
                                          max_steps=max(self.max_steps, int(step) + 1))
            return conv, None

        h, w = obs.frame.shape[:2]
        try:
            conv, _, fit = fit_request(build, self.image_budget, len(picks),
                                       client_request_limit(self.vlm), frame_size=(w, h),
                                       what=f"{self.name}:{self.vlm.model}")
        except VLMError as e:  # the request cannot fit the provider's limit
            return Decision(None, error=f"{type(e).__name__}: {e}",
                            latency_s=time.perf_counter() - t0)
        try:
            reply = self.vlm.complete(conv, validate=fpv_answer_validator(self.commands))
        except VLMError as e:
            return Decision(None, error=f"{type(e).__name__}: {e}",
                            latency_s=time.perf_counter() - t0,
                            transcript=transcript_json(conv, getattr(e, "text", None),
                                                       getattr(e, "exchanges", ())),
                            request=request_record(fit, conv, self.vlm))
        d = reply.data
        objects = {str(o["name"]): float(o["bearing"]) for o in d.get("objects", [])}
        return Decision(int(d["current_command"]), objects, str(d.get("explanation", "")),
                        next_command=d.get("next_command"), usage=reply.usage,
                        latency_s=time.perf_counter() - t0,
                        transcript=transcript_json(conv, reply.text, reply.exchanges),
                        request=request_record(fit, conv, self.vlm))
