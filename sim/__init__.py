"""sim: the software-in-the-loop vehicle of ipi-mav.

The NPS AUV II six-degree-of-freedom model (Healey & Lienard 1993, as
transcribed in Fossen's MSS ``npsauv.m``) as a pure right-hand side, its
actuators and sensors, an RK4 integrator, a pure IPDT plant, and the process
shell that serves them over PX4's simulator MAVLink API. Importing this
package has no side effects.
"""

from __future__ import annotations

from sim.actuators import ActuatorCommand, ActuatorConfig, Actuators
from sim.core import LoadDisturbance, SimConfig, SimCore, TruthState
from sim.environment import Environment
from sim.identify import IdentifyConfig, IdentifyResult, IpdtFit, fit_ipdt, identify_ipdt
from sim.integrate import rk4_step, rk4_step_list
from sim.kinematics import J, Rzyx, Smtrx, Tzyx
from sim.sensors import SensorConfig, Sensors, SensorSample
from sim.vehicles.ipdt import IpdtPlant
from sim.vehicles.npsauv.dynamics import (
    INPUT_NAMES,
    STATE_NAMES,
    initial_state,
    mass_matrix,
    rhs,
    rpm_for_speed,
    speed_for_rpm,
)
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
from sim.vehicles.npsauv.params import HydroCoefficients, NpsAuvParams
from sim.vehicles.npsauv.trim import (
    LinearModel,
    SteadyDive,
    TrimPoint,
    dive_rate_gain,
    linearize,
    steady_dive,
    trim_level,
)

__all__: list[str] = [
    "INPUT_NAMES",
    "STATE_NAMES",
    "ActuatorCommand",
    "ActuatorConfig",
    "Actuators",
    "Environment",
    "FastNpsAuv",
    "HydroCoefficients",
    "IdentifyConfig",
    "IdentifyResult",
    "IpdtFit",
    "IpdtPlant",
    "J",
    "LinearModel",
    "LoadDisturbance",
    "NpsAuvParams",
    "Rzyx",
    "SensorConfig",
    "SensorSample",
    "Sensors",
    "SimConfig",
    "SimCore",
    "Smtrx",
    "SteadyDive",
    "TrimPoint",
    "TruthState",
    "Tzyx",
    "dive_rate_gain",
    "fit_ipdt",
    "identify_ipdt",
    "initial_state",
    "linearize",
    "mass_matrix",
    "rhs",
    "rk4_step",
    "rk4_step_list",
    "rpm_for_speed",
    "speed_for_rpm",
    "steady_dive",
    "trim_level",
]
