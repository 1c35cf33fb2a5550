"""The command line: help, version, ``python -m ipi_mav``, error mapping."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ipi_mav import __version__
from ipi_mav.cli import main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage: ipi-mav" in capsys.readouterr().err


def test_python_dash_m() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ipi_mav", "--help"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0
    assert "usage: ipi-mav" in proc.stdout


# ----------------------------------------------------------------- --config FILE.json


def test_a_setup_file_is_what_the_options_would_give(tmp_path: Path) -> None:
    """``--config`` gives the same setup as the options it stands for; options beside it
    override what they set (how the runner passes ``RunSpec.sim_args``)."""
    from ipi_mav import configfile
    from ipi_mav.autopilot.setup import AutopilotSetup
    from ipi_mav.cli import build_parser
    from ipi_mav.commands import autopilot, link, sim
    from ipi_mav.link.setup import LinkSetup
    from sim.setup import SimSetup

    cases = [
        (sim, SimSetup, ["sim", "--rate-hz", "50", "--vehicle", "ipdt", "--seed", "3"],
         ["--truth-rate-hz", "5"]),
        (autopilot, AutopilotSetup, ["autopilot", "--sim", "udpout:127.0.0.1:9",
                                     "--depth-steps", "0:20,5:30", "--k", "0.4",
                                     "--disarmed"], ["--zeta", "0.9"]),
        (link, LinkSetup, ["link", "--listen", "udpin:127.0.0.1:0", "--forward",
                           "udpout:127.0.0.1:9", "--mode", "lockstep", "--step-s", "0.1",
                           "--delay-ms", "200"], ["--loss", "0.1"]),
    ]
    parser = build_parser()
    for module, cls, argv, extra in cases:
        plain = module.setup_from_args(parser.parse_args([*argv, *extra]))
        path = tmp_path / f"{argv[0]}.json"
        configfile.write(path, module.setup_from_args(parser.parse_args(argv)))
        args = parser.parse_args([argv[0], "--config", str(path), *extra])
        assert module.setup(args) == plain
        assert isinstance(plain, cls)
