"""The child processes of a SITL run: the simulator, the autopilot and the link emulator.

:class:`SitlProcesses` starts them on loopback (every port chosen by the kernel: port 0
and ready files), each with its setup as a JSON file (``ipi-mav sim --config
work/sim.config.json``, ...: :func:`ipi_mav.experiments.specs.flight_configs`'s setups,
:mod:`ipi_mav.configfile`) and ``RunSpec.sim_args`` / ``autopilot_args`` beside it,
waits for them with timeouts and stops them **by PID** (SIGTERM, then SIGKILL after a
grace period). The autopilot and the link are *pre-started* together with the
simulator (see :class:`_Child`); see :mod:`ipi_mav.experiments.runner` for the timing.

Every child ends with its parent: it gets :data:`ipi_mav.lifeline.PARENT_ENV` and asks
the kernel for SIGTERM when this process dies (:func:`ipi_mav.lifeline.die_with_parent`),
so a ``kill -9`` of ``ipi-mav run`` or ``up`` leaves no simulator flying. A child that
fails is named in :attr:`SitlProcesses.failed` (:meth:`_Child.failure_info`: its name,
PID, exit code or signal, last line of stderr).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ipi_mav import configfile
from ipi_mav.affinity import pin
from ipi_mav.errors import LinkTimeout, SimulationError
from ipi_mav.experiments.specs import (
    RunSpec,
    autopilot_setup,
    flight_configs,
    link_setup,
    program_command,
    sim_setup,
)
from ipi_mav.lifeline import child_env

__all__ = ["SitlProcesses", "autopilot_command", "link_command", "load_json", "sim_command",
           "tail"]

#: How often the runner looks at a child's ready file / exit [s]: a short sweep point
#: waits for three of them, so 20 ms polls cost ~2 % of its wall time; 5 ms costs nothing.
_POLL_S = 0.005


def sim_command(spec: RunSpec, *, work: Path, duration_s: float | None) -> list[str]:
    """Write the simulator's setup to ``work/sim.config.json``; its command line."""
    path = work / "sim.config.json"
    configfile.write(path, sim_setup(spec, work=work, duration_s=duration_s))
    return [*program_command(), "sim", "--config", str(path), *spec.sim_args]


def autopilot_command(spec: RunSpec, *, sim_port: int, work: Path,
                      duration_s: float | None) -> list[str]:
    """Write the autopilot's setup to ``work/autopilot.config.json``; its command line."""
    path = work / "autopilot.config.json"
    configfile.write(path, autopilot_setup(spec, sim_port=sim_port, work=work,
                                           duration_s=duration_s))
    return [*program_command(), "autopilot", "--config", str(path), *spec.autopilot_args]


def link_command(spec: RunSpec, *, forward_port: int, work: Path) -> list[str]:
    """Write the link emulator's setup to ``work/link.config.json``; its command line."""
    path = work / "link.config.json"
    configfile.write(path, link_setup(spec, forward_port=forward_port, work=work))
    return [*program_command(), "link", "--config", str(path)]


def load_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` ({} if missing, unreadable or not an object)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _read_ready(path: Path) -> dict[str, Any] | None:
    try:
        text = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    if not text:
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return {"port": int(text.split()[0])} if text.split()[0].isdigit() else None
    if isinstance(data, int):
        return {"port": data}
    return data if isinstance(data, dict) else None


def _port_of(ready: dict[str, Any], key: str, who: str) -> int:
    port = ready.get(key)
    if not isinstance(port, int) or not 0 < port < 65536:
        raise SimulationError(f"the {who}'s ready file has no valid {key}: {ready!r}")
    return port


def tail(path: Path, n: int = 8) -> str:
    """The last ``n`` lines of a log file, joined by `` | `` ("" if missing)."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except FileNotFoundError:
        return ""
    return " | ".join(lines[-n:])


#: Bound on how long a pre-started child waits for its command line [s].
_PRESTART_TIMEOUT_S = 300.0

#: A pre-started child (see :class:`_Child`): imports the modules named on its command
#: line while the runner waits for the peer whose port it needs, then reads its ``ipi-mav``
#: arguments (one JSON line) on stdin and runs them. No line (the runner is gone: EOF) or
#: none within the bound: exit 3.
_PRESTART = f"""\
import importlib, json, select, sys
from ipi_mav.lifeline import die_with_parent
die_with_parent()
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except Exception:
        pass
ready, _, _ = select.select([sys.stdin], [], [], {_PRESTART_TIMEOUT_S!r})
line = sys.stdin.readline() if ready else ""
if not line:
    sys.exit(3)
argv = json.loads(line)
sys.argv = ["ipi-mav", *argv]
from ipi_mav.cli import main
sys.exit(main(argv))
"""

#: What each kind of pre-started child imports before it knows its command line.
_PRESTART_MODULES: dict[str, tuple[str, ...]] = {
    "autopilot": ("ipi_mav.cli", "ipi_mav.autopilot.core", "ipi_mav.autopilot.shell",
                  "ipi_mav.autopilot.setup", "ipi_mav.configfile", "ipi_mav.gcs.port"),
    "link": ("ipi_mav.cli", "ipi_mav.link.shell", "ipi_mav.link.setup", "ipi_mav.configfile"),
}


class _Child:
    """One child process with its stdout/stderr files, stopped by PID.

    With ``argv=None`` the child is *pre-started*: a Python interpreter that imports
    the heavy modules of ``ipi-mav NAME`` at once and waits for :meth:`launch` to
    give it its command line. The runner pre-starts the autopilot (and the link)
    together with the simulator, so their start-up overlaps with the simulator's
    instead of following it; the process, its PID and its outputs are the same.
    """

    def __init__(self, name: str, argv: Sequence[str] | None, work: Path, *,
                 cpu: int | None = None) -> None:
        self.name = name
        self.argv = list(argv) if argv is not None else []
        self.stdout_path = work / f"{name}.out"
        self.stderr_path = work / f"{name}.err"
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            if argv is None:
                cmd = [sys.executable, "-c", _PRESTART, *_PRESTART_MODULES.get(name, ())]
                self.proc = subprocess.Popen(cmd, stdout=out, stderr=err,
                                             stdin=subprocess.PIPE, env=child_env())
            else:
                self.proc = subprocess.Popen(self.argv, stdout=out, stderr=err,
                                             stdin=subprocess.DEVNULL, env=child_env())
        pin(self.proc.pid, cpu)  # during its imports, long before its first exchange

    def launch(self, argv: Sequence[str]) -> None:
        """Give a pre-started child its command line (``[python, -m, ipi_mav, ...]``)."""
        cli = program_command()
        if list(argv[:len(cli)]) != cli or self.proc.stdin is None:
            raise SimulationError(f"{self.name}: cannot launch {list(argv)!r}")
        self.argv = list(argv)
        try:
            self.proc.stdin.write((json.dumps(list(argv[len(cli):])) + "\n").encode())
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):  # it died during its imports: poll() tells
            pass

    @property
    def pid(self) -> int:
        return int(self.proc.pid)

    def poll(self) -> int | None:
        return self.proc.poll()

    def failure(self) -> str:
        return (f"{self.name} (pid {self.pid}) {self._how_it_ended()}: "
                f"{tail(self.stderr_path) or 'no error output'}")

    def _how_it_ended(self) -> str:
        code = self.proc.returncode
        if code is not None and code < 0:
            with contextlib.suppress(ValueError):
                return f"was killed by {signal.Signals(-code).name}"
        return f"exited with code {code}"

    def failure_info(self) -> dict[str, Any]:
        """What ``summary.json`` says about a child that failed: ``child``, ``pid``,
        ``exit_code`` (negative: the signal that killed it), ``signal``, ``ended`` (in
        words) and ``stderr_last_line``."""
        code = self.proc.returncode
        sig = None
        if code is not None and code < 0:
            with contextlib.suppress(ValueError):
                sig = signal.Signals(-code).name
        return {"child": self.name, "pid": self.pid, "exit_code": code, "signal": sig,
                "ended": self._how_it_ended(), "stderr_last_line": tail(self.stderr_path, 1)}

    def stop(self, *, grace_s: float = 5.0, sig: int = signal.SIGTERM) -> int | None:
        """Signal our child by its PID, wait up to ``grace_s``, then SIGKILL it."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()  # a pre-started child never launched: EOF ends it
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=grace_s)
        return self.proc.returncode


class SitlProcesses:
    """A running simulator + autopilot pair on loopback (use :meth:`start`, then :meth:`stop`).

    Attributes
    ----------
    sim_port : int
        The simulator's UDP port on 127.0.0.1.
    work_dir : Path
        Where the children's logs and outputs go.
    """

    def __init__(self, spec: RunSpec, work_dir: Path, *, duration_s: float | None,
                 ready_timeout_s: float = 30.0) -> None:
        self.spec = spec
        self.work_dir = work_dir
        self.duration_s = duration_s
        self.ready_timeout_s = ready_timeout_s
        self.sim: _Child | None = None
        self.autopilot: _Child | None = None
        self.link: _Child | None = None
        self.sim_port = 0
        self.link_port = 0
        self.cpu: int | None = None
        self.placement: dict[str, Any] = {}  # where the children run (RunSpec.placement)
        self.sim_ready: dict[str, Any] = {}
        self.autopilot_ready: dict[str, Any] = {}
        self.link_ready: dict[str, Any] = {}
        #: The child whose failure ended the run (None while none has failed).
        self.failed: _Child | None = None

    @property
    def link_stats_path(self) -> Path:
        """Where the link emulator writes its statistics when it stops (``link.json``)."""
        return self.work_dir / "link.json"

    def start(self) -> SitlProcesses:
        """Start the simulator, wait for its port, (the link emulator, wait for its port,)
        start the autopilot, wait for it.

        Raises
        ------
        LinkTimeout
            A process did not become ready within ``ready_timeout_s``.
        SimulationError
            A process exited during start-up (its error output is in the message).
        """
        work = self.work_dir
        flight_configs(self.spec, work=work)  # valid setups before anything is created
        work.mkdir(parents=True, exist_ok=True)
        self.placement = self.spec.placement()
        self.cpu = self.placement["sim_cpu"]
        try:
            self.sim = _Child("sim", sim_command(self.spec, work=work,
                                                 duration_s=self.duration_s), work, cpu=self.cpu)
            # the others start importing now; they get their command lines (the port of
            # their peer) as soon as that peer is ready
            self.autopilot = _Child("autopilot", None, work, cpu=self.placement["autopilot_cpu"])
            if self.spec.link is not None:
                self.link = _Child("link", None, work, cpu=self.cpu)
            self.sim_ready = self._wait_ready(self.sim, work / "sim.ready")
            self.sim_port = _port_of(self.sim_ready, "port", "simulator")
            target = self.sim_port
            if self.link is not None:
                self.link.launch(link_command(self.spec, forward_port=self.sim_port, work=work))
                self.link_ready = self._wait_ready(self.link, work / "link.ready")
                self.link_port = target = _port_of(self.link_ready, "listen_port",
                                                   "link emulator")
            self.autopilot.launch(autopilot_command(
                self.spec, sim_port=target, work=work, duration_s=self.duration_s))
            self.autopilot_ready = self._wait_ready(self.autopilot, work / "autopilot.ready")
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self, child: _Child, path: Path) -> dict[str, Any]:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            info = _read_ready(path)
            if info is not None:
                return info
            if child.poll() is not None:
                self.failed = child
                raise SimulationError(f"start-up failed: {child.failure()}")
            time.sleep(_POLL_S)
        raise LinkTimeout(f"{child.name} (pid {child.pid}) was not ready within "
                          f"{self.ready_timeout_s:g} s; its stderr: {tail(child.stderr_path)}")

    def wait_autopilot(self, timeout_s: float) -> int:
        """Wait for the autopilot to finish its duration; fail early if the simulator dies.

        Raises
        ------
        LinkTimeout
            Not finished within ``timeout_s`` wall seconds.
        SimulationError
            Either process failed.
        """
        assert self.autopilot is not None and self.sim is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            code = self.autopilot.poll()
            if code is not None:
                if code != 0:
                    self.failed = self.autopilot
                    raise SimulationError(f"the run failed: {self.autopilot.failure()}")
                return code
            if self.sim.poll() is not None and self.sim.proc.returncode != 0:
                self.failed = self.sim
                raise SimulationError(f"the run failed: {self.sim.failure()}")
            if self.link is not None and self.link.poll() not in (None, 0):
                self.failed = self.link
                raise SimulationError(f"the run failed: {self.link.failure()}")
            time.sleep(_POLL_S)
        raise LinkTimeout(f"the run did not finish within {timeout_s:g} s of wall time "
                          f"(sim time asked: {self.duration_s} s); raise the timeout or "
                          "shorten --duration-s")

    def wait_sim(self, timeout_s: float) -> int | None:
        """Give the simulator up to ``timeout_s`` to end by itself (after its duration).

        Returns its exit code, or None if it is still running (then :meth:`stop` ends it).
        """
        assert self.sim is not None
        try:
            return self.sim.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def first_dead(self) -> _Child | None:
        """The first child (sim, link, autopilot) that has ended (for an open-ended session:
        any end is a failure); it is also recorded in :attr:`failed`."""
        for child in (self.sim, self.link, self.autopilot):
            if child is not None and child.poll() is not None:
                self.failed = child
                return child
        return None

    def pids(self) -> dict[str, int]:
        """PIDs of the children that were started."""
        out = {}
        for child in (self.sim, self.link, self.autopilot):
            if child is not None:
                out[child.name] = child.pid
        return out

    def stop(self, *, grace_s: float = 5.0) -> None:
        """Stop the children by PID: the autopilot first (it flushes its logs), then the sim,
        then the link emulator (it writes its statistics on SIGTERM)."""
        for child in (self.autopilot, self.sim, self.link):
            if child is not None:
                child.stop(grace_s=grace_s)

    def link_stats(self) -> dict[str, Any] | None:
        """The link emulator's statistics (after :meth:`stop`); None without a link."""
        if self.spec.link is None:
            return None
        return load_json(self.link_stats_path) or None

    def __enter__(self) -> SitlProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


