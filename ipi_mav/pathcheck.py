"""Up-front checks of the paths a command will write or read, before any long work starts.

Every command checks its output paths when it starts, before it binds a socket, starts
a process or runs a benchmark: a path it cannot write is refused at once with one
:class:`~ipi_mav.errors.FileSystemError` naming the option, the path and the cause (the
command line prints it as one line and exits 3), and nothing is created on the way
(an output directory that does not exist yet is probed in its nearest existing
ancestor, not made).

The probe *writes*: it creates and removes a temporary file (named as
:func:`ipi_mav.fileio.temp_path` names them) in the directory, so a read-only file
system (EROFS), a full inode table, missing permissions and a path under a regular
file (ENOTDIR) are all caught the same way, also for root (whom ``os.access`` does not
refuse a ``chmod`` read-only directory).
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

from ipi_mav.errors import ConfigError, FileSystemError
from ipi_mav.fileio import temp_path

__all__ = ["check_output_dir", "check_output_file", "check_text_file", "describe_os_error"]


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError``: the path(s) and the cause (``strerror``)."""
    cause = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is not None and exc.filename2 is not None:
        return f"{exc.filename} -> {exc.filename2}: {cause}"
    if exc.filename is not None:
        return f"{exc.filename}: {cause}"
    return cause


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (as a name: a file counts)."""
    p = path
    while not os.path.lexists(p):
        parent = p.parent
        if parent == p:
            break
        p = parent
    return p


def _probe(directory: Path, option: str, path: Path) -> None:
    """Create and remove a file in ``directory``; FileSystemError with the cause if that fails."""
    probe = temp_path(directory / "ipi-mav-probe")
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except OSError as exc:
        raise FileSystemError(f"{option} {path}: cannot write in {directory}: "
                              f"{exc.strerror or exc}; choose a writable place") from exc
    with contextlib.suppress(OSError):  # not removable: the next start removes it
        os.unlink(probe)


def check_output_dir(path: str | os.PathLike[str], option: str) -> Path:
    """Refuse (FileSystemError) an output directory that exists as a file, lies under a file,
    or whose nearest existing ancestor cannot be written; create nothing. Returns the path."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_dir():
        raise FileSystemError(f"{option} {p}: exists and is not a directory; "
                              "name a directory (it is created if missing)")
    anc = _nearest_existing(p)
    if not anc.is_dir():
        raise FileSystemError(f"{option} {p}: {anc} is not a directory "
                              f"({os.strerror(errno.ENOTDIR)})")
    _probe(anc, option, p)
    return p


def check_output_file(path: str | os.PathLike[str], option: str) -> Path:
    """Refuse (FileSystemError) an output file whose directory is missing or not writable, that
    is a directory, or that exists read-only; create nothing. Returns the path."""
    p = Path(path)
    if p.is_dir():
        raise FileSystemError(f"{option} {p}: is a directory; name a file")
    parent = p.parent
    if not os.path.lexists(parent):
        raise FileSystemError(f"{option} {p}: directory {parent} does not exist; "
                              "create it or choose another path")
    if not parent.is_dir():
        raise FileSystemError(f"{option} {p}: {parent} is not a directory "
                              f"({os.strerror(errno.ENOTDIR)})")
    _probe(parent, option, p)
    if p.exists() and not os.access(p, os.W_OK):
        raise FileSystemError(f"{option} {p}: the file is read-only "
                              f"({os.strerror(errno.EACCES)})")
    return p


def check_text_file(path: str | os.PathLike[str], option: str, *,
                    expected: str = "a UTF-8 text file") -> str | None:
    """The UTF-8 text of an input file that may be missing (None then).

    Raises
    ------
    ConfigError
        It is not UTF-8 text (names the offset of the first bad byte).
    FileSystemError
        It exists but cannot be read (a directory, no permission).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise FileSystemError(f"{option} {p}: cannot read: {exc.strerror or exc}") from exc
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{option} {p}: not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                          f"offset {exc.start}); give {expected}") from None
