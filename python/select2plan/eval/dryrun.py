"""``eval tpv --dry-run`` and ``eval fpv --dry-run``: what a run would send, sending nothing.

The planner is built as for the real run, but with a
:class:`~select2plan.vlm.estimate.DryRunClient`: every frame (TPV) or the first step of every
episode (FPV) is annotated, its examples are retrieved and its conversation is built exactly
as in the run; the client keeps the conversation and sends nothing. Tokens are estimated with
:mod:`select2plan.vlm.estimate` (the one place that counts them). No run folder is written.

TPV: one request per frame and run (repeated runs send the same conversations). FPV: an
episode asks once per step, up to ``max_steps``, and its later prompts are its first one plus a
few lines of episodic memory, so the estimate is the first step's request times ``max_steps``:
an upper bound. Neither counts repair turns after an invalid answer or retries after an error.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from select2plan.vlm.estimate import DryRunClient, Provider, TokenEstimate, dry_run_report
from select2plan.vlm.images import ImageBudget


def dry_run_tpv(dataset_dir: str | Path, make_planner: Callable[[DryRunClient], Any], *,
                provider: Provider, model: str | None, runs: int, limit: int | None,
                prices: Mapping[str, tuple[float, float]] | None = None,
                image_budget: ImageBudget | None = None,
                max_request_bytes: int | None = None) -> dict[str, Any]:
    """The dry-run report of a TPV evaluation (``make_planner(client)`` builds the planner of
    the run around ``client``; ``image_budget`` / ``max_request_bytes``: the run's, default
    the provider's)."""
    from select2plan.datasets.tpv import load_tpv_dataset
    from select2plan.eval.tpv import frame_input

    ds = load_tpv_dataset(dataset_dir, on_error="skip")
    n = len(ds) if limit is None else min(limit, len(ds))
    client = DryRunClient(provider, model, image_budget=image_budget,
                          max_request_bytes=max_request_bytes)
    planner = make_planner(client)
    for i in range(n):
        rec = ds[i]
        planner.plan(frame_input(ds, rec), keypoints=rec.keypoints)
    per_run = client.estimate()
    return dry_run_report(provider, model, len(client.conversations) * runs,
                          per_run.times(runs), prices=prices,
                          note=f"{n} frames x {runs} runs, one request each; repair turns and "
                               "retries are not counted")


def dry_run_fpv(env: Any, make_planner: Callable[[DryRunClient], Any],
                episodes: Sequence[Any], commands: Any, *, provider: Provider,
                model: str | None, max_steps: int,
                prices: Mapping[str, tuple[float, float]] | None = None,
                image_budget: ImageBudget | None = None,
                max_request_bytes: int | None = None) -> dict[str, Any]:
    """The dry-run report of an FPV evaluation: each episode's first request, counted
    ``max_steps`` times (an upper bound: an episode may stop earlier with DONE)."""
    from select2plan.memory.episodic import EpisodicMemory

    client = DryRunClient(provider, model, image_budget=image_budget,
                          max_request_bytes=max_request_bytes)
    planner = make_planner(client)
    total = TokenEstimate(0, 0, 0)
    from select2plan.vlm.estimate import conversation_tokens

    for spec in episodes:
        obs = env.reset(spec)
        memory = EpisodicMemory(commands=commands, horizon=float(obs.agent.horizon))
        before = len(client.conversations)
        planner.decide(obs, spec.target, memory, 0)
        for conv in client.conversations[before:]:
            total = total + conversation_tokens(provider, conv).times(max_steps)
    return dry_run_report(provider, model, len(client.conversations) * max_steps, total,
                          prices=prices,
                          note=f"at most: {len(episodes)} episodes x {max_steps} steps, each "
                               "step's request estimated by the episode's first; repair turns "
                               "and retries are not counted")


__all__ = ["dry_run_fpv", "dry_run_tpv"]
