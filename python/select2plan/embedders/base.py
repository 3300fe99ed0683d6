"""The embedder interface, input checking and the name -> embedder registry.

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
import numpy.typing as npt

from select2plan._lazy import require

#: The paper's Swin checkpoint on the Hugging Face hub (used by ``get_embedder("swin")``).
SWIN_DEFAULT_MODEL = "microsoft/swin-base-patch4-window7-224"

#: How to install the optional dependencies of each back-end.
INSTALL_HINTS = {"swin": 'pip install "select2plan[swin]"'}

ImageU8 = npt.NDArray[np.uint8]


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


def check_images(images: Sequence[np.ndarray]) -> list[ImageU8]:
    """Validate a batch of images and return them as C-contiguous ``HxWx3`` uint8 BGR arrays.

    Grayscale (``HxW`` or ``HxWx1``) is replicated to three channels. Anything else (a float
    image, four channels, an empty image, a non-array) raises ``ValueError`` naming its index. A
    single image passed without a list is refused too, since iterating it would silently embed
    its rows.
    """
    if isinstance(images, np.ndarray):
        if images.ndim != 4:
            raise ValueError(
                f"images: expected a sequence of images (a list, or a [B, H, W, 3] array), got one "
                f"array of shape {images.shape}; wrap a single image in a list"
            )
    elif not isinstance(images, Sequence) or isinstance(images, str | bytes):
        raise ValueError(f"images: expected a sequence of images, got {type(images).__name__}")
    out: list[ImageU8] = []
    for i, img in enumerate(images):
        if not isinstance(img, np.ndarray):
            raise ValueError(f"images[{i}]: expected a numpy array, got {type(img).__name__}")
        if img.dtype != np.uint8:
            raise ValueError(
                f"images[{i}]: expected dtype uint8 (0-255, as OpenCV reads images), got "
                f"{img.dtype}; convert e.g. with (img * 255).round().astype(np.uint8)"
            )
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        elif img.ndim != 3 or img.shape[2] != 3:
            hint = " (BGRA? drop alpha with cv2.cvtColor(img, cv2.COLOR_BGRA2BGR))" if (
                img.ndim == 3 and img.shape[2] == 4) else ""
            raise ValueError(
                f"images[{i}]: expected shape HxWx3 (BGR) or HxW (gray), got {img.shape}{hint}"
            )
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise ValueError(f"images[{i}]: empty image of shape {img.shape}")
        out.append(np.ascontiguousarray(img))
    return out


# --------------------------------------------------------------------------------------------
# registry


def _classical(arg: str | None, **kwargs: Any) -> Embedder:
    if arg is not None:
        raise ValueError(f"embedder 'classical' takes no ':' argument, got 'classical:{arg}'")
    from select2plan.embedders.classical import ClassicalEmbedder

    return ClassicalEmbedder(**kwargs)


def _swin(arg: str | None, **kwargs: Any) -> Embedder:
    from select2plan.embedders.swin import SwinEmbedder

    if arg is not None and not arg:
        raise ValueError("embedder 'swin:': give a model directory or hub id after ':'")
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
    classical one). An unknown name raises ``ValueError`` listing the known ones; a missing
    optional dependency raises ``ImportError`` with the install command.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"spec: expected an embedder name such as 'swin', got {spec!r}")
    name, sep, arg = spec.strip().partition(":")
    factory = _REGISTRY.get(name.lower())
    if factory is None:
        raise ValueError(
            f"spec: unknown embedder {name!r}; known: {', '.join(available_embedders())} "
            f"(e.g. 'swin:/path/to/model' for a local Swin directory)"
        )
    return factory(arg if sep else None, **kwargs)


def import_optional(module: str, extra: str) -> Any:
    """Import ``module`` or raise ``ImportError`` with the install hint of ``extra``."""
    return require(module, extra, f"the {extra!r} embedder")
