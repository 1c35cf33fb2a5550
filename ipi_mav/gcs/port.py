"""The ground-station endpoints of the autopilot process: UDP around one :class:`GcsCore`.

:class:`GcsPort` is an :class:`ipi_mav.autopilot.shell.SidePort`: the autopilot
process shell calls :meth:`GcsPort.service` after every simulator sensor datagram and
at least every ``idle_poll_s`` of wall time, with the current **sim time**. It
then

1. takes what is waiting on every ground-station socket without waiting (at
   most ``max_datagrams`` per endpoint and call), decodes each datagram with
   that endpoint's codec and hands the messages to the one
   :class:`~ipi_mav.gcs.core.GcsCore` (one vehicle, however many ground stations);
2. calls ``GcsCore.tick(sim_time_s)`` for the telemetry that is due;
3. sends every reply and every telemetry message to **every** ground station:
   to the fixed address of a ``udpout`` endpoint, and to each peer heard
   within ``peer_timeout_s`` (wall) on a ``udpin`` endpoint (so several
   clients may share one ``udpin`` port, as with ArduPilot's SITL). Replies
   name their requester in their target fields, as ArduPilot's do.

Who speaks first: a ``udpout`` endpoint (the default,
``udpout:127.0.0.1:14550``, what ArduSub SITL and BlueOS do) sends from the
start, so a client listening with ``udpin:...:14550`` sees the vehicle at
once; a ``udpin`` endpoint can only answer a client that has sent something
(MAVProxy and MAVSDK send a HEARTBEAT every second, so they are heard within
a second).

Telemetry is stamped and paced in sim time; before the first sensor message
only the heartbeat, SYS_STATUS and similar status messages flow (sim time 0).

**When sim time stands still** (the simulator is not started yet, paused,
killed), a schedule in sim time would send nothing, and the ground station
would think the vehicle gone. ArduSub sends its 1 Hz HEARTBEAT in wall time
whatever happens, so once sim time has not moved for ``stall_after_s``
(1.5 s) of wall time the port sends HEARTBEAT and SYS_STATUS
(:meth:`GcsCore.status_messages`) every ``stall_interval_s`` (1 s) of wall
time: ``system_status`` CRITICAL while the simulator-link failsafe is active
(BOOT before the first sensor message), the sensor health bits of the
simulated sensors cleared. As soon as sim time moves again the sim-time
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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipi_mav.autopilot.params import ParamStore
from ipi_mav.autopilot.vehicle_state import VehicleState
from ipi_mav.errors import ConfigError, LinkError
from ipi_mav.gcs.core import GcsConfig, GcsCore
from ipi_mav.gcs.tlog import GcsTlog
from ipi_mav.mavlink.codec import MavCodec, SigningHook
from ipi_mav.mavlink.endpoint import Endpoint, parse_endpoint
from ipi_mav.mavlink.transport import Address, Transport, UdpTransport

__all__ = ["DEFAULT_GCS_ENDPOINT", "GcsPort", "HeadlessGcs", "build_gcs_ports", "headless_gcs",
           "params_from_depth_loop"]

_log = logging.getLogger(__name__)

#: Where ArduSub SITL and BlueOS send by default (BlueROV2 scripts listen with udpin :14550).
DEFAULT_GCS_ENDPOINT = "udpout:127.0.0.1:14550"

_MAX_PEERS = 16


@dataclass
class _Link:
    endpoint: Endpoint
    transport: Transport
    codec: MavCodec
    peers: dict[Address, float] = field(default_factory=dict)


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
    tlog : GcsTlog, optional
        Records every frame decoded from a ground station and every frame sent (once per
        link), stamped in wall time (``gcs.tlog``, :mod:`ipi_mav.gcs.tlog`); closed with
        the port.
    stall_after_s, stall_interval_s : float
        Wall seconds without sim-time progress before HEARTBEAT and SYS_STATUS
        are sent in wall time, and their interval then (module docstring).
    max_datagrams : int
        At most this many datagrams are taken from each endpoint per
        :meth:`service` call; the rest wait for the next call (and, under a
        flood, the kernel drops what does not fit its buffer). This bounds the
        time a ground station can take from the control loop, which services
        the port after every simulator sensor datagram. The default, 200, drains
        20 000 datagrams/s at a 100 Hz exchange: twice the 10 000/s flood the
        reliability test sends, so the kernel never has to drop the genuine
        ground station's heartbeats among the flood's (with 50 it drained only
        5 000/s, heartbeats were dropped at random, and one run in a few lost
        five in a row and tripped the GCS failsafe, which disarms).
    """

    def __init__(self, core: GcsCore, endpoints: Sequence[Endpoint], *,
                 transports: Sequence[Transport] | None = None,
                 peer_timeout_s: float = 30.0, signing: SigningHook | None = None,
                 max_datagrams: int = 200, stall_after_s: float = 1.5,
                 stall_interval_s: float = 1.0, tlog: GcsTlog | None = None) -> None:
        for name, value in (("stall_after_s", stall_after_s),
                            ("stall_interval_s", stall_interval_s)):
            if not (isinstance(value, int | float) and math.isfinite(value)
                    and 0.0 < value <= 60.0):
                raise ConfigError(f"{name}={value!r} is invalid: valid range is (0, 60] s")
        self._stall_after_s = float(stall_after_s)
        self._stall_interval_s = float(stall_interval_s)
        self._last_sim_s = -math.inf
        self._progress_wall_s: float | None = None
        self._next_wall_status_s: float | None = None
        if not (isinstance(max_datagrams, int) and max_datagrams >= 1):
            raise ConfigError(f"max_datagrams={max_datagrams!r} is invalid: must be an int >= 1")
        self._max_datagrams = max_datagrams
        if not endpoints:
            raise ConfigError("GcsPort needs at least one endpoint, e.g. udpout:127.0.0.1:14550")
        if transports is not None and len(transports) != len(endpoints):
            raise ConfigError("give one transport per endpoint")
        if not (math.isfinite(peer_timeout_s) and peer_timeout_s > 0.0):
            raise ConfigError(f"peer_timeout_s={peer_timeout_s!r} is invalid: must be > 0 s")
        self.core = core
        self._tlog = tlog
        self._peer_timeout_s = peer_timeout_s
        self._links: list[_Link] = []
        sysid, compid = core.config.system_id, core.config.component_id
        try:
            for i, ep in enumerate(endpoints):
                tr = transports[i] if transports is not None else UdpTransport.open(ep)
                codec = MavCodec(system_id=sysid, component_id=compid, signing=signing)
                self._links.append(_Link(ep, tr, codec))
        except BaseException:
            self.close()
            raise
        self.stats: dict[str, int] = {"datagrams_in": 0, "messages_in": 0, "messages_out": 0,
                                      "send_errors": 0, "errors": 0, "wall_heartbeats": 0}
        self._closed = False

    @property
    def local_addresses(self) -> list[Address]:
        """The bound ``(host, port)`` of each endpoint (read a ``udpin`` port 0 back here)."""
        return [getattr(link.transport, "local_address", ("", 0)) for link in self._links]

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Handle what is waiting, send what is due; never blocks."""
        core = self.core
        out: list[Any] = []
        stats = self.stats
        for link in self._links:
            for _ in range(self._max_datagrams):
                try:
                    got = link.transport.recv(0.0)
                except LinkError as exc:
                    stats["errors"] += 1
                    _log.warning("ground-station receive failed on %s: %s", link.endpoint, exc)
                    break
                if got is None:
                    break
                data, addr = got
                stats["datagrams_in"] += 1
                msgs = link.codec.feed(data)
                if msgs and link.endpoint.kind == "udpin":
                    # a peer is remembered only for a valid MAVLink frame, so garbage from
                    # anywhere can neither become a destination nor evict a real one
                    self._remember(link, addr, wall_s)
                for msg in msgs:
                    stats["messages_in"] += 1
                    if self._tlog is not None:
                        self._tlog.record(msg.get_msgbuf(), wall_s)
                    try:
                        out.extend(core.handle(msg, sim_time_s))
                    except Exception:  # one bad message must never stop the autopilot
                        stats["errors"] += 1
                        _log.exception("ground-station message %s not processed", msg.get_type())
        try:
            out.extend(core.tick(sim_time_s))
            if sim_time_s != self._last_sim_s:  # sim time moves: its own schedule paces all
                self._last_sim_s = sim_time_s
                self._progress_wall_s = wall_s
                self._next_wall_status_s = None
            else:
                self._wall_status(sim_time_s, wall_s, out)
        except Exception:
            stats["errors"] += 1
            _log.exception("ground-station tick failed")
        if out:
            self._broadcast(out, wall_s)
        if self._tlog is not None:
            self._tlog.tick(wall_s)

    def _wall_status(self, sim_time_s: float, wall_s: float, out: list[Any]) -> None:
        """Sim time stands still: HEARTBEAT and SYS_STATUS at 1 Hz of wall time."""
        since = self._progress_wall_s
        if since is None:
            self._progress_wall_s = wall_s
            return
        if wall_s - since < self._stall_after_s:
            return
        nxt = self._next_wall_status_s
        if nxt is not None and wall_s < nxt:
            return
        out.extend(self.core.status_messages(sim_time_s))
        self.stats["wall_heartbeats"] += 1
        base = wall_s if nxt is None or wall_s - nxt > self._stall_interval_s else nxt
        self._next_wall_status_s = base + self._stall_interval_s

    def _remember(self, link: _Link, addr: Address, wall_s: float) -> None:
        peers = link.peers
        peers[addr] = wall_s
        if len(peers) > _MAX_PEERS:
            oldest = min(peers, key=peers.__getitem__)
            del peers[oldest]

    def _broadcast(self, msgs: list[Any], wall_s: float) -> None:
        for link in self._links:
            if link.endpoint.kind == "udpin":
                stale = [a for a, t in link.peers.items() if wall_s - t > self._peer_timeout_s]
                for a in stale:
                    del link.peers[a]
                dests: list[Address | None] = list(link.peers)
                if not dests:
                    continue
            else:
                dests = [None]
            tlog = self._tlog
            for msg in msgs:
                data = link.codec.encode(msg)
                if tlog is not None:
                    tlog.record(data, wall_s)
                for dest in dests:
                    try:
                        link.transport.send(data, dest)
                        self.stats["messages_out"] += 1
                    except LinkError as exc:
                        self.stats["send_errors"] += 1
                        if self.stats["send_errors"] <= 3:
                            _log.warning("ground-station send failed on %s: %s",
                                         link.endpoint, exc)

    def close(self) -> None:
        """Close every socket (idempotent)."""
        for link in self._links:
            link.transport.close()
        if self._tlog is not None:
            self._tlog.close()
        self._closed = True


def params_from_depth_loop(depth: Any) -> dict[str, float]:
    """``IPI_*`` parameter values matching an :class:`ipi_mav.autopilot.core.DepthLoopConfig`.

    So the parameter store starts from what the autopilot was started with
    (command-line tuning), not from the table's defaults.
    """
    values = {
        "IPI_KP": float(depth.kp_m_s_per_rad),
        "IPI_DEAD_T": float(depth.dead_time_s),
        "IPI_ZETA": float(depth.zeta),
        "IPI_RATE_HZ": float(depth.rate_hz),
        "IPI_LIM_DEG": math.degrees(float(depth.stern_limit_rad)),
    }
    if depth.wn_rad_s is not None:
        values["IPI_WN"], values["IPI_K"] = float(depth.wn_rad_s), 0.0
    else:
        values["IPI_WN"], values["IPI_K"] = 0.0, float(depth.k)
    return values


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
        MAVLink 2 signing for the ground-station links (see :class:`GcsPort`).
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
    params = ParamStore(overrides=overrides, path=params_path)
    if config is None:
        ap_cfg = getattr(core, "config", None)
        config = GcsConfig(system_id=int(getattr(ap_cfg, "system_id", 1)),
                           component_id=int(getattr(ap_cfg, "component_id", 1)),
                           unix_epoch_s=time.time())
    gcs = GcsCore(state, params, config=config)
    warn_refused_params(params)
    state.params_revision += 1  # the control side re-reads the tuning (a saved file may differ)
    tlog = GcsTlog(tlog_path) if tlog_path is not None else None
    return [GcsPort(gcs, parsed, signing=signing, tlog=tlog)]


class HeadlessGcs:
    """The ground-station core of an autopilot that serves no ground station.

    Without ``--gcs`` (``ipi-mav run``, ``demo``, sweeps) nothing would apply
    announce the mode changes a failsafe makes through the commander (surface on
    the depth limit, MANUAL on a failed depth sensor, ...) nor start or drop a
    mission on them: :meth:`GcsCore.tick` does. This side port ticks the core
    only when the commander has announced something (so a quiet run costs
    nothing), drops the telemetry and logs each STATUSTEXT at WARNING on stderr.
    """

    def __init__(self, core: GcsCore) -> None:
        self.core = core

    def service(self, *, sim_time_s: float, wall_s: float) -> None:
        """Announce the commander's pending events at sim time ``sim_time_s`` [s]; log texts."""
        if not self.core.has_pending():
            return
        for msg in self.core.tick(sim_time_s):
            if msg.get_type() == "STATUSTEXT":
                _log.warning("STATUSTEXT: %s", msg.text)

    def close(self) -> None:
        """Nothing to release (SidePort protocol)."""


def headless_gcs(*, core: Any, params_path: str | Path | None = None) -> HeadlessGcs:
    """A :class:`HeadlessGcs` on ``core.state``, parameters seeded as by :func:`build_gcs_ports`."""
    state: VehicleState = core.state
    overrides = params_from_depth_loop(core.depth_config) if hasattr(core, "depth_config") else {}
    params = ParamStore(overrides=overrides, path=params_path)
    ap_cfg = getattr(core, "config", None)
    config = GcsConfig(system_id=int(getattr(ap_cfg, "system_id", 1)),
                       component_id=int(getattr(ap_cfg, "component_id", 1)),
                       unix_epoch_s=0.0)
    gcs = GcsCore(state, params, config=config)
    warn_refused_params(params)
    return HeadlessGcs(gcs)


def warn_refused_params(params: ParamStore) -> None:
    """The refused entries of a loaded ``--params`` file: a warning on stderr each.

    The vehicle starts with the rest (issue 14): each refusal is logged at WARNING
    (stderr); :class:`~ipi_mav.gcs.core.GcsCore` sends them as STATUSTEXT (WARNING)
    to each ground station on its first heartbeat (one posted now would reach none).
    """
    for text in params.refused:
        _log.warning("parameter file: %s", text)
