"""Malformed command lines of every subcommand (issue 14 items 7 and 8): one line, the right
exit code, no traceback, nothing written.

Each case runs ``ipi_mav.cli.main`` in-process (argument and path validation happens
before any process starts, socket is bound or long work begins: an escaping exception --
a traceback -- fails the test) in an empty working directory holding ``afile`` (a regular
file), ``bad.parm`` (not UTF-8) and, for the file-system cases, ``{ro}``: a directory this
process cannot write (``chmod 555`` as a normal user; as root, who ignores modes, ``/sys``,
read-only to root too). Each asserts the exact exit code (2: bad usage or bad content,
3: a file-system or link error), exactly one stderr line ``ipi-mav CMD: error: ...``
naming the problem, nothing on stdout, and no file or directory created.
A few cases also run as real processes (what the user sees).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ipi_mav.cli import main
from ipi_mav.mavlink.transport import UdpTransport

_BUSY = "{busy}"  # a port this module holds bound
_RO = "{ro}"  # a directory this process cannot write
_SIM_OK = ["--port", "0", "--connect-timeout-s", "1"]  # a port the kernel picks
_AP_OK = ["--sim", "udpout:127.0.0.1:5", "--start-timeout-s", "1"]
_LINK_OK = ["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:5"]
_RUN_OK = ["--depth-steps", "0:20", "--duration-s", "5", "--out", "o"]
_TUNE_OK = ["--kp", "0.5", "--dead-time", "10", "--zeta", "0.7", "--wn", "0.03"]

# (subcommand, arguments, exit code, a word the line must contain)
CASES: list[tuple[str, list[str], int, str]] = [
    # ---------------------------------------------------------------- every command
    *[(c, ["--no-such-option"], 2, "arguments")
      for c in ("sim", "autopilot", "link", "run", "demo", "up", "sweep", "identify", "tune",
                "paper", "bench")],
    # ---------------------------------------------------------------- sim
    ("sim", ["--port", "70000"], 2, "port"),
    ("sim", ["--port", "x"], 2, "port"),
    ("sim", ["--port", _BUSY], 3, "--port"),
    ("sim", [*_SIM_OK, "--rate-hz", "0"], 2, "rate_hz"),
    ("sim", [*_SIM_OK, "--rate-hz", "nan"], 2, "rate_hz"),
    ("sim", [*_SIM_OK, "--speedup", "0", "--realtime"], 2, "speedup"),
    ("sim", [*_SIM_OK, "--host", "999.1.1.1"], 2, "999.1.1.1"),
    ("sim", [*_SIM_OK, "--host", "1.2.3"], 2, "1.2.3"),
    ("sim", [*_SIM_OK, "--vehicle", "boat"], 2, "vehicle"),
    ("sim", [*_SIM_OK, "--on-timeout", "explode"], 2, "on-timeout"),
    ("sim", [*_SIM_OK, "--seed", "x"], 2, "seed"),
    ("sim", [*_SIM_OK, "--seed", "-1"], 2, "seed"),
    ("sim", [*_SIM_OK, "--speed", "0"], 2, "0"),
    ("sim", [*_SIM_OK, "--realtime-spin-us", "99999"], 2, "range"),
    ("sim", [*_SIM_OK, "--truth-csv", "afile/t.csv"], 3, "afile"),
    ("sim", [*_SIM_OK, "--ready-file", "afile/r.json"], 3, "afile"),
    ("sim", [*_SIM_OK, "--summary-json", "afile/s.json"], 3, "afile"),
    ("sim", [*_SIM_OK, "--truth-csv", "nodir/t.csv"], 3, "nodir"),
    ("sim", [*_SIM_OK, "--ready-file", "."], 3, "directory"),
    ("sim", [*_SIM_OK, "--summary-json", f"{_RO}/s.json"], 3, "cannot write"),
    ("sim", [*_SIM_OK, "--truth-csv", f"{_RO}/t.csv"], 3, "cannot write"),
    ("sim", ["--config", "missing-sim.json"], 2, "missing-sim.json"),
    ("sim", ["--config", "afile"], 2, "afile"),
    # ---------------------------------------------------------------- autopilot
    ("autopilot", ["--sim", "bogus:xx"], 2, "bogus"),
    ("autopilot", ["--sim", "udpout:127.0.0.1:99999"], 2, "port"),
    ("autopilot", ["--sim", "udpin:127.0.0.1:5"], 2, "udpout"),
    ("autopilot", [*_AP_OK, "--zeta", "-1"], 2, "zeta"),
    ("autopilot", [*_AP_OK, "--zeta", "nan"], 2, "zeta"),
    ("autopilot", [*_AP_OK, "--wn", "0"], 2, "wn"),
    ("autopilot", [*_AP_OK, "--kp", "0"], 2, "kp"),
    ("autopilot", [*_AP_OK, "--dead-time", "-1"], 2, "dead"),
    ("autopilot", [*_AP_OK, "--rate-hz", "0"], 2, "rate"),
    ("autopilot", [*_AP_OK, "--mode", "MOTOR_DETECT"], 2, "MOTOR_DETECT"),
    ("autopilot", [*_AP_OK, "--mode", "20"], 2, "MOTOR_DETECT"),
    ("autopilot", [*_AP_OK, "--mode", "LAND"], 2, "LAND"),
    ("autopilot", [*_AP_OK, "--mode", "99"], 2, "99"),
    ("autopilot", [*_AP_OK, "--params", "bad.parm"], 2, "UTF-8"),
    ("autopilot", [*_AP_OK, "--params", "afile/v.parm"], 3, "afile"),
    ("autopilot", [*_AP_OK, "--params", f"{_RO}/v.parm"], 3, "cannot write"),
    ("autopilot", [*_AP_OK, "--csv", "afile/run.csv"], 3, "afile"),
    ("autopilot", [*_AP_OK, "--csv", "nodir/run.csv"], 3, "nodir"),
    ("autopilot", [*_AP_OK, "--csv", f"{_RO}/run.csv"], 3, "cannot write"),
    ("autopilot", [*_AP_OK, "--tlog", "nodir/run.tlog"], 3, "nodir"),
    ("autopilot", [*_AP_OK, "--stats-json", "."], 3, "directory"),
    ("autopilot", [*_AP_OK, "--ready-file", "afile/r.json"], 3, "afile"),
    ("autopilot", [*_AP_OK, "--depth-steps", "banana"], 2, "banana"),
    ("autopilot", [*_AP_OK, "--depth-steps", "0:nan"], 2, "nan"),
    ("autopilot", [*_AP_OK, "--duration-s", "-1"], 2, "duration"),
    ("autopilot", [*_AP_OK, "--gcs", "bogus:xx"], 2, "bogus"),
    ("autopilot", [*_AP_OK, "--gcs", f"udpin:127.0.0.1:{_BUSY}"], 3, "--gcs"),
    ("autopilot", ["--config", "missing-ap.json"], 2, "missing-ap.json"),
    # ---------------------------------------------------------------- link
    ("link", ["--forward", "udpout:127.0.0.1:5"], 2, "--listen"),
    ("link", ["--listen", "udpin:127.0.0.1:0"], 2, "--forward"),
    ("link", [*_LINK_OK, "--loss", "1.5"], 2, "loss"),
    ("link", [*_LINK_OK, "--loss", "-0.1"], 2, "loss"),
    ("link", [*_LINK_OK, "--delay-ms", "-1"], 2, "delay"),
    ("link", [*_LINK_OK, "--delay-ms", "x"], 2, "delay"),
    ("link", [*_LINK_OK, "--mode", "lockstep"], 2, "step-s"),
    ("link", [*_LINK_OK, "--spin-us", "99999"], 2, "spin"),
    ("link", [*_LINK_OK, "--duration-s", "0"], 2, "duration"),
    ("link", [*_LINK_OK, "--stats-json", "afile/s.json"], 3, "afile"),
    ("link", [*_LINK_OK, "--ready-file", "nodir/r.json"], 3, "nodir"),
    ("link", [*_LINK_OK, "--stats-json", f"{_RO}/s.json"], 3, "cannot write"),
    ("link", ["--listen", "tcp:127.0.0.1:5", "--forward", "udpout:127.0.0.1:5"], 2, "tcp"),
    ("link", ["--listen", f"udpin:127.0.0.1:{_BUSY}", "--forward", "udpout:127.0.0.1:5"],
     3, "--listen"),
    ("link", ["--config", "missing-link.json"], 2, "missing-link.json"),
    # ---------------------------------------------------------------- run
    ("run", ["--depth-steps", "0:20"], 2, "--out"),
    ("run", ["--out", "o"], 2, "--depth-steps"),
    ("run", ["--depth-steps", "banana", "--out", "o"], 2, "depth"),
    ("run", ["--depth-steps", "0:20,10:nan", "--out", "o"], 2, "nan"),
    ("run", [*_RUN_OK, "--duration-s", "-1"], 2, "duration"),
    ("run", [*_RUN_OK, "--duration-s", "0"], 2, "duration"),
    ("run", [*_RUN_OK, "--seed", "-1"], 2, "seed"),
    ("run", [*_RUN_OK, "--seed", "x"], 2, "seed"),
    ("run", [*_RUN_OK, "--speed", "0"], 2, "0"),
    ("run", [*_RUN_OK, "--speed", "9"], 2, "9"),
    ("run", [*_RUN_OK, "--speedup", "2"], 2, "--realtime"),
    ("run", [*_RUN_OK, "--speedup", "0", "--realtime"], 2, "speedup"),
    ("run", [*_RUN_OK, "--vehicle", "boat"], 2, "vehicle"),
    ("run", [*_RUN_OK, "--cpu", "banana"], 2, "cpu"),
    ("run", [*_RUN_OK, "--cpu", "999"], 2, "cpu"),
    ("run", [*_RUN_OK, "--sim-rate-hz", "0"], 2, "sim_rate_hz"),
    ("run", [*_RUN_OK, "--initial-depth", "-5"], 2, "initial_depth"),
    ("run", [*_RUN_OK, "--link-loss", "1.5"], 2, "loss"),
    ("run", [*_RUN_OK, "--link-delay-ms", "-1"], 2, "delay"),
    ("run", [*_RUN_OK, "--zeta", "0"], 2, "zeta"),
    ("run", [*_RUN_OK, "--wn", "nan"], 2, "wn"),
    ("run", [*_RUN_OK, "--kp", "1e-45"], 2, "tuning"),
    ("run", [*_RUN_OK, "--model-backend", "fortran"], 2, "model-backend"),
    ("run", [*_RUN_OK, "--out", "afile"], 3, "not a directory"),
    ("run", [*_RUN_OK, "--out", "afile/sub"], 3, "afile"),
    ("run", [*_RUN_OK, "--out", f"{_RO}/sub"], 3, "cannot write"),
    # ---------------------------------------------------------------- demo
    ("demo", ["--out", "afile"], 3, "not a directory"),
    ("demo", ["--out", "afile/sub"], 3, "afile"),
    ("demo", ["--out", f"{_RO}/demo"], 3, "cannot write"),
    ("demo", ["--out", "d", "--seed", "-1"], 2, "seed"),
    ("demo", ["--out", "d", "--seed", "x"], 2, "seed"),
    # ---------------------------------------------------------------- up
    ("up", ["--gcs", "bogus:xx"], 2, "bogus"),
    ("up", ["--gcs", f"udpin:127.0.0.1:{_BUSY}", "--out", "up"], 3, "in use"),
    ("up", ["--out", "afile"], 3, "not a directory"),
    ("up", ["--out", "afile/sub"], 3, "afile"),
    ("up", ["--out", f"{_RO}/up"], 3, "cannot write"),
    ("up", ["--params", "bad.parm", "--out", "up"], 2, "UTF-8"),
    ("up", ["--params", "afile/v.parm", "--out", "up"], 3, "afile"),
    ("up", ["--speedup", "0", "--out", "up"], 2, "speedup"),
    ("up", ["--speedup", "nan", "--out", "up"], 2, "speedup"),
    ("up", ["--seed", "-1", "--out", "up"], 2, "seed"),
    ("up", ["--speed", "0", "--out", "up"], 2, "0"),
    ("up", ["--vehicle", "boat", "--out", "up"], 2, "vehicle"),
    ("up", ["--depth-steps", "banana", "--out", "up"], 2, "banana"),
    ("up", ["--initial-depth", "-1", "--out", "up"], 2, "initial_depth"),
    ("up", ["--zeta", "-1", "--out", "up"], 2, "zeta"),
    # ---------------------------------------------------------------- sweep
    ("sweep", [], 2, "--out"),
    ("sweep", ["--set", "vehicle=ipdt"], 2, "--out"),
    ("sweep", ["--out", "sw", "--grid", "missing-grid.json"], 2, "missing-grid.json"),
    ("sweep", ["--out", "sw", "--set", "nonsense_axis=1,2"], 2, "nonsense_axis"),
    ("sweep", ["--out", "sw", "--set", "vehicle=boat"], 2, "boat"),
    ("sweep", ["--out", "sw"], 2, "grid"),
    ("sweep", ["--out", "afile", "--set", "vehicle=ipdt"], 3, "not a directory"),
    ("sweep", ["--out", "afile/sub", "--set", "vehicle=ipdt"], 3, "afile"),
    ("sweep", ["--out", f"{_RO}/sw", "--set", "vehicle=ipdt"], 3, "cannot write"),
    # ---------------------------------------------------------------- identify
    ("identify", ["--step-deg", "90"], 2, "step"),
    ("identify", ["--duration", "-5"], 2, "duration"),
    ("identify", ["--speed", "-1"], 2, "speed"),
    ("identify", ["--speed", "x"], 2, "speed"),
    ("identify", ["--plot", "afile/p.png"], 3, "afile"),
    ("identify", ["--plot", "nodir/p.png"], 3, "nodir"),
    ("identify", ["--plot", "."], 3, "directory"),
    ("identify", ["--plot", f"{_RO}/p.png"], 3, "cannot write"),
    # ---------------------------------------------------------------- tune
    ("tune", ["--kp", "0", "--dead-time", "10", "--zeta", "0.7", "--wn", "0.03"], 2, "kp"),
    ("tune", ["--kp", "0.5", "--dead-time", "10", "--zeta", "0.7"], 2, "k"),
    ("tune", ["--kp", "x", "--dead-time", "10", "--zeta", "0.7", "--wn", "0.03"], 2, "kp"),
    ("tune", [*_TUNE_OK[:-1], "nan"], 2, "wn"),
    ("tune", ["--kp", "1e-45", *_TUNE_OK[2:]], 2, "tuning"),
    # ---------------------------------------------------------------- paper
    ("paper", [], 2, "--out"),
    ("paper", ["--out", "afile"], 3, "not a directory"),
    ("paper", ["--out", "file.txt/sub"], 3, "file.txt"),
    ("paper", ["--out", f"{_RO}/paper"], 3, "cannot write"),
    # ---------------------------------------------------------------- bench
    ("bench", ["--trials", "0"], 2, "trials"),
    ("bench", ["--trials", "x"], 2, "trials"),
    ("bench", ["--out", "nodir/bench.json", "--quick"], 3, "nodir"),
    ("bench", ["--out", "afile/bench.json", "--quick"], 3, "afile"),
    ("bench", ["--markdown", "nodir/bench.md", "--quick"], 3, "nodir"),
    ("bench", ["--out", ".", "--quick"], 3, "directory"),
    ("bench", ["--out", f"{_RO}/bench.json", "--quick"], 3, "cannot write"),
]


@pytest.fixture(scope="module")
def busy_port() -> Iterator[int]:
    t = UdpTransport(port=0)  # loopback, a free port, held for the module
    try:
        yield t.port
    finally:
        t.close()


def _read_only_dir(tmp_path: Path) -> Path:
    if os.geteuid() == 0:  # root ignores modes; /sys refuses new files to root too
        probe = Path("/sys")
        if not probe.is_dir():
            pytest.skip("running as root without /sys: no read-only directory to test with")
        return probe
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def _files(root: Path) -> set[Path]:
    return set(root.rglob("*"))


def test_at_least_a_hundred_cases_over_every_subcommand() -> None:
    from ipi_mav.cli import COMMAND_MODULES

    assert len(CASES) >= 100
    assert {c for c, *_ in CASES} == {m.rsplit(".", 1)[1] for m in COMMAND_MODULES}


@pytest.mark.parametrize(("cmd", "argv", "code", "word"), CASES,
                         ids=[f"{c}-{i}" for i, (c, *_r) in enumerate(CASES)])
def test_malformed_one_line_exit_code_nothing_written(
        cmd: str, argv: list[str], code: int, word: str, busy_port: int, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    (work / "afile").write_text("a file, not a directory\n")
    (work / "file.txt").write_text("a file, not a directory\n")
    (work / "bad.parm").write_bytes(b"\xff\xfeIPI_KP 0.5\n")
    ro = _read_only_dir(tmp_path) if any(_RO in a for a in argv) else None
    before = _files(work)
    ro_before = set(os.listdir(ro)) if ro is not None else set()
    args = [a.replace(_BUSY, str(busy_port)).replace(_RO, str(ro)) for a in argv]
    try:
        got = main([cmd, *args])
    except SystemExit as exc:  # argparse's usage errors
        got = int(exc.code) if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"ipi-mav {cmd}: error:"), lines[0]
    assert word.lower() in lines[0].lower(), lines[0]
    assert got == code, lines[0]
    assert out == ""
    assert _files(work) == before, sorted(_files(work) - before)
    if ro is not None:
        assert set(os.listdir(ro)) == ro_before


@pytest.mark.parametrize(("argv", "code"), [
    (["run", "--depth-steps", "0:20", "--out", "afile"], 3),
    (["up", "--out", "afile"], 3),
    (["run", "--depth-steps", "0:20", "--out", "o", "--seed", "-1"], 2),
    (["autopilot", "--sim", "udpout:127.0.0.1:5", "--params", "bad.parm"], 2),
])
def test_as_a_process_one_line_and_no_directory(argv: list[str], code: int,
                                                tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x\n")
    (tmp_path / "bad.parm").write_bytes(b"\xff\n")
    before = _files(tmp_path)
    p = subprocess.run([sys.executable, "-m", "ipi_mav", *argv], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == code, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert p.stdout == "" and _files(tmp_path) == before
