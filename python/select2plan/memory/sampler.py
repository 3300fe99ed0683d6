"""The sampler (paper, "Sampler"): embed the live frame, filter the memory, pick k diverse and
relevant experiences with exact MMR over the whole (filtered) memory."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

import select2plan
from select2plan.memory.filters import Filter, QueryContext, scenario_filter
from select2plan.memory.store import ExperientialMemory, StoredRecord


@dataclass(frozen=True)
class Retrieved:
    """One retrieved experience: the record, its row and its MMR score at selection."""

    record: StoredRecord
    row: int
    score: float


class Sampler:
    """k in-context examples for a live frame (the paper uses k = 10).

    ``lambda_`` weighs relevance against diversity as in :func:`select2plan.mmr`. The memory's
    embedder is checked against ``embedder`` once, here: a different model is refused.
    ``index=True`` keeps a :class:`select2plan.MemoryIndex` (a prepared copy: faster repeated
    queries, ~7 bytes per dimension per record of RAM).
    """

    def __init__(self, memory: ExperientialMemory, embedder: Any, *, k: int = 10,
                 lambda_: float = 0.5, index: bool = False) -> None:
        if k < 1:
            raise ValueError(f"k: must be at least 1, got {k}")
        if not 0.0 <= lambda_ <= 1.0:
            raise ValueError(f"lambda_: must be in [0, 1], got {lambda_}")
        memory.check_embedder(embedder)
        self.memory = memory
        self.embedder = embedder
        self.k = k
        self.lambda_ = lambda_
        self._index = select2plan.MemoryIndex(memory.embeddings) if index and len(memory) else None

    def embed(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        """The query vector of one frame."""
        return np.asarray(self.embedder.embed([image]), dtype=np.float32)[0]

    def sample(self, image: npt.NDArray[np.uint8] | None = None, *,
               query_vector: npt.ArrayLike | None = None, scenario: str = "all",
               query: QueryContext | None = None, filter: Filter | None = None,
               k: int | None = None, lambda_: float | None = None) -> list[Retrieved]:
        """Retrieve for ``image`` (or a precomputed ``query_vector``) under a scenario / filter.

        Returns at most k records in selection order; fewer when fewer are candidates.
        """
        k = self.k if k is None else k
        lam = self.lambda_ if lambda_ is None else lambda_
        if (image is None) == (query_vector is None):
            raise ValueError("image: give exactly one of image and query_vector")
        q = self.embed(image) if image is not None else np.asarray(query_vector, np.float32)
        f = scenario_filter(scenario, query, base=filter)
        mask = f.mask(self.memory)
        if not mask.any():
            return []
        cand = None if mask.all() else mask
        if self._index is not None and len(self._index) == len(self.memory):
            rows, scores = self._index.mmr(q, k, lam, candidates=cand)
        else:
            rows, scores = select2plan.mmr(self.memory.embeddings, q, k, lam, candidates=cand)
        return [Retrieved(self.memory.get(int(r)), int(r), float(s))
                for r, s in zip(rows, scores, strict=True)]


def contact_sheet(query_image: npt.NDArray[np.uint8], memory: ExperientialMemory,
                  picks: Sequence[Retrieved], *, thumb: int = 240) -> npt.NDArray[np.uint8]:
    """One picture: the query frame, then each retrieved frame with its rank, score and room."""
    import cv2

    def fit(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        h, w = img.shape[:2]
        s = thumb / max(h, w)
        small = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))),
                           interpolation=cv2.INTER_AREA)
        tile = np.full((thumb + 22, thumb, 3), 255, np.uint8)
        tile[22:22 + small.shape[0], :small.shape[1]] = small
        return tile

    def caption(tile: npt.NDArray[np.uint8], text: str) -> npt.NDArray[np.uint8]:
        cv2.putText(tile, text[:38], (3, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
        return tile

    q = query_image if query_image.ndim == 3 else cv2.cvtColor(query_image, cv2.COLOR_GRAY2BGR)
    tiles = [caption(fit(q), "query")]
    for i, p in enumerate(picks):
        img = memory.image(p.record.annotated_image or p.record.image)
        tiles.append(caption(fit(img), f"{i + 1}. {p.score:+.3f} {p.record.room}"))
    cols = min(len(tiles), 4)
    rows = -(-len(tiles) // cols)
    blank = np.full_like(tiles[0], 255)
    tiles += [blank] * (rows * cols - len(tiles))
    grid = [np.hstack(tiles[r * cols:(r + 1) * cols]) for r in range(rows)]
    return np.vstack(grid)
