"""The run folder every evaluation writes (TPV and FPV alike), and its failure accounting.

A run folder holds ``manifest.json`` (what was run; written atomically: temp file, fsync,
rename), ``results.jsonl`` (one JSON row per finished unit of work, appended and fsynced, so a
killed run resumes where it stopped and recomputes nothing; a torn last line is cut on resume)
and an exclusive lock (``.lock``, ``flock``) held for the whole run, so two evaluations never
share a folder. The run id is a hash of the configuration ("identity"): the same configuration
resumes, another one is refused with the settings that differ (old and new values), unless
the folder holds no result yet (a run that failed before its first row, e.g. without an API
key): then the new configuration replaces the manifest. A refusal changes nothing on disk.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import threading
from collections.abc import Callable, Hashable, Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Generic, TypeVar

from select2plan.errors import InputError

Row = dict[str, Any]
"""One JSON object of ``results.jsonl`` (a frame of a TPV run, an episode of an FPV run)."""

K = TypeVar("K", bound=Hashable)

MANIFEST = "manifest.json"
RESULTS = "results.jsonl"
LOCK = ".lock"
_ABSENT = "<absent>"


class EvalError(InputError):
    """A configuration or run-folder problem (names the folder, file or option)."""


def config_id(identity: Mapping[str, object]) -> str:
    """The run id: the first 16 hex digits of the sha256 of the configuration as sorted JSON."""
    return hashlib.sha256(json.dumps(dict(identity), sort_keys=True).encode()).hexdigest()[:16]


def git_commit() -> str | None:
    """The package's git commit (None outside a checkout), for the manifest."""
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                           text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return (r.stdout.strip() or None) if r.returncode == 0 else None


def _canonical(value: object) -> str:
    return _ABSENT if value is _ABSENT else json.dumps(value, sort_keys=True)


def _show(text: str) -> str:
    return text if len(text) <= 80 else text[:77] + "..."


def config_diff(old: Mapping[str, object], new: Mapping[str, object],
                keys: Iterable[str]) -> list[tuple[str, str, str]]:
    """``(key, old value, new value)`` (as JSON text) for every key in ``keys`` whose values
    differ as JSON (so a tuple equals the list the manifest stored, an int key its string)."""
    out = []
    for k in sorted(set(keys)):
        a, b = _canonical(old.get(k, _ABSENT)), _canonical(new.get(k, _ABSENT))
        if a != b:
            out.append((k, _show(a), _show(b)))
    return out


def write_atomic(path: Path, data: str | bytes, *, durable: bool = True) -> None:
    """Write a file so that a crash leaves the old or the new content, never a torn one
    (temp file in the same folder, fsync, rename, fsync of the folder; ``durable=False``
    skips the fsyncs, for outputs that are cheaper to redraw than to sync, e.g. images)."""
    raw = data.encode() if isinstance(data, str) else data
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(raw)
        while view:
            view = view[os.write(fd, view):]
        if durable:
            os.fsync(fd)
    finally:
        os.close(fd)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a directory; the rename is still atomic
    finally:
        os.close(fd)


class RunFolder(Generic[K]):
    """One evaluation's folder: lock, manifest, resumable results (see the module docs).

    ``identity`` is what defines the run (its hash is the run id); ``extra`` is written to the
    manifest beside it (package version, seeds, ...) without being part of the id; ``key``
    names a row (e.g. ``(run, frame_id)``), so that a resumed run skips the keys already done.
    Use it as a context manager (``with folder: ...``), which holds the lock inside."""

    def __init__(self, path: str | Path, identity: Mapping[str, object], *,
                 key: Callable[[Row], K], extra: Mapping[str, object] | None = None) -> None:
        self.path = Path(path)
        self.identity = dict(identity)
        self.extra = dict(extra or {})
        clash = sorted(set(self.identity) & set(self.extra) | {"run_id", "identity_keys"}
                       & (set(self.identity) | set(self.extra)))
        if clash:
            raise ValueError(f"extra: {clash} would overwrite the run's identity in the manifest")
        self.key = key
        self.run_id = config_id(self.identity)
        self._fd: int | None = None
        self._append_lock = threading.Lock()

    # ---- lock and manifest -----------------------------------------------------------------

    def open(self) -> RunFolder[K]:
        """Lock the folder and check (or write) the manifest; cut a torn last result line.
        Raises :class:`EvalError`, leaving the folder as it was, when another evaluation holds
        the folder or it holds results of another configuration."""
        if self._fd is not None:
            raise EvalError(f"{self.path}: this run folder is already open")
        if self.path.exists() and not self.path.is_dir():
            raise EvalError(f"{self.path}: is a file, not a run folder")
        self.path.mkdir(parents=True, exist_ok=True)
        lock = self.path / LOCK
        created = not lock.exists()
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise EvalError(f"{self.path}: another evaluation is running in this folder "
                            "(use another --out, or wait for it)") from None
        try:
            self._check_manifest()
        except BaseException:
            if created:  # leave the folder exactly as it was
                lock.unlink(missing_ok=True)
            os.close(fd)
            raise
        self._fd = fd
        self._cut_torn_tail()
        return self

    def close(self) -> None:
        """Release the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunFolder[K]:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def manifest(self) -> dict[str, Any]:
        """What this run writes to ``manifest.json``."""
        return {"run_id": self.run_id, "identity_keys": sorted(self.identity),
                **self.identity, **self.extra}

    def _check_manifest(self) -> None:
        f = self.path / MANIFEST
        has_results = bool(self._read_rows())
        if not f.exists():
            if has_results:
                raise EvalError(f"{self.path}: holds {RESULTS} but no {MANIFEST}, so the "
                                "configuration that produced them is unknown; use a new --out "
                                "(nothing was changed)")
            write_atomic(f, json.dumps(self.manifest(), indent=1))
            return
        try:
            old = json.loads(f.read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, UnicodeDecodeError, ValueError) as e:
            if has_results:
                raise EvalError(f"{f}: unreadable ({e}); use a new --out (nothing was "
                                "changed)") from None
            old = {}
        if old.get("run_id") == self.run_id:
            return
        keys = set(self.identity) | set(old.get("identity_keys") or ())
        diff = config_diff(old, self.identity, keys)
        if not has_results or (not diff and "identity_keys" not in old):
            # a run that failed before its first row: take the folder over; or the same
            # settings in a manifest of an older version (another run id): upgrade it
            write_atomic(f, json.dumps(self.manifest(), indent=1))
            return
        what = ("; ".join(f"{k}: {a} in the folder, {b} now" for k, a, b in diff)
                or "the same settings under another run id")
        raise EvalError(f"{self.path}: holds run {old.get('run_id')} with another configuration "
                        f"({what}); use a new --out, or the folder's settings to resume "
                        "(nothing was changed)")

    # ---- results ---------------------------------------------------------------------------

    def _cut_torn_tail(self) -> None:
        """Cut a last line without its newline (a write killed half-way) before appending."""
        f = self.path / RESULTS
        if not f.exists():
            return
        data = f.read_bytes()
        if data and not data.endswith(b"\n"):
            os.truncate(f, data.rfind(b"\n") + 1)

    def _read_rows(self) -> list[Row]:
        f = self.path / RESULTS
        if not f.exists():
            return []
        data = f.read_bytes()
        complete = data[:data.rfind(b"\n") + 1]  # a torn last line is not a result
        rows = []
        for line in complete.decode(errors="replace").splitlines():
            try:
                r = json.loads(line)
                if isinstance(r, dict):
                    self.key(r)
                    rows.append(r)
            except (ValueError, KeyError, TypeError):
                continue
        return rows

    def done(self) -> dict[K, Row]:
        """The rows recorded so far, by key (the last one wins; unreadable lines are skipped)."""
        return {self.key(r): r for r in self._read_rows()}

    def append(self, row: Row) -> None:
        """Record one finished row: one line, flushed and fsynced (thread-safe)."""
        if self._fd is None:
            raise EvalError(f"{self.path}: the run folder is not open")
        line = (json.dumps(row) + "\n").encode()
        with self._append_lock, open(self.path / RESULTS, "ab") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def write_text(self, name: str, text: str) -> Path:
        """A derived output (csv, summary, report), written atomically; returns its path."""
        target = self.path / name
        write_atomic(target, text)
        return target


# ---- failure accounting ----------------------------------------------------------------------


def failure_summary(rows: int, failed: int, first_error: str | None, *,
                    unit: str = "row") -> dict[str, Any]:
    """The failure fields every evaluation summary carries: ``rows``, ``failed_rows``,
    ``status`` (``ok`` / ``some rows failed`` / ``every row failed``) and, when every row
    failed, a ``warning`` saying the scores are not a result."""
    status = ("ok" if failed == 0 else
              "every row failed" if failed >= rows else "some rows failed")
    out: dict[str, Any] = {"rows": rows, "failed_rows": failed, "status": status,
                           "first_error": first_error}
    if rows and failed >= rows:
        out["warning"] = (f"every {unit} failed ({failed} of {rows}); the scores are not a "
                          f"result. First error: {first_error or 'no plan'}")
    return out


def exit_status(summary: Mapping[str, Any], strict: bool = False) -> int:
    """The exit code of an evaluation that ran: 1 when every row failed (at least one row),
    or when ``strict`` and any row failed; else 0."""
    rows = int(summary.get("rows") or 0)
    failed = int(summary.get("failed_rows") or 0)
    if rows and failed >= rows:
        return 1
    return 1 if strict and failed else 0


__all__ = ["LOCK", "MANIFEST", "RESULTS", "EvalError", "Row", "RunFolder", "config_diff",
           "config_id", "exit_status", "failure_summary", "git_commit", "write_atomic"]
