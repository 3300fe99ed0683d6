"""Floor mask from Segment Anything (SAM), prompted with the robot position, cached per camera.

As in the paper the mask is taken *once*, at setup: :meth:`SamFloorMask.mask` computes it on the
first call for a camera and saves it (a 0/255 PNG under ``cache_dir``); later calls, and later
processes, load the file and never build or run the model.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from select2plan.perception._common import (
    FloorMaskError,
    as_bgr_image,
    as_point,
    require,
)
from select2plan.perception.floor import (
    BoolMask,
    check_floor_mask,
    floor_mask_from_file,
    save_floor_mask,
)

SAM_MODEL_TYPES = ("default", "vit_h", "vit_l", "vit_b")
_CAMERA_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")


def select_best_mask(masks: npt.ArrayLike, scores: npt.ArrayLike) -> tuple[BoolMask, int]:
    """The highest-scoring non-empty mask of SAM's multimask output and its index.

    ``masks`` is [C, H, W], ``scores`` [C] (SAM's predicted IoU); ties go to the lowest index.
    FloorMaskError when every mask is empty.
    """
    m = np.asarray(masks).astype(bool)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if m.ndim != 3 or m.shape[0] != len(s):
        raise ValueError(f"masks: expected [C, H, W] with C = len(scores) = {len(s)}, "
                         f"got shape {m.shape}")
    for i in np.argsort(-s, kind="stable").tolist():
        if m[i].any():
            return m[i], int(i)
    raise FloorMaskError("SAM returned only empty masks for the robot prompt")


class SamFloorMask:
    """Segment the floor with SAM from a checkpoint path or an already-built ``Sam`` model.

    ``checkpoint`` is a local checkpoint path (built by ``builder(checkpoint=path)``, by default
    ``segment_anything.sam_model_registry[model_type]``), or a ``segment_anything.modeling.Sam``
    instance (a fine-tuned or custom model). The model is built lazily, on the first mask that
    is not in the cache. ``device`` is a torch device (None: CUDA when available, else CPU);
    ``cache_dir`` keeps computed masks on disk (None: in memory only). ``model_runs`` counts the
    times the model was actually run.
    """

    def __init__(
        self,
        checkpoint: str | Path | Any,
        model_type: str = "vit_b",
        *,
        device: str | None = None,
        cache_dir: str | Path | None = None,
        builder: Callable[..., Any] | None = None,
    ) -> None:
        self._model: Any = None
        self.checkpoint: Path | None = None
        if isinstance(checkpoint, str | Path):
            p = Path(checkpoint)
            if not p.is_file():
                raise ValueError(f"checkpoint: {str(checkpoint)!r} is not an existing file")
            self.checkpoint = p
        elif hasattr(checkpoint, "image_encoder") and hasattr(checkpoint, "mask_decoder"):
            self._model = checkpoint
        else:
            raise ValueError("checkpoint: expected a checkpoint path or a segment_anything Sam "
                             f"model, got {type(checkpoint).__name__}")
        if builder is None and model_type not in SAM_MODEL_TYPES:
            raise ValueError(f"model_type: expected one of {SAM_MODEL_TYPES}, got {model_type!r}")
        if builder is not None and not callable(builder):
            raise ValueError("builder: expected a callable(checkpoint=path) -> Sam")
        self.model_type = model_type
        self.device = device
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self._builder = builder
        self._predictor: Any = None
        self._memory: dict[str, BoolMask] = {}
        self.model_runs = 0

    # -- the model ---------------------------------------------------------------------------
    def _get_predictor(self) -> Any:
        if self._predictor is not None:
            return self._predictor
        torch = require("torch", "the Segment Anything floor mask")
        sa = require("segment_anything", "the Segment Anything floor mask")
        if self._model is None:
            build = self._builder or sa.sam_model_registry[self.model_type]
            self._model = build(checkpoint=str(self.checkpoint))
        dev = self.device or ("cuda" if torch.cuda.is_available() else "cpu")
        self._model.to(dev)
        self._model.eval()
        self._predictor = sa.SamPredictor(self._model)
        return self._predictor

    def predict(
        self,
        image_bgr: npt.NDArray[np.uint8],
        robot_xy: Sequence[float],
        *,
        positive: Sequence[Sequence[float]] = (),
        negative: Sequence[Sequence[float]] = (),
    ) -> tuple[BoolMask, float]:
        """Run SAM once (no cache): the best multimask output for the prompt and its score.

        The prompt is ``robot_xy`` and ``positive`` as floor points, ``negative`` as not-floor.
        """
        img = as_bgr_image(image_bgr)
        h, w = img.shape[:2]
        pts = [as_point(robot_xy, "robot_xy")]
        pts += [as_point(p, f"positive[{i}]") for i, p in enumerate(positive)]
        neg = [as_point(p, f"negative[{i}]") for i, p in enumerate(negative)]
        for x, y in pts + neg:
            if not (0 <= x < w and 0 <= y < h):
                raise ValueError(f"prompt point ({x}, {y}) is outside the {w}x{h} image")
        coords = np.asarray(pts + neg, dtype=np.float32)
        labels = np.asarray([1] * len(pts) + [0] * len(neg), dtype=np.int32)
        predictor = self._get_predictor()
        predictor.set_image(img, image_format="BGR")
        masks, scores, _ = predictor.predict(point_coords=coords, point_labels=labels,
                                             multimask_output=True)
        self.model_runs += 1
        best, i = select_best_mask(masks, scores)
        return best, float(np.asarray(scores).reshape(-1)[i])

    # -- the cache ---------------------------------------------------------------------------
    def cache_key(self, image_bgr: npt.NDArray[np.uint8], robot_xy: Sequence[float],
                  positive: Sequence[Sequence[float]] = (),
                  negative: Sequence[Sequence[float]] = (),
                  camera_id: str | None = None) -> str:
        """The cache entry name: ``camera_id`` itself, else a hash of the image and prompt."""
        if camera_id is not None:
            if not isinstance(camera_id, str) or not _CAMERA_ID.fullmatch(camera_id):
                raise ValueError(f"camera_id: expected letters, digits, '.', '_' or '-' "
                                 f"(a file name), got {camera_id!r}")
            return camera_id
        img = as_bgr_image(image_bgr)
        hsh = hashlib.sha256()
        hsh.update(repr(img.shape).encode())
        hsh.update(img.tobytes())
        prompt = [as_point(robot_xy, "robot_xy"), *(as_point(p, "positive") for p in positive),
                  None, *(as_point(p, "negative") for p in negative)]
        hsh.update(repr(prompt).encode())
        return "sam-" + hsh.hexdigest()[:24]

    def cache_path(self, key: str) -> Path | None:
        """Where the mask of ``key`` lives on disk (None without a ``cache_dir``)."""
        return None if self.cache_dir is None else self.cache_dir / f"{key}.png"

    def mask(
        self,
        image_bgr: npt.NDArray[np.uint8],
        robot_xy: Sequence[float],
        *,
        camera_id: str | None = None,
        positive: Sequence[Sequence[float]] = (),
        negative: Sequence[Sequence[float]] = (),
        refresh: bool = False,
    ) -> BoolMask:
        """The floor mask of this camera: from the cache, or computed once and cached.

        With ``camera_id`` the mask is cached under that name (one mask per fixed camera, as
        the paper does at setup); without it, under a hash of the image and prompt. A cached
        mask of another size than ``image_bgr`` is an error (FloorMaskError). ``refresh``
        recomputes and overwrites the entry.
        """
        img = as_bgr_image(image_bgr)
        key = self.cache_key(img, robot_xy, positive, negative, camera_id)
        path = self.cache_path(key)
        if not refresh:
            if key in self._memory:
                return check_floor_mask(self._memory[key], img.shape[:2], name=f"cache {key!r}")
            if path is not None and path.is_file():
                m = floor_mask_from_file(path, img.shape)
                self._memory[key] = m
                return m.copy()
        m, _ = self.predict(img, robot_xy, positive=positive, negative=negative)
        if path is not None:
            save_floor_mask(m, path)
        self._memory[key] = m
        return m.copy()

    def __repr__(self) -> str:
        src = str(self.checkpoint) if self.checkpoint is not None else "<Sam model>"
        return f"SamFloorMask({src!r}, model_type={self.model_type!r}, cache_dir={self.cache_dir})"

