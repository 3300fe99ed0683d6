"""The embedder interface and the name -> embedder registry (input checking re-exported).

An embedder maps a batch of images to float32 vectors ``[B, dim]``. Its ``id`` is recorded in
the experiential memory with ``dim`` and ``preprocessing``, and a memory refuses queries from an
embedder with another id, so the id must change whenever the vectors would.

Images follow the package's OpenCV convention: ``HxWx3`` uint8 in **BGR** order, or ``HxW``
uint8 grayscale (converted to BGR by replicating the channel).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from select2plan._deps import require
from select2plan.embedders._common import SWIN_DEFAULT_MODEL, ImageU8, check_images
from select2plan.errors import InputError

# SWIN_DEFAULT_MODEL, ImageU8 and check_images live in _common (the back-ends share them)
__all__ = ["SWIN_DEFAULT_MODEL", "Embedder", "ImageU8", "available_embedders", "check_images",
           "get_embedder", "import_optional"]


@runtime_checkable
class Embedder(Protocol):
    """Anything that turns images into fixed-size float32 vectors.

    ``id``: stable identity, changes whenever the vectors would (model + weights + preprocessing);
    ``dim``: vector length; ``preprocessing``: a JSON-serialisable description (input size,
    normalisation, colour order, pooling). ``embed`` takes ``HxWx3`` BGR or ``HxW`` gray uint8
    images and returns a C-contiguous float32 array ``[len(images), dim]`` (``(0, dim)`` for an
    empty list).
    """

    id: str
    dim: int
    preprocessing: dict[str, Any]

    def embed(self, images: Sequence[np.ndarray]) -> np.ndarray: ...


# --------------------------------------------------------------------------------------------
# registry


def _classical(arg: str | None, **kwargs: Any) -> Embedder:
    if arg is not None:
        raise InputError(f"embedder 'classical' takes no ':' argument, got 'classical:{arg}'")
    from select2plan.embedders.classical import ClassicalEmbedder

    return ClassicalEmbedder(**kwargs)


def _swin(arg: str | None, **kwargs: Any) -> Embedder:
    from select2plan.embedders.swin import SwinEmbedder

    if arg is not None and not arg:
        raise InputError("embedder 'swin:': give a model directory or hub id after ':'")
    return SwinEmbedder(arg if arg is not None else SWIN_DEFAULT_MODEL, **kwargs)


#: name -> factory(argument after ':' or None, **kwargs); factories import their back-end lazily.
_REGISTRY: dict[str, Callable[..., Embedder]] = {
    "classical": _classical,
    "swin": _swin,
}


def available_embedders() -> list[str]:
    """Names ``get_embedder`` knows (whether or not their optional dependencies are installed)."""
    return sorted(_REGISTRY)


def get_embedder(spec: str, **kwargs: Any) -> Embedder:
    """Build an embedder from a name: ``"classical"``, ``"swin"`` or ``"swin:<dir-or-hub-id>"``.

    ``kwargs`` go to the class (e.g. ``device=``, ``batch_size=`` for Swin, ``grid=`` for the
    classical one). An unknown name raises :class:`InputError` (a ``ValueError``) listing the
    known ones; a missing optional dependency raises
    :class:`~select2plan.errors.MissingDependencyError` (an ``ImportError``) with the install
    command and the offline alternative (``--embedder classical``).
    """
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"spec: expected an embedder name such as 'swin', got {spec!r}")
    name, sep, arg = spec.strip().partition(":")
    factory = _REGISTRY.get(name.lower())
    if factory is None:
        raise InputError(
            f"spec: unknown embedder {name!r}; known: {', '.join(available_embedders())} "
            f"(e.g. 'swin:/path/to/model' for a local Swin directory)"
        )
    return factory(arg if sep else None, **kwargs)


def import_optional(module: str, extra: str) -> Any:
    """Import ``module`` for the ``extra`` back-end, or raise
    :class:`~select2plan.errors.MissingDependencyError` with the hint of
    :mod:`select2plan._deps`."""
    return require(module, f"the {extra!r} embedder")
