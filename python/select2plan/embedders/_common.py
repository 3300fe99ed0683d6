"""What every embedder back-end shares: the image batch check and the paper's Swin id.

Kept apart from :mod:`select2plan.embedders.base` (the registry, which imports the back-ends
lazily) so that a back-end never imports the registry: no import cycle.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from select2plan.errors import InputError

#: The paper's Swin checkpoint on the Hugging Face hub (used by ``get_embedder("swin")``).
SWIN_DEFAULT_MODEL = "microsoft/swin-base-patch4-window7-224"

ImageU8 = npt.NDArray[np.uint8]


def check_images(images: Sequence[np.ndarray]) -> list[ImageU8]:
    """Validate a batch of images and return them as C-contiguous ``HxWx3`` uint8 BGR arrays.

    Grayscale (``HxW`` or ``HxWx1``) is replicated to three channels. Anything else (a float
    image, four channels, an empty image, a non-array) raises :class:`InputError` (a
    ``ValueError``) naming its index. A
    single image passed without a list is refused too, since iterating it would silently embed
    its rows.
    """
    if isinstance(images, np.ndarray):
        if images.ndim != 4:
            raise InputError(
                f"images: expected a sequence of images (a list, or a [B, H, W, 3] array), got one "
                f"array of shape {images.shape}; wrap a single image in a list"
            )
    elif not isinstance(images, Sequence) or isinstance(images, str | bytes):
        raise InputError(f"images: expected a sequence of images, got {type(images).__name__}")
    out: list[ImageU8] = []
    for i, img in enumerate(images):
        if not isinstance(img, np.ndarray):
            raise InputError(f"images[{i}]: expected a numpy array, got {type(img).__name__}")
        if img.dtype != np.uint8:
            raise InputError(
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
            raise InputError(
                f"images[{i}]: expected shape HxWx3 (BGR) or HxW (gray), got {img.shape}{hint}"
            )
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise InputError(f"images[{i}]: empty image of shape {img.shape}")
        out.append(np.ascontiguousarray(img))
    return out
