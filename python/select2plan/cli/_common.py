"""What every command shares: option helpers (VLM, retrieval, cache, output), bounded argparse
types, the configs built from parsed options, and output (one JSON document on stdout; prose and
progress on stderr)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any

from select2plan.config import (
    CACHE_MODES,
    DEFAULT_EMBEDDER,
    DEFAULT_GEMINI_MODEL,
    SCENARIOS,
    ClosedLoopConfig,
    RetrievalConfig,
    VLMConfig,
)
from select2plan.errors import InputError

#: The option defaults come from the config dataclasses (one default each).
_RETRIEVAL = RetrievalConfig()
_VLM = VLMConfig()
_LOOP = ClosedLoopConfig()


class UsageError(InputError):
    """Options that do not go together (or lack a companion): exits 2, like argparse's own."""


Command = Callable[[argparse.Namespace], int]


# ---- bounded argparse types ------------------------------------------------------------------


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """argparse type: an int in [lo, hi] (no upper bound when hi is None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            span = f"at least {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return value

    return parse


positive_int = int_in(1)
nonnegative_int = int_in(0)
image_side = int_in(96, 4096)


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def unit_interval(text: str) -> float:
    """argparse type: a float in [0, 1]."""
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = _float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def floats(*counts: int) -> Callable[[str], tuple[float, ...]]:
    """argparse type: ``counts`` comma-separated finite numbers (e.g. ``x,y`` or ``x,y,r``)."""
    want = " or ".join(map(str, counts))

    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            vals = ()
        if len(vals) not in counts or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"expected {want} comma-separated numbers, got "
                                             f"{text!r}")
        return vals

    return parse


# ---- option helpers --------------------------------------------------------------------------


def add_vlm_options(p: argparse.ArgumentParser, *, kinds: tuple[str, ...] = (
        "geometric", "gemini", "openai"), default: str = "geometric", flag: str = "--vlm",
        oracle_help: str = "the privileged shortest-path reference, no VLM") -> None:
    """--vlm (or ``flag``; the value lands in ``args.vlm``), --model, --base-url, --timeout,
    --max-retries, --max-repairs."""
    fallback = {"geometric": "the geometric fallback, a non-VLM baseline",
                "oracle": oracle_help}
    none_kinds = ", ".join(f"{k} ({fallback[k]})" for k in kinds if k in fallback)
    p.add_argument(flag, dest="vlm", choices=kinds, default=default,
                   help=f"planner: {none_kinds}, gemini (GEMINI_API_KEY), openai (any "
                   f"OpenAI-compatible server: vLLM, Ollama, llama.cpp) (default: {default})")
    p.add_argument("--model", default=_VLM.model,
                   help=f"VLM model id (gemini: default {DEFAULT_GEMINI_MODEL}; openai: "
                   "required, the server's model name)")
    p.add_argument("--base-url", default=_VLM.base_url,
                   help="VLM server URL (openai: required, e.g. http://localhost:8000/v1)")
    p.add_argument("--timeout", dest="timeout_s", type=positive_float, default=_VLM.timeout_s,
                   help="seconds per VLM request (default: the client's)")
    p.add_argument("--max-retries", type=nonnegative_int, default=_VLM.max_retries,
                   help="retries after a 429 / 5xx / timeout, with backoff (default: the "
                   "client's)")
    p.add_argument("--max-repairs", type=nonnegative_int, default=_VLM.max_repairs,
                   help="repair turns after an invalid answer (default: the client's)")
    p.add_argument("--image-max-side", type=positive_int, default=_VLM.image_max_side,
                   help="longest side in pixels of the images sent to the VLM; frames are "
                   "resized to it before they are annotated (default: the provider's budget, "
                   "1024)")
    p.add_argument("--image-quality", type=positive_int, default=_VLM.image_quality,
                   help="JPEG / WebP quality 1-100 of the images sent (default: 85)")
    p.add_argument("--image-format", choices=("jpeg", "webp", "png"),
                   default=_VLM.image_format,
                   help="encoding of the images sent (default: jpeg)")
    p.add_argument("--max-request-mb", type=positive_float, default=_VLM.max_request_mb,
                   help="the VLM service's request-size limit in MB; larger requests are "
                   "fitted (lower quality, smaller images, fewer examples) or refused before "
                   "they are sent (default: 20, Gemini's inline limit)")


def add_cache_options(p: argparse.ArgumentParser, *, what: str = "replays a run offline"
                      ) -> None:
    """--cache, --cache-mode."""
    p.add_argument("--cache", default=_VLM.cache, help=f"VLM response cache folder ({what})")
    p.add_argument("--cache-mode", choices=CACHE_MODES, default=_VLM.cache_mode,
                   help=f"read: replay only, never call the VLM (default: {_VLM.cache_mode})")


def add_memory_option(p: argparse.ArgumentParser, *, required: bool = False,
                      help: str = "experiential memory for in-context examples") -> None:
    """--memory: a memory folder or a Qdrant location."""
    p.add_argument("--memory", required=required, default=_RETRIEVAL.memory,
                   help=f"{help}: a memory folder, or qdrant:<url or path>/<collection> "
                   "(e.g. qdrant:http://localhost:6333/tpv, qdrant:./qdrant-data/tpv)")


def add_embedder_option(p: argparse.ArgumentParser, *, building: bool = False,
                        default_note: str | None = None) -> None:
    """--embedder (default: the memory's own spec; a new memory gets Swin, the paper's)."""
    what = ((f"embedder of a new memory (default: {DEFAULT_EMBEDDER}, the paper's, needs the "
             "swin extra; swin:<dir-or-hub-id>; classical: the offline fallback, no weights); "
             "an existing memory keeps the one it records") if building else
            "the embedder spec to query with (default: the one the memory records; a "
            "different embedder is refused)")
    if default_note:
        what = default_note
    p.add_argument("--embedder", default=_RETRIEVAL.embedder, help=what)


def add_retrieval_options(p: argparse.ArgumentParser, *, scenario: bool = True,
                          memory: bool = True, embedder: bool = True,
                          memory_help: str = "experiential memory for in-context examples"
                          ) -> None:
    """--memory, --embedder, --k, --lambda, --scenario (defaults: RetrievalConfig)."""
    if memory:
        add_memory_option(p, help=memory_help)
    if embedder:
        add_embedder_option(p)
    p.add_argument("--k", type=positive_int, default=_RETRIEVAL.k,
                   help=f"in-context examples (default: {_RETRIEVAL.k}, as the paper)")
    p.add_argument("--lambda", dest="lambda_", type=unit_interval, default=_RETRIEVAL.lambda_,
                   help=f"MMR relevance weight in [0, 1] (default: {_RETRIEVAL.lambda_})")
    if scenario:
        p.add_argument("--scenario", choices=SCENARIOS, default=_RETRIEVAL.scenario,
                       help="retrieval scenario (paper): A unrestricted, all but the query "
                       "frame; D other rooms only; H human only; O online only; all; zero-shot "
                       f"(default: {_RETRIEVAL.scenario})")
        p.add_argument("--leave-episode-out", action="store_true",
                       help="also leave the query's whole episode out (stricter than the "
                       "paper's scenarios)")
        p.add_argument("--allow-empty", action="store_true",
                       help="run scenario H or O even when the memory holds no human / online "
                       "records (it is then zero-shot; refused by default)")


def add_horizon_option(p: argparse.ArgumentParser) -> None:
    """--horizon (default: ClosedLoopConfig)."""
    p.add_argument("--horizon", type=positive_int, default=_LOOP.horizon,
                   help=f"labels per plan (default: {_LOOP.horizon})")


def add_closed_loop_options(p: argparse.ArgumentParser) -> None:
    """--replan-after, --horizon (defaults: ClosedLoopConfig)."""
    p.add_argument("--replan-after", type=positive_int, default=_LOOP.replan_after,
                   help=f"re-plan after this many tracked points (default: "
                   f"{_LOOP.replan_after}, as the paper)")
    add_horizon_option(p)


def add_output_option(p: argparse.ArgumentParser, default: str | None, *,
                      help: str = "output folder") -> None:
    """--out (required when ``default`` is None)."""
    if default is None:
        p.add_argument("--out", required=True, help=help)
    else:
        p.add_argument("--out", default=default, help=f"{help} (default: {default})")


def add_seed_option(p: argparse.ArgumentParser, help: str = "random seed", *,
                    default: int = 0) -> None:
    """--seed (default 0 unless a command has its own)."""
    p.add_argument("--seed", type=int, default=default, help=f"{help} (default: {default})")


# ---- configs from options --------------------------------------------------------------------


def vlm_config(args: argparse.Namespace) -> VLMConfig:
    """The VLMConfig of the parsed options (missing companions are usage errors: exit 2)."""
    try:
        return VLMConfig(kind=args.vlm, model=args.model, base_url=args.base_url,
                         cache=getattr(args, "cache", None),
                         cache_mode=getattr(args, "cache_mode", _VLM.cache_mode),
                         timeout_s=getattr(args, "timeout_s", None),
                         max_retries=getattr(args, "max_retries", None),
                         max_repairs=getattr(args, "max_repairs", None),
                         image_max_side=getattr(args, "image_max_side", None),
                         image_quality=getattr(args, "image_quality", None),
                         image_format=getattr(args, "image_format", None),
                         max_request_mb=getattr(args, "max_request_mb", None))
    except InputError as e:
        raise UsageError(_flagged(str(e))) from None


def retrieval_config(args: argparse.Namespace) -> RetrievalConfig:
    """The RetrievalConfig of the parsed options."""
    return RetrievalConfig(memory=getattr(args, "memory", None),
                           embedder=getattr(args, "embedder", None), k=args.k,
                           lambda_=args.lambda_,
                           scenario=getattr(args, "scenario", _RETRIEVAL.scenario),
                           leave_episode_out=getattr(args, "leave_episode_out", False),
                           allow_empty=getattr(args, "allow_empty", False))


_FLAGS = {"model": "--model", "base_url": "--base-url", "timeout_s": "--timeout",
          "max_retries": "--max-retries", "max_repairs": "--max-repairs",
          "cache_mode": "--cache-mode", "kind": "--vlm", "max_request_mb": "--max-request-mb",
          "image budget": "--image-max-side / --image-quality / --image-format"}


def _flagged(message: str) -> str:
    """A config message ``field: ...`` as ``--flag: ...``."""
    name, sep, rest = message.partition(": ")
    return f"{_FLAGS[name]}: {rest}" if sep and name in _FLAGS else message


# ---- output ----------------------------------------------------------------------------------


def emit(doc: Any) -> None:
    """The command's one JSON document, on stdout."""
    sys.stdout.write(json.dumps(doc, indent=1) + "\n")
    sys.stdout.flush()


def say(text: str) -> None:
    """Prose for the person at the terminal, on stderr."""
    print(text, file=sys.stderr, flush=True)


def note_embedder(embedder: object) -> None:
    """Say so when the embedder (a spec, or an embedder with an ``id``) is the classical
    descriptor, the offline fallback."""
    from select2plan._deps import OPTIONAL

    name = embedder if isinstance(embedder, str) else str(getattr(embedder, "id", ""))
    if name.split(":")[0].split("-")[0] == "classical":
        say("embedder: the classical descriptor (the offline fallback, not Swin); "
            f"--embedder swin gives the paper's ({OPTIONAL['transformers'].install})")


def progress(label: str) -> Callable[[int, int | None], None]:
    """A tqdm progress bar on stderr (quiet when stderr is not a terminal)."""
    from select2plan._progress import tqdm_progress

    return tqdm_progress(label)


def read_image(path: str) -> Any:
    """A BGR image; FileNotFoundError (exit 3) naming the file when it is missing or is not an
    image (checked before OpenCV, which would print its own warning)."""
    import os

    from select2plan._deps import cv2_module

    if not os.path.isfile(path):
        raise FileNotFoundError(2, "no such image file", path)
    cv2 = cv2_module()
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(2, "cannot read the image (not an image OpenCV can decode)",
                                path)
    return image


__all__ = [
    "Command",
    "UsageError",
    "add_cache_options",
    "add_closed_loop_options",
    "add_embedder_option",
    "add_horizon_option",
    "add_memory_option",
    "add_output_option",
    "add_retrieval_options",
    "add_seed_option",
    "add_vlm_options",
    "emit",
    "floats",
    "image_side",
    "int_in",
    "nonnegative_int",
    "note_embedder",
    "positive_float",
    "positive_int",
    "read_image",
    "progress",
    "retrieval_config",
    "say",
    "unit_interval",
    "vlm_config",
]

