"""Image files of a TPV dataset: sizes from the headers (no decoding) and masks as booleans."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG from its header; other formats are decoded."""
    with open(path, "rb") as f:
        head = f.read(32)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            w, h = struct.unpack(">II", head[16:24])
            return int(w), int(h)
        if head[:2] == b"\xff\xd8":
            f.seek(2)
            while True:
                b = f.read(1)
                while b and b != b"\xff":
                    b = f.read(1)
                while b == b"\xff":
                    b = f.read(1)
                if not b:
                    break
                marker = b[0]
                if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                    continue
                seg = f.read(2)
                if len(seg) < 2:
                    break
                (length,) = struct.unpack(">H", seg)
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                    data = f.read(5)
                    h, w = struct.unpack(">HH", data[1:5])
                    return int(w), int(h)
                f.seek(length - 2, 1)
    cv2 = cv2_module()

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("is not an image OpenCV can read")
    return int(img.shape[1]), int(img.shape[0])


def read_mask(path: Path) -> npt.NDArray[np.bool_] | None:
    """A mask file as bool [H, W] (non-zero in any colour channel = set); None if unreadable.

    Read unchanged, so 16-bit masks and masks with small values (1 rather than 255) keep every
    non-zero pixel (a grey-scale read would scale or round them to 0); alpha is ignored.
    """
    cv2 = cv2_module()

    m: Any = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        return None
    if m.ndim == 3:
        m = m[:, :, :3].any(axis=2) if m.shape[2] > 1 else m[:, :, 0]
    return np.asarray(m) != 0


__all__ = ["image_size", "read_mask"]
