"""The lockstep link core: delays the autopilot's actuator commands by whole sim steps.

In lockstep the sim waits for the answer to each sensor message, so a wall-clock hold
would only slow the run down; :class:`LockstepLinkCore` turns the configured delay
into a dead time in *sim* time instead (the class docstring has the rules). Its
outputs are due at once and depend on the message sequence and the seed alone.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError
from ipi_mav.link.config import LOCKSTEP_INITIAL, Direction, LinkConfig, LockstepInitial
from ipi_mav.link.stages import N_DRAWS, GilbertElliott, direction_rng, jitter_draw
from ipi_mav.link.stats import DirectionCounters, LinkStats, LockstepStats

__all__ = ["LockstepLinkCore"]

_HIL_SENSOR = 107
_HIL_ACTUATOR_CONTROLS = 93
_LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


@dataclass(frozen=True)
class _Command:
    """A held actuator command: what is needed to re-stamp it for another sensor message."""

    controls: tuple[float, ...]
    mode: int
    flags: int
    system_id: int
    component_id: int


class LockstepLinkCore:
    """Lockstep link emulator core: delays actuator commands by whole sim steps.

    In PX4's lockstep the sim sends HIL_SENSOR (id 0), waits for the
    HIL_ACTUATOR_CONTROLS that answers it (``time_usec`` echoed), then steps.
    A wall-clock hold would only slow the run down (or trip the sim's
    timeout), never create dead time in sim time. So this core:

    * relays each HIL_SENSOR (id 0) at once (unless lost) and notes its
      ``time_usec`` t_n: the link's clock is the sensor's sim time;
    * takes the autopilot's HIL_ACTUATOR_CONTROLS that echoes t_n as the
      answer, and schedules its command for release at sim time
      ``t_n + k_n·step_s``, ``k_n = max(0, round((up.delay_s + down.delay_s +
      J_up + J_down) / step_s))`` (J: each direction's jitter draw), FIFO;
    * answers the sim at once with exactly one HIL_ACTUATOR_CONTROLS stamped
      t_n (so the sim accepts it as the answer): the controls, mode and flags
      of the last command released by t_n (released: due within half a step),
      the previous one again if nothing new is due, and for the first k steps,
      before anything is released, the *initial* answer (``initial``):

      - ``"hold"`` (default): every control NaN (mode 0, flags LOCKSTEP). The
        ipi-mav sim keeps the previous value of a non-finite channel
        (:mod:`ipi_mav.mavlink.hil`), so it flies its own initial command for k steps,
        exactly as with its ``actuator_delay_steps`` and as in real time
        before the first command arrives (it counts them as rejected values);
      - ``"first"``: the autopilot's first command (neutral until one exists);
      - ``"neutral"``: every control 0, mode 0 (disarmed), flags LOCKSTEP;
        for sims that cannot take NaN.

    Loss keeps the exchange alive: a lost sensor message is not relayed and the
    link answers the sim itself (the autopilot never saw it); a lost actuator
    message is never released (the sim keeps the previous command, as a real
    actuator holding its last input). A sensor message re-sent with the same
    ``time_usec`` (the sim's start-up and timeout re-sends) draws no random
    number: if it is still unanswered it is relayed again, else the link's
    answer is repeated; an autopilot answer that echoes nothing outstanding is
    dropped (``stray_actuators``). Which direction is which is learnt from the
    traffic: the direction that carries HIL_SENSOR is the sensor direction, the
    answer goes back the way the actuator message came. Every other datagram
    (HEARTBEAT, HIL_STATE_QUATERNION, commands, garbage) is relayed at once,
    unchanged and unimpaired.

    ``now_s`` is accepted for interface compatibility and only stamps the
    outputs as due at once; results depend on the message sequence and the
    seed alone (bit-reproducible).

    Parameters
    ----------
    config : LinkConfig
        ``mode="lockstep"`` with ``step_s``.
    initial : {"hold", "first", "neutral"}
        Answer for the first k steps (see above).
    """

    def __init__(self, config: LinkConfig, *, initial: LockstepInitial = "hold") -> None:
        if config.mode != "lockstep":
            raise ConfigError(f"LockstepLinkCore needs mode='lockstep', got mode={config.mode!r}")
        if initial not in LOCKSTEP_INITIAL:
            raise ConfigError(f"initial={initial!r} is unknown; use one of "
                              f"{', '.join(LOCKSTEP_INITIAL)}")
        from ipi_mav.mavlink.codec import MavCodec  # pymavlink is heavy; only lockstep needs it

        assert config.step_s is not None  # validated by LinkConfig
        self.config = config
        self._step_s = config.step_s
        self._step_us = config.step_s * 1e6
        self._k = config.lockstep_k
        self._initial = initial
        self._codec_cls = MavCodec
        self._decoders = {d: MavCodec(system_id=255, component_id=0) for d in Direction}
        self._encoders: dict[tuple[int, int], Any] = {}
        self._rngs = {d: direction_rng(config.seed, d) for d in Direction}
        self._ge = {d: GilbertElliott(config.direction(d)) for d in Direction}
        self._counters = {d: DirectionCounters(config.seed, 0 if d is Direction.UP else 1)
                          for d in Direction}
        self._out: list[tuple[Direction, bytes]] = []
        self._out_due_s = math.inf
        self._last_sensor_us: int | None = None  # time_usec of the latest sensor message
        self._pending = False  # is it still waiting for the autopilot's answer?
        self._last_reply: tuple[Direction, bytes] | None = None
        self._held: deque[tuple[float, _Command]] = deque()  # (release time_usec, command)
        self._fifo_release_us = -math.inf
        self._current: _Command | None = None
        self._first: _Command | None = None
        self._actuator_dir = Direction.UP  # learnt from the traffic
        self._ls = {"sensor_steps": 0, "replies": 0, "initial_replies": 0,
                    "repeated_replies": 0, "resent_sensors": 0, "unanswered_sensors": 0,
                    "stray_actuators": 0, "passthrough": 0}

    def _emit(self, direction: Direction, datagram: bytes, now_s: float) -> None:
        c = self._counters[direction]
        c.packets_out += 1
        c.bytes_out += len(datagram)
        self._out.append((direction, datagram))
        self._out_due_s = min(self._out_due_s, now_s)

    def _draws(self, direction: Direction) -> NDArray[np.float64]:
        return self._rngs[direction].random(N_DRAWS)

    def _lost(self, direction: Direction, u: NDArray[np.float64]) -> bool:
        cfg = self.config.direction(direction)
        c = self._counters[direction]
        burst = self._ge[direction].lost(float(u[1]), float(u[2]))
        if u[0] < cfg.loss:
            c.dropped_loss += 1
            return True
        if burst:
            c.dropped_burst += 1
            return True
        return False

    def _encode(self, cmd: _Command | None, time_usec: int, *, hold: bool = False) -> bytes:
        controls: tuple[float, ...]
        if cmd is None:
            key, controls, mode, flags = (1, 1), (math.nan if hold else 0.0,) * 16, 0, \
                _LOCKSTEP_FLAG
        else:
            key = (cmd.system_id, cmd.component_id)
            controls, mode, flags = cmd.controls, cmd.mode, cmd.flags
        codec = self._encoders.get(key)
        if codec is None:
            codec = self._codec_cls(system_id=key[0], component_id=key[1])
            self._encoders[key] = codec
        msg = codec.mav.hil_actuator_controls_encode(time_usec, list(controls), mode, flags)
        data: bytes = codec.encode(msg)
        return data

    def _reply(self, sim_direction: Direction, t_us: int, now_s: float) -> None:
        """Answer the sim's sensor message stamped ``t_us`` with exactly one command."""
        limit = t_us + 0.5 * self._step_us
        released = False
        held = self._held
        while held and held[0][0] <= limit:
            self._current = held.popleft()[1]
            released = True
        ls = self._ls
        ls["replies"] += 1
        cmd = self._current
        hold = False
        if cmd is None:
            if self._initial == "first" and self._first is not None:
                cmd = self._first
            elif self._initial == "hold":
                hold = True
            ls["initial_replies"] += 1
        elif not released:
            ls["repeated_replies"] += 1
        data = self._encode(cmd, t_us, hold=hold)
        self._last_reply = (sim_direction, data)
        self._emit(sim_direction, data, now_s)

    def push(self, direction: Direction, datagram: bytes, now_s: float) -> None:
        """Take one datagram travelling in ``direction``; what it causes is due at ``now_s``."""
        c = self._counters[direction]
        c.packets_in += 1
        c.bytes_in += len(datagram)
        msgs = self._decoders[direction].feed(datagram)
        sensor = next((m for m in msgs if m.get_msgId() == _HIL_SENSOR and m.id == 0), None)
        actuator = next((m for m in msgs if m.get_msgId() == _HIL_ACTUATOR_CONTROLS), None)
        ls = self._ls
        if sensor is not None:
            self._on_sensor(direction, datagram, int(sensor.time_usec), now_s)
        elif actuator is not None:
            self._on_actuator(direction, actuator, now_s)
        else:
            ls["passthrough"] += 1
            self._emit(direction, datagram, now_s)

    def _on_sensor(self, direction: Direction, datagram: bytes, t_us: int, now_s: float) -> None:
        ls = self._ls
        if t_us == self._last_sensor_us:  # a re-send: no new step, no random draw
            ls["resent_sensors"] += 1
            if self._pending:
                self._emit(direction, datagram, now_s)
            elif self._last_reply is not None:
                self._emit(*self._last_reply, now_s)
            return
        ls["sensor_steps"] += 1
        if self._pending:
            ls["unanswered_sensors"] += 1
        self._last_sensor_us = t_us
        self._counters[direction].delay.add(0.0)
        if self._lost(direction, self._draws(direction)):
            self._pending = False
            self._reply(direction.opposite, t_us, now_s)
        else:
            self._pending = True
            self._emit(direction, datagram, now_s)

    def _on_actuator(self, direction: Direction, msg: Any, now_s: float) -> None:
        ls = self._ls
        t_n = self._last_sensor_us
        if not self._pending or t_n is None or int(msg.time_usec) != t_n:
            ls["stray_actuators"] += 1
            return
        self._pending = False
        self._actuator_dir = direction
        cmd = _Command(controls=tuple(float(x) for x in msg.controls), mode=int(msg.mode),
                       flags=int(msg.flags), system_id=int(msg.get_srcSystem()) or 1,
                       component_id=int(msg.get_srcComponent()))
        if self._first is None:
            self._first = cmd
        u = self._draws(direction)
        u_other = self._draws(direction.opposite)
        if not self._lost(direction, u):
            cfg, other = self.config.direction(direction), self.config.direction(direction.opposite)
            # the whole loop delay sits on the actuator path; both directions' jitters add
            delay = (cfg.delay_s + other.delay_s + jitter_draw(cfg, float(u[5]))
                     + jitter_draw(other, float(u_other[5])))
            k_n = max(0, round(delay / self._step_s))
            release = max(t_n + k_n * self._step_us, self._fifo_release_us)
            self._fifo_release_us = release
            self._held.append((release, cmd))
            self._counters[direction].delay.add((release - t_n) * 1e-6)
        self._reply(direction, t_n, now_s)

    def next_due_s(self) -> float | None:
        """``now_s`` of the earliest pending output, or ``None`` when there is none."""
        return self._out_due_s if self._out else None

    def pop_due(self, now_s: float) -> list[tuple[Direction, bytes]]:
        """Return every pending output (lockstep outputs are due at once), in order."""
        if not self._out or now_s < self._out_due_s:
            return []
        out, self._out = self._out, []
        self._out_due_s = math.inf
        return out

    def stats(self) -> LinkStats:
        """A snapshot of what the link did so far."""
        held = {d: (len(self._held) if d is self._actuator_dir else 0) for d in Direction}
        return LinkStats(
            mode="lockstep", seed=self.config.seed,
            up=self._counters[Direction.UP].snapshot(Direction.UP, held[Direction.UP]),
            down=self._counters[Direction.DOWN].snapshot(Direction.DOWN, held[Direction.DOWN]),
            lockstep=LockstepStats(k_steps=self._k, **self._ls),
        )
