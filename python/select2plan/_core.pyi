"""Type stubs of the native core (rust/py/)."""

from typing import Literal, final

import numpy as np
import numpy.typing as npt

__all__ = ["MemoryIndex", "__version__", "mmr"]

__version__: str

_Metric = Literal["cosine", "dot"]
_Picks = tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]

def mmr(
    embeddings: npt.ArrayLike,
    query: npt.ArrayLike,
    k: int,
    lambda_: float = 0.5,
    *,
    candidates: npt.ArrayLike | None = None,
    metric: _Metric = "cosine",
) -> _Picks:
    """Exact greedy Maximal Marginal Relevance over ``embeddings`` ([N, d]).

    Picks ``min(k, number of candidates)`` rows in selection order; the score of row i given the
    picked set C is ``lambda_ * rel(i) - (1 - lambda_) * max_{j in C} sim(i, j)`` (0 for empty C),
    ties to the lowest index, scores reported at selection time. float32 C-contiguous input is
    read in place (no copy); float64 is converted to float32. ``candidates`` restricts the search
    to some rows: integer row indices or a boolean mask of length N. Releases the GIL.
    """

@final
class MemoryIndex:
    """A prepared copy of a memory (normalised under cosine, stored as float32 or float16, plus
    an int8 sketch) for repeated exact MMR and top-k queries."""

    def __new__(
        cls,
        embeddings: npt.ArrayLike,
        *,
        metric: _Metric = "cosine",
        dtype: Literal["float32", "float16"] = "float32",
    ) -> MemoryIndex: ...
    def mmr(
        self,
        query: npt.ArrayLike,
        k: int,
        lambda_: float = 0.5,
        *,
        candidates: npt.ArrayLike | None = None,
    ) -> _Picks:
        """Exact greedy MMR, as :func:`select2plan.mmr`, over the stored rows."""
    def search(
        self, query: npt.ArrayLike, k: int, *, candidates: npt.ArrayLike | None = None
    ) -> _Picks:
        """Plain top-k by relevance (MMR with ``lambda_ = 1``), ties to the lowest index."""
    def mmr_batch(
        self, queries: npt.ArrayLike, k: int, lambda_: float = 0.5
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """One MMR per row of ``queries`` ([B, d]); returns arrays of shape [B, min(k, N)]."""
    def __len__(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def metric(self) -> str: ...
    @property
    def dtype(self) -> str: ...
    @property
    def nbytes(self) -> int: ...
