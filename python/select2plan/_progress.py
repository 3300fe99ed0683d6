"""Progress bars on stderr from tqdm, quiet when stderr is not a terminal.

The package's long loops report progress through a ``(done, total)`` callback
(:func:`select2plan.memory.importers.build_memory`, the evaluation harnesses); this module turns
such a callback into a tqdm bar, so no module draws its own.
"""

from __future__ import annotations

import sys
from typing import Any


class TqdmProgress:
    """A ``progress(done, total)`` callback drawing one tqdm bar on stderr (``total`` None: a
    count); the bar closes when ``done`` reaches ``total``. ``disable=None`` lets tqdm stay
    silent when stderr is not a terminal (logs, pipes, tests)."""

    def __init__(self, label: str, *, disable: bool | None = None) -> None:
        self.label = label
        self.disable = disable
        self._bar: Any = None

    def __call__(self, done: int, total: int | None) -> None:
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.label, file=sys.stderr, unit="",
                             disable=self.disable, leave=True, dynamic_ncols=True)
        bar = self._bar
        if total is not None and bar.total != total:
            bar.total = total
        bar.update(max(0, done - bar.n))
        if total is not None and done >= total:
            self.close()

    def close(self) -> None:
        """End the bar (idempotent); a later call starts a new one."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def tqdm_progress(label: str, *, disable: bool | None = None) -> TqdmProgress:
    """A progress callback for ``label`` (see :class:`TqdmProgress`)."""
    return TqdmProgress(label, disable=disable)


__all__ = ["TqdmProgress", "tqdm_progress"]
