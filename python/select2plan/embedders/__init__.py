"""Image embedders for the experiential memory: one Protocol, a registry, two back-ends.

- ``SwinEmbedder`` (``"swin"``, ``"swin:<dir-or-hub-id>"``): the paper's embedding, the mean of a
  Swin Transformer's last hidden layer, via transformers (``pip install "select2plan[swin]"``).
- ``ClassicalEmbedder`` (``"classical"``): the **offline fallback**, colour + gradient histograms
  on a spatial grid; needs no weights, is not Swin, and is much weaker at semantics.

Importing this package loads numpy only: the back-ends (and with them OpenCV, torch and
transformers) are imported on first use, e.g. ``select2plan.embedders.SwinEmbedder``.
"""

from __future__ import annotations

from select2plan._lazy import lazy_attributes
from select2plan.embedders.base import (
    SWIN_DEFAULT_MODEL,
    Embedder,
    available_embedders,
    check_images,
    get_embedder,
)

_LAZY = {
    "ClassicalEmbedder": "classical",
    "SwinEmbedder": "swin",
}

__all__ = [
    "SWIN_DEFAULT_MODEL",
    "ClassicalEmbedder",
    "Embedder",
    "SwinEmbedder",
    "available_embedders",
    "check_images",
    "get_embedder",
]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
