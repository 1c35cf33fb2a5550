"""Every live port survives a seeded fuzz run of 100 000 hostile datagrams and flies on unchanged.

Ports: the simulator link (``ipi-mav sim``, the test plays the autopilot), the
same through the link emulator (``ipi-mav link --mode lockstep``), and the
autopilot's ground-station port (``ipi-mav autopilot --gcs udpin:...``). The
runs are ``tools/fuzz_ports.py``'s; these tests assert what must hold whatever
the machine's speed: every datagram sent, the processes alive and exiting
cleanly, the vehicle's state unchanged (lockstep: the sensor stream is
byte-identical to a clean reference run; ground station: mode, armed flag,
every parameter and the depth setpoint unchanged), and the loop still stepping
after the fuzz. The rates before/during/after are printed (``-s``), never
asserted (speed figures are the tool's business).

From a **foreign socket** (issue 14: the simulator link authenticated by its peer): the
simulator's port, and the link emulator's forward socket (the port it talks to the sim
from), each burst opening with an intact forgery (an answer with full planes or a
HEARTBEAT as the autopilot's system at the sim; a HIL_SENSOR at the current sim time
with abs_pressure 1e30 hPa at the link's forward socket). Besides the checks above,
every hostile datagram must be counted as foreign by the victim.

``IPI_MAV_PORT_FUZZ_COUNT`` overrides the count (default 100 000);
``IPI_MAV_PORT_FUZZ_FOREIGN_COUNT`` that of the foreign-socket runs (default 50 000).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.integration

COUNT = int(os.environ.get("IPI_MAV_PORT_FUZZ_COUNT", "100000"))
FOREIGN_COUNT = int(os.environ.get("IPI_MAV_PORT_FUZZ_FOREIGN_COUNT", "50000"))
MAX_WALL_S = 240.0  # a bound, not a target: a run this long has a problem worth seeing


def _tool() -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "tools" / "fuzz_ports.py"
    spec = importlib.util.spec_from_file_location("fuzz_ports", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("fuzz_ports", mod)
    spec.loader.exec_module(mod)
    return mod


fuzz_ports = _tool()


def _check(res: object, count: int = COUNT) -> None:
    print(res.line())  # type: ignore[attr-defined]  # the figures, for -s runs
    d = res.as_dict()  # type: ignore[attr-defined]
    assert d["datagrams_sent"] >= count, d["notes"]
    assert d["alive"], f"a process died under fuzz: {d['exit_codes']} {d['notes']}"
    failed = {k: v for k, v in d["checks"].items() if not v}
    assert not failed, f"state or liveness checks failed: {failed}; notes: {d['notes']}"
    assert d["udp_drops"] in (0, None), "the loopback buffer overflowed: pacing is wrong"
    kinds = d["kinds"]
    for kind in ("bit_flip", "random", "crc_valid_known", "crc_valid_unknown", "wrong_target",
                 "bad_signature", "oversize", "empty"):
        assert kinds.get(kind, 0) > 0, kind


@pytest.mark.timeout(600)
def test_simulator_port_survives_fuzz_and_its_sensor_stream_is_unchanged() -> None:
    _check(fuzz_ports.fuzz_lockstep(target="sim", count=COUNT, seed=101, max_wall_s=MAX_WALL_S))


@pytest.mark.timeout(600)
def test_link_emulator_port_survives_fuzz_and_the_relayed_stream_is_unchanged() -> None:
    _check(fuzz_ports.fuzz_lockstep(target="link", count=COUNT, seed=202,
                                    max_wall_s=MAX_WALL_S))


@pytest.mark.timeout(600)
def test_simulator_port_ignores_a_foreign_socket_whatever_it_sends() -> None:
    res = fuzz_ports.fuzz_lockstep(target="sim-foreign", count=FOREIGN_COUNT, seed=404,
                                   max_wall_s=MAX_WALL_S)
    _check(res, FOREIGN_COUNT)
    assert res.checks["foreign_datagrams_counted"] and res.kinds.get("forged", 0) > 0


@pytest.mark.timeout(600)
def test_link_forward_port_relays_nothing_from_a_foreign_socket() -> None:
    res = fuzz_ports.fuzz_lockstep(target="link-forward", count=FOREIGN_COUNT, seed=505,
                                   max_wall_s=MAX_WALL_S)
    _check(res, FOREIGN_COUNT)
    assert res.checks["foreign_datagrams_counted"] and res.kinds.get("forged", 0) > 0


@pytest.mark.timeout(600)
def test_ground_station_port_survives_fuzz_and_vehicle_state_is_unchanged() -> None:
    _check(fuzz_ports.fuzz_autopilot_gcs(count=COUNT, seed=303, max_wall_s=MAX_WALL_S))


def test_tool_refuses_bad_arguments_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert fuzz_ports.main(["--count", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--count" in err[0]
    with pytest.raises(SystemExit):
        fuzz_ports.main(["--target", "nowhere"])
