"""Before a paid run: how many input tokens a conversation costs, and what a run would cost.

The one place that estimates tokens without asking a provider (``eval ... --dry-run`` and the
planning-step cost use it). The estimates follow each provider's published counting rule:

- **Gemini** (:func:`gemini_image_tokens`): an image whose sides are both at most 384 px counts
  258 tokens; a larger one is cut into 768 x 768 tiles of 258 tokens each.
- **OpenAI-compatible servers** (:func:`patch_image_tokens`), sized for Qwen2.5-VL (the usual
  open model behind vLLM / Ollama): one token per 28 x 28 pixel patch (14 px patches merged
  2 x 2), the sides rounded up to whole patches.
- **Text** (:func:`text_tokens`): about four characters a token (Gemini's documented rule of
  thumb; close for English with other tokenisers).

They are estimates: the provider's own count (``Usage`` of a real reply) is what is billed.
Prices (:data:`PRICES`, US dollars per million tokens) are a small table of list prices; pass
your own with :func:`load_prices` (``--prices FILE``) when they differ or for other models.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from select2plan.errors import InputError
from select2plan.vlm.base import Conversation, ImagePart, VLMError, VLMReply
from select2plan.vlm.images import (
    GEMINI_IMAGE_BUDGET,
    GEMINI_MAX_REQUEST_BYTES,
    OPENAI_IMAGE_BUDGET,
    OPENAI_MAX_REQUEST_BYTES,
    ImageBudget,
    check_request_size,
)

Provider = Literal["gemini", "openai"]

GEMINI_SMALL_SIDE = 384  # both sides at most this: one block of GEMINI_TILE_TOKENS
GEMINI_TILE = 768  # larger images: tiles of this side
GEMINI_TILE_TOKENS = 258
QWEN_PATCH = 28  # Qwen2.5-VL: one visual token per 28 x 28 pixels

#: Output tokens assumed per request when estimating a cost (a JSON answer with a sentence
#: of explanation; thinking tokens of reasoning models are not included).
DEFAULT_OUTPUT_TOKENS = 150

#: List prices, US dollars per million tokens (input, output), Gemini API standard tier, as
#: published on ai.google.dev/gemini-api/docs/pricing (checked 2026-12; prompts up to 200k
#: tokens). A local OpenAI-compatible server has no price: no cost is printed for it.
PRICES: dict[str, tuple[float, float]] = {
    "gemini-2.5-pro": (1.25, 10.0),
    "gemini-2.5-flash": (0.30, 2.50),
    "gemini-2.5-flash-lite": (0.10, 0.40),
    "gemini-2.0-flash": (0.10, 0.40),
}


def gemini_image_tokens(width: int, height: int) -> int:
    """Gemini's count for one image: 258 when both sides are <= 384 px, else 258 per 768 x 768
    tile (``ceil(w / 768) * ceil(h / 768)`` tiles)."""
    w, h = _side(width, "width"), _side(height, "height")
    if w <= GEMINI_SMALL_SIDE and h <= GEMINI_SMALL_SIDE:
        return GEMINI_TILE_TOKENS
    return math.ceil(w / GEMINI_TILE) * math.ceil(h / GEMINI_TILE) * GEMINI_TILE_TOKENS


def patch_image_tokens(width: int, height: int, patch: int = QWEN_PATCH) -> int:
    """An OpenAI-compatible server's count for one image, sized for Qwen2.5-VL: one token per
    ``patch`` x ``patch`` pixels, sides rounded up to whole patches."""
    w, h = _side(width, "width"), _side(height, "height")
    return math.ceil(w / patch) * math.ceil(h / patch)


def text_tokens(text: str) -> int:
    """About four characters a token (rounded up; 0 for empty text)."""
    return math.ceil(len(text) / 4)


def image_tokens(provider: Provider, width: int, height: int) -> int:
    """One image's estimated input tokens for ``provider``."""
    if provider == "gemini":
        return gemini_image_tokens(width, height)
    if provider == "openai":
        return patch_image_tokens(width, height)
    raise InputError(f"provider: expected 'gemini' or 'openai', got {provider!r}")


def image_size(part: ImagePart) -> tuple[int, int]:
    """(width, height) of a PNG, JPEG or WebP part, read from its header (no decoding)."""
    data = part.data
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(data):
            if data[i] != 0xFF:
                i += 1
                continue
            marker = data[i + 1]
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD,
                          0xCE, 0xCF):
                h, w = struct.unpack(">HH", data[i + 5:i + 9])
                return int(w), int(h)
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP" and len(data) >= 30:
        chunk = data[12:16]
        if chunk == b"VP8 ":  # lossy: 14-bit sizes after the frame tag and start code
            w, h = struct.unpack("<HH", data[26:30])
            return int(w & 0x3FFF), int(h & 0x3FFF)
        if chunk == b"VP8L":  # lossless: 14-bit width-1, height-1 after the signature byte
            b = int.from_bytes(data[21:25], "little")
            return int((b & 0x3FFF) + 1), int(((b >> 14) & 0x3FFF) + 1)
        if chunk == b"VP8X":  # extended: 24-bit canvas width-1, height-1
            return (int.from_bytes(data[24:27], "little") + 1,
                    int.from_bytes(data[27:30], "little") + 1)
    raise InputError(f"image: not a PNG, JPEG or WebP ({part.mime_type}); its size is unknown")


@dataclass(frozen=True)
class TokenEstimate:
    """Estimated input of one request: images, their tokens, the text tokens."""

    images: int
    image_tokens: int
    text_tokens: int

    @property
    def input_tokens(self) -> int:
        return self.image_tokens + self.text_tokens

    def __add__(self, other: TokenEstimate) -> TokenEstimate:
        return TokenEstimate(self.images + other.images, self.image_tokens + other.image_tokens,
                             self.text_tokens + other.text_tokens)

    def times(self, n: int) -> TokenEstimate:
        """This estimate for ``n`` requests."""
        return TokenEstimate(self.images * n, self.image_tokens * n, self.text_tokens * n)


def conversation_tokens(provider: Provider, conversation: Conversation) -> TokenEstimate:
    """The estimated input of one request: the system text, every turn's text and images, and
    the response schema (sent with the request)."""
    text = len(conversation.system or "")
    n_img = img_tok = 0
    for turn in conversation.turns:
        text += len(turn.text or "")
        for part in turn.images:
            w, h = image_size(part)
            n_img += 1
            img_tok += image_tokens(provider, w, h)
    text += len(json.dumps(dict(conversation.response_schema))) if conversation.response_schema \
        else 0
    return TokenEstimate(n_img, img_tok, math.ceil(text / 4))


def load_prices(path: str | Path | None) -> dict[str, tuple[float, float]]:
    """:data:`PRICES` updated from a JSON file ``{"model": [input, output], ...}`` (US dollars
    per million tokens); an InputError names the file and the bad entry."""
    prices = dict(PRICES)
    if path is None:
        return prices
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"prices {p}: cannot read a JSON object ({e})") from None
    if not isinstance(doc, Mapping):
        raise InputError(f"prices {p}: expected {{\"model\": [input, output], ...}}")
    for model, pair in doc.items():
        ok = (isinstance(pair, list | tuple) and len(pair) == 2
              and all(isinstance(v, int | float) and not isinstance(v, bool)
                      and math.isfinite(v) and v >= 0 for v in pair))
        if not ok:
            raise InputError(f"prices {p}: {model!r}: expected [input, output] US dollars per "
                             f"million tokens, got {pair!r}")
        prices[str(model)] = (float(pair[0]), float(pair[1]))
    return prices


def estimate_cost(model: str | None, input_tokens: int, output_tokens: int,
                  prices: Mapping[str, tuple[float, float]] | None = None) -> float | None:
    """US dollars for the tokens at ``model``'s price, None when its price is unknown."""
    table = PRICES if prices is None else prices
    if model is None or model not in table:
        return None
    pin, pout = table[model]
    return (input_tokens * pin + output_tokens * pout) / 1e6


def dry_run_report(provider: Provider, model: str | None, requests: int,
                   estimate: TokenEstimate, *, prices: Mapping[str, Any] | None = None,
                   output_tokens_per_request: int = DEFAULT_OUTPUT_TOKENS,
                   note: str = "") -> dict[str, Any]:
    """The ``--dry-run`` document: requests, images, estimated input tokens and, when the
    model's price is known, the estimated cost (input + ``output_tokens_per_request`` each)."""
    out_tokens = requests * output_tokens_per_request
    cost = estimate_cost(model, estimate.input_tokens, out_tokens, prices)
    return {"dry_run": True, "sent": 0, "provider": provider, "model": model,
            "requests": requests, "images": estimate.images,
            "input_tokens_estimate": estimate.input_tokens,
            "image_tokens_estimate": estimate.image_tokens,
            "text_tokens_estimate": estimate.text_tokens,
            "output_tokens_assumed": out_tokens,
            "cost_usd_estimate": None if cost is None else round(cost, 4),
            "price_known": cost is not None, "note": note}


class VLMDryRun(VLMError):
    """Raised by :class:`DryRunClient` instead of sending: nothing left the machine."""


class DryRunClient:
    """A :class:`~select2plan.vlm.base.VLMClient` that sends nothing: it keeps each
    conversation it is given (to estimate its tokens) and raises :class:`VLMDryRun`, which a
    planner turns into a failed plan or decision, as for any VLM error."""

    def __init__(self, provider: Provider, model: str | None, *,
                 image_budget: ImageBudget | None = None,
                 max_request_bytes: int | None = None) -> None:
        self.provider: Provider = provider
        self.model = model or "(no model)"
        self.conversations: list[Conversation] = []
        # the provider's own image budget and request limit, so a dry run sizes requests as
        # the real client would
        self.image_budget = image_budget or (GEMINI_IMAGE_BUDGET if provider == "gemini"
                                             else OPENAI_IMAGE_BUDGET)
        self.max_request_bytes = max_request_bytes or (
            GEMINI_MAX_REQUEST_BYTES if provider == "gemini" else OPENAI_MAX_REQUEST_BYTES)

    def complete(self, conversation: Conversation, *, validate: Any = None) -> VLMReply:
        check_request_size(conversation, self.max_request_bytes, f"dry run ({self.provider})")
        self.conversations.append(conversation)
        raise VLMDryRun("dry run: nothing was sent")

    def estimate(self) -> TokenEstimate:
        """The summed estimate of every conversation kept so far."""
        total = TokenEstimate(0, 0, 0)
        for conv in self.conversations:
            total = total + conversation_tokens(self.provider, conv)
        return total


def _side(v: int, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise InputError(f"{name}: expected a positive number of pixels, got {v!r}")
    return v


__all__ = ["DEFAULT_OUTPUT_TOKENS", "PRICES", "DryRunClient", "TokenEstimate", "VLMDryRun",
           "conversation_tokens", "dry_run_report", "estimate_cost", "gemini_image_tokens",
           "image_size", "image_tokens", "load_prices", "patch_image_tokens", "text_tokens"]
