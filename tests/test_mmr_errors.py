"""Bad input is refused with a ValueError that names the argument; nothing panics."""

from __future__ import annotations

import numpy as np
import pytest

import select2plan

E = np.random.default_rng(0).standard_normal((20, 4)).astype(np.float32)
Q = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)


def with_value(row, col, value):
    e = E.copy()
    e[row, col] = value
    return e


def zero_row(row):
    e = E.copy()
    e[row] = 0.0
    return e


CASES = [
    ("embeddings", dict(embeddings=with_value(3, 1, np.nan))),
    ("embeddings", dict(embeddings=with_value(7, 0, np.inf))),
    ("embeddings", dict(embeddings=with_value(2, 2, 3e38))),  # its norm overflows float32
    ("embeddings", dict(embeddings=zero_row(5))),  # zero row under cosine
    ("embeddings", dict(embeddings=E[0])),  # 1-D
    ("embeddings", dict(embeddings=E[None])),  # 3-D
    ("embeddings", dict(embeddings=np.zeros((0, 4), np.float32))),  # empty memory
    ("embeddings", dict(embeddings=np.zeros((3, 0), np.float32))),  # zero dimension
    ("embeddings", dict(embeddings=E.astype(np.int64))),  # unsupported dtype
    ("embeddings", dict(embeddings=E.astype(np.float16))),
    ("embeddings", dict(embeddings="not an array")),
    ("query", dict(query=Q[:3])),  # mismatched dims
    ("query", dict(query=np.array([np.nan, 0, 0, 0], np.float32))),
    ("query", dict(query=np.zeros(4, np.float32))),  # zero query under cosine
    ("query", dict(query=Q[None])),
    ("k", dict(k=0)),
    ("k", dict(k=-3)),
    ("lambda_", dict(lambda_=1.5)),
    ("lambda_", dict(lambda_=-0.1)),
    ("lambda_", dict(lambda_=float("nan"))),
    ("candidates", dict(candidates=[0, 20])),  # out of range
    ("candidates", dict(candidates=[-1])),
    ("candidates", dict(candidates=[3, 3])),  # repeated
    ("candidates", dict(candidates=np.ones(19, dtype=bool))),  # mask of the wrong length
    ("candidates", dict(candidates=[0.5, 1.5])),  # not indices
    ("candidates", dict(candidates=np.zeros((2, 2), np.int64))),
    ("metric", dict(metric="euclidean")),
]


@pytest.mark.parametrize("arg,override", CASES, ids=[f"{a}-{i}" for i, (a, _) in enumerate(CASES)])
def test_mmr_refuses(arg, override):
    kwargs = dict(embeddings=E, query=Q, k=3, lambda_=0.5) | override
    with pytest.raises(ValueError, match=rf"^{arg}: "):
        select2plan.mmr(**kwargs)


INDEX_CASES = [c for c in CASES if c[0] in ("embeddings", "metric")]


@pytest.mark.parametrize("arg,override", INDEX_CASES)
def test_index_refuses(arg, override):
    kwargs = dict(embeddings=E) | {k: v for k, v in override.items() if k in ("embeddings",
                                                                              "metric")}
    with pytest.raises(ValueError, match=rf"^{arg}: "):
        select2plan.MemoryIndex(**kwargs)


QUERY_CASES = [c for c in CASES if c[0] in ("query", "k", "lambda_", "candidates")]


@pytest.mark.parametrize("arg,override", QUERY_CASES)
def test_index_query_refuses(arg, override):
    idx = select2plan.MemoryIndex(E)
    kwargs = dict(query=Q, k=3, lambda_=0.5) | override
    with pytest.raises(ValueError, match=rf"^{arg}: "):
        idx.mmr(**kwargs)


def test_index_specific_refusals():
    with pytest.raises(ValueError, match=r"^dtype: "):
        select2plan.MemoryIndex(E, dtype="int8")
    with pytest.raises(ValueError, match=r"^embeddings: .*float16"):
        select2plan.MemoryIndex(E * 1e5, metric="dot", dtype="float16")
    idx = select2plan.MemoryIndex(E)
    with pytest.raises(ValueError, match=r"^queries: "):
        idx.mmr_batch(np.ones((2, 3), np.float32), 2)
    with pytest.raises(ValueError, match=r"^queries: row 1"):
        idx.mmr_batch(np.array([[1, 0, 0, 0], [0, 0, 0, 0]], np.float32), 2)
    with pytest.raises(ValueError, match=r"^k: "):
        idx.search(Q, 0)


def test_error_names_the_bad_row():
    with pytest.raises(ValueError, match=r"row 3 has a non-finite value at column 1"):
        select2plan.mmr(with_value(3, 1, np.nan), Q, 2)
    with pytest.raises(ValueError, match=r"row 5 is a zero vector"):
        select2plan.mmr(zero_row(5), Q, 2)
    # A zero row is fine under the dot metric, and rows outside the candidates are not read.
    assert len(select2plan.mmr(zero_row(5), Q, 2, metric="dot")[0]) == 2
    assert len(select2plan.mmr(zero_row(5), Q, 2, candidates=[0, 1, 2])[0]) == 2
