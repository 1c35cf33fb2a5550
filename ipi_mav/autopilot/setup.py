"""What the autopilot process is started with (:class:`AutopilotSetup`) and the one builder
of its objects, shared by ``ipi-mav autopilot`` (from its options or ``--config FILE.json``)
and the in-process flight (:mod:`ipi_mav.experiments.inprocess`, from a ``RunSpec``).

``build_core(setup)`` is the control side (:class:`~ipi_mav.autopilot.core.AutopilotCore`
with its initial mode, arming, heading target and depth schedule),
``build_side_ports(setup, core)`` the ground-station side (a headless one without
``gcs`` endpoints: it still applies the mode changes the failsafes request), and
``run_autopilot(setup)`` the whole process.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
from ipi_mav.autopilot.modes import Mode
from ipi_mav.autopilot.schedule import DepthSchedule, SpeedSchedule
from ipi_mav.autopilot.shell import AutopilotProcConfig, SidePort
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.endpoint import LOOPBACK, Endpoint, parse_endpoint
from ipi_mav.validate import finite

if TYPE_CHECKING:
    from ipi_mav.mavlink.signing import SigningConfig

__all__ = ["AutopilotSetup", "build_core", "build_side_ports", "run_autopilot",
           "signing_config"]


def _default_process() -> AutopilotProcConfig:
    return AutopilotProcConfig(sim=Endpoint("udpout", LOOPBACK, 4560))


@dataclass(frozen=True)
class AutopilotSetup:
    """Everything the autopilot process needs to build its objects.

    Parameters
    ----------
    config
        The control side: depth, heading and surge loops, lockstep flag, MAVLink identity.
    mode
        Initial ArduSub mode (default ALT_HOLD: hold the depth).
    armed
        Start armed (default) or disarmed (planes neutral).
    heading_target_rad
        Heading to hold [rad]; None: the heading at engage.
    schedule
        Depth targets in sim time; None: hold the depth found at the start (or a ground
        station's).
    speed_schedule
        Surge-speed targets in sim time (``--speed-steps``); None: the configured speed.
    process
        The shell: the simulator's endpoint, duration, timeouts, output files.
    gcs
        Ground-station endpoints (``udpin:`` / ``udpout:`` strings); empty: headless.
    params_path
        Ground-station parameter file (loaded if it exists, rewritten on every change).
    gcs_tlog_path
        Log both directions of every ground-station link here (wall-clock stamps,
        :mod:`ipi_mav.gcs.tlog`); None: not logged.
    cpu
        Run on this CPU only (Linux affinity); None: the scheduler's choice.
    autotune_at_s
        Start an auto-tune at this sim time [s] (issue 18; as if a ground station had sent
        MAV_CMD_DO_AUTOTUNE_ENABLE); None: only on a ground station's command.
    signing_key_file, signing_passphrase
        MAVLink 2 signing of the ground-station links from the start: the key from a
        file (64 hex digits or 32 raw bytes) or SHA-256 of a passphrase (as MAVProxy's
        ``signing setup``); at most one. None of both: the key stored beside
        ``params_path`` by an earlier SETUP_SIGNING, if any, else unsigned
        (:mod:`ipi_mav.mavlink.signing_link`).
    """

    config: AutopilotConfig = field(default_factory=AutopilotConfig)
    mode: Mode = Mode.ALT_HOLD
    armed: bool = True
    heading_target_rad: float | None = None
    schedule: DepthSchedule | None = None
    speed_schedule: SpeedSchedule | None = None
    process: AutopilotProcConfig = field(default_factory=_default_process)
    gcs: tuple[str, ...] = ()
    params_path: Path | None = None
    cpu: int | None = None
    gcs_tlog_path: Path | None = None
    autotune_at_s: float | None = None
    signing_key_file: Path | None = None
    signing_passphrase: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.autotune_at_s is not None:
            finite("autotune_at_s", self.autotune_at_s, "s")
        if self.signing_key_file is not None and self.signing_passphrase is not None:
            raise ConfigError("give either a signing key file or a signing passphrase, not both")
        if self.heading_target_rad is not None:
            finite("heading_target_rad", self.heading_target_rad, "rad")
        for ep in self.gcs:
            parse_endpoint(ep)
        if self.cpu is not None and self.cpu < 0:
            raise ConfigError(f"cpu={self.cpu!r} is invalid: a CPU number >= 0")


def build_core(setup: AutopilotSetup) -> AutopilotCore:
    """The control side :class:`~ipi_mav.autopilot.core.AutopilotCore` of ``setup``."""
    from ipi_mav.autopilot.vehicle_state import VehicleState

    state = VehicleState(mode=setup.mode, armed=setup.armed,
                         heading_target_rad=setup.heading_target_rad)
    state.autotune.start_at_s = setup.autotune_at_s
    return AutopilotCore(setup.config, state=state, schedule=setup.schedule,
                         speed_schedule=setup.speed_schedule)


def build_side_ports(setup: AutopilotSetup, core: AutopilotCore) -> list[SidePort]:
    """The ground-station side: ``setup.gcs``'s ports, or a headless ground-station core
    (it applies the mode changes the failsafes request: surface on the depth limit, ...)."""
    if not setup.gcs:
        from ipi_mav.gcs.port import headless_gcs

        return [headless_gcs(core=core, params_path=setup.params_path)]
    import importlib

    # The ground-station side provides ``build_gcs_ports(endpoints, *, core)`` returning
    # :class:`ipi_mav.autopilot.side_port.SidePort` objects.
    try:
        factory = getattr(importlib.import_module("ipi_mav.gcs.port"), "build_gcs_ports", None)
    except ImportError:
        factory = None
    if factory is None:
        raise ConfigError("--gcs is not available in this build "
                          "(no ipi_mav.gcs.port.build_gcs_ports)")
    kwargs: dict[str, Any] = {}
    if setup.params_path is not None:
        kwargs["params_path"] = setup.params_path
    if setup.gcs_tlog_path is not None:
        kwargs["tlog_path"] = setup.gcs_tlog_path
    start_key = signing_config(setup)
    if start_key is not None:
        from ipi_mav.mavlink.signing_link import LinkSigning

        kwargs["signing"] = LinkSigning.at_start(start_key, params_path=setup.params_path,
                                                 now_unix_s=time.time())
    ports: list[SidePort] = factory(list(setup.gcs), core=core, **kwargs)
    return ports


def signing_config(setup: AutopilotSetup) -> SigningConfig | None:
    """The signing key ``setup`` starts with (key file or passphrase), or None.

    Raises
    ------
    ConfigError
        The key file cannot be read or holds no key; the passphrase is empty.
    """
    from ipi_mav.mavlink.signing import SigningConfig

    if setup.signing_key_file is not None:
        return SigningConfig.from_key_file(setup.signing_key_file)
    if setup.signing_passphrase is not None:
        return SigningConfig.from_passphrase(setup.signing_passphrase)
    return None


def run_autopilot(setup: AutopilotSetup) -> None:
    """Run the autopilot process of ``setup`` until its duration, a signal or a link timeout.

    Raises
    ------
    ConfigError
        An output file's directory does not exist, or the CPU is not available.
    """
    from ipi_mav.affinity import pin_self
    from ipi_mav.autopilot.shell import AutopilotProcess

    p = setup.process
    for opt, path in (("csv", p.csv_path), ("tlog", p.tlog_path),
                      ("gcs-tlog", setup.gcs_tlog_path),
                      ("stats-json", p.stats_path), ("ready-file", p.ready_path)):
        if path is not None and not path.parent.is_dir():
            raise ConfigError(f"--{opt} {path}: directory {path.parent} "
                              "does not exist; create it first")
    pin_self(setup.cpu)
    core = build_core(setup)
    AutopilotProcess(core, p, side_ports=build_side_ports(setup, core)).run()
