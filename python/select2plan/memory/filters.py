"""Metadata filters that compile to a candidate mask for MMR, and the paper's scenarios.

Scenarios (paper, TPV experiments): **A** unrestricted retrieval, all experiences but the query
frame; **D** experiences from other rooms only (the query's room excluded); **H** human
traversals only; **O** online footage only; **zero-shot** no examples. Every scenario excludes
the query frame itself (leave-one-out: by its record uid and by its image content hash, so a
copied or renamed dataset still leaves it out), so a memory built from an evaluation set can be
used on it. ``QueryContext.leave_episode_out`` also excludes the query's whole episode (the
stricter variant of A that was the default before).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from select2plan.errors import InputError

if TYPE_CHECKING:
    from select2plan.memory.store import ExperientialMemory

SCENARIOS = ("A", "D", "H", "O", "zero-shot", "all")


@dataclass(frozen=True)
class Filter:
    """Which records may be retrieved. ``None`` = no constraint; ``exclude_*`` always apply."""

    setting: str | None = None
    sources: tuple[str, ...] | None = None
    rooms: tuple[str, ...] | None = None
    cameras: tuple[str, ...] | None = None
    exclude_rooms: tuple[str, ...] = ()
    exclude_episodes: tuple[str, ...] = ()
    exclude_uids: tuple[str, ...] = ()
    exclude_rows: tuple[int, ...] = ()
    exclude_images: tuple[str, ...] = ()  # stored image refs (content hashes) of the query
    answered: bool = False  # only records with an answer (what an in-context example needs)
    none: bool = False  # zero-shot: nothing is a candidate

    def __post_init__(self) -> None:
        # a bare string is one value, not its characters: Filter(exclude_rooms="lab") must
        # exclude the lab (iterating it would silently exclude rooms "l", "a" and "b")
        for name in ("sources", "rooms", "cameras", "exclude_rooms", "exclude_episodes",
                     "exclude_uids", "exclude_rows", "exclude_images"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, str | int):
                v = (v,)
            try:
                object.__setattr__(self, name, tuple(v))
            except TypeError:
                raise InputError(f"filter: {name} must be a sequence of values, got {v!r}"
                                 ) from None

    def mask(self, memory: ExperientialMemory) -> npt.NDArray[np.bool_]:
        """Boolean [len(memory)]: True where a record is a candidate."""
        n = len(memory)
        out = np.ones(n, dtype=bool)
        if self.none or n == 0:
            return out & (not self.none)

        def isin(col: str, values: Sequence[str]) -> npt.NDArray[np.bool_]:
            codes = memory.codes(col)
            wanted = [codes[v] for v in values if v in codes]
            column = np.asarray(memory.column(col))
            if len(wanted) > 4:
                return np.isin(column, wanted)
            # A few values (a room, a source): comparisons, ~10x faster than np.isin's sort.
            hit = np.zeros(n, dtype=bool)
            for code in wanted:
                hit |= column == code
            return hit

        if self.setting is not None:
            out &= isin("setting", [self.setting])
        if self.sources is not None:
            out &= isin("source", self.sources)
        if self.rooms is not None:
            out &= isin("room", self.rooms)
        if self.cameras is not None:
            out &= isin("camera", self.cameras)
        if self.exclude_rooms:
            out &= ~isin("room", self.exclude_rooms)
        episodes = [e for e in self.exclude_episodes if e]
        if episodes:
            out &= ~isin("episode", episodes)
        for uid in self.exclude_uids:
            row = memory.row_of(uid)
            if row is not None:
                out[row] = False
        rows = [r for r in self.exclude_rows if 0 <= r < n]
        out[rows] = False
        if self.exclude_images:
            out[memory.rows_with_image(self.exclude_images)] = False
        if self.answered:
            out &= memory.answered()
        return out


@dataclass(frozen=True)
class QueryContext:
    """What the scenarios need to know about the live frame (all optional). ``image_ref``: the
    content-hash name of the query frame (:func:`~select2plan.memory.store.image_ref`), so the
    frame is left out under any record uid or dataset folder name; ``leave_episode_out``: also
    leave the query's whole ``episode`` out (stricter than the paper's scenarios)."""

    uid: str | None = None
    room: str | None = None
    episode: str | None = None
    setting: str | None = None
    image_ref: str | None = None
    leave_episode_out: bool = False


def scenario_filter(scenario: str, query: QueryContext | None = None, *,
                    base: Filter | None = None) -> Filter:
    """The paper's scenario as a :class:`Filter` (:class:`InputError`, a ``ValueError``, for an
    unknown name, or for D without the query's room)."""
    q = query or QueryContext()
    f = base or Filter()
    if q.setting is not None and f.setting is None:
        f = replace(f, setting=q.setting)
    if q.uid:
        f = replace(f, exclude_uids=(*f.exclude_uids, q.uid))
    if q.image_ref:
        f = replace(f, exclude_images=(*f.exclude_images, q.image_ref))
    if q.leave_episode_out and q.episode:
        f = replace(f, exclude_episodes=(*f.exclude_episodes, q.episode))
    if scenario in ("all", "A"):  # the paper's A: unrestricted, but for the query frame
        return f
    if scenario == "zero-shot":
        return replace(f, none=True)
    if scenario == "D":
        if not q.room:
            raise InputError("scenario: D excludes the query's room, so the query needs a room")
        return replace(f, exclude_rooms=(*f.exclude_rooms, q.room))
    if scenario == "H":
        return replace(f, sources=_only(f.sources, "human"))
    if scenario == "O":
        return replace(f, sources=_only(f.sources, "online"))
    raise InputError(f"scenario: must be one of {', '.join(SCENARIOS)}, got {scenario!r}")


def _only(sources: tuple[str, ...] | None, source: str) -> tuple[str, ...]:
    """A scenario's source restriction intersected with a base filter's."""
    return (source,) if sources is None or source in sources else ()
