"""One place that turns configuration into objects: the VLM client, the retriever, the TPV and
FPV planners and the FPV environment. Every command of ``select2plan.cli`` builds through here,
so a policy (the default model, a memory without an embedder spec, the fallback planner) is
decided once.

Heavy modules are imported inside the functions: importing this module loads nothing but the
configuration types.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from select2plan.config import (
    DEFAULT_EMBEDDER,
    DEFAULT_HORIZON,
    DEFAULT_SCENARIO,
    RetrievalConfig,
    VLMConfig,
)
from select2plan.errors import InputError, ServiceError

if TYPE_CHECKING:
    from select2plan.envs.fpv import CommandSet, FPVEnvironment
    from select2plan.envs.tpv.scene import TPVScene
    from select2plan.eval.fpv import FPVWorker
    from select2plan.keypoints import KeypointParams
    from select2plan.memory import Retriever
    from select2plan.planners import GeometricPlanner, TPVPlanner
    from select2plan.planners.fpv import FPVPlanner
    from select2plan.planners.oracles import OracleFPVPlanner, OracleTPVPlanner
    from select2plan.vlm import Conversation, Validator, VLMClient, VLMReply


class VLMServiceFailure(ServiceError):
    """The VLM service failed (an HTTP error, a timeout, a refused connection) where one plan is
    the whole result: raised through the planner, which turns only a bad *answer* into a failed
    plan, so the command stops with the service's error (exit 5)."""


class FailFastClient:
    """A :class:`~select2plan.vlm.VLMClient` that re-raises service failures as
    :class:`VLMServiceFailure` (which planners do not catch) and leaves a bad answer or a
    cache miss in replay mode as a VLM error (a failed plan)."""

    def __init__(self, inner: VLMClient) -> None:
        self.inner = inner
        self.model = inner.model
        # what the inner client's provider reads and accepts: planners size requests by it
        self.provider = getattr(inner, "provider", None)
        self.image_budget = getattr(inner, "image_budget", None)
        self.max_request_bytes = getattr(inner, "max_request_bytes", None)

    def complete(self, conversation: Conversation, *,
                 validate: Validator | None = None) -> VLMReply:
        from select2plan.vlm import VLMBadAnswer, VLMCacheMiss, VLMError

        try:
            return self.inner.complete(conversation, validate=validate)
        except (VLMBadAnswer, VLMCacheMiss):
            raise
        except VLMError as e:
            raise VLMServiceFailure(f"the VLM service ({self.model}) failed: "
                                    f"{type(e).__name__}: {e}") from e


def make_vlm_client(cfg: VLMConfig, *, cache: str | None = None) -> VLMClient:
    """The client for ``cfg`` (``gemini`` or ``openai``); ``cache`` overrides ``cfg.cache``
    (e.g. one sub-folder per evaluation run). InputError for a kind without a VLM."""
    from select2plan.vlm import make_client

    if not cfg.uses_service:
        raise InputError(f"kind: {cfg.kind!r} uses no VLM, so it has no client")
    kw: dict[str, object] = {}
    folder = cache if cache is not None else cfg.cache
    if folder:
        from select2plan.vlm import ResponseCache

        kw["cache"] = ResponseCache(folder, mode=cfg.cache_mode)
    if cfg.timeout_s is not None:
        kw["timeout_s"] = cfg.timeout_s
    if cfg.max_retries is not None:
        kw["max_retries"] = cfg.max_retries
    if cfg.max_repairs is not None:
        kw["max_repairs"] = cfg.max_repairs
    kw["image_budget"] = cfg.image_budget()
    if cfg.max_request_bytes is not None:
        kw["max_request_bytes"] = cfg.max_request_bytes
    model = cfg.model_id
    assert model is not None and cfg.kind in ("gemini", "openai")
    kind: Literal["gemini", "openai"] = "gemini" if cfg.kind == "gemini" else "openai"
    return make_client(kind, model, base_url=cfg.base_url, **kw)


def make_retriever(cfg: RetrievalConfig) -> Retriever | None:
    """The retriever over ``cfg.memory`` (a memory folder or ``qdrant:<url or path>/<collection>``),
    or None without a memory. The embedder is ``cfg.embedder`` or the one the memory records;
    a memory that records none is refused with an InputError naming it (pass ``--embedder``)."""
    if not cfg.memory:
        return None
    from select2plan.memory import open_retriever

    return open_retriever(cfg.memory, embedder=cfg.embedder, k=cfg.k, lambda_=cfg.lambda_)


def building_embedder_spec(folder: str | Path, given: str | None = None) -> str:
    """The embedder spec for adding records to the memory folder ``folder``: ``given``, else
    the spec an existing memory records (InputError naming it when it records none: pass
    ``--embedder``), else :data:`~select2plan.config.DEFAULT_EMBEDDER` for a new memory."""
    if given:
        return given
    from select2plan.memory import ExperientialMemory, MemoryStoreError

    p = Path(folder)
    if not (p.is_dir() and any(p.iterdir())):
        return DEFAULT_EMBEDDER
    try:
        with ExperientialMemory.open(p) as mem:
            spec = mem.embedder_spec
    except MemoryStoreError:
        return DEFAULT_EMBEDDER  # not a memory: creating one there says what is wrong
    if not spec:
        raise InputError(f"memory {str(p)!r}: records no embedder spec; pass --embedder")
    return spec


def make_tpv_planner(vlm: VLMConfig, retriever: Retriever | None, *,
                     horizon: int = DEFAULT_HORIZON, scenario: str = DEFAULT_SCENARIO,
                     keypoints: KeypointParams | None = None,
                     cache: str | None = None, fail_fast: bool = False,
                     scene: TPVScene | None = None, leave_episode_out: bool = False,
                     allow_empty: bool = False, clearance_m: float | None = None,
                     fallback_clearance_m: float | None = None
                     ) -> TPVPlanner | GeometricPlanner | OracleTPVPlanner:
    """Select2Plan with a VLM (``TPVPlanner``), or the geometric fallback (a non-VLM baseline
    with the same output) for ``kind="geometric"``, which ignores the retriever, or for
    ``kind="oracle"`` with a synthetic ``scene`` its ground truth (``OracleTPVPlanner``).
    ``fail_fast``: a service failure stops the caller (:class:`VLMServiceFailure`) instead of
    becoming a failed plan; for commands whose result is one plan or one closed loop.
    Scenario H or O on a memory with no human / online TPV records is refused
    (:class:`~select2plan.memory.EmptyScenarioError`) unless ``allow_empty``.
    ``clearance_m`` / ``fallback_clearance_m`` (m, geometric only; None: its defaults): the
    clearance the fallback's chain keeps, and the one it retries at where nothing makes
    progress (not below the robot's radius on a real robot)."""
    from select2plan.planners import GeometricPlanner, TPVPlanner
    from select2plan.planners.oracles import OracleTPVPlanner

    if vlm.kind == "geometric":
        if clearance_m is None:
            return GeometricPlanner(horizon=horizon, keypoints=keypoints)
        fb = fallback_clearance_m
        ratios = (fb / clearance_m,) if fb is not None and 0 < fb < clearance_m else ()
        return GeometricPlanner(horizon=horizon, keypoints=keypoints, clearance_m=clearance_m,
                                fallback_ratios=ratios)
    if vlm.kind == "oracle":
        if scene is not None:
            return OracleTPVPlanner(scene, horizon=horizon, params=keypoints)
        raise InputError("kind: 'oracle' is the FPV reference (in TPV only the synthetic "
                         "world's, with its scene); a TPV planner is 'geometric', 'gemini' or "
                         "'openai'")
    if retriever is not None:
        from select2plan.memory import check_scenario_records

        check_scenario_records(retriever, scenario, setting="tpv", allow_empty=allow_empty)
    client = make_vlm_client(vlm, cache=cache)
    return TPVPlanner(FailFastClient(client) if fail_fast else client, retriever,
                      horizon=horizon, scenario=scenario, keypoints=keypoints,
                      leave_episode_out=leave_episode_out)


def make_fpv_policy(vlm: VLMConfig, env: FPVEnvironment, commands: CommandSet,
                    retriever: Retriever | None = None, *, max_steps: int = 25,
                    client: VLMClient | None = None) -> FPVPlanner | OracleFPVPlanner:
    """Select2Plan in first person (``FPVPlanner``, which names "Step N of at most
    ``max_steps``"), or for ``kind="oracle"`` the privileged shortest-path reference of the
    environment (no VLM). ``client`` replaces the configured VLM client (``--dry-run``)."""
    from select2plan.planners.fpv import FPVPlanner
    from select2plan.planners.oracles import OracleFPVPlanner

    if vlm.kind == "oracle":
        return OracleFPVPlanner(env, commands)
    if vlm.kind == "geometric":
        raise InputError("kind: 'geometric' is the TPV fallback; an FPV policy is 'oracle', "
                         "'gemini' or 'openai'")
    from select2plan.envs.fpv.base import horizontal_fov_of

    return FPVPlanner(client if client is not None else make_vlm_client(vlm), commands,
                      retriever, max_steps=max_steps, hfov=horizontal_fov_of(env))


def make_fpv_env(kind: str = "offline", *, seed: int = 0, visibility_distance: float = 1.5,
                 platform: str | None = "CloudRendering") -> FPVEnvironment:
    """The FPV environment: ``offline`` (no download, no GPU) or ``ai2thor`` (needs the
    ``ai2thor`` extra and its Unity build; ``platform`` is its rendering platform)."""
    if kind == "offline":
        from select2plan.envs.fpv import OfflineFPVEnv

        return OfflineFPVEnv(seed=seed, visibility_distance=visibility_distance)
    if kind == "ai2thor":
        from select2plan.envs.fpv import AI2ThorEnv

        return AI2ThorEnv(visibility_distance=visibility_distance, platform=platform)
    raise InputError(f"env: must be 'offline' or 'ai2thor', got {kind!r}")


@dataclass(frozen=True)
class FPVWorkerSpec:
    """What an ``eval fpv --workers N`` worker builds for itself: its own environment (an
    offline environment, an AI2-THOR adapter with its own Controller), retriever and policy,
    exactly as the sequential run builds them. Picklable, so a worker process calls it."""

    env: str
    seed: int
    visibility_distance: float
    platform: str | None
    vlm: VLMConfig
    retrieval: RetrievalConfig
    commands: CommandSet
    max_steps: int

    def __post_init__(self) -> None:
        if self.retrieval.memory and self.vlm.kind != "oracle":
            from select2plan.memory.retriever import parse_memory_spec

            ms = parse_memory_spec(self.retrieval.memory)
            if ms.kind == "qdrant" and not ms.is_server and ms.location != ":memory:":
                raise InputError(f"memory {self.retrieval.memory!r}: a local Qdrant folder "
                                 "opens in one client at a time, so workers cannot share it; "
                                 "use a Qdrant server, a memory folder, or one worker")

    @property
    def parallel(self) -> Literal["process", "thread"]:
        """Offline: processes (its raycaster is Python, one process per core); AI2-THOR:
        threads, one Controller each (the simulation runs in that Controller's Unity process;
        the Python side waits on it and on the VLM)."""
        return "process" if self.env == "offline" else "thread"

    def __call__(self, index: int) -> FPVWorker:
        """Worker ``index``'s environment and policy (``index`` only names it)."""
        from select2plan.eval.fpv import FPVWorker

        env = make_fpv_env(self.env, seed=self.seed,
                           visibility_distance=self.visibility_distance,
                           platform=self.platform)
        retriever = None
        try:
            if self.vlm.kind != "oracle":
                retriever = make_retriever(self.retrieval)
            planner = make_fpv_policy(self.vlm, env, self.commands, retriever,
                                      max_steps=self.max_steps)
        except BaseException:
            env.close()
            if retriever is not None:
                retriever.close()
            raise

        def close() -> None:
            try:
                env.close()
            finally:
                if retriever is not None:
                    retriever.close()

        return FPVWorker(env, planner, close)


def load_commands(path: str | None) -> CommandSet:
    """The FPV command vocabulary: the default, or a CommandSet JSON file (OSError naming a
    file that cannot be read, InputError for malformed content)."""
    from pathlib import Path

    from select2plan.envs.fpv import CommandSet

    return CommandSet.from_json(Path(path)) if path else CommandSet.default()


__all__ = [
    "FPVWorkerSpec",
    "FailFastClient",
    "building_embedder_spec",
    "VLMServiceFailure",
    "load_commands",
    "make_fpv_env",
    "make_fpv_policy",
    "make_retriever",
    "make_tpv_planner",
    "make_vlm_client",
]
