"""What :class:`ipi_mav.mavlink.fuzz.DatagramFuzzer` generates: the kinds, their weights, the ids.

:data:`FUZZ_KINDS` fixes the kinds' order (the seed's meaning depends on it; the kinds
are described in :mod:`ipi_mav.mavlink.fuzz`), :data:`DEFAULT_WEIGHTS` their default
mix, :class:`FuzzConfig` one generator's frozen settings and :class:`FuzzDatagram` one
generated datagram. Re-exported by :mod:`ipi_mav.mavlink.fuzz`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ipi_mav.errors import ConfigError

__all__ = [
    "DEFAULT_WEIGHTS",
    "FUZZ_KINDS",
    "MAX_FRAME",
    "MAX_UDP_PAYLOAD",
    "FuzzConfig",
    "FuzzDatagram",
]

#: Largest UDP payload over IPv4 (65535 - 8 UDP - 20 IP header bytes).
MAX_UDP_PAYLOAD = 65_507
#: MAVLink 2's largest frame: 10 header + 255 payload + 2 CRC + 13 signature bytes.
MAX_FRAME = 280

#: The datagram kinds, in a fixed order (the seed's meaning depends on it).
FUZZ_KINDS: tuple[str, ...] = (
    "bit_flip", "truncate", "length_lie", "insert", "delete", "random",
    "crc_valid_known", "crc_valid_unknown", "wrong_target", "bad_signature",
    "oversize", "huge", "empty",
)

#: Default relative weights (normalised by :class:`FuzzConfig`).
DEFAULT_WEIGHTS: Mapping[str, float] = {
    "bit_flip": 0.12, "truncate": 0.08, "length_lie": 0.08, "insert": 0.06, "delete": 0.06,
    "random": 0.12, "crc_valid_known": 0.18, "crc_valid_unknown": 0.07, "wrong_target": 0.10,
    "bad_signature": 0.08, "oversize": 0.01, "huge": 0.0002, "empty": 0.01,
}



class FuzzDatagram(NamedTuple):
    """One generated datagram: its kind (one of :data:`FUZZ_KINDS`) and bytes."""

    kind: str
    data: bytes


@dataclass(frozen=True)
class FuzzConfig:
    """What :class:`DatagramFuzzer` generates (frozen).

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng`` (>= 0).
    victim_system, victim_component : int
        The ids of the process under test (1..255): wrong-target frames avoid
        them (and broadcast 0); ``forge_targeted`` forgeries address them.
    gcs_system, gcs_component : int
        The genuine ground station's ids, which signed forgeries impersonate.
    source_system, source_component : int
        Sender ids of every other generated frame (default 213/158: neither the
        usual GCS 255 nor the vehicle, so no fuzz heartbeat passes for the GCS).
    weights : mapping of str to float
        Relative weight per kind (missing kinds weigh 0); default
        :data:`DEFAULT_WEIGHTS`.
    exclude_msg_ids : frozenset of int
        Message ids never produced as CRC-valid random payloads (the port's
        legitimate untargeted inputs, e.g. ``HIL_SENSOR`` = 107).
    huge_len : int
        Length of ``huge`` datagrams, 281..65507 bytes.
    forge_targeted : bool
        ``bad_signature`` frames carry commands addressed to the victim (only
        for a port that requires signing: there they must all be refused).
    pool_size : int
        0 (default): every frame of the pymavlink-packed kinds (``crc_valid_*``,
        ``wrong_target``, ``bad_signature``) is fresh. N > 0: the first N of each
        such kind are kept and later ones drawn from them (about 5x cheaper to
        generate; for long runs against live ports, where the generator must
        not be the bottleneck).
    """

    seed: int
    victim_system: int = 1
    victim_component: int = 1
    gcs_system: int = 255
    gcs_component: int = 190
    source_system: int = 213
    source_component: int = 158
    weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    exclude_msg_ids: frozenset[int] = frozenset()
    huge_len: int = MAX_UDP_PAYLOAD
    forge_targeted: bool = False
    pool_size: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r} is invalid; use an integer >= 0")
        for name in ("victim_system", "victim_component", "gcs_system", "gcs_component",
                     "source_system", "source_component"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise ConfigError(f"{name}={v!r} is out of range; use 1..255")
        unknown = sorted(set(self.weights) - set(FUZZ_KINDS))
        if unknown:
            raise ConfigError(f"weights has unknown kinds {unknown}; use {', '.join(FUZZ_KINDS)}")
        w = {k: float(self.weights.get(k, 0.0)) for k in FUZZ_KINDS}
        if any(not np.isfinite(x) or x < 0.0 for x in w.values()) or sum(w.values()) <= 0.0:
            raise ConfigError(f"weights={dict(self.weights)!r} are invalid; use finite values "
                              ">= 0 with a positive sum")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "exclude_msg_ids", frozenset(self.exclude_msg_ids))
        if isinstance(self.pool_size, bool) or not isinstance(self.pool_size, int) or (
                self.pool_size < 0):
            raise ConfigError(f"pool_size={self.pool_size!r} is invalid; use an integer >= 0")
        if not MAX_FRAME < self.huge_len <= MAX_UDP_PAYLOAD:
            raise ConfigError(f"huge_len={self.huge_len!r} is out of range; "
                              f"use {MAX_FRAME + 1}..{MAX_UDP_PAYLOAD}")
