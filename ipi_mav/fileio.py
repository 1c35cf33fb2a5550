"""Atomic file writes: the one way ipi-mav replaces a file.

Every output that must never be seen half-written (parameter files, ready
files, summaries, results tables, plots, signing timestamps) goes through
:func:`atomic_path`: the content is written to a temporary file in the target's
directory, flushed to disk, then renamed over the target with
:func:`os.replace` (atomic on POSIX). If anything fails, the old file is
left as it was and the temporary file is removed. New files get the
permissions the umask gives any file (as ``open(path, "w")`` would).
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

__all__ = [
    "StreamingFile", "atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
    "json_clean",
]

_counter = itertools.count()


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
    tmp = target.with_name(f".{target.stem}.{os.getpid()}-{next(_counter)}.tmp{target.suffix}")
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
        return [json_clean(v) for v in obj]
    item = getattr(obj, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if item is not None and callable(item):
        return json_clean(item())
    return obj


def atomic_write_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 2,
                      sort_keys: bool = False) -> None:
    """Write ``data`` as JSON (cleaned by :func:`json_clean`, a trailing newline), atomically."""
    text = json.dumps(json_clean(data), indent=indent, sort_keys=sort_keys, allow_nan=False)
    atomic_write_text(path, text + "\n")


class StreamingFile:
    """Base of the log writers that stream to an open file (CSV rows, tlog records).

    Subclasses open ``self._fh`` in their ``__init__`` and write to it; this
    base gives them the common life cycle: :meth:`flush` (the owner calls it
    at least once per wall-clock second, so a killed run stays readable up to
    the last flush), an idempotent :meth:`close`, and the context manager.
    """

    _fh: IO[Any] | None

    def flush(self) -> None:
        """Push buffered data to the OS (readable by others, and after a kill -9 of this)."""
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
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
