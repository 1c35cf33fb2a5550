"""Where the ground-station port's messages go: every link, or the link and address that asked.

ArduPilot answers a request on the channel it came in on and sends its status to every
channel (docs/ground-station.md, "Where answers go": COMMAND_ACK by
``mavlink_msg_command_ack_send(chan, ...)`` in ``handle_command_long``, STATUSTEXT by
``GCS::send_textv`` to every channel, ``libraries/GCS_MAVLink/GCS_Common.cpp``). Here a
channel is one ``--gcs`` endpoint, a :class:`Link`; a ``udpin`` link may serve several
clients (its peers, each its own address), which ArduPilot's UDP input cannot
(``libraries/AP_HAL_Linux/UDPDevice.cpp`` connects to the first sender), so:

* a broadcast (where ``None``) goes to every link: to the fixed address of a ``udpout``
  link, to every peer heard within ``peer_timeout_s`` [wall s] on a ``udpin`` link;
* a direct answer (where = ``(link index, sender address)``, marked by the core in its
  :class:`~ipi_mav.gcs.wire.Out`) goes on that link only: to the asking address on a
  ``udpin`` link, to the fixed address on a ``udpout`` link (one peer, as ArduPilot's
  connected ``udpclient`` socket, ``libraries/AP_HAL_SITL/UARTDriver.cpp``).

A message is encoded once per link that sends it, so a link's sequence numbers count what
that link sends only, and recorded once per link in ``gcs.tlog``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain

from ipi_mav.errors import LinkError
from ipi_mav.gcs.intake import Intake
from ipi_mav.gcs.tlog import GcsTlog
from ipi_mav.gcs.wire import Msg, ReplyTo, Routed
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.endpoint import Endpoint
from ipi_mav.mavlink.transport import Address, Transport

__all__ = ["MAX_PEERS", "Link", "deliver"]

_log = logging.getLogger(__name__)

#: ``udpin`` clients remembered per link; a new one beyond this evicts the longest silent.
MAX_PEERS = 16


@dataclass
class Link:
    """One ground-station endpoint of the port: its socket, codec, intake and ``udpin`` peers
    (address -> wall time [s] it was last heard)."""

    index: int
    endpoint: Endpoint
    transport: Transport
    codec: MavCodec
    intake: Intake
    peers: dict[Address, float] = field(default_factory=dict)

    def remember(self, addr: Address, wall_s: float) -> None:
        """``addr`` sent a valid frame at wall ``wall_s`` [s]: a destination of broadcasts."""
        peers = self.peers
        peers[addr] = wall_s
        if len(peers) > MAX_PEERS:
            del peers[min(peers, key=peers.__getitem__)]

    def destinations(self, wall_s: float, peer_timeout_s: float) -> list[Address | None]:
        """Where a broadcast goes now: the fixed address (None) of a ``udpout`` link, the
        peers heard within ``peer_timeout_s`` of a ``udpin`` link (the others forgotten)."""
        if self.endpoint.kind != "udpin":
            return [None]
        peers = self.peers
        for a in [a for a, t in peers.items() if wall_s - t > peer_timeout_s]:
            del peers[a]
        return list(peers)

    def answer_to(self, where: ReplyTo) -> list[Address | None]:
        """Where a direct answer for ``where`` goes on this link: nowhere unless it asked on
        this link; its address on ``udpin``, the fixed address on ``udpout``."""
        if not (isinstance(where, tuple) and len(where) == 2 and where[0] == self.index):
            return []
        return [where[1]] if self.endpoint.kind == "udpin" else [None]


def deliver(links: Sequence[Link], common: Sequence[Routed], own: Sequence[Sequence[Msg]], *,
            wall_s: float, peer_timeout_s: float, tlog: GcsTlog | None,
            stats: dict[str, int]) -> None:
    """Send ``common`` (messages with where they go) and each link's ``own[link.index]``
    telemetry (every peer of that link) at wall ``wall_s`` [s]; count ``messages_out`` and
    ``send_errors`` in ``stats`` (a failed send is counted and logged, never raised)."""
    for link in links:
        dests = link.destinations(wall_s, peer_timeout_s)
        streams = own[link.index] if link.index < len(own) else ()
        for msg, where in chain(common, ((m, None) for m in streams)):
            targets = dests if where is None else link.answer_to(where)
            if not targets:
                continue
            data = link.codec.encode(msg)
            if tlog is not None:
                tlog.record(data, wall_s)
            for dest in targets:
                try:
                    link.transport.send(data, dest)
                    stats["messages_out"] += 1
                except LinkError as exc:
                    stats["send_errors"] += 1
                    if stats["send_errors"] <= 3:
                        _log.warning("ground-station send failed on %s: %s", link.endpoint, exc)
