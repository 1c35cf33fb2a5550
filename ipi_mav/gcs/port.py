"""The ground-station endpoints of the autopilot process: UDP around one :class:`GcsCore`.

:class:`GcsPort` is an :class:`ipi_mav.autopilot.side_port.SidePort`: the autopilot
process shell calls :meth:`GcsPort.service` after every simulator sensor datagram and
at least every ``idle_poll_s`` of wall time, with the current **sim time**. It
then

1. reads what is waiting on every ground-station socket without waiting and
   within a budget (:mod:`ipi_mav.gcs.intake`: at most ``max_datagrams`` handled
   per endpoint and call, fairly by sender and within a time budget; of the rest
   only the heartbeats the GCS failsafe watches, the others dropped and counted),
   decodes each datagram with that endpoint's codec and hands the messages to the
   one :class:`~ipi_mav.gcs.core.GcsCore` (one vehicle, however many ground stations);
2. calls ``GcsCore.tick(sim_time_s)`` for the telemetry that is due;
3. writes a held parameter change when due (:mod:`ipi_mav.gcs.persist`), limits the
   STATUSTEXT (:mod:`ipi_mav.gcs.textlimit`), and
4. sends (:mod:`ipi_mav.gcs.delivery`) the telemetry and the broadcasts (STATUSTEXT,
   PARAM_VALUE after an accepted PARAM_SET, ...) to **every** ground station: to the
   fixed address of a ``udpout`` endpoint, and to each peer heard within
   ``peer_timeout_s`` (wall) on a ``udpin`` endpoint (so several clients may share one
   ``udpin`` port); and each direct answer (COMMAND_ACK, MESSAGE_INTERVAL, PARAM_VALUE
   for a read, the mission protocol, ...) on the link and to the address its request
   came from only, as ArduPilot answers on the requesting channel (the core marks
   them, :meth:`GcsCore.handle_routed`; docs/ground-station.md, "Where answers go").
   Replies also name their requester in their target fields, as ArduPilot's do.

Who speaks first: a ``udpout`` endpoint (the default,
``udpout:127.0.0.1:14550``, what ArduSub SITL and BlueOS do) sends from the
start, so a client listening with ``udpin:...:14550`` sees the vehicle at
once; a ``udpin`` endpoint can only answer a client that has sent something
(MAVProxy and MAVSDK send a HEARTBEAT every second, so they are heard within
a second).

Telemetry is stamped and paced in sim time; before the first sensor message
only the heartbeat, SYS_STATUS and similar status messages flow (sim time 0).

**When sim time stands still** (the simulator is not started yet, paused,
killed) the port sends HEARTBEAT and SYS_STATUS (:meth:`GcsCore.status_messages`)
in wall time, as ArduSub does (:mod:`ipi_mav.gcs.stall`: after ``stall_after_s``,
1.5 s, every ``stall_interval_s``, 1 s): ``system_status`` CRITICAL while the
simulator-link failsafe is active (BOOT before the first sensor message), the
sensor health bits of the simulated sensors cleared. As soon as sim time moves again the sim-time
schedule alone paces them, as before: a run whose sim time never stalls
sends exactly what it sent without this (``stats["wall_heartbeats"]`` counts
the extra ones).
A datagram that the codec rejects is dropped and counted; a message the core
cannot process is counted in ``stats["errors"]`` and never stops the loop.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.core import GcsConfig, GcsCore
from ipi_mav.gcs.delivery import Link, deliver
from ipi_mav.gcs.headless import (
    HeadlessGcs,
    headless_gcs,
    params_from_depth_loop,
    warn_refused_params,
)
from ipi_mav.gcs.intake import Intake, IntakeBudget
from ipi_mav.gcs.persist import DebouncedSaver
from ipi_mav.gcs.stall import StallClock
from ipi_mav.gcs.textlimit import TextLimiter
from ipi_mav.gcs.tlog import GcsTlog
from ipi_mav.gcs.wire import WARNING, Routed
from ipi_mav.mavlink.codec import MavCodec, SigningHook
from ipi_mav.mavlink.endpoint import Endpoint, parse_endpoint
from ipi_mav.mavlink.signing_link import LinkSigning
from ipi_mav.mavlink.transport import Address, Transport, UdpTransport

__all__ = ["DEFAULT_GCS_ENDPOINT", "GcsPort", "HeadlessGcs", "build_gcs_ports", "headless_gcs",
           "params_from_depth_loop", "warn_refused_params"]

_log = logging.getLogger(__name__)

#: Where ArduSub SITL and BlueOS send by default (BlueROV2 scripts listen with udpin :14550).
DEFAULT_GCS_ENDPOINT = "udpout:127.0.0.1:14550"


class GcsPort:
    """Serve ground stations on one or more UDP endpoints (see the module docstring).

    Parameters
    ----------
    core : GcsCore
        The ground-station core (shares its VehicleState with the autopilot core).
    endpoints : sequence of Endpoint
        Where to serve; ``udpin`` binds, ``udpout`` sends to a fixed address.
    transports : sequence of Transport, optional
        Already-open transports, one per endpoint (tests); default: open UDP.
    peer_timeout_s : float
        A ``udpin`` peer silent for longer than this [wall s] is no longer sent to.
    signing : SigningHook, optional
        MAVLink 2 signing for every ground-station link (e.g.
        :class:`ipi_mav.mavlink.signing.MavSigning`), installed on each link's codec:
        incoming frames are verified there, outgoing ones signed.
    stall_after_s, stall_interval_s : float
        Wall seconds without sim-time progress before HEARTBEAT and SYS_STATUS
        are sent in wall time, and their interval then (module docstring).
    max_datagrams : int
        At most this many datagrams are handled per endpoint and :meth:`service`
        call (:attr:`IntakeBudget.max_messages`; ``budget`` gives the other limits).
    budget : IntakeBudget, optional
        What one call may take (:mod:`ipi_mav.gcs.intake`): every waiting datagram is
        read (within a drain budget), ``max_datagrams`` of them are handled, fairly by
        sender and within a time budget, and of the rest only the heartbeats of the
        ground stations the failsafe watches are decoded; the others are dropped and
        counted (:meth:`report`, ``intake.dropped``). The control loop services the port between
        two sensor messages, so this bounds what a flood can take from it.
    save_interval_s : float
        With a parameter file: a change is written at once, the changes that follow
        within this many wall seconds are written together at its end (and on
        :meth:`close`), so a PARAM_SET flood writes the file at most once per interval.
    texts : TextLimiter, optional
        The STATUSTEXT limit (:mod:`ipi_mav.gcs.textlimit`; default 10/s, bursts of 20).
    tlog : GcsTlog, optional
        Records every frame decoded from a ground station and every frame sent (once per
        link), stamped in wall time (``gcs.tlog``, :mod:`ipi_mav.gcs.tlog`); closed with
        the port. Datagrams dropped over budget are not decoded, so not logged.
    """

    def __init__(self, core: GcsCore, endpoints: Sequence[Endpoint], *,
                 transports: Sequence[Transport] | None = None,
                 peer_timeout_s: float = 30.0, signing: SigningHook | None = None,
                 max_datagrams: int = 16, stall_after_s: float = 1.5,
                 stall_interval_s: float = 1.0, budget: IntakeBudget | None = None,
                 save_interval_s: float = 1.0, texts: TextLimiter | None = None,
                 tlog: GcsTlog | None = None) -> None:
        self._stall = StallClock(stall_after_s, stall_interval_s)
        if not (isinstance(max_datagrams, int) and max_datagrams >= 1):
            raise ConfigError(f"max_datagrams={max_datagrams!r} is invalid: must be an int >= 1")
        budget = replace(budget if budget is not None else IntakeBudget(),
                         max_messages=max_datagrams)
        self.saver = DebouncedSaver(core.params, interval_s=save_interval_s)
        self.texts = texts if texts is not None else TextLimiter()
        self._tlog = tlog
        if not endpoints:
            raise ConfigError("GcsPort needs at least one endpoint, e.g. udpout:127.0.0.1:14550")
        if transports is not None and len(transports) != len(endpoints):
            raise ConfigError("give one transport per endpoint")
        if not (math.isfinite(peer_timeout_s) and peer_timeout_s > 0.0):
            raise ConfigError(f"peer_timeout_s={peer_timeout_s!r} is invalid: must be > 0 s")
        self.core = core
        self._peer_timeout_s = peer_timeout_s
        self._links: list[Link] = []
        sysid, compid = core.config.system_id, core.config.component_id
        try:
            for i, ep in enumerate(endpoints):
                tr = transports[i] if transports is not None else UdpTransport.open(ep)
                codec = MavCodec(system_id=sysid, component_id=compid, signing=signing)
                intake = Intake(tr, budget)
                intake.configure()
                self._links.append(Link(i, ep, tr, codec, intake))
        except BaseException:
            self.close()
            raise
        self._signing_clock: Callable[[float], None] = getattr(signing, "update_time",
                                                               lambda _unix_s: None)
        self.stats: dict[str, int] = {"datagrams_in": 0, "messages_in": 0, "messages_out": 0,
                                      "send_errors": 0, "errors": 0, "wall_heartbeats": 0,
                                      "skipped": 0}
        self._dropping = False
        self._flooded = False
        self._last_service_s = -math.inf
        self._flood_interval_s = 0.005
        self._closed = False

    @property
    def local_addresses(self) -> list[Address]:
        """The bound ``(host, port)`` of each endpoint (read a ``udpin`` port 0 back here)."""
        return [getattr(link.transport, "local_address", ("", 0)) for link in self._links]

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Handle what is waiting (within the budget), send what is due; never blocks.

        Under a flood (the last call dropped datagrams) calls closer than
        5 ms [wall] to the last one are skipped: a control loop that
        fell behind catches up on its sensor messages instead of paying the flood's
        reads again after each of them."""
        if self._flooded and wall_s - self._last_service_s < self._flood_interval_s:
            self.stats["skipped"] += 1
            return
        self._last_service_s = wall_s
        self._flooded = False
        core = self.core
        out: list[Routed] = []  # each message with where it goes (None: every link)
        stats = self.stats
        # whose heartbeats count even over budget: the failsafe's GCS, every GCS seen
        wanted = {int(core.params.get("SYSID_MYGCS"))} | {s for s, _ in core.gcs_seen}
        for idx, link in enumerate(self._links):
            core.use_link(idx)  # a link's rate requests set its own streams
            try:
                self._take(link, sim_time_s, wanted, wall_s, out)
            except Exception:  # whatever arrives, the autopilot flies on
                stats["errors"] += 1
                _log.exception("ground-station intake failed on %s", link.endpoint)
        self._signing_clock(time.time())  # LinkSigning's timestamps follow the wall clock
        own: list[list[Any]] = []  # each link's own telemetry streams
        try:
            out.extend(core.tick_routed(sim_time_s, streams=False).routed())
            own = core.link_streams(len(self._links), sim_time_s)
            if self._stall.due(sim_time_s, wall_s):  # sim time stands still (stall.py)
                out.extend((m, None) for m in core.status_messages(sim_time_s))
                stats["wall_heartbeats"] += 1
        except Exception:
            stats["errors"] += 1
            _log.exception("ground-station tick failed")
        self._persist(wall_s, out)
        out = self.texts.filter(out, wall_s, msg_of=_message)
        if out or any(own):
            deliver(self._links, out, own, wall_s=wall_s, peer_timeout_s=self._peer_timeout_s,
                    tlog=self._tlog, stats=stats)
        if self._tlog is not None:
            self._tlog.tick(wall_s)

    def _take(self, link: Link, sim_time_s: float, wanted: set[int], wall_s: float,
              out: list[Routed]) -> None:
        """One endpoint's datagrams within its budget (:class:`Intake`); of the rest, the
        heartbeats of the ``wanted`` systems only."""
        intake = link.intake
        queues = intake.drain()
        if not queues:
            return
        taken, rest = intake.take(queues)
        for i, (data, addr) in enumerate(taken):
            if intake.spent(i):
                rest = intake.give_back(taken[i:], rest)
                break
            self._handle(link, data, addr, sim_time_s, wall_s, out, beats_only=False)
        if rest:
            dropped = intake.stats["dropped"]
            for data, addr in intake.over_budget(rest, wanted.__contains__):
                self._handle(link, data, addr, sim_time_s, wall_s, out, beats_only=True)
            self._flooded = self._flooded or intake.stats["dropped"] > dropped
            if intake.stats["dropped"] and not self._dropping:
                self._dropping = True
                _log.warning("ground-station port %s: more datagrams than the control loop "
                             "can take; the excess is dropped (heartbeats kept) and counted",
                             link.endpoint)

    def _handle(self, link: Link, data: bytes, addr: Address, sim_time_s: float,
                wall_s: float, out: list[Routed], *, beats_only: bool) -> None:
        stats = self.stats
        stats["datagrams_in"] += 1
        msgs = link.codec.feed(data)
        if msgs and link.endpoint.kind == "udpin":
            # a peer is remembered only for a valid MAVLink frame, so garbage from
            # anywhere can neither become a destination nor evict a real one
            link.remember(addr, wall_s)
        core = self.core
        asker = (link.index, addr)  # where its direct answers go (delivery.py)
        for msg in msgs:
            if beats_only and msg.get_type() != "HEARTBEAT":
                continue
            stats["messages_in"] += 1
            if self._tlog is not None:
                self._tlog.record(msg.get_msgbuf(), wall_s)
            try:
                out.extend(core.handle_routed(msg, sim_time_s, asker).routed())
            except Exception:  # one bad message must never stop the autopilot
                stats["errors"] += 1
                _log.exception("ground-station message %s not processed", msg.get_type())

    def _persist(self, wall_s: float, out: list[Routed], *, final: bool = False) -> None:
        news = self.saver.poll(wall_s, final=final)
        if news:
            out.extend((m, None) for m in self.core.text_messages(WARNING, news))

    def report(self) -> dict[str, Any]:
        """The port's counters for the autopilot's stats file: datagrams, the budget's
        drops, the parameter transfers, the STATUSTEXT limit."""
        intake: dict[str, int] = {}
        for link in self._links:
            for k, v in link.intake.stats.items():
                intake[k] = intake.get(k, 0) + v
        return {**self.stats, "intake": intake, "param_held_saves": self.saver.held_saves,
                "param_lists": dict(self.core.param_transfers.stats),
                "statustext": dict(self.texts.stats)}

    def close(self) -> None:
        """Write a held parameter change, say what the budget dropped, close every socket
        (idempotent)."""
        if not getattr(self, "_closed", True):
            self._persist(math.inf, [], final=True)
            dropped = sum(link.intake.stats["dropped"] for link in self._links)
            if dropped or self.texts.stats["suppressed"]:
                _log.warning("ground-station port: %d datagrams dropped over budget, %d "
                             "STATUSTEXT suppressed", dropped, self.texts.stats["suppressed"])
        for link in self._links:
            link.transport.close()
        tlog: GcsTlog | None = getattr(self, "_tlog", None)  # (None if __init__ failed early)
        if tlog is not None:
            tlog.close()
        self._closed = True


def _message(item: Routed) -> Any:
    return item[0]


def build_gcs_ports(endpoints: Sequence[str], *, core: Any,
                    params_path: str | Path | None = None,
                    config: GcsConfig | None = None,
                    signing: SigningHook | None = None,
                    tlog_path: str | Path | None = None) -> list[GcsPort]:
    """The ground-station side for an autopilot process (hook of ``ipi-mav autopilot --gcs``).

    Parameters
    ----------
    endpoints : sequence of str
        Endpoint strings (``udpin:H:P`` / ``udpout:H:P``); empty gives no port.
    core : ipi_mav.autopilot.core.AutopilotCore
        The control side; its ``state`` is shared, its depth-loop configuration
        seeds the ``IPI_*`` parameters.
    params_path : path, optional
        Parameter file (loaded if present, rewritten atomically on change).
    config : GcsConfig, optional
        Identity; default system 1 component 1 with SYSTEM_TIME's Unix epoch
        taken from the wall clock now.
    signing : SigningHook, optional
        MAVLink 2 signing for the ground-station links (see :class:`GcsPort`); SETUP_SIGNING
        switches a ``LinkSigning`` (None: one with the key stored beside ``params_path``).
    tlog_path : path, optional
        Log both directions of every link here (``gcs.tlog``, :class:`GcsTlog`).

    Raises
    ------
    ConfigError
        A bad endpoint string, parameter value or parameter file.
    LinkError
        A port cannot be bound.
    """
    if not endpoints:
        return []
    parsed = [parse_endpoint(e) for e in endpoints]
    state: VehicleState = core.state
    overrides = params_from_depth_loop(core.depth_config) if hasattr(core, "depth_config") else {}
    ap_cfg = getattr(core, "config", None)
    overrides["SYSID_THISMAV"] = float(getattr(config or ap_cfg, "system_id", 1))
    params = ParamStore(overrides=overrides, path=params_path)
    if config is None:  # a saved SYSID_THISMAV applies at this start (ArduPilot: at reboot)
        config = GcsConfig(system_id=int(params.get("SYSID_THISMAV")),
                           component_id=int(getattr(ap_cfg, "component_id", 1)),
                           unix_epoch_s=time.time())
    gcs = GcsCore(state, params, config=config)
    warn_refused_params(params)
    state.params_revision += 1  # the control side re-reads the tuning (a saved file may differ)
    if signing is None or isinstance(signing, LinkSigning):  # SETUP_SIGNING can switch it
        signing = gcs.signing_link = signing or LinkSigning.at_start(
            None, params_path=params_path, now_unix_s=time.time())
    tlog = GcsTlog(tlog_path) if tlog_path is not None else None
    return [GcsPort(gcs, parsed, signing=signing, tlog=tlog)]
