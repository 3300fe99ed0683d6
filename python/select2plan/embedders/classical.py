"""The classical offline-fallback embedder: colour and gradient histograms on a spatial grid.

**This is not Swin.** It needs no weights and no torch, so a memory can be built and queried on a
machine without a model (tests, benchmarks, a robot offline), but it only sees colour layout and
edge orientation: it is much weaker than the paper's Swin embedding at scene semantics, and
vectors from the two are not comparable (different ids, so a memory refuses to mix them).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan._deps import cv2_module
from select2plan.embedders._common import check_images
from select2plan.errors import InputError

F32 = npt.NDArray[np.float32]

#: Bump when the descriptor's computation changes, so old memories are refused.
_VERSION = 1


def _soft_hist(pos: F32, weight: F32, cell: npt.NDArray[np.intp], n_cells: int, n_bins: int,
               *, circular: bool) -> F32:
    """Per-cell histograms [n_cells, n_bins] with linear (soft) binning of ``pos`` (in bins).

    A value ``pos`` votes ``weight`` split between the two nearest bin centres (bin b covers
    [b, b + 1), centre b + 0.5); circular histograms wrap, others clamp at the ends.
    """
    x = pos - 0.5
    lo = np.floor(x)
    frac = (x - lo).astype(np.float32)
    lo = lo.astype(np.intp)
    hi = lo + 1
    if circular:
        lo %= n_bins
        hi %= n_bins
    else:
        np.clip(lo, 0, n_bins - 1, out=lo)
        np.clip(hi, 0, n_bins - 1, out=hi)
    base = cell * n_bins
    size = n_cells * n_bins
    h = np.bincount(base + lo, weight * (1.0 - frac), minlength=size)
    h += np.bincount(base + hi, weight * frac, minlength=size)
    return h.reshape(n_cells, n_bins).astype(np.float32)


class ClassicalEmbedder:
    """Offline fallback descriptor (not Swin; much weaker at semantics): no weights needed.

    The image is resized to ``size`` (width, height) with area interpolation. On a spatial
    pyramid of the whole image plus a ``grid`` x ``grid`` grid, each cell gets

    - a colour block: HSV marginal histograms, hue (``hue_bins``, circular, each pixel weighted
      by its saturation so grey pixels cast no random hue), saturation (``sat_bins``) and value
      (``val_bins``);
    - a gradient block: a HOG-like histogram of unsigned gradient orientation (``orient_bins``
      over 0-180 degrees), weighted by gradient magnitude.

    All bins are soft (linear). Each histogram is L1-normalised (with a small floor on the mass,
    so a cell with almost no saturation or gradient stays near zero instead of amplifying noise;
    a constant cell gives an exact zero gradient block), square-rooted (the Hellinger map, so
    cosine similarity is a Bhattacharyya coefficient), and weighted so every cell's colour block
    and gradient block have at most unit norm. A constant bias component is appended so the
    vector is never zero, then the whole vector is L2-normalised. Deterministic.
    """

    def __init__(self, grid: int = 4, *, size: tuple[int, int] = (128, 96), hue_bins: int = 8,
                 sat_bins: int = 4, val_bins: int = 4, orient_bins: int = 9,
                 bias: float = 0.05) -> None:
        if not isinstance(grid, int) or grid < 1:
            raise InputError(f"grid: expected an integer >= 1, got {grid!r}")
        w, h = (int(s) for s in size)
        if w < 2 * grid or h < 2 * grid:
            raise InputError(f"size: must be at least 2 * grid pixels each way, got {size}")
        for name, n in (("hue_bins", hue_bins), ("sat_bins", sat_bins), ("val_bins", val_bins),
                        ("orient_bins", orient_bins)):
            if int(n) < 2:
                raise InputError(f"{name}: expected at least 2 bins, got {n}")
        if not bias > 0:
            raise InputError(f"bias: must be positive (keeps the vector non-zero), got {bias}")
        self.grid = grid
        self.size = (w, h)
        self.bins = (int(hue_bins), int(sat_bins), int(val_bins), int(orient_bins))
        self.bias = float(bias)
        self.levels = (1, grid) if grid > 1 else (1,)
        self.n_cells = sum(g * g for g in self.levels)
        self._cells = self._cell_index()
        counts = np.bincount(self._cells, minlength=grid * grid).astype(np.float32)
        self._pixels = counts if grid == 1 else np.concatenate([[counts.sum()], counts])
        hb, sb, vb, ob = self.bins
        self.dim = self.n_cells * (hb + sb + vb + ob) + 1
        self.id = (f"classical-offline-fallback-v{_VERSION}:grid{grid}:{w}x{h}:"
                   f"hsv{hb}-{sb}-{vb}:grad{ob}:bias{self.bias:g}")
        self.preprocessing: dict[str, Any] = {
            "kind": "classical-offline-fallback",
            "version": _VERSION,
            "input_size": [w, h],
            "resize": "cv2.INTER_AREA",
            "colour_order": "BGR",
            "colour": {"space": "HSV (OpenCV, uint8)", "hue_bins": hb, "sat_bins": sb,
                       "val_bins": vb, "hue_weight": "saturation"},
            "gradient": {"orientation_bins": ob, "range_deg": 180, "weight": "magnitude",
                         "kernel": "[-1, 0, 1] on gray in [0, 1]"},
            "grid_levels": list(self.levels),
            "normalisation": "per-block L1 with mass floor, sqrt (Hellinger), bias, global L2",
            "pooling": "spatial-pyramid histograms",
        }

    def __repr__(self) -> str:
        return f"ClassicalEmbedder(id={self.id!r}, dim={self.dim})"

    def _cell_index(self) -> npt.NDArray[np.intp]:
        """[H*W]: the finest-grid cell of every resized pixel (row-major cells)."""
        w, h = self.size
        rows, cols = np.indices((h, w))
        g = self.grid
        return ((rows * g // h) * g + (cols * g // w)).ravel().astype(np.intp)

    def _pool(self, pos: F32, weight: F32, n_bins: int, *, circular: bool) -> F32:
        """Soft histograms of every pyramid cell, [n_cells, n_bins]: the whole image, then the grid.

        Only the grid is binned; the whole-image histogram is the sum of its cells (exact).
        """
        g = self.grid
        fine = _soft_hist(pos, weight, self._cells, g * g, n_bins, circular=circular)
        if g == 1:
            return fine
        return np.concatenate([fine.sum(axis=0, keepdims=True), fine])

    def _embed_one(self, img: np.ndarray) -> F32:
        cv2 = cv2_module()
        w, h = self.size
        hb, sb, vb, ob = self.bins
        small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.float32)
        hue = hsv[:, 0] * (hb / 180.0)
        sat = hsv[:, 1] * (1.0 / 255.0)
        val = hsv[:, 2] * (1.0 / 255.0)
        ones = np.ones_like(sat)
        gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY).astype(np.float32) * (1.0 / 255.0)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1, borderType=cv2.BORDER_REPLICATE)
        mag, ang = cv2.cartToPolar(gx.ravel(), gy.ravel(), angleInDegrees=True)
        mag, ang = mag.ravel(), ang.ravel() % 180.0

        pixels = self._pixels
        # (histogram, mass floor per pixel): the floor keeps near-empty cells near zero.
        blocks = (
            (self._pool(hue, sat, hb, circular=True), 0.1),
            (self._pool(sat * sb, ones, sb, circular=False), 0.0),
            (self._pool(val * vb, ones, vb, circular=False), 0.0),
            (self._pool(ang * (ob / 180.0), mag, ob, circular=True), 0.02),
        )
        parts = []
        colour_scale = 1.0 / np.sqrt(3.0)  # three colour histograms share one unit block
        for i, (hist, floor) in enumerate(blocks):
            mass = np.maximum(hist.sum(axis=1, keepdims=True), floor * pixels[:, None])
            mass = np.maximum(mass, 1e-12)
            block = np.sqrt(hist / mass)
            parts.append(block * (colour_scale if i < 3 else 1.0))
        vec = np.concatenate([*(p.ravel() for p in parts), [self.bias]]).astype(np.float32)
        return vec / np.linalg.norm(vec)

    def embed(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Embed a batch of BGR/gray uint8 images -> C-contiguous float32 [B, dim], unit rows."""
        checked = check_images(images)
        out = np.empty((len(checked), self.dim), dtype=np.float32)
        for i, img in enumerate(checked):
            out[i] = self._embed_one(img)
        return out
