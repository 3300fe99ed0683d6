"""Configuration as dataclasses, one default each: the VLM, retrieval, the closed loop and the
evaluations.

Every command line option that sets one of these takes its default from here (``select2plan.cli``
builds its parser from these values), and :mod:`select2plan.factory` turns them into objects, so
a default is written once. Keypoint parameters are :class:`select2plan.keypoints.KeypointParams`
(one type for the dataset, the planners and the synthetic world). Importing this module loads
nothing heavy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Literal

from select2plan.envs.fpv.base import SCENE_TYPES
from select2plan.errors import InputError
from select2plan.memory.filters import SCENARIOS  # the paper's A/D/H/O, "zero-shot", "all"

if TYPE_CHECKING:
    from select2plan.vlm.images import ImageBudget

#: The Gemini model used when ``--vlm gemini`` is given without ``--model`` (only for Gemini:
#: an OpenAI-compatible server has no default model, its name is required).
DEFAULT_GEMINI_MODEL = "gemini-2.5-flash"

#: The embedder of a new memory when none is named: Swin, as the paper (the ``swin`` extra;
#: without it a command that builds a memory stops with the install hint). A memory that is
#: queried always uses the embedder it records.
DEFAULT_EMBEDDER = "swin"

#: The named offline fallback embedder (``--embedder classical``: no torch, no weights); the
#: demo, which must run offline, builds its memory with it and says so.
OFFLINE_EMBEDDER = "classical"

#: The retrieval scenario when none is named: the paper's A (unrestricted retrieval: every
#: experience except the query frame). ``RetrievalConfig.leave_episode_out`` is the stricter
#: variant that also leaves the query's episode out.
DEFAULT_SCENARIO = "A"

#: Labels a TPV plan asks for (the closed loop tracks the first ``replan_after`` of them).
DEFAULT_HORIZON = 4

VLMKind = Literal["geometric", "oracle", "gemini", "openai"]
#: The planner kinds: ``geometric`` (TPV) and ``oracle`` (FPV) use no VLM.
VLM_KINDS: tuple[str, ...] = ("geometric", "oracle", "gemini", "openai")
#: The kinds that call a VLM service.
SERVICE_KINDS: tuple[str, ...] = ("gemini", "openai")

CacheMode = Literal["readwrite", "read", "off"]
CACHE_MODES: tuple[str, ...] = ("readwrite", "read", "off")


@dataclass(frozen=True)
class VLMConfig:
    """Which VLM plans and how it is called.

    ``kind``: ``geometric`` / ``oracle`` (no VLM), ``gemini`` (google-genai, ``GEMINI_API_KEY``)
    or ``openai`` (any OpenAI-compatible server: ``model`` and ``base_url`` are required).
    ``cache``: a response-cache folder (``cache_mode`` ``read`` replays without calling the
    service). ``timeout_s``, ``max_retries`` (after a 429 / 5xx / timeout) and ``max_repairs``
    (after an invalid answer) left as None take the client's own defaults. ``image_max_side``,
    ``image_quality``, ``image_format`` override the client's image budget
    (:mod:`select2plan.vlm.images`), ``max_request_mb`` its request-size limit (megabytes).
    """

    kind: VLMKind = "geometric"
    model: str | None = None
    base_url: str | None = None
    cache: str | None = None
    cache_mode: CacheMode = "readwrite"
    timeout_s: float | None = None
    max_retries: int | None = None
    max_repairs: int | None = None
    image_max_side: int | None = None
    image_quality: int | None = None
    image_format: str | None = None
    max_request_mb: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in VLM_KINDS:
            raise InputError(f"kind: must be one of {', '.join(VLM_KINDS)}, got {self.kind!r}")
        if self.cache_mode not in CACHE_MODES:
            raise InputError(f"cache_mode: must be one of {', '.join(CACHE_MODES)}, got "
                             f"{self.cache_mode!r}")
        if self.kind == "openai":
            if not self.model:
                raise InputError("model: an OpenAI-compatible server needs its model name "
                                 "(--model NAME); there is no default")
            if not self.base_url:
                raise InputError("base_url: an OpenAI-compatible server needs its URL "
                                 "(--base-url, e.g. http://localhost:8000/v1)")
        if self.timeout_s is not None and not (math.isfinite(self.timeout_s)
                                               and self.timeout_s > 0):
            raise InputError(f"timeout_s: must be > 0, got {self.timeout_s}")
        for name in ("max_retries", "max_repairs"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise InputError(f"{name}: must be at least 0, got {value}")
        if self.max_request_mb is not None and not (math.isfinite(self.max_request_mb)
                                                    and self.max_request_mb >= 0.01):
            raise InputError(f"max_request_mb: must be at least 0.01 MB, got "
                             f"{self.max_request_mb}")
        if self.uses_service:
            self.image_budget()  # an InputError naming a bad override, before any work

    def image_budget(self) -> ImageBudget:
        """The image budget of the configured provider with this configuration's overrides."""
        from select2plan.vlm.images import (
            GEMINI_IMAGE_BUDGET,
            OPENAI_IMAGE_BUDGET,
            budget_from_options,
        )

        base = GEMINI_IMAGE_BUDGET if self.kind == "gemini" else OPENAI_IMAGE_BUDGET
        return budget_from_options(base, max_side=self.image_max_side,
                                   quality=self.image_quality, fmt=self.image_format)

    @property
    def max_request_bytes(self) -> int | None:
        """The request-size limit override in bytes (None: the client's default)."""
        return None if self.max_request_mb is None else int(self.max_request_mb * 1e6)

    @property
    def uses_service(self) -> bool:
        """Whether this configuration calls a VLM service."""
        return self.kind in SERVICE_KINDS

    @property
    def model_id(self) -> str | None:
        """The model asked: ``model``, or :data:`DEFAULT_GEMINI_MODEL` for Gemini; None
        without a VLM."""
        if not self.uses_service:
            return None
        if self.kind == "gemini":
            return self.model or DEFAULT_GEMINI_MODEL
        return self.model


@dataclass(frozen=True)
class RetrievalConfig:
    """Where the in-context examples come from and how many.

    ``memory``: a memory folder or a Qdrant location ``qdrant:<url or path>/<collection>``
    (None: no memory, zero-shot). ``embedder``: None means the memory's own recorded spec when
    opening one and :data:`DEFAULT_EMBEDDER` when building one. ``k`` = 10 and ``lambda_`` = 0.5
    as in the paper. ``leave_episode_out``: also exclude the query's episode (stricter than the
    paper's A); ``allow_empty``: run scenario H / O on a memory without such records (else
    refused).
    """

    memory: str | None = None
    embedder: str | None = None
    k: int = 10
    lambda_: float = 0.5
    scenario: str = DEFAULT_SCENARIO
    leave_episode_out: bool = False
    allow_empty: bool = False

    def __post_init__(self) -> None:
        if self.k < 1:
            raise InputError(f"k: must be at least 1, got {self.k}")
        if not (math.isfinite(self.lambda_) and 0.0 <= self.lambda_ <= 1.0):
            raise InputError(f"lambda_: must be in [0, 1], got {self.lambda_}")
        if self.scenario not in SCENARIOS:
            raise InputError(f"scenario: must be one of {', '.join(SCENARIOS)}, got "
                             f"{self.scenario!r}")

    @property
    def build_embedder(self) -> str:
        """The embedder spec used when building a memory."""
        return self.embedder or DEFAULT_EMBEDDER


@dataclass(frozen=True)
class TrackerGains:
    """PathTracker gains; a field left as None takes the core's tuned default (floor metres
    and seconds; see ``select2plan.PathTracker(...).gains``)."""

    kp: float | None = None
    kd: float | None = None
    k_heading: float | None = None
    v_max: float | None = None
    omega_max: float | None = None
    goal_tolerance: float | None = None

    def as_kwargs(self) -> dict[str, float]:
        """The gains that were set, as PathTracker keywords."""
        return {f.name: float(v) for f in fields(self) if (v := getattr(self, f.name)) is not None}


@dataclass(frozen=True)
class ClosedLoopConfig:
    """The TPV closed loop: re-plan after ``replan_after`` tracked points (the paper: 1-2),
    ``horizon`` labels per plan, control period ``dt`` seconds."""

    replan_after: int = 2
    horizon: int = DEFAULT_HORIZON
    dt: float = 0.05
    max_plans: int = 60
    gains: TrackerGains = field(default_factory=TrackerGains)

    def __post_init__(self) -> None:
        for name in ("replan_after", "horizon", "max_plans"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"dt: must be > 0, got {self.dt}")


#: The demo stops its closed loop sooner than a simulation does (it is a walk-through).
DEMO_MAX_PLANS = 12


@dataclass(frozen=True)
class TPVEvalSettings:
    """How ``eval tpv`` runs: ``runs`` repetitions (the paper: 3), ``horizon`` labels asked,
    a path within ``cross_radius`` pixels of a dangerous keypoint crosses it, ``concurrency``
    frames in flight, ``gt_labels`` ground-truth labels scored (None: ``horizon``; 0: the
    whole chain)."""

    runs: int = 3
    horizon: int = DEFAULT_HORIZON
    cross_radius: float = 10.0
    concurrency: int = 4
    limit: int | None = None
    gt_labels: int | None = None
    on_bad_record: Literal["skip", "refuse"] = "skip"
    strict: bool = False

    @property
    def scored_labels(self) -> int | None:
        """Ground-truth labels compared (None: all of them)."""
        if self.gt_labels == 0:
            return None
        return self.gt_labels or self.horizon


@dataclass(frozen=True)
class FPVEvalSettings:
    """How ``eval fpv`` runs: ``episodes`` per scene type sampled with ``seed`` over
    ``scene_types`` (the paper: 300 per type), novel (test) objects and scenes by default (the
    paper's split), at most ``max_steps`` commands per episode; ``visibility_distance`` is
    AI2-THOR's (metres, 1.5 its default, 1.0 the ObjectNav challenges'); ``platform`` the
    AI2-THOR rendering platform (``None``: ai2thor picks); ``workers`` environments run
    episodes side by side (1: one after another)."""

    env: Literal["offline", "ai2thor"] = "offline"
    episodes: int = 20
    seed: int = 0
    scene_types: tuple[str, ...] = SCENE_TYPES
    objects: Literal["known", "novel"] = "novel"
    scenes: Literal["known", "novel"] = "novel"
    max_steps: int = 25
    strict: bool = False
    visibility_distance: float = 1.5
    platform: str | None = "CloudRendering"
    workers: int = 1

    def __post_init__(self) -> None:
        if not self.visibility_distance > 0:
            raise InputError(f"visibility_distance: must be > 0, got {self.visibility_distance}")
        bad = [t for t in self.scene_types if t not in SCENE_TYPES]
        if bad or not self.scene_types:
            raise InputError(f"scene_types: {bad or list(self.scene_types)} not in "
                             f"{', '.join(SCENE_TYPES)}")
        for name in ("episodes", "max_steps", "workers"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}: must be at least 1, got {getattr(self, name)}")


__all__ = [
    "CACHE_MODES",
    "DEFAULT_EMBEDDER",
    "DEFAULT_GEMINI_MODEL",
    "DEFAULT_HORIZON",
    "DEFAULT_SCENARIO",
    "OFFLINE_EMBEDDER",
    "DEMO_MAX_PLANS",
    "SCENARIOS",
    "SERVICE_KINDS",
    "VLM_KINDS",
    "CacheMode",
    "ClosedLoopConfig",
    "FPVEvalSettings",
    "RetrievalConfig",
    "TPVEvalSettings",
    "TrackerGains",
    "VLMConfig",
    "VLMKind",
]
