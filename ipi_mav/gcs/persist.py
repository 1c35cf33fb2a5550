"""The parameter file under a PARAM_SET flood: written at once, then at most once per interval.

Every accepted change used to rewrite the ``--params`` file (temporary file, ``fsync``,
``os.replace``): 20 000 PARAM_SET/s made the autopilot spend its control period in the
file system (issue 14 item 5). :class:`DebouncedSaver` keeps the first write of a
quiet spell immediate (so a single change is on disk at once, and a file that cannot be
written still refuses that change, as :meth:`ParamStore.set` does) and holds the
writes that follow (:attr:`ParamStore.hold_saves`: the store marks itself dirty): at
the end of each ``interval_s`` [wall s] the latest values are written in one go, and
on :meth:`DebouncedSaver.poll` with ``final=True`` (the port's close). A held write
that fails keeps the values in memory, is reported once (log and STATUSTEXT) and is
tried again one interval later.
"""

from __future__ import annotations

import logging
import math

from ipi_mav.autopilot.params import ParamStore
from ipi_mav.errors import ConfigError

__all__ = ["DebouncedSaver"]

_log = logging.getLogger(__name__)


class DebouncedSaver:
    """Debounce the writes of ``store`` (see the module docstring).

    Attributes
    ----------
    held_saves : int
        Files written at the end of a hold (the writes saved: changes minus these).
    """

    def __init__(self, store: ParamStore, *, interval_s: float = 1.0) -> None:
        if not (math.isfinite(interval_s) and 0.0 < interval_s <= 60.0):
            raise ConfigError(f"save_interval_s={interval_s!r} is invalid: "
                              "valid range is (0, 60] s")
        self.store = store
        self.interval_s = float(interval_s)
        self._hold_until_s = -math.inf
        self._saves_seen = store.saves
        self._failed = ""
        self.held_saves = 0

    def poll(self, wall_s: float, *, final: bool = False) -> str:
        """Hold or write at wall time ``wall_s`` [s]; the error to announce ("" if none)."""
        store = self.store
        if store.path is None:
            return ""
        if store.saves != self._saves_seen:  # written just now: hold the next changes
            self._saves_seen = store.saves
            store.hold_saves = True
            self._hold_until_s = wall_s + self.interval_s
            return ""
        if not store.hold_saves or not (final or wall_s >= self._hold_until_s):
            return ""
        if not store.dirty:
            store.hold_saves = False
            return ""
        news = ""
        try:
            store.save()
            self._failed = ""
            self.held_saves += 1
        except ConfigError as exc:  # kept in memory; tried again after the next interval
            if str(exc) != self._failed:
                self._failed = news = str(exc)
                _log.warning("%s", exc)
        self._saves_seen = store.saves
        self._hold_until_s = wall_s + self.interval_s
        return news
