"""Lazy attribute loading for subpackages: names resolve to their module on first use, so that
importing a package does not import its heavy optional back-ends (the polars / fsspec pattern)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_attributes(package: str, names: Mapping[str, str], namespace: dict[str, Any]
                    ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: ``names`` maps an attribute to the submodule
    that defines it; a resolved name is cached in ``namespace`` (the package's globals)."""

    def __getattr__(name: str) -> Any:
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__


def require(module: str, extra: str | None = None, what: str = "this feature") -> Any:
    """Import an optional dependency, or raise MissingDependencyError naming the extra that
    installs it (the hint comes from the one table in :mod:`select2plan._deps`; ``extra`` is
    kept for old callers and ignored)."""
    from select2plan._deps import require as _require

    return _require(module, what)
