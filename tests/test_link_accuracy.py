"""``tools/link_accuracy.py``: both receivers and both relay hold origins produce sound rows.

Not a timing test: it checks that each measurement variant runs, labels itself,
loses nothing on loopback and never reports a datagram meaningfully *before* its
delay (causality: the error is a delay, not a prediction). Accuracy figures are
the tool's output, quoted in ``docs/link.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ipi_mav.mavlink.transport import UdpTransport

pytestmark = pytest.mark.bench


def _tool() -> Any:
    from ipi_mav.link import accuracy  # the module the bench itself uses

    return accuracy


def _kernel_here() -> bool:
    with UdpTransport(kernel_timestamps=True) as t:
        return t.kernel_timestamps


@pytest.mark.parametrize(("receiver", "link_read_time"),
                         [("kernel", False), ("spin", True)])
def test_measure_relay_variants(tmp_path: Path, receiver: str, link_read_time: bool) -> None:
    acc = _tool()
    row = acc.measure_relay(0.002, count=25, interval_s=0.003, spin_us=500.0,
                            workdir=tmp_path, receiver=receiver,
                            link_read_time=link_read_time)
    expected = receiver if _kernel_here() else "spin"
    assert row["receiver"] == expected
    assert row["n"] == 25 and row["lost"] == 0
    assert row["p50_us"] > -100.0  # nothing arrives meaningfully before its delay
    assert row["hold_p50_us"] is not None
    if expected == "spin" and _kernel_here():
        k = row["rx_kernel"]  # the same datagrams by their kernel stamps
        assert k["n"] == 25
        assert k["p50_us"] <= row["p50_us"]  # the stamp is never later than the read


def test_unknown_receiver_is_refused(tmp_path: Path) -> None:
    acc = _tool()
    with pytest.raises(ValueError, match="receiver"):
        acc.measure_relay(0.001, count=1, interval_s=0.003, spin_us=0.0, workdir=tmp_path,
                          receiver="psychic")
