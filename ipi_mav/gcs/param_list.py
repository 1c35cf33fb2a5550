"""Parameter-list transfers (PARAM_REQUEST_LIST): one per client at a time, paced.

ArduPilot (``libraries/GCS_MAVLink/GCS_Param.cpp``, ``handle_param_request_list`` and
``queued_param_send``) keeps **one** queued transfer per MAVLink channel: a
PARAM_REQUEST_LIST points ``_queued_parameter`` at the first parameter (a repeated
request *restarts* the running transfer at index 0, never runs a second one beside it),
and the deferred-message loop sends the next few PARAM_VALUEs on each pass: at most
30 % of the link's bandwidth, at most 5 per pass without flow control, at most 1 ms
per pass.

This emulator keeps the bound and changes the restart, because over UDP many clients
share one port (a channel here would be every ground station at once, so a stranger's
requests would restart the real ground station's download):

* a transfer per **client** (its system and component id), at most
  ``max_clients`` at a time (a request beyond that is refused and counted);
* a request from a client whose transfer is running neither restarts nor duplicates
  it: the transfer goes on from where it is and now ends one full cycle after the
  latest request, so every parameter is still sent at least once after every request
  (a client that re-asks because it missed some still gets them all) and a flood of
  requests costs no more than one transfer;
* paced by the caller's passes (:meth:`ParamTransfers.next_batch`, at most ``batch``
  PARAM_VALUEs per client and pass; the ground-station core passes once per tick,
  i.e. per sensor message or ``idle_poll_s``), the first batch sent at once;
* every batch goes where the client's (latest) request came from, on that link and to
  that address only, as ArduPilot's runs on the requesting channel (the core keeps the
  route, :meth:`ipi_mav.gcs.core.GcsCore.tick_routed`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ipi_mav.errors import ConfigError

__all__ = ["ParamTransfers"]

Client = tuple[int, int]


@dataclass
class _Transfer:
    next_index: int
    remaining: int


class ParamTransfers:
    """The running parameter-list transfers (see the module docstring).

    Parameters
    ----------
    count : int
        Number of parameters (indices 0..count-1).
    batch : int
        PARAM_VALUEs per client and pass.
    max_clients : int
        Transfers running at once.

    Attributes
    ----------
    stats : dict
        ``started``, ``merged`` (a repeat folded into the running transfer),
        ``refused`` (no room), ``completed``, ``sent`` (PARAM_VALUEs).
    """

    def __init__(self, count: int, *, batch: int = 10, max_clients: int = 16) -> None:
        for name, v in (("count", count), ("batch", batch), ("max_clients", max_clients)):
            if not (isinstance(v, int) and v >= (0 if name == "count" else 1)):
                raise ConfigError(f"ParamTransfers {name}={v!r} is invalid: must be an int "
                                  f">= {0 if name == 'count' else 1}")
        self.count = count
        self.batch = batch
        self.max_clients = max_clients
        self._running: dict[Client, _Transfer] = {}
        self.stats: dict[str, int] = {"started": 0, "merged": 0, "refused": 0,
                                      "completed": 0, "sent": 0}

    @property
    def active(self) -> int:
        """Transfers running now."""
        return len(self._running)

    @property
    def clients(self) -> list[Client]:
        """The clients whose transfers are running, in the order they started."""
        return list(self._running)

    def request(self, client: Client) -> bool:
        """A PARAM_REQUEST_LIST from ``client``: True if a transfer started (send its first
        batch now), False if it was folded into the running one or refused."""
        if self.count == 0:
            return False
        running = self._running.get(client)
        if running is not None:
            running.remaining = self.count  # one full cycle from here on
            self.stats["merged"] += 1
            return False
        if len(self._running) >= self.max_clients:
            self.stats["refused"] += 1
            return False
        self._running[client] = _Transfer(0, self.count)
        self.stats["started"] += 1
        return True

    def next_batch(self, client: Client | None = None) -> list[int]:
        """The parameter indices to send in this pass: up to ``batch`` per running
        transfer (only ``client``'s if given), in each transfer's order."""
        out: list[int] = []
        clients = list(self._running) if client is None else [client]
        for c in clients:
            t = self._running.get(c)
            if t is None:
                continue
            n = min(self.batch, t.remaining)
            out.extend((t.next_index + k) % self.count for k in range(n))
            t.next_index = (t.next_index + n) % self.count
            t.remaining -= n
            if t.remaining <= 0:
                del self._running[c]
                self.stats["completed"] += 1
        self.stats["sent"] += len(out)
        return out
