"""The commands of the ``wrong_target`` and forged ``bad_signature`` fuzz kinds.

Each builder makes, with a pymavlink object's ``*_encode``, a well-formed command that
would change the vehicle's state if it were addressed to it (arm, disarm, mode, depth
setpoint, parameter set, manual control, RC override, mission clear, signing set-up,
attitude target). :class:`ipi_mav.mavlink.fuzz.DatagramFuzzer` picks one, addresses it
elsewhere (or, for ``forge_targeted`` forgeries, to the victim) and packs it; the
builder draws its random arguments from the fuzzer (:class:`Draws`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

__all__ = ["WRONG_TARGET_BUILDERS", "Builder", "Draws"]

_PARAM_NAMES = (b"ARMING_CHECK", b"FS_GCS_ENABLE", b"FS_DEPTH_MAX", b"SYSID_THISMAV",
                b"PILOT_SPEED_DN", b"SURFACE_DEPTH", b"IPI_KI", b"", b"\xff\xfe\x00bad")


class Draws(Protocol):
    """The seeded draws a builder uses (:class:`ipi_mav.mavlink.fuzz.DatagramFuzzer`'s)."""

    def randbytes(self, n: int) -> bytes: ...

    def below(self, n: int) -> int: ...

    def between(self, lo: int, hi: int) -> int: ...

    def uniform(self, lo: float, hi: float) -> float: ...

    def coin(self) -> bool: ...

    def pick(self, items: Sequence[Any]) -> Any: ...


#: ``builder(mav, draws, target_system, target_component) -> message``.
Builder = Callable[[Any, Draws, int, int], Any]


def _wrong_target_builders() -> tuple[tuple[Builder, bool], ...]:
    """Commands that would change the vehicle's state if they were addressed to it."""
    nan = float("nan")

    def arm(mav: Any, f: Draws, s: int, c: int) -> Any:
        force = 21196.0 if f.coin() else 0.0
        return mav.command_long_encode(s, c, 400, 0, 1.0, force, 0, 0, 0, 0, 0)

    def disarm(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.command_long_encode(s, c, 400, 0, 0.0, 21196.0, nan, nan, nan, nan, nan)

    def do_set_mode(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.command_long_encode(s, c, 176, 0, 1.0, float(f.pick((0, 2, 4, 9, 16, 19))),
                                       0, 0, 0, 0, 0)

    def set_mode(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.set_mode_encode(s, 1, int(f.pick((0, 2, 4, 9, 16, 19))))

    def depth_global(mav: Any, f: Draws, s: int, c: int) -> Any:
        alt = f.uniform(-300.0, 10.0)
        return mav.set_position_target_global_int_encode(
            0, s, c, 5, 0xFFF8 & ~0x4, 0, 0, alt, 0, 0, 0, 0, 0, 0, 0, 0)

    def depth_local(mav: Any, f: Draws, s: int, c: int) -> Any:
        z = f.uniform(-10.0, 300.0)
        return mav.set_position_target_local_ned_encode(
            0, s, c, 1, 0xFFF8 & ~0x4, 0, 0, z, 0, 0, 0, 0, 0, 0, 0, 0)

    def param_set(mav: Any, f: Draws, s: int, c: int) -> Any:
        value = float(f.pick((0.0, 1.0, -1.0, 1e9, nan, float("inf"))))
        return mav.param_set_encode(s, c, f.pick(_PARAM_NAMES), value, 9)

    def manual(mav: Any, f: Draws, s: int, c: int) -> Any:
        x, z = f.between(-1000, 1001), f.between(-1000, 1001)
        return mav.manual_control_encode(s, x, 0, z, 0, 0)

    def rc_override(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.rc_channels_override_encode(s, c, *(f.between(1000, 2001) for _ in range(8)))

    def mission_clear(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.mission_clear_all_encode(s, c, 0)

    def setup_signing(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.setup_signing_encode(s, c, list(f.randbytes(32)), f.below(1 << 40))

    def command_int(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.command_int_encode(s, c, 0, 400, 0, 0, 1.0, 0, 0, 0, 0, 0, 0.0)

    def attitude(mav: Any, f: Draws, s: int, c: int) -> Any:
        return mav.set_attitude_target_encode(0, s, c, 0, [0.7, 0.7, 0.0, 0.0], 0, 0, 0, 0.5)

    # (builder, whether the message has a target_component field)
    return ((arm, True), (disarm, True), (do_set_mode, True), (set_mode, False),
            (depth_global, True), (depth_local, True), (param_set, True), (manual, False),
            (rc_override, True), (mission_clear, True), (setup_signing, True),
            (command_int, True), (attitude, True))


#: The wrong-target commands: ``(builder, whether the message has a target_component field)``.
WRONG_TARGET_BUILDERS = _wrong_target_builders()
