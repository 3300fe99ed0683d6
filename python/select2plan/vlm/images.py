"""Images sized for the model and requests within the provider's limits.

Every VLM client declares an :class:`ImageBudget` (how large an image its model usefully reads,
and how it is encoded) and a request-size limit (``max_request_bytes``). Planners resize the
frame to the budget *before* annotating it (labels are drawn at the size the model sees),
encode images as JPEG (or WebP / PNG) once, reuse the encoded bytes of stored examples
(:class:`EncodedImages`, keyed by image identity and budget), and fit the request to the limit
(:func:`fit_request`: lower the quality, then the size, within the budget's stated bounds, then
drop the least relevant examples), recording every step. What still cannot fit is a
:class:`VLMRequestTooLarge`, raised before anything is sent.

Defaults, from the providers' documentation:

- **Gemini**: inline images and text of one request at most 20 MB ("Image understanding",
  ai.google.dev); images are read in 768 x 768 tiles of 258 tokens, so a long side of 1024 px
  costs at most two tiles for 4:3 and 16:9 frames.
- **OpenAI-compatible servers** (sized for Qwen2.5-VL): at most ``1280 * 28 * 28`` pixels
  (the ``max_pixels`` its model card suggests) and the same 1024 px long side; the request
  limit is configuration (20 MB by default, a common proxy limit is lower).
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.errors import InputError
from select2plan.vlm.base import Conversation, ImagePart, VLMError

ImageFormat = Literal["jpeg", "webp", "png"]
IMAGE_FORMATS: tuple[ImageFormat, ...] = ("jpeg", "webp", "png")
MIME: dict[str, str] = {"jpeg": "image/jpeg", "webp": "image/webp", "png": "image/png"}

#: Gemini's documented limit on one request with inline data (images + text): 20 MB.
GEMINI_MAX_REQUEST_BYTES = 20 * 1000 * 1000
#: The default limit for an OpenAI-compatible server (configurable: ``--max-request-mb``).
OPENAI_MAX_REQUEST_BYTES = 20 * 1000 * 1000
#: What a request carries besides its images and texts (JSON keys, roles, generation config).
ENVELOPE_BYTES = 2048

#: Quality steps :func:`fit_request` tries, from the budget's quality down to its minimum.
_QUALITY_STEPS = (85, 75, 65, 55, 45, 35)
_SIDE_STEP = 0.8  # each size step keeps this much of the long side


@dataclass(frozen=True)
class ImageBudget:
    """How large an image a model reads and how it is sent.

    ``max_side``: the longest side in pixels (None: no bound); ``max_pixels``: width x height
    (None: no bound); ``format`` and ``quality`` (JPEG / WebP, 1-100; PNG is lossless). When a
    request is over its provider's limit, :func:`fit_request` may lower ``quality`` down to
    ``min_quality`` and the long side down to ``min_side``, never further. Images are only
    ever made smaller, never enlarged.
    """

    max_side: int | None = 1024
    max_pixels: int | None = None
    format: ImageFormat = "jpeg"
    quality: int = 85
    min_side: int = 448
    min_quality: int = 45

    def __post_init__(self) -> None:
        for name in ("max_side", "max_pixels"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 16):
                raise InputError(f"image budget: {name} must be an integer >= 16 or None, "
                                 f"got {v!r}")
        if self.format not in IMAGE_FORMATS:
            raise InputError(f"image budget: format must be one of {', '.join(IMAGE_FORMATS)}, "
                             f"got {self.format!r}")
        for name in ("quality", "min_quality"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100:
                raise InputError(f"image budget: {name} must be an integer in 1..100, got {v!r}")
        if self.min_quality > self.quality:
            raise InputError(f"image budget: min_quality {self.min_quality} is above quality "
                             f"{self.quality}")
        if isinstance(self.min_side, bool) or not isinstance(self.min_side, int) \
                or self.min_side < 16:
            raise InputError(f"image budget: min_side must be an integer >= 16, got "
                             f"{self.min_side!r}")
        if self.max_side is not None and self.min_side > self.max_side:
            raise InputError(f"image budget: min_side {self.min_side} is above max_side "
                             f"{self.max_side}")

    def scale_for(self, width: int, height: int) -> float:
        """The factor (<= 1) that brings a ``width`` x ``height`` image within the budget."""
        s = 1.0
        if self.max_side is not None:
            s = min(s, self.max_side / max(width, height))
        if self.max_pixels is not None:
            s = min(s, math.sqrt(self.max_pixels / (width * height)))
        return s

    def size_for(self, width: int, height: int) -> tuple[int, int]:
        """(width, height) an image is sent at: within the budget, aspect ratio kept."""
        s = self.scale_for(width, height)
        if s >= 1.0:
            return int(width), int(height)
        return max(1, int(width * s)), max(1, int(height * s))

    def with_(self, **changes: Any) -> ImageBudget:
        """This budget with some fields changed (validated)."""
        return replace(self, **changes)

    def key(self) -> str:
        """What identifies the encoded bytes this budget produces (the encoded-image cache's
        key part)."""
        return f"{self.max_side}:{self.max_pixels}:{self.format}:{self.quality}"

    def to_json(self) -> dict[str, Any]:
        return {"max_side": self.max_side, "max_pixels": self.max_pixels,
                "format": self.format, "quality": self.quality, "min_side": self.min_side,
                "min_quality": self.min_quality}


#: The Gemini clients' default: 1024 px long side (at most two 768-px tiles for 4:3 / 16:9
#: frames), JPEG quality 85.
GEMINI_IMAGE_BUDGET = ImageBudget(max_side=1024)
#: The OpenAI-compatible clients' default, sized for Qwen2.5-VL: 1024 px long side and at most
#: 1280 x 28 x 28 pixels, JPEG quality 85.
OPENAI_IMAGE_BUDGET = ImageBudget(max_side=1024, max_pixels=1280 * 28 * 28)


class VLMRequestTooLarge(VLMError):
    """A request over the provider's size limit even at the smallest images the budget allows
    and without examples: refused before it is sent."""

    def __init__(self, message: str, size: int, limit: int) -> None:
        super().__init__(message)
        self.size = size
        self.limit = limit


def client_image_budget(client: Any) -> ImageBudget:
    """The budget a client declares (``client.image_budget``; a wrapper such as the factory's
    ``FailFastClient`` passes on its inner client's), or the OpenAI-compatible default for a
    client that declares none."""
    b = getattr(client, "image_budget", None)
    return b if isinstance(b, ImageBudget) else OPENAI_IMAGE_BUDGET


def client_provider(client: Any) -> Literal["gemini", "openai"]:
    """The token-counting rule of a client (:mod:`select2plan.vlm.estimate`): ``"gemini"`` for
    a Gemini client (or a wrapper of one), else the OpenAI-compatible (Qwen2.5-VL) one."""
    return "gemini" if getattr(client, "provider", None) == "gemini" else "openai"


def request_record(fit: FitReport, conversation: Conversation, client: Any,
                   **extra: Any) -> dict[str, Any]:
    """What a plan or decision records of its request: the fit, the provider and the token
    estimate (images, text) by that provider's rule, next to which the reply's usage is the
    provider's own count."""
    from select2plan.vlm.estimate import conversation_tokens

    provider = client_provider(client)
    est = conversation_tokens(provider, conversation)
    return {**fit.to_json(), **extra, "provider": provider,
            "tokens_estimate": {"input": est.input_tokens, "images": est.image_tokens,
                                "text": est.text_tokens}}


def client_request_limit(client: Any) -> int | None:
    """The request-size limit in bytes a client declares (``max_request_bytes``), or None."""
    v = getattr(client, "max_request_bytes", None)
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def resize_to_budget(image: npt.NDArray[np.uint8], budget: ImageBudget
                     ) -> tuple[npt.NDArray[np.uint8], float, float]:
    """``image`` shrunk to the budget (area averaging), and the x and y factors applied (1, 1
    when it already fits; the image itself is then returned, not a copy)."""
    h, w = image.shape[:2]
    nw, nh = budget.size_for(w, h)
    if (nw, nh) == (w, h):
        return image, 1.0, 1.0
    cv2 = cv2_module()
    out = cv2.resize(np.ascontiguousarray(image), (nw, nh), interpolation=cv2.INTER_AREA)
    return out, nw / w, nh / h


def encode_image(image: npt.NDArray[np.uint8], budget: ImageBudget) -> ImagePart:
    """A BGR (or grey) image resized to ``budget`` and encoded in its format and quality."""
    cv2 = cv2_module()
    img, _, _ = resize_to_budget(np.asarray(image), budget)
    if budget.format == "jpeg":
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img),
                               [cv2.IMWRITE_JPEG_QUALITY, budget.quality])
    elif budget.format == "webp":
        ok, buf = cv2.imencode(".webp", np.ascontiguousarray(img),
                               [cv2.IMWRITE_WEBP_QUALITY, budget.quality])
    else:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise InputError(f"image: could not be encoded as {budget.format}")
    return ImagePart(buf.tobytes(), MIME[budget.format])


def pixel_digest(image: npt.NDArray[np.uint8]) -> str:
    """sha1 of an image's shape and pixels: equal digests mean the same picture."""
    a = np.ascontiguousarray(image)
    h = hashlib.sha1(str(a.shape).encode())
    h.update(a.data)
    return h.hexdigest()


class EncodedImages:
    """A bounded cache of encoded images keyed by (identity, budget): a stored example is
    decoded, resized and encoded once per budget, not once per request. ``identity`` is what
    names the image (a memory's content-hash reference); ``hits`` / ``misses`` count lookups.
    Safe to share between threads."""

    def __init__(self, max_entries: int = 2048) -> None:
        if max_entries < 1:
            raise InputError(f"max_entries: must be at least 1, got {max_entries}")
        self.max_entries = int(max_entries)
        self._items: OrderedDict[tuple[str, str], ImagePart] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, identity: str, budget: ImageBudget,
            load: Callable[[], npt.NDArray[np.uint8]]) -> ImagePart:
        """The encoded image of ``identity`` at ``budget``; ``load`` decodes it on a miss."""
        key = (identity, budget.key())
        with self._lock:  # planners are shared by the frames an evaluation plans at once
            part = self._items.get(key)
            if part is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return part
            self.misses += 1
        part = encode_image(load(), budget)  # outside the lock: encodings run in parallel
        with self._lock:
            self._items[key] = part
            while len(self._items) > self.max_entries:
                self._items.popitem(last=False)
        return part

    def __len__(self) -> int:
        return len(self._items)


def _b64_len(n: int) -> int:
    return 4 * math.ceil(n / 3)


def request_bytes(conversation: Conversation) -> int:
    """The size of a request carrying ``conversation``, as the providers count it: every
    image base64-encoded (both APIs send inline images so), the texts and the response schema
    as JSON strings, and :data:`ENVELOPE_BYTES` of keys and configuration."""
    n = ENVELOPE_BYTES + len(json.dumps(conversation.system))
    for turn in conversation.turns:
        n += len(json.dumps(turn.text)) + 64
        n += sum(_b64_len(len(im.data)) + 64 for im in turn.images)
    if conversation.response_schema:
        n += len(json.dumps(dict(conversation.response_schema)))
    return n


def check_request_size(conversation: Conversation, limit: int | None, what: str) -> int:
    """The request's size; :class:`VLMRequestTooLarge` naming ``what`` when it is over
    ``limit`` bytes (None: no limit)."""
    size = request_bytes(conversation)
    if limit is not None and size > limit:
        raise VLMRequestTooLarge(
            f"{what}: the request is {size / 1e6:.2f} MB, over the provider's limit of "
            f"{limit / 1e6:.2f} MB; send smaller images (--image-max-side, --image-quality) or "
            f"fewer examples (--k)", size, limit)
    return size


@dataclass
class FitReport:
    """How a request was fitted to its limit: the budget used, the examples kept
    (``examples``) and dropped (least relevant first), every step taken, the final size and
    the limit."""

    budget: ImageBudget
    size: int
    limit: int | None
    examples: int
    dropped_examples: int = 0
    steps: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"bytes": self.size, "limit": self.limit, "image_budget": self.budget.to_json(),
                "examples": self.examples, "dropped_examples": self.dropped_examples,
                "fit_steps": list(self.steps)}


T = TypeVar("T")


def _smaller_budgets(budget: ImageBudget, width: int, height: int) -> list[tuple[ImageBudget,
                                                                                 str]]:
    """The budgets :func:`fit_request` tries after ``budget``: quality steps down to
    ``min_quality`` (JPEG / WebP), then at the lowest quality long sides shrinking by 0.8 down
    to ``min_side``."""
    out: list[tuple[ImageBudget, str]] = []
    b = budget
    if b.format != "png":
        for q in _QUALITY_STEPS:
            if b.min_quality <= q < b.quality:
                b = b.with_(quality=q)
                out.append((b, f"quality {q}"))
        if b.quality > b.min_quality:
            b = b.with_(quality=b.min_quality)
            out.append((b, f"quality {b.min_quality}"))
    side = max(b.size_for(width, height))
    while True:
        nxt = int(side * _SIDE_STEP)
        if nxt < b.min_side:
            if side > b.min_side:
                nxt = b.min_side
            else:
                break
        side = nxt
        b = b.with_(max_side=side, min_side=min(b.min_side, side))
        out.append((b, f"long side {side} px"))
    return out


def fit_request(build: Callable[[ImageBudget, int], tuple[Conversation, T]],
                budget: ImageBudget, n_examples: int, limit: int | None, *,
                frame_size: tuple[int, int], what: str) -> tuple[Conversation, T, FitReport]:
    """The first request ``build(budget, n)`` (``n`` examples, the most relevant first) that
    fits ``limit`` bytes: at ``budget`` with every example, else at lower qualities and then
    smaller sizes (within the budget's bounds), else with the least relevant examples dropped
    one by one at the smallest images. ``frame_size``: (width, height) of the live frame.
    :class:`VLMRequestTooLarge` when even zero examples at the smallest images do not fit."""
    conv, extra = build(budget, n_examples)
    size = request_bytes(conv)
    report = FitReport(budget, size, limit, n_examples)
    if limit is None or size <= limit:
        return conv, extra, report
    steps = [f"{size / 1e6:.2f} MB > limit {limit / 1e6:.2f} MB"]
    smaller = _smaller_budgets(budget, *frame_size)
    for b, step in smaller:
        conv, extra = build(b, n_examples)
        size = request_bytes(conv)
        steps.append(f"{step}: {size / 1e6:.2f} MB")
        if size <= limit:
            return conv, extra, FitReport(b, size, limit, n_examples, 0, steps)
    b = smaller[-1][0] if smaller else budget
    for n in range(n_examples - 1, -1, -1):
        conv, extra = build(b, n)
        size = request_bytes(conv)
        steps.append(f"{n} example(s): {size / 1e6:.2f} MB")
        if size <= limit:
            return conv, extra, FitReport(b, size, limit, n, n_examples - n, steps)
    raise VLMRequestTooLarge(
        f"{what}: the request is {size / 1e6:.2f} MB even without examples and with images "
        f"at quality {b.quality}, long side {b.max_side} px; the provider's limit is "
        f"{limit / 1e6:.2f} MB (raise it with --max-request-mb if your server accepts more)",
        size, limit)


def budget_from_options(base: ImageBudget, *, max_side: int | None = None,
                        quality: int | None = None, fmt: str | None = None) -> ImageBudget:
    """``base`` with the user's overrides (``--image-max-side``, ``--image-quality``,
    ``--image-format``); the size bounds follow a smaller ``max_side``."""
    changes: dict[str, Any] = {}
    if max_side is not None:
        changes["max_side"] = int(max_side)
        changes["min_side"] = min(base.min_side, int(max_side))
    if quality is not None:
        changes["quality"] = int(quality)
        changes["min_quality"] = min(base.min_quality, int(quality))
    if fmt is not None:
        changes["format"] = fmt
    return base.with_(**changes) if changes else base


def data_url(part: ImagePart) -> str:
    """An image part as a ``data:`` URL (the OpenAI-compatible APIs' inline image)."""
    return f"data:{part.mime_type};base64,{base64.b64encode(part.data).decode('ascii')}"


__all__ = ["ENVELOPE_BYTES", "GEMINI_IMAGE_BUDGET", "GEMINI_MAX_REQUEST_BYTES", "IMAGE_FORMATS",
           "OPENAI_IMAGE_BUDGET", "OPENAI_MAX_REQUEST_BYTES", "EncodedImages", "FitReport",
           "ImageBudget", "VLMRequestTooLarge", "budget_from_options", "check_request_size",
           "client_image_budget", "client_provider", "client_request_limit", "data_url",
           "encode_image", "fit_request", "pixel_digest", "request_bytes", "request_record",
           "resize_to_budget"]
