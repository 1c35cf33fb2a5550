"""Tests of the run record: named signals, unit-suffixed CSV, streaming writer."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.autopilot.runlog import RUNLOG_COLUMNS, CsvLogWriter, LogRecord, RunLog, RunLogRecorder
from ipi_mav.errors import ConfigError

_UNIT_SUFFIXES = ("_s", "_m", "_rad", "_rad_s", "_m_s", "_rpm", "_flag")


def _record(i: int) -> LogRecord:
    vals = {name: float(i) + k / 7.0 for k, name in enumerate(RUNLOG_COLUMNS)}
    vals["setpoint_m"] = math.nan if i == 0 else 20.0
    return LogRecord(**vals)


def test_every_column_carries_a_unit() -> None:
    for name in RUNLOG_COLUMNS:
        assert name.endswith(_UNIT_SUFFIXES), name
    assert RUNLOG_COLUMNS[0] == "time_s"
    # RunLog and LogRecord describe the same signals in the same order.
    assert tuple(f.name for f in dataclasses.fields(RunLog)) == RUNLOG_COLUMNS


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    rec = RunLogRecorder()
    for i in range(50):
        rec.append(_record(i))
    log = rec.to_runlog()
    assert len(log) == 50
    path = tmp_path / "run.csv"
    text = log.to_csv(path)
    assert text.splitlines()[0] == ",".join(RUNLOG_COLUMNS)
    back = RunLog.from_csv(path)
    for name in RUNLOG_COLUMNS:
        np.testing.assert_array_equal(back.signal(name), log.signal(name))
    assert math.isnan(back.setpoint_m[0])
    # Writing the read-back log gives byte-identical text (the determinism tests rely on it).
    assert back.to_csv() == text


def test_stream_writer_matches_to_csv_and_survives_a_cut(tmp_path: Path) -> None:
    path = tmp_path / "stream.csv"
    records = [_record(i) for i in range(20)]
    with CsvLogWriter(path) as writer:
        for r in records:
            writer.write(r)
        writer.flush()
        # Readable by another reader while still open, after a flush.
        assert len(RunLog.from_csv(path)) == 20
    assert path.read_text() == RunLog.from_records(records).to_csv()
    # A line cut short (kill -9 mid-write) is dropped, not an error.
    cut = tmp_path / "cut.csv"
    cut.write_text(path.read_text()[:-10])
    assert len(RunLog.from_csv(cut)) == 19


def test_bad_files_and_names_raise(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ConfigError, match="header"):
        RunLog.from_csv(bad)
    with pytest.raises(ConfigError, match="unknown RunLog signal"):
        RunLog.empty().signal("depth")
    arrays = {n: np.zeros(3) for n in RUNLOG_COLUMNS}
    arrays["depth_m"] = np.zeros(2)
    with pytest.raises(ConfigError, match="same length"):
        RunLog(**arrays)


def _synthetic_log() -> RunLog:
    """A 10 m step at t = 10 s answered by a known second-order response (zeta 0.7, wn 0.1)."""
    t = np.arange(0.0, 200.0, 0.1)
    zeta, wn = 0.7, 0.1
    wd = wn * math.sqrt(1 - zeta**2)
    tau = np.clip(t - 10.0, 0.0, None)
    resp = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau)
                                           + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tau))
    depth = 20.0 + 10.0 * resp
    zeros = np.zeros_like(t)
    arrays = {n: zeros.copy() for n in RUNLOG_COLUMNS}
    arrays.update(time_s=t, depth_m=depth, true_depth_m=depth,
                  setpoint_m=np.where(t >= 10.0, 30.0, 20.0),
                  stern_rad=0.2 * np.exp(-tau / 20.0) * (t >= 10.0))
    return RunLog(**arrays)


def test_run_summary_measures_the_step(tmp_path: Path) -> None:
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments.outputs import run_summary, write_summary_json

    s = run_summary(_synthetic_log(), parse_depth_steps("0:20,10:30"), extra={"x": math.nan})
    assert len(s["steps"]) == 1  # the hold at 20 m is not a step
    # zeta = 0.7: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 4.6 %
    assert s["overshoot_pct"] == pytest.approx(4.6, abs=0.1)
    assert s["peak_stern_deg"] == pytest.approx(math.degrees(0.2))
    assert 0.0 < s["rise_s"] < s["settling_s"] < 190.0
    assert s["x"] is None  # non-finite values become JSON null
    write_summary_json(tmp_path / "s.json", s)
    assert "NaN" not in (tmp_path / "s.json").read_text()


def test_tlog_round_trip_and_truncated_tail(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.tlog import TlogWriter, read_tlog

    codec = MavCodec(system_id=1, component_id=1)
    path = tmp_path / "x.tlog"
    with TlogWriter(path) as w:
        for k in range(5):
            msg = mavlink2.MAVLink_hil_actuator_controls_message(10_000 * k, [0.1] * 16, 129, 1)
            w.write(10_000 * k, codec.encode(msg))
    # 8-byte big-endian microsecond stamp, then the frame (MAVLink 2 magic 0xFD).
    raw = path.read_bytes()
    assert raw[:8] == (0).to_bytes(8, "big") and raw[8] == 0xFD
    got = list(read_tlog(path))
    assert [t for t, _m in got] == [m.time_usec for _t, m in got] == [0, 10_000, 20_000,
                                                                        30_000, 40_000]
    path.write_bytes(raw[:-5])  # killed mid-record
    assert len(list(read_tlog(path))) == 4


def test_tlog_write_frames_is_write_of_each(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from ipi_mav.mavlink.codec import MavCodec
    from ipi_mav.mavlink.tlog import TlogWriter, read_tlog

    codec = MavCodec(system_id=1, component_id=1)
    frames = [codec.encode(mavlink2.MAVLink_heartbeat_message(12, 3, 0, 0, 3, 3)),
              codec.encode(mavlink2.MAVLink_hil_actuator_controls_message(
                  20_000, [0.25] * 16, 129, 1))]
    with TlogWriter(tmp_path / "one.tlog") as one, TlogWriter(tmp_path / "many.tlog") as many:
        for f in frames:
            one.write(20_000, f)
        many.write_frames(20_000, frames)
        many.write_frames(30_000, [])  # nothing to log: no record
        assert one.records == many.records == 2
    assert (tmp_path / "one.tlog").read_bytes() == (tmp_path / "many.tlog").read_bytes()
    got = list(read_tlog(tmp_path / "many.tlog"))
    assert [(t, m.get_type()) for t, m in got] == [(20_000, "HEARTBEAT"),
                                                    (20_000, "HIL_ACTUATOR_CONTROLS")]
