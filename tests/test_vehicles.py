"""The vehicle registry: profiles in ipi_mav, plants in sim, every --vehicle choice from it."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys

import pytest

from ipi_mav.autopilot.config import AutopilotConfig, DepthLoopConfig
from ipi_mav.errors import ConfigError
from ipi_mav.mavlink import hil
from ipi_mav.vehicles import (
    IPDT,
    NPSAUV_II,
    VEHICLES,
    ChannelMap,
    VehicleProfile,
    vehicle_names,
    vehicle_profile,
)


def test_both_vehicles_are_registered_with_their_facts() -> None:
    assert vehicle_names() == ("npsauv", "ipdt")
    assert vehicle_profile("npsauv") is NPSAUV_II and vehicle_profile("ipdt") is IPDT
    assert NPSAUV_II.plane_limit_rad == math.radians(20.0)
    assert NPSAUV_II.prop_max_rpm == 1500.0
    assert NPSAUV_II.rpm_per_m_s == pytest.approx(60.0 / (2 * math.pi * 0.012))
    assert NPSAUV_II.has_attitude and not IPDT.has_attitude
    with pytest.raises(ConfigError, match="one of"):
        vehicle_profile("remus")


def test_every_profile_names_a_plant_the_sim_builds() -> None:
    from sim.config import SimConfig
    from sim.core import SimCore
    from sim.vehicles import plant_factory

    for name in VEHICLES:
        assert callable(plant_factory(name))
        core = SimCore(SimConfig(vehicle=name, model_backend="python"))
        core.advance(0.1)
        assert core.truth().depth_m == pytest.approx(20.0, abs=0.05)


def test_the_profile_module_imports_no_sim() -> None:
    code = ("import sys, ipi_mav.vehicles, ipi_mav.mavlink.hil, ipi_mav.autopilot.core; "
            "print(any(m == 'sim' or m.startswith('sim.') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "False"


def test_the_wire_scaling_and_loop_defaults_come_from_the_profile() -> None:
    s = hil.HilScaling.for_profile(NPSAUV_II)
    assert s == hil.HilScaling()
    channels = NPSAUV_II.channels
    assert (channels.stern, channels.prop) == (hil.CONTROL_STERN, hil.CONTROL_PROP)
    assert DepthLoopConfig().kp_m_s_per_rad == NPSAUV_II.depth_kp_m_s_per_rad
    assert AutopilotConfig().profile is NPSAUV_II
    assert AutopilotConfig(vehicle="ipdt").profile is IPDT
    assert AutopilotConfig.for_vehicle("npsauv") == AutopilotConfig()
    assert AutopilotConfig.for_vehicle("ipdt").depth.kp_m_s_per_rad == 0.0506
    with pytest.raises(ConfigError, match="vehicle"):
        AutopilotConfig(vehicle="remus")


def test_a_channel_map_moves_the_channels_on_the_wire() -> None:
    swapped = ChannelMap(stern=4, rudder=3, bow_port=2, bow_stbd=1, prop=0)
    s = hil.HilScaling(channels=swapped)
    cmd = hil.HilCommand(stern_rad=math.radians(10.0), prop_rpm=750.0)
    controls = hil.controls_from_command(cmd, s)
    assert controls[4] == pytest.approx(0.5) and controls[0] == pytest.approx(0.5)
    assert len(controls) == 16
    back, rejected, clipped = hil.command_from_controls(controls, scaling=s)
    assert back.stern_rad == pytest.approx(cmd.stern_rad) and back.prop_rpm == 750.0
    assert rejected == clipped == 0
    with pytest.raises(ConfigError, match="distinct"):
        ChannelMap(stern=0, rudder=0)


def test_a_profile_is_validated() -> None:
    with pytest.raises(ConfigError, match="plant"):
        VehicleProfile(name="x", description="", plant="nocolon", plane_limit_rad=0.3,
                       prop_max_rpm=100.0)
    with pytest.raises(ConfigError, match="plane_limit_rad"):
        VehicleProfile(name="x", description="", plant="m:f", plane_limit_rad=0.0,
                       prop_max_rpm=100.0)


def test_every_vehicle_choice_reads_the_registry() -> None:
    from ipi_mav.cli import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    found = 0
    for name in ("sim", "run", "up"):
        for action in subs.choices[name]._actions:
            if "--vehicle" in action.option_strings:
                assert tuple(action.choices) == vehicle_names()
                found += 1
    assert found == 3


class _ToyPlant:
    """A new vehicle in one place: sinks at a depth rate proportional to the stern plane."""

    def __init__(self, config: object, dt_s: float) -> None:
        self.depth_m = float(config.initial_depth_m)  # type: ignore[attr-defined]

    backend = None
    params = None

    def start(self) -> tuple[list[float], float, float | None]:
        x = [0.0] * 12
        x[2] = self.depth_m
        return x, 0.0, None

    def stepper(self):  # type: ignore[no-untyped-def]
        def step(t_s: float, x: list[float], u: list[float], dt_s: float, env: object
                 ) -> list[float]:
            out = list(x)
            out[8] = 0.1 * u[1]
            out[2] = x[2] + out[8] * dt_s
            return out
        return step

    def snapshot(self) -> object:
        return None

    def restore(self, snapshot: object) -> None:
        pass


def make_toy_plant(config: object, dt_s: float) -> _ToyPlant:
    return _ToyPlant(config, dt_s)


def test_a_new_vehicle_is_a_plant_and_one_registration() -> None:
    """What adding a vehicle takes: its plant (here, in this file) and one register call;
    the sim flies it, the autopilot accepts it and every --vehicle choice offers it."""
    from ipi_mav.cli import build_parser
    from ipi_mav.vehicles import register
    from sim.actuators import ActuatorCommand
    from sim.config import SimConfig
    from sim.core import SimCore

    register(VehicleProfile(name="toy", description="a test vehicle",
                            plant=f"{__name__}:make_toy_plant", plane_limit_rad=0.3,
                            prop_max_rpm=1000.0, has_attitude=False))
    try:
        core = SimCore(SimConfig(vehicle="toy"))
        core.set_command(ActuatorCommand(stern_rad=0.2))
        core.advance(10.0)
        assert core.truth().depth_m > 20.0  # it sank
        ap = AutopilotConfig.for_vehicle("toy")
        assert ap.depth.stern_limit_rad == ap.heading.rudder_limit_rad == 0.3
        assert ap.surge.rpm_limit == 1000.0
        with pytest.raises(ConfigError, match="stern_limit_rad"):
            AutopilotConfig(vehicle="toy")  # the NPS AUV II's 20° loops exceed its 0.3 rad
        args = build_parser().parse_args(["up", "--vehicle", "toy"])
        assert args.vehicle == "toy"
    finally:
        VEHICLES.pop("toy")
