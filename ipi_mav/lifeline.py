"""Process hygiene: a child ends with its parent; SIGTERM ends a command as Ctrl-C does.

Children die with their parent
------------------------------
The runner (:mod:`ipi_mav.experiments.processes`) starts every child with
:data:`PARENT_ENV` set to its own PID (:func:`child_env`). The child's first act
(:func:`die_with_parent`, called by :func:`ipi_mav.cli.main` and by the pre-started
interpreter before its imports) asks the Linux kernel for **SIGTERM when the parent
dies** (``prctl(PR_SET_PDEATHSIG)`` through ctypes), then checks that its parent is
still the one named (a parent killed before the ``prctl`` took effect leaves the child
adopted: it ends at once). SIGTERM, not SIGKILL, so that the child stops as on a clean
stop: the autopilot flushes and closes its CSV and ``.tlog``, the simulator moves its
truth file into place, the link writes its statistics.

Why the kernel and not a pipe the child polls: the death signal arrives whatever the
child is doing (importing numpy, blocked in ``recv``, busy-waiting for a deadline,
stopped in a debugger's breakpoint loop), costs nothing per cycle, and needs no code in
the loops. Where ``prctl`` is not available (not Linux), a daemon thread polls
``os.getppid()`` every :data:`WATCHDOG_PERIOD_S` and sends the same SIGTERM.

The variable is removed from the environment once read, so a grandchild started
without :func:`child_env` is not bound to the wrong process.

SIGTERM as SIGINT
-----------------
:func:`sigterm_as_interrupt` makes SIGTERM raise :class:`Terminated` (a
``KeyboardInterrupt``) in the commands that do not handle it themselves (``run``,
``demo``, ``sweep``, ...): the same clean-up as Ctrl-C (children stopped by PID, a
failed run's files kept), exit code 143.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType

__all__ = ["PARENT_ENV", "WATCHDOG_PERIOD_S", "Terminated", "child_env", "die_with_parent",
           "sigterm_as_interrupt"]

#: Environment variable naming the PID of the parent a child must not outlive.
PARENT_ENV = "IPI_MAV_PARENT_PID"
#: How often the fallback watchdog (no ``prctl``) looks at the parent [s].
WATCHDOG_PERIOD_S = 0.2
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (raised by the handler of :func:`sigterm_as_interrupt`)."""


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child that must end with this process (:data:`PARENT_ENV` set)."""
    out = dict(os.environ if env is None else env)
    out[PARENT_ENV] = str(os.getpid())
    return out


def _prctl_pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watchdog(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(WATCHDOG_PERIOD_S)
    os.kill(os.getpid(), signal.SIGTERM)


def die_with_parent() -> str:
    """Bind this process's life to the parent :data:`PARENT_ENV` names (see the module doc).

    Returns how: ``"prctl"``, ``"watchdog"`` or ``""`` (the variable is not set: nothing
    to do). If the parent is already gone, SIGTERM is sent to this process at once.
    """
    value = os.environ.pop(PARENT_ENV, "")
    if not value.isdigit():
        return ""
    parent = int(value)
    how = "prctl" if _prctl_pdeathsig(signal.SIGTERM) else "watchdog"
    if os.getppid() != parent:  # it died before the prctl: we were adopted already
        os.kill(os.getpid(), signal.SIGTERM)
        return how
    if how == "watchdog":
        threading.Thread(target=_watchdog, args=(parent,), name="ipi-mav-parent-watchdog",
                         daemon=True).start()
    return how


def _raise_terminated(_signum: int, _frame: FrameType | None) -> None:
    raise Terminated("SIGTERM")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises :class:`Terminated`, unless a handler other than the
    default is installed (or this is not the main thread); the old handler comes back after."""
    old: object = None
    try:
        if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            old = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: leave SIGTERM alone
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
