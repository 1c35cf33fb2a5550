"""Atomic file writes: the one way ipi-mav replaces a file.

Every output that must never be seen half-written (parameter files, ready
files, summaries, results tables, plots, signing timestamps) goes through
:func:`atomic_path`: the content is written to a temporary file in the target's
directory, flushed to disk, then renamed over the target with
:func:`os.replace` (atomic on POSIX). If anything fails, the old file is
left as it was and the temporary file is removed. New files get the
permissions the umask gives any file (as ``open(path, "w")`` would).

Temporary files
---------------
Every temporary file is named ``.STEM.PID-N.tmpSUFFIX`` beside its target
(:func:`temp_path`; ``PID`` is the writer's process). A writer killed by
SIGKILL cannot remove its own; the rule is: **the temporary files of dead
PIDs are removed on the next start** (:func:`remove_stale_temps`, called by
the commands on their output directories and parameter files before they
write), and a parent that saw its child die may first *salvage* the child's
streamed file (:func:`salvage_temp`: a killed simulator's ground truth).

Full disk
---------
:class:`StreamingFile` (the run CSV, the ``.tlog``, the truth CSV) stops
logging at the first ``OSError`` of a write, flush or close (ENOSPC, EIO,
...): it keeps what it wrote, drops later rows and calls its ``on_error``
(the autopilot shell warns on stderr and by STATUSTEXT); it never raises
into the flight.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

__all__ = [
    "StreamingFile", "atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
    "json_clean", "json_text", "pid_alive", "remove_stale_temps", "salvage_temp", "temp_path",
]

_counter = itertools.count()
_log = logging.getLogger(__name__)

#: ``.STEM.PID-N.tmpSUFFIX``: the name of every temporary file (:func:`temp_path`).
_TEMP_NAME = re.compile(r"^\.(?P<stem>.*)\.(?P<pid>[0-9]+)-[0-9]+\.tmp(?P<suffix>.*)$")


def temp_path(target: str | os.PathLike[str]) -> Path:
    """A fresh temporary name beside ``target``: ``.STEM.PID-N.tmpSUFFIX`` (this process's PID,
    a counter; the suffix kept, so writers that infer a format from it work)."""
    t = Path(target)
    return t.with_name(f".{t.stem}.{os.getpid()}-{next(_counter)}.tmp{t.suffix}")


def pid_alive(pid: int) -> bool:
    """True if a process with this PID runs (signal 0; one we may not signal counts; a zombie,
    dead but not yet reaped, does not: its ``/proc/PID/stat`` state is Z)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True  # no /proc (not Linux): signal 0 is all we know
    return state not in (b"Z", b"X")


def remove_stale_temps(directory: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files (:func:`temp_path` names) of dead processes in ``directory``.

    The rule for what a SIGKILL leaves behind (a parameter save, a streamed truth file cut
    short): a temporary file whose writer's PID no longer exists is removed; those of live
    processes (this one included) are left alone. A missing or unreadable directory removes
    nothing. Returns the files removed.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    me = os.getpid()
    for entry in entries:
        m = _TEMP_NAME.match(entry.name)
        if m is None or int(m["pid"]) == me or pid_alive(int(m["pid"])):
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


def salvage_temp(target: str | os.PathLike[str], pid: int) -> Path | None:
    """Move the temporary file process ``pid`` was writing for ``target`` over ``target``.

    For a parent whose child died before it could move its streamed file into place (a
    killed simulator's ``truth.csv``): what it wrote is kept (a last row cut short is the
    reader's to drop). The newest candidate wins; None if there is none.
    """
    t = Path(target)
    found = sorted(t.parent.glob(f".{t.stem}.{pid}-*.tmp{t.suffix}"),
                   key=lambda p: p.stat().st_mtime_ns)
    if not found:
        return None
    os.replace(found[-1], t)
    for extra in found[:-1]:
        extra.unlink(missing_ok=True)
    return t


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success move it over ``path``.

    The temporary file exists (empty) when yielded and keeps ``path``'s suffix,
    so writers that infer a format from it (``matplotlib.savefig``) work.

    Examples
    --------
    >>> with atomic_path(out_dir / "table.csv") as tmp:   # doctest: +SKIP
    ...     tmp.write_text(text)
    """
    target = Path(path)
    tmp = temp_path(target)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException:  # the old file stays, no temporary is left behind
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)


def json_clean(obj: Any) -> Any:
    """``obj`` as valid JSON data: NaN and infinities as None, numpy scalars and arrays as
    Python numbers and lists, tuples as lists, mapping keys as strings."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        if _clean_numbers(obj):  # (a timing list: copied in C, no call per item)
            return list(obj)
        return [json_clean(v) for v in obj]
    item = getattr(obj, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if item is not None and callable(item):
        return json_clean(item())
    return obj


def _clean_numbers(items: list[Any] | tuple[Any, ...]) -> bool:
    """True if ``items`` are all plain ints or all plain finite floats (nothing to clean;
    the checks loop in C). Subclasses (bool, numpy's float64) and mixtures: False."""
    kinds = set(map(type, items))
    if kinds == _FLOAT:
        return all(map(math.isfinite, items))
    return kinds <= _INT


_FLOAT, _INT = frozenset({float}), frozenset({int})
_CONTAINERS = frozenset({dict, list})


def json_text(data: Any, *, indent: int | None = 2, sort_keys: bool = False,
              inline_lists: bool = False) -> str:
    """``data`` cleaned by :func:`json_clean` as JSON text (no trailing newline).

    ``inline_lists``: with ``indent``, a list that holds no list or dict is written on one
    line (``[1, 2, 3]``) instead of one item a line; the same data, and json's C encoder
    writes those lists (the pure-Python one behind ``indent`` costs a few calls per
    number: the autopilot's stats file has thousands of timings).
    """
    clean = json_clean(data)
    if indent is None or not inline_lists:
        return json.dumps(clean, indent=indent, sort_keys=sort_keys, allow_nan=False)
    return _indented(clean, " " * indent, "\n", sort_keys)


def _indented(obj: Any, step: str, newline: str, sort_keys: bool) -> str:
    """``obj`` (clean JSON data) indented by ``step`` per level below ``newline`` (a
    newline and the current indentation), flat lists on one line."""
    inner = newline + step
    if type(obj) is dict and obj:
        items = sorted(obj.items()) if sort_keys else obj.items()
        body = ("," + inner).join(f"{json.dumps(k)}: {_indented(v, step, inner, sort_keys)}"
                                  for k, v in items)
        return "{" + inner + body + newline + "}"
    if type(obj) is list and obj and not _CONTAINERS.isdisjoint(map(type, obj)):
        body = ("," + inner).join(_indented(v, step, inner, sort_keys) for v in obj)
        return "[" + inner + body + newline + "]"
    return json.dumps(obj, allow_nan=False)  # a scalar, a flat list, {} or []


def atomic_write_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 2,
                      sort_keys: bool = False, inline_lists: bool = False) -> None:
    """Write ``data`` as JSON (:func:`json_text`: cleaned by :func:`json_clean`; flat lists
    on one line if ``inline_lists``), a trailing newline, atomically."""
    text = json_text(data, indent=indent, sort_keys=sort_keys, inline_lists=inline_lists)
    atomic_write_text(path, text + "\n")


class StreamingFile:
    """Base of the log writers that stream to an open file (CSV rows, tlog records).

    Subclasses open ``self._fh`` in their ``__init__`` and write through :meth:`_put`;
    this base gives them the common life cycle: :meth:`flush` (the owner calls it
    at least once per wall-clock second, so a killed run stays readable up to the last
    flush), an idempotent :meth:`close`, and the context manager.

    A file-system error (``OSError``: a full disk, an I/O error) in a write, a flush or
    the close stops the logging, never its owner: the file is closed with what reached
    it, later writes are dropped, :attr:`error` keeps the exception and ``on_error``
    (set by the owner; default: a warning in the log) is called once with a one-line
    description naming the path and the cause.
    """

    _fh: IO[Any] | None
    path: Path
    #: The error that stopped the logging (None while it goes on).
    error: OSError | None = None
    #: Called once with a description when the logging stops (the owner's seam).
    on_error: Callable[[str], None] | None = None

    def _put(self, data: Any) -> bool:
        """Write ``data`` to the file; False (and the logging stopped) on a file-system error."""
        fh = self._fh
        if fh is None:
            if self.error is not None:
                return False  # logging stopped: drop quietly
            raise ValueError(f"{type(self).__name__}({self.path}) is closed")
        try:
            fh.write(data)
        except OSError as exc:
            self._stop_logging(exc)
            return False
        return True

    def _stop_logging(self, exc: OSError) -> None:
        self.error = exc
        fh, self._fh = self._fh, None
        if fh is not None:
            with contextlib.suppress(OSError):
                fh.close()
        text = (f"logging to {self.path} stopped: {exc.strerror or exc} "
                f"(errno {exc.errno}); what was written before is kept")
        if self.on_error is not None:
            self.on_error(text)
        else:
            _log.warning("%s", text)

    @property
    def logging(self) -> bool:
        """True while the file is open and writes reach it."""
        return self._fh is not None

    def flush(self) -> None:
        """Push buffered data to the OS (readable by others, and after a kill -9 of this)."""
        if self._fh is not None:
            try:
                self._fh.flush()
            except OSError as exc:
                self._stop_logging(exc)

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._fh is not None:
            fh = self._fh
            try:
                fh.flush()
                fh.close()
            except OSError as exc:
                self._stop_logging(exc)
            self._fh = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
