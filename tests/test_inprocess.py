"""The in-process lockstep runner flies the programs' flight byte for byte.

:func:`ipi_mav.experiments.inprocess.run_inprocess` builds the sim, link and autopilot cores from
the
command lines :mod:`ipi_mav.experiments.runner` gives the programs and hands MAVLink datagrams
between them; each test flies the same spec both ways (``run_sitl``: real processes
over UDP loopback on kernel-chosen ports) and compares the files.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.inprocess import run_inprocess
from ipi_mav.experiments.runner import LinkSpec, RunSpec, run_sitl

pytestmark = pytest.mark.integration

_FILES = ("run.csv", "run.tlog", "truth.csv")
_METRICS = ("rise_s", "settling_s", "overshoot_pct", "steady_state_error_m", "iae_m_s",
            "peak_stern_rad", "saturated_fraction", "sim_steps", "sim_rejected_values")


def _both(spec: RunSpec, tmp: Path) -> tuple[dict[str, object], dict[str, object]]:
    procs = run_sitl(spec, tmp / "programs", plot=False)
    inproc = run_inprocess(spec, tmp / "inprocess", plot=False)
    for name in _FILES:
        a, b = (tmp / "programs" / name).read_bytes(), (tmp / "inprocess" / name).read_bytes()
        assert a == b, f"{name} differs ({len(a)} against {len(b)} bytes)"
    for key in _METRICS:
        assert procs.summary.get(key) == inproc.summary.get(key), key
    assert inproc.summary["executor"] == "in-process"
    return procs.summary, inproc.summary


def test_nps_auv_flight_is_the_programs_flight(tmp_path: Path) -> None:
    spec = RunSpec(schedule=parse_depth_steps("0:20,5:23"), duration_s=40.0, seed=7)
    _, inproc = _both(spec, tmp_path)
    assert inproc["sim_steps"] == 40 * 100 + 1  # both flew every exchange to the duration
    # a real flight: the dive toward 23 m has begun and the stern plane moved
    assert inproc["peak_stern_rad"] > 0.05  # type: ignore[operator]


def test_through_a_lossy_jittery_lockstep_link(tmp_path: Path) -> None:
    """The lockstep link core between the two: delay, jitter and 15 % loss each way, the
    link's own answers to lost sensor messages included."""
    spec = RunSpec(schedule=parse_depth_steps("0:20,2:22"), duration_s=30.0, seed=4,
                   link=LinkSpec(delay_s=0.05, jitter_s=0.02, loss=0.15))
    procs, inproc = _both(spec, tmp_path)
    a = json.loads((tmp_path / "programs" / "link.json").read_text())
    b = json.loads((tmp_path / "inprocess" / "link.json").read_text())
    for part in ("up", "down", "lockstep"):
        assert a[part] == b[part], part
    assert b["up"]["dropped_loss"] > 0 and b["lockstep"]["k_steps"] == 10
    assert inproc["link"]["lockstep"] == procs["link"]["lockstep"]  # type: ignore[index]


def test_ipdt_vehicle_at_a_slow_exchange(tmp_path: Path) -> None:
    spec = RunSpec(schedule=parse_depth_steps("0:20,5:25"), duration_s=60.0, vehicle="ipdt",
                   sim_rate_hz=10.0, seed=2)
    _both(spec, tmp_path)


def test_real_time_and_open_ended_specs_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="lockstep runs only"):
        run_inprocess(RunSpec(schedule=parse_depth_steps("0:20"), duration_s=5.0,
                              lockstep=False), tmp_path)
    with pytest.raises(ConfigError, match="schedule and a duration"):
        run_inprocess(RunSpec(schedule=None, duration_s=None), tmp_path)
    with pytest.raises(ConfigError, match="unrecognized arguments: --warp"):
        run_inprocess(RunSpec(schedule=parse_depth_steps("0:20"), duration_s=5.0,
                              sim_args=("--warp", "9")), tmp_path / "bad")
    # nothing is left behind: the output directory of the refused run is empty
    assert [p.name for p in tmp_path.iterdir()] == ["bad"]
    assert not any((tmp_path / "bad").iterdir())
