"""One exception hierarchy for the whole package.

Every exception select2plan defines derives from :class:`Select2PlanError`, so a caller can catch
"anything select2plan refused" in one place, and the CLI maps each family to one exit code:

- :class:`InputError` (also a ``ValueError``): bad input (a malformed file, an argument out of
  range, a record that does not validate); the CLI exits 3.
- :class:`MissingDependencyError` (also an ``ImportError``): an optional back-end is not
  installed; its message names the extra that installs it; the CLI exits 4.
- :class:`ServiceError`: a remote service (the VLM provider) failed or answered unusably; the
  VLM errors (:class:`select2plan.vlm.VLMError`) derive from it; the CLI exits 5.
"""

from __future__ import annotations


class Select2PlanError(Exception):
    """Root of every exception the package defines."""


class InputError(Select2PlanError, ValueError):
    """Bad input: the message names the argument, file, line or record that is wrong."""


class MissingDependencyError(Select2PlanError, ImportError):
    """An optional dependency is missing; ``extra`` is the pip extra that installs it and
    ``hint`` the whole install command (plus an offline alternative where one exists)."""

    def __init__(self, message: str, *, module: str, extra: str | None, hint: str) -> None:
        super().__init__(message, name=module)
        self.module = module
        self.extra = extra
        self.hint = hint


class ServiceError(Select2PlanError):
    """A remote service failed (HTTP error, timeout, refused connection, unusable answer)."""


__all__ = ["InputError", "MissingDependencyError", "Select2PlanError", "ServiceError"]
