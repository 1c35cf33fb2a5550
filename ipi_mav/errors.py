"""The one exception tree of ipi-mav.

Every error the package raises on purpose is an :class:`IpiMavError`. Each
also subclasses the builtin a caller would naturally catch, so
``except ValueError`` keeps working for bad configuration::

    IpiMavError
    ├── ConfigError(ValueError)          bad parameter, option or file content (ours to fix)
    ├── SimulationError(RuntimeError)    a simulation diverged or left its valid envelope
    ├── LinkError(OSError)               transport trouble: cannot bind, peer unreachable
    │   └── LinkTimeout(TimeoutError)    a bounded wait ran out (no reply, no sensor message)
    ├── FileSystemError(OSError)         a path cannot be read, created or written (names it)
    └── ProtocolError
        ├── RemoteProtocolError          the peer sent something invalid (bad target, NaN setpoint)
        └── LocalProtocolError           we were about to send something invalid

Library code raises these and never prints or exits; the command line maps
them to a one-line message and a non-zero exit code (see :mod:`ipi_mav.cli`).
Messages say what is wrong *and what to do about it*.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "FileSystemError",
    "IpiMavError",
    "LinkError",
    "LinkTimeout",
    "LocalProtocolError",
    "ProtocolError",
    "RemoteProtocolError",
    "SimulationError",
]


class IpiMavError(Exception):
    """Root of every error raised on purpose by ipi-mav."""


class ConfigError(IpiMavError, ValueError):
    """A parameter, option or file content is invalid; the message names it and its valid range."""


class SimulationError(IpiMavError, RuntimeError):
    """A simulation diverged (non-finite state) or left the model's valid envelope."""


class LinkError(IpiMavError, OSError):
    """A transport problem: a port cannot be bound, a peer cannot be reached."""


class FileSystemError(IpiMavError, OSError):
    """A path cannot be read, created or written: the message names the path and the cause
    (the command line exits 3, as for a link problem; see :mod:`ipi_mav.cli`)."""


class LinkTimeout(LinkError, TimeoutError):
    """A bounded wait ran out: no reply, no sensor message, no heartbeat within the timeout."""


class ProtocolError(IpiMavError):
    """A MAVLink exchange broke the protocol."""


class RemoteProtocolError(ProtocolError):
    """The peer sent something invalid (wrong target, out-of-range or non-finite setpoint)."""


class LocalProtocolError(ProtocolError):
    """We were about to send something invalid; a bug on our side."""
