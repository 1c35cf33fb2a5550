"""Every subcommand refuses bad input with one clear line, a non-zero exit and no output left.

Issue 7 ("bad input never crashes anything"): ranges, malformed endpoints,
ports in use, unreadable or missing files, unwritable outputs. Each case runs
``ipi_mav.cli.main`` in-process (an escaping exception -- a traceback -- fails
the test) in an empty working directory, and checks: exit code != 0, stderr is
exactly one line starting ``ipi-mav CMD: error:`` and naming the problem,
nothing on stdout, and no file created anywhere under the working directory.
Two cases also run as real processes to show the one line is all the user sees.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ipi_mav.cli import main
from ipi_mav.mavlink.transport import UdpTransport

_BUSY = "{busy}"  # replaced by a port this test holds bound


@pytest.fixture(scope="module")
def busy_port() -> Iterator[int]:
    t = UdpTransport(port=0)  # loopback, a free port, held for the module
    try:
        yield t.port
    finally:
        t.close()


# (subcommand, arguments, a word the one line must contain)
CASES: list[tuple[str, list[str], str]] = [
    ("sim", ["--port", "70000"], "port"),
    ("sim", ["--port", _BUSY], "in use"),
    ("sim", ["--rate-hz", "0"], "rate_hz"),
    ("sim", ["--speedup", "nan", "--realtime"], "speedup"),
    ("autopilot", ["--sim", "udpout:127.0.0.1:99999"], "port"),
    ("autopilot", ["--sim", "udpin:127.0.0.1:5"], "udpout"),
    ("autopilot", ["--sim", "udpout:127.0.0.1:5", "--zeta", "-1"], "zeta"),
    ("autopilot", ["--sim", "udpout:127.0.0.1:5", "--gcs", f"udpin:127.0.0.1:{_BUSY}"],
     "in use"),
    ("autopilot", ["--sim", "udpout:127.0.0.1:5", "--csv", "nodir/run.csv"], "nodir"),
    ("run", ["--depth-steps", "0:20", "--out", "o", "--duration-s", "-1"], "duration"),
    ("run", ["--depth-steps", "banana", "--out", "o"], "depth"),
    ("run", ["--depth-steps", "0:20"], "--out"),
    ("link", ["--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:5",
              "--loss", "1.5"], "loss"),
    ("link", ["--listen", f"udpin:127.0.0.1:{_BUSY}", "--forward", "udpout:127.0.0.1:5"],
     "in use"),
    ("link", ["--listen", "tcp:127.0.0.1:5", "--forward", "udpout:127.0.0.1:5"], "tcp"),
    ("link", ["--forward", "udpout:127.0.0.1:5"], "--listen"),
    ("link", ["--config", "missing-link.json"], "missing-link.json"),
    ("sim", ["--config", "missing-sim.json"], "missing-sim.json"),
    ("autopilot", ["--config", "missing-ap.json"], "missing-ap.json"),
    ("sweep", ["--out", "sw", "--grid", "missing-grid.json"], "missing-grid.json"),
    ("sweep", ["--out", "sw", "--set", "nonsense_axis=1,2"], "nonsense_axis"),
    ("identify", ["--step-deg", "90"], "step"),
    ("identify", ["--duration", "-5"], "duration"),
    ("identify", ["--speed", "-1"], "speed"),
    ("tune", ["--kp", "0", "--dead-time", "10", "--zeta", "0.7", "--wn", "0.03"], "kp"),
    ("tune", ["--kp", "0.5", "--dead-time", "10", "--zeta", "0.7"], "k"),
    ("paper", ["--out", "file.txt/sub"], "file.txt"),
    ("up", ["--gcs", "bogus:xx"], "bogus"),
    ("up", ["--gcs", f"udpin:127.0.0.1:{_BUSY}", "--out", "up"], "in use"),
    ("bench", ["--trials", "0"], "trials"),
    ("bench", ["--out", "nodir/bench.json", "--quick"], "nodir"),
]


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


@pytest.mark.parametrize(("cmd", "argv", "word"), CASES,
                         ids=[f"{c}-{i}" for i, (c, _a, _w) in enumerate(CASES)])
def test_bad_input_one_line_nonzero_nothing_written(
        cmd: str, argv: list[str], word: str, busy_port: int, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("a file, not a directory\n")
    before = _files(tmp_path)
    args = [a.replace(_BUSY, str(busy_port)) for a in argv]
    try:
        code = main([cmd, *args])
    except SystemExit as exc:  # argparse's usage errors
        code = int(exc.code) if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code != 0
    assert len(lines) == 1, err
    assert lines[0].startswith(f"ipi-mav {cmd}: error:"), lines[0]
    assert word.lower() in lines[0].lower(), lines[0]
    assert "Traceback" not in err
    assert out == ""
    assert _files(tmp_path) == before, sorted(_files(tmp_path) - before)


@pytest.mark.parametrize("argv", [["sim", "--port", "-3"],
                                  ["tune", "--kp", "x", "--dead-time", "1", "--zeta", "1"]])
def test_as_a_process_the_user_sees_one_line(argv: list[str], tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "ipi_mav", *argv], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert p.stdout == "" and list(tmp_path.iterdir()) == []
