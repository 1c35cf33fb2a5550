"""A full disk stops logging, never the flight; file-system checks and temp-file rules
(issue 14 items 6 and 7).

ENOSPC is injected through the writers' seam (:class:`ipi_mav.fileio.StreamingFile`'s
open file, wrapped to fail after a number of bytes), in the autopilot's own loop
(:class:`ipi_mav.autopilot.shell.AutopilotProcess`) against an in-process lockstep
simulator: the flight reaches its duration, a warning goes to stderr and a STATUSTEXT
(WARNING) to the ground stations, the CSV keeps the rows written before the disk filled.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
from ipi_mav.autopilot.intent import StatusText
from ipi_mav.autopilot.runlog import CsvLogWriter, RunLog
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.autopilot.shell import AutopilotProcConfig, AutopilotProcess
from ipi_mav.errors import FileSystemError
from ipi_mav.fileio import remove_stale_temps, salvage_temp, temp_path
from ipi_mav.mavlink import hil
from ipi_mav.mavlink.codec import MavCodec
from ipi_mav.mavlink.endpoint import parse_endpoint
from ipi_mav.mavlink.tlog import TlogWriter, read_tlog
from ipi_mav.pathcheck import check_output_dir, check_output_file
from sim.core import SimConfig, SimCore
from sim.sitl_core import SitlConfig, SitlCore
from sim.truth_csv import TruthCsvWriter

_SIM = ("127.0.0.1", 9)


class _FullDisk:
    """A file that takes ``room`` bytes, then fails every write and flush with ENOSPC."""

    def __init__(self, fh: Any, room: int) -> None:
        self.fh, self.room = fh, room

    def write(self, data: Any) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return int(self.fh.write(data))

    def flush(self) -> None:
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


class _SimLink:
    """The autopilot's transport; its far end is an in-process lockstep simulator."""

    local_address = ("127.0.0.1", 8)

    def __init__(self, duration_s: float) -> None:
        self.sitl = SitlCore(SimCore(SimConfig(seed=2)), SitlConfig(duration_s=duration_s))
        self.codec = MavCodec(system_id=hil.SIM_SYSTEM_ID, component_id=hil.SIM_COMPONENT_ID)
        self.inbox: list[bytes] = []
        self.peer = _SIM

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        for msg in self.codec.feed(data):
            self.inbox += [self.codec.encode(m) for m in self.sitl.handle(msg, now_s=0.0)]

    def recv(self, timeout_s: float) -> tuple[bytes, tuple[str, int]] | None:
        return (self.inbox.pop(0), _SIM) if self.inbox else None

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = [(d, _SIM) for d in self.inbox]
        self.inbox = []
        return out

    def close(self) -> None:
        pass


def test_a_full_disk_stops_the_logs_not_the_flight(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import ipi_mav.autopilot.shell as shell

    writers: list[Any] = []

    def full_after(cls: type, room: int) -> Any:
        def make(path: Path) -> Any:
            w = cls(path)
            w._fh = _FullDisk(w._fh, room)  # the seam: the writer's open file
            writers.append(w)
            return w
        return make

    monkeypatch.setattr(shell, "CsvLogWriter", full_after(CsvLogWriter, 5_000))
    monkeypatch.setattr(shell, "TlogWriter", full_after(TlogWriter, 15_000))
    core = AutopilotCore(AutopilotConfig(), schedule=parse_depth_steps("0:20,1:21"))
    texts: list[StatusText] = []
    core.state.commander.subscribe(lambda ev: texts.append(ev) if isinstance(ev, StatusText)
                                   else None)
    cfg = AutopilotProcConfig(sim=parse_endpoint("udpout:127.0.0.1:9"), duration_s=3.0,
                              csv_path=tmp_path / "run.csv", tlog_path=tmp_path / "run.tlog",
                              start_timeout_s=5.0, sim_timeout_s=5.0)
    stats = AutopilotProcess(core, cfg, transport=_SimLink(4.0)).run(
        install_signal_handlers=False)
    # the flight went on to its end
    assert stats.stop_reason == "duration reached" and stats.sensor_messages == 301
    assert all(w.error is not None and w.error.errno == errno.ENOSPC for w in writers)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("warning: logging to" in e and "No space left" in e
                                 for e in err), err
    assert {"run.csv", "run.tlog"} <= {Path(line.split("logging to ")[1].split(" stopped")[0]).name
                                       for line in err}
    assert len(texts) == 2 and all(t.severity == 4 and "Logging stopped" in t.text
                                   for t in texts)
    # what was written before the disk filled is readable
    log = RunLog.from_csv(tmp_path / "run.csv")
    assert 0 < len(log) < 31 and log.time_s[0] == 0.0
    assert 0 < len(list(read_tlog(tmp_path / "run.tlog"))) < 602


def test_a_full_disk_keeps_the_truth_rows_written(tmp_path: Path) -> None:
    from sim.core import TruthState

    target = tmp_path / "truth.csv"
    w = TruthCsvWriter(target)
    w._fh = _FullDisk(w._fh, 2_000)
    core = SimCore(SimConfig(seed=1))
    truth: TruthState = core.truth()
    for _ in range(50):
        w.write(truth, 0.0)
    assert w.error is not None and w.error.errno == errno.ENOSPC
    w.close()
    lines = target.read_text().splitlines()
    assert lines[0].startswith("time_s,") and 1 < len(lines) < 50
    assert not list(tmp_path.glob(".*"))


def test_stale_temps_of_dead_pids_go_live_ones_stay(tmp_path: Path) -> None:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=30)
    dead = tmp_path / f".vehicle.{p.pid}-3.tmp.parm"
    live = temp_path(tmp_path / "vehicle.parm")
    other = tmp_path / ".hidden-but-not-ours"
    for f in (dead, live, other):
        f.write_text("x")
    assert remove_stale_temps(tmp_path) == [dead]
    assert live.exists() and other.exists() and not dead.exists()
    # a child's streamed file salvaged by its parent
    (tmp_path / f".truth.{p.pid}-0.tmp.csv").write_text("time_s\n1.0\n")
    assert salvage_temp(tmp_path / "truth.csv", p.pid) == tmp_path / "truth.csv"
    assert (tmp_path / "truth.csv").read_text() == "time_s\n1.0\n"
    assert salvage_temp(tmp_path / "truth.csv", p.pid) is None


def test_paths_under_a_file_or_read_only_are_refused_for_root_too(tmp_path: Path) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    for check, path in ((check_output_dir, f / "out"), (check_output_file, f / "x.csv"),
                        (check_output_dir, f)):
        with pytest.raises(FileSystemError, match="afile"):
            check(path, "--out")
    if os.geteuid() == 0:
        ro = Path("/sys")  # root ignores modes; /sys refuses new files to root too
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
    with pytest.raises(FileSystemError, match="cannot write"):
        check_output_dir(ro / "new" / "deeper", "--out")
    with pytest.raises(FileSystemError, match="cannot write"):
        check_output_file(ro / "x.json", "--out")
    assert not (tmp_path / "out").exists()
    assert check_output_dir(tmp_path / "new" / "deeper", "--out") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not created
