"""SETUP_SIGNING on the ground-station side, handled as ArduPilot handles it.

ArduPilot (``libraries/GCS_MAVLink/GCS_Signing.cpp``, ``handle_setup_signing``, called
from ``GCS_Common.cpp``'s ``handle_common_message`` for any sender) stores the key and
initial timestamp of the message and activates it at once on all links; it answers
nothing (no ACK exists for SETUP_SIGNING; MAVProxy's ``signing setup`` prints "Sent
secret_key" / "Setup signing key" on its own). Here :attr:`SigningMixin.signing_link`
(an :class:`ipi_mav.mavlink.signing_link.LinkSigning`, set by
:func:`ipi_mav.gcs.port.build_gcs_ports`) does the storing and switching; this handler
sends nothing either, except a STATUSTEXT (WARNING) when the key cannot be applied
(ArduPilot prints "Failed to save signing key" on its console only).

Once a link requires signing, an unsigned SETUP_SIGNING never reaches this handler:
the codec refuses it, so only a holder of the current key can change or remove it.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.gcs.base import GcsBase
from ipi_mav.gcs.wire import WARNING, Msg, Out
from ipi_mav.mavlink.signing_link import LinkSigning

__all__ = ["SigningMixin"]

_M = mavlink2


class SigningMixin(GcsBase):
    """The SETUP_SIGNING handler of the ground-station core."""

    #: The vehicle's link signing (None: SETUP_SIGNING is answered with a STATUSTEXT).
    signing_link: LinkSigning | None = None

    def _on_setup_signing(self, msg: Msg, src: tuple[int, int], now_s: float,
                          out: Out) -> None:
        link = self.signing_link
        if link is None:
            self._text(out, WARNING, "SETUP_SIGNING: signing is not available on this port")
            return
        why = link.setup(bytes(msg.secret_key), int(msg.initial_timestamp))
        if why:
            self._text(out, WARNING, f"SETUP_SIGNING refused: {why}")
