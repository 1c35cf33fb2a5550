"""ipi-mav: a MAVLink-speaking autopilot emulator for underwater vehicles.

The core is Kadam's I + PI controller for integrating processes with dead
time (feedforward I on the setpoint plus feedback PI on the measurement),
flown over MAVLink 2 against a software-in-the-loop NPS AUV II (package
:mod:`sim`). Importing this package has no side effects and imports nothing
heavy; the public names below are re-exported lazily from their modules.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    "IpiMavError": "ipi_mav.errors",
    "ConfigError": "ipi_mav.errors",
    "SimulationError": "ipi_mav.errors",
    "LinkError": "ipi_mav.errors",
    "LinkTimeout": "ipi_mav.errors",
    "ProtocolError": "ipi_mav.errors",
    "RemoteProtocolError": "ipi_mav.errors",
    "LocalProtocolError": "ipi_mav.errors",
    "MavCodec": "ipi_mav.mavlink.codec",
    "SigningConfig": "ipi_mav.mavlink.signing",
    "MavSigning": "ipi_mav.mavlink.signing",
    "DatagramFuzzer": "ipi_mav.mavlink.fuzz",
    "FuzzConfig": "ipi_mav.mavlink.fuzz",
    "Endpoint": "ipi_mav.mavlink.endpoint",
    "parse_endpoint": "ipi_mav.mavlink.endpoint",
    "UdpTransport": "ipi_mav.mavlink.transport",
    "MemoryTransport": "ipi_mav.mavlink.transport",
    "free_udp_port": "ipi_mav.mavlink.transport",
    "IpdtModel": "ipi_mav.control.ipdt",
    "IpiTuning": "ipi_mav.control.tuning",
    "tune_ipi": "ipi_mav.control.tuning",
    "IpiConfig": "ipi_mav.control.ipi",
    "IpiController": "ipi_mav.control.ipi",
    "IpiStep": "ipi_mav.control.ipi",
    "IpiState": "ipi_mav.control.ipi",
    "Controller": "ipi_mav.control.ipi",
    "ControllerStep": "ipi_mav.control.ipi",
    "simulate_ipdt_loop": "ipi_mav.control.loopsim",
    "LoopResult": "ipi_mav.control.loopsim",
    "LoopMargins": "ipi_mav.control.analysis",
    "loop_margins": "ipi_mav.control.analysis",
    "ipi_margins": "ipi_mav.control.analysis",
    "gain_crossover_rad_s": "ipi_mav.control.analysis",
    "phase_margin_deg": "ipi_mav.control.analysis",
    "delay_margin_s": "ipi_mav.control.analysis",
    "critical_dead_time_s": "ipi_mav.control.analysis",
    "max_stable_k": "ipi_mav.control.analysis",
    "StepMetrics": "ipi_mav.control.metrics",
    "DisturbanceMetrics": "ipi_mav.control.metrics",
    "step_metrics": "ipi_mav.control.metrics",
    "disturbance_metrics": "ipi_mav.control.metrics",
    "PidSettings": "ipi_mav.control.peers",
    "PidController": "ipi_mav.control.peers",
    "PidStep": "ipi_mav.control.peers",
    "PeerMethod": "ipi_mav.control.peers",
    "PEER_METHODS": "ipi_mav.control.peers",
    "PeerFormulaNotFound": "ipi_mav.control.peers",
    "peer_method": "ipi_mav.control.peers",
    "peer_settings": "ipi_mav.control.peers",
    "series_to_ideal": "ipi_mav.control.peers",
    "PAPER_TABLE": "ipi_mav.experiments.paper",
    "PaperReport": "ipi_mav.experiments.paper",
    "run_paper": "ipi_mav.experiments.paper",
    "search_ipi_row": "ipi_mav.experiments.paper",
    "depth_to_pressure_hpa": "ipi_mav.mavlink.pressure",
    "pressure_to_depth_m": "ipi_mav.mavlink.pressure",
    "Direction": "ipi_mav.link.core",
    "DirectionConfig": "ipi_mav.link.core",
    "LinkConfig": "ipi_mav.link.core",
    "LinkCore": "ipi_mav.link.core",
    "LinkStats": "ipi_mav.link.core",
    "LockstepLinkCore": "ipi_mav.link.core",
    "AutopilotCore": "ipi_mav.autopilot.core",
    "FailsafeMonitor": "ipi_mav.autopilot.failsafe",
    "SensorGate": "ipi_mav.autopilot.failsafe",
    "AutopilotConfig": "ipi_mav.autopilot.core",
    "DepthLoopConfig": "ipi_mav.autopilot.core",
    "HeadingLoopConfig": "ipi_mav.autopilot.core",
    "SurgeLoopConfig": "ipi_mav.autopilot.core",
    "DepthSchedule": "ipi_mav.autopilot.schedule",
    "parse_depth_steps": "ipi_mav.autopilot.schedule",
    "RunLog": "ipi_mav.autopilot.runlog",
    "LogRecord": "ipi_mav.autopilot.runlog",
    "RunSpec": "ipi_mav.experiments.runner",
    "RunResult": "ipi_mav.experiments.runner",
    "run_sitl": "ipi_mav.experiments.runner",
    "Sitl": "ipi_mav.api",
    "sitl": "ipi_mav.api",
    "SweepPoint": "ipi_mav.experiments.sweep",
    "SweepGrid": "ipi_mav.experiments.sweep",
    "SweepResult": "ipi_mav.experiments.sweep",
    "Measurement": "ipi_mav.experiments.sweep",
    "run_sweep": "ipi_mav.experiments.sweep",
    "parse_set": "ipi_mav.experiments.sweep",
    "load_grid_toml": "ipi_mav.experiments.sweep",
    "stability_boundary": "ipi_mav.experiments.sweep",
    "Prediction": "ipi_mav.control.predict",
    "StabilityVerdict": "ipi_mav.control.predict",
    "predict_point": "ipi_mav.control.predict",
    "classify_stability": "ipi_mav.control.predict",
    "plot_sweep": "ipi_mav.experiments.sweep_plot",
    "Mode": "ipi_mav.autopilot.modes",
    "mode_from_name": "ipi_mav.autopilot.modes",
    "VehicleState": "ipi_mav.autopilot.vehicle_state",
    "Telemetry": "ipi_mav.autopilot.vehicle_state",
    "ManualInputs": "ipi_mav.autopilot.vehicle_state",
    "ControlKind": "ipi_mav.autopilot.vehicle_state",
    "ParamStore": "ipi_mav.autopilot.params",
    "ParamSpec": "ipi_mav.autopilot.params",
    "MissionProtocol": "ipi_mav.autopilot.mission",
    "MissionRunner": "ipi_mav.autopilot.mission",
    "MissionItem": "ipi_mav.autopilot.mission",
    "GcsCore": "ipi_mav.gcs.core",
    "GcsConfig": "ipi_mav.gcs.core",
    "GcsPort": "ipi_mav.gcs.port",
    "BenchConfig": "ipi_mav.experiments.bench",
    "run_bench": "ipi_mav.experiments.bench",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ipi_mav' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(__all__)
