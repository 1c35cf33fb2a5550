"""Seeded hostile-datagram generators for the MAVLink ports (issue 7: bad input never crashes).

:class:`DatagramFuzzer` draws datagrams of the kinds below from one
``numpy.random.default_rng(seed)``; the same seed and configuration give the
same byte sequence (reproducible failures). Every frame is built by pymavlink
itself (``*_encode``/``pack``, or ``MAVLink_message._pack`` with the dialect's
``crc_extra`` for random payloads): no protocol constant is hand-packed beyond
reading the dialect's tables (``mavlink_map``, ``crc_extra``, field names).

Kinds (:data:`FUZZ_KINDS`)
--------------------------
``bit_flip``       1..8 flipped bits in a valid template frame (CRC catches them)
``truncate``       a template cut short (0..len-1 bytes kept)
``length_lie``     a template whose payload-length byte lies
``insert``         1..8 random bytes inserted into a template
``delete``         1..8 bytes deleted from a template
``random``         1..280 random bytes, half of them starting with a MAVLink magic
``crc_valid_known``    a known message id with a random payload and a **correct**
                   CRC (the only way to reach the decoder; Auterion's fuzzing
                   note), its target fields rewritten to someone else
``crc_valid_unknown``  a message id the dialect does not know, random payload, framed
``wrong_target``   a well-formed command (arm, mode, depth setpoint, parameter
                   set, manual control, mission clear, signing set-up, ...)
                   addressed to another system, or to our system but another component
``bad_signature``  a signed frame with a wrong key, timestamps up to 2**48 - 1,
                   forging the real ground station's ids (the lock-out attack);
                   with ``forge_targeted`` its content is a command *to us*
``oversize``       281..2048 bytes: valid frames glued with garbage, or random
``huge``           ``huge_len`` bytes (default 65507, the largest UDP/IPv4 payload)
``empty``          a zero-length datagram

"Harmless" by construction: apart from ``forge_targeted`` signed forgeries,
no generated datagram is a well-formed message a correct receiver should act
on: every valid frame is addressed elsewhere, has no target (telemetry-like),
or is in a kind whose CRC check must fail. Message ids a port legitimately acts
on without a target field (``HIL_SENSOR`` at the autopilot's sim port,
``HIL_ACTUATOR_CONTROLS`` at the simulator) go in ``exclude_msg_ids`` so that a
random payload cannot be a legitimate input. A mutated template passes its CRC
by chance (about 1 in 65 536 length-changing mutations): templates must
therefore be harmless themselves (the default ones are addressed elsewhere).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.codec import mavlink2
from ipi_mav.mavlink.fuzz_config import (
    DEFAULT_WEIGHTS,
    FUZZ_KINDS,
    MAX_FRAME,
    MAX_UDP_PAYLOAD,
    FuzzConfig,
    FuzzDatagram,
)
from ipi_mav.mavlink.fuzz_targets import WRONG_TARGET_BUILDERS

__all__ = [
    "DEFAULT_WEIGHTS",
    "FUZZ_KINDS",
    "MAX_UDP_PAYLOAD",
    "DatagramFuzzer",
    "FuzzConfig",
    "FuzzDatagram",
]

_POOLED = ("crc_valid_known", "crc_valid_unknown", "wrong_target", "bad_signature")
_MAX_TS = (1 << 48) - 1  # the largest signing timestamp


class DatagramFuzzer:
    """Seeded generator of hostile datagrams (see the module docstring for the kinds).

    Parameters
    ----------
    config : FuzzConfig
        Seed, identities, weights.
    templates : sequence of bytes
        Valid frames to mutate (must be harmless to the victim). Default: a
        heartbeat and a set of commands addressed to another system.

    Attributes
    ----------
    counts : dict of str to int
        Datagrams generated per kind.

    Examples
    --------
    >>> fz = DatagramFuzzer(FuzzConfig(seed=1))
    >>> [d.kind for d in fz.take(3)] == [d.kind for d in DatagramFuzzer(FuzzConfig(seed=1)).take(3)]
    True
    """

    def __init__(self, config: FuzzConfig, *, templates: Sequence[bytes] = ()) -> None:
        if not isinstance(config, FuzzConfig):
            raise ConfigError(f"config must be a FuzzConfig, got {type(config).__name__}")
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        w = np.array([config.weights[k] for k in FUZZ_KINDS], dtype=np.float64)
        self._cum = np.cumsum(w / w.sum())
        self._cum[-1] = 1.0
        self._draws: list[float] = []
        self._ints: list[int] = []
        self._pool = b""
        self._pool_pos = 0
        self._kind = FUZZ_KINDS[0]
        self._pools: dict[str, list[bytes]] = (
            {k: [] for k in _POOLED} if config.pool_size > 0 else {})
        self.counts: dict[str, int] = dict.fromkeys(FUZZ_KINDS, 0)
        # One plain pymavlink object packs everything; another signs forgeries.
        self._mav = mavlink2.MAVLink(None, srcSystem=config.source_system,
                                     srcComponent=config.source_component)
        self._mav.robust_parsing = True
        self._signer = mavlink2.MAVLink(None, srcSystem=config.gcs_system,
                                        srcComponent=config.gcs_component)
        s = self._signer.signing
        s.secret_key = self.rng.bytes(32)  # a random key: never the victim's
        s.sign_outgoing = True
        self._known = [(mid, cls) for mid, cls in sorted(mavlink2.mavlink_map.items())
                       if mid not in config.exclude_msg_ids]
        self._target_fields = {mid: tuple(n for n in cls.fieldnames if n in (
            "target_system", "target_component", "target")) for mid, cls in self._known}
        self._templates = [bytes(t) for t in templates] or self._default_templates()
        if any(len(t) < 2 for t in self._templates):
            raise ConfigError("templates must be whole MAVLink frames (at least 2 bytes each)")
        self._makers: dict[str, Callable[[], bytes]] = {
            "bit_flip": self._bit_flip, "truncate": self._truncate,
            "length_lie": self._length_lie, "insert": self._insert, "delete": self._delete,
            "random": self._random, "crc_valid_known": self._crc_valid_known,
            "crc_valid_unknown": self._crc_valid_unknown, "wrong_target": self._wrong_target,
            "bad_signature": self._bad_signature, "oversize": self._oversize,
            "huge": self._huge, "empty": lambda: b"",
        }

    # -- small helpers (public: the builders use them) -----------------------------
    # numpy's scalar draws cost microseconds each; draw 63-bit integers in blocks
    # and hand them out (the sequence is still a pure function of the seed).
    def _u(self) -> int:
        if not self._ints:
            self._ints = self.rng.integers(0, 1 << 63, size=4096, dtype=np.int64).tolist()
        return int(self._ints.pop())

    def randbytes(self, n: int) -> bytes:
        """``n`` random bytes (sliced from a block drawn from the generator)."""
        pool, pos = self._pool, self._pool_pos
        if pos + n > len(pool):
            pool, pos = self.rng.bytes(max(1 << 17, n)), 0
            self._pool = pool
        self._pool_pos = pos + n
        return pool[pos:pos + n]

    def below(self, n: int) -> int:
        """A random integer in ``0..n-1`` (``n`` >= 1)."""
        return self._u() % n

    def between(self, lo: int, hi: int) -> int:
        """A random integer in ``lo..hi-1``."""
        return lo + self._u() % (hi - lo)

    def uniform(self, lo: float, hi: float) -> float:
        """A random float in ``[lo, hi)``."""
        return lo + (hi - lo) * (self._u() / float(1 << 63))

    def coin(self) -> bool:
        """A fair coin from the fuzzer's generator."""
        return bool(self._u() & 1)

    def pick(self, items: Sequence[Any]) -> Any:
        """A uniformly chosen element of ``items``."""
        return items[self._u() % len(items)]

    def _wrong_ids(self, with_component: bool = True) -> tuple[int, int]:
        """(target_system, target_component) not addressed to the victim (nor broadcast).

        Without a ``target_component`` field only another system will do.
        """
        cfg = self.config
        if not with_component or self.coin():  # another system
            s = self.between(2, 256)
            if s == cfg.victim_system:
                s = 1 if s != 1 else 2
            return s, self.below(256)
        c = self.between(2, 256)  # our system, another component
        if c == cfg.victim_component:
            c = 1 if c != 1 else 2
        return cfg.victim_system, c

    def _pack(self, msg: Any, mav: Any | None = None) -> bytes:
        m = self._mav if mav is None else mav
        data = bytes(msg.pack(m))
        m.seq = (m.seq + 1) & 0xFF
        return data

    def _default_templates(self) -> list[bytes]:
        mav = self._mav
        out = [self._pack(mav.heartbeat_encode(6, 8, 0, 0, 4))]
        for build, with_component in WRONG_TARGET_BUILDERS:
            s, c = self._wrong_ids(with_component)
            out.append(self._pack(build(mav, self, s, c)))
        return out

    def _template(self) -> bytearray:
        return bytearray(self.pick(self._templates))

    # -- kinds ----------------------------------------------------------------------
    def _bit_flip(self) -> bytes:
        buf = self._template()
        for _ in range(self.between(1, 9)):
            pos = self.below(len(buf) * 8)
            buf[pos >> 3] ^= 1 << (pos & 7)
        return bytes(buf)

    def _truncate(self) -> bytes:
        buf = self._template()
        return bytes(buf[: self.below(len(buf))])

    def _length_lie(self) -> bytes:
        buf = self._template()
        true_len = buf[1]
        lie = self.below(256)
        buf[1] = lie if lie != true_len else (lie + 1) & 0xFF
        return bytes(buf)

    def _insert(self) -> bytes:
        buf = self._template()
        for _ in range(self.between(1, 9)):
            pos = self.below(len(buf) + 1)
            buf[pos:pos] = self.randbytes(1)
        return bytes(buf)

    def _delete(self) -> bytes:
        buf = self._template()
        for _ in range(self.between(1, 9)):
            if len(buf) <= 1:
                break
            del buf[self.below(len(buf))]
        return bytes(buf)

    def _random(self) -> bytes:
        n = self.between(1, MAX_FRAME + 1)
        data = bytearray(self.randbytes(n))
        if self.coin():
            data[0] = 0xFD if self.coin() else 0xFE  # start like a frame to reach the parser
        return bytes(data)

    def _random_payload_frame(self, msg_id: int, crc_extra: int, size: int) -> bytes:
        n = self.below(min(size + 8, 255) + 1)
        msg = mavlink2.MAVLink_message(msg_id, "FUZZ")
        data = bytes(msg._pack(self._mav, crc_extra, self.randbytes(n)))
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        return data

    def _crc_valid_known(self) -> bytes:
        mid, cls = self.pick(self._known)
        frame = self._random_payload_frame(mid, int(cls.crc_extra), int(cls.unpacker.size))
        fields = self._target_fields[mid]
        if not fields:
            return frame  # no target: telemetry-like content, random values
        try:
            msg = self._mav.decode(bytearray(frame))
            s, c = self._wrong_ids("target_component" in fields)
            for name in fields:
                setattr(msg, name, c if name == "target_component" else s)
            return self._pack(msg)
        except Exception:  # a random payload pymavlink cannot re-pack: send an unknown id
            self._kind = "crc_valid_unknown"
            return self._crc_valid_unknown()

    def _crc_valid_unknown(self) -> bytes:
        while True:
            mid = self.below(1 << 24)
            if mid not in mavlink2.mavlink_map:
                break
        return self._random_payload_frame(mid, self.below(256), 255)

    def _wrong_target(self) -> bytes:
        build, with_component = self.pick(WRONG_TARGET_BUILDERS)
        s, c = self._wrong_ids(with_component)
        return self._pack(build(self._mav, self, s, c))

    def _bad_signature(self) -> bytes:
        cfg = self.config
        signer = self._signer
        signer.signing.timestamp = _MAX_TS if self.below(10) < 3 else self.below(_MAX_TS)
        signer.signing.link_id = 0 if self.coin() else self.below(256)
        build, with_component = self.pick(WRONG_TARGET_BUILDERS)
        if cfg.forge_targeted:
            s, c = cfg.victim_system, cfg.victim_component
        else:
            s, c = self._wrong_ids(with_component)
        frame = bytearray(self._pack(build(signer, self, s, c), signer))
        if self.coin():  # also a corrupted trailer (still the wrong key)
            frame[-1 - self.below(13)] ^= 1 << self.below(8)
        return bytes(frame)

    def _oversize(self) -> bytes:
        n = self.between(MAX_FRAME + 1, 2049)
        if self.coin():
            return self.randbytes(n)
        parts: list[bytes] = []
        total = 0
        while total < n:
            part = self._template() if self.coin() else bytearray(
                self.randbytes(self.between(1, 80)))
            parts.append(bytes(part))
            total += len(part)
        return b"".join(parts)[:n]

    def _huge(self) -> bytes:
        return self.randbytes(self.config.huge_len)

    # -- drawing ----------------------------------------------------------------------
    def next(self) -> FuzzDatagram:
        """The next hostile datagram."""
        if not self._draws:
            self._draws = self.rng.random(1024).tolist()
            self._draws.reverse()
        kind = FUZZ_KINDS[int(np.searchsorted(self._cum, self._draws.pop(), side="right"))]
        self._kind = kind
        pool = self._pools.get(kind)
        if pool is not None and len(pool) >= self.config.pool_size:
            data = self.pick(pool)
        else:
            data = self._makers[kind]()
            kind = self._kind  # a maker may fall back to another kind
            pool = self._pools.get(kind)
            if pool is not None and len(pool) < self.config.pool_size:
                pool.append(data)
        self.counts[kind] += 1
        return FuzzDatagram(kind, data)

    def take(self, count: int) -> Iterator[FuzzDatagram]:
        """``count`` datagrams, lazily."""
        if count < 0:
            raise ConfigError(f"count={count} is negative; use >= 0")
        for _ in range(count):
            yield self.next()
