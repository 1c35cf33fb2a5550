"""Sensor models of the simulated vehicle: pressure (depth), IMU, magnetometer, attitude.

What the autopilot sees, built from the true state by :class:`Sensors` (sans-IO, no
clock: the caller passes sim time). The sample maps one-to-one onto PX4's
``HIL_SENSOR`` (and the attitude onto ``HIL_STATE_QUATERNION``'s quaternion
convention, w first).

* **Pressure** (``abs_pressure_hpa``): absolute pressure from depth by
  :func:`ipi_mav.mavlink.pressure.depth_to_pressure_hpa` (the autopilot inverts it with the same
  constants), plus a bias, Gaussian noise, then quantization; out of the water
  (depth < 0) it reads the atmosphere. Defaults after Blue Robotics' Bar30
  (TE MS5837-30BA): about 0.2 mbar RMS noise at the highest oversampling and 0.1 mbar
  output resolution, i.e. ≈ 2 mm and 1 mm of sea water. Bias 0 (an absolute offset of
  tens of mbar is that sensor's accuracy spec; set ``pressure_bias_hpa`` to study it).
* **IMU**: body angular rates (rad/s) and specific force (m/s²), i.e. the kinematic
  acceleration of the body origin *minus* gravity, in body axes (x fwd, y stbd, z down),
  so a vehicle at rest reads ``(0, 0, -g)``. Defaults are those of a consumer MEMS IMU
  sampled at ~100 Hz: 1e-3 rad/s (0.06 °/s) gyro and 0.02 m/s² (2 mg) accelerometer
  white noise, no bias.
* **Magnetometer** (optional): a constant Earth field given in NED (gauss) rotated into
  body axes; default ``(0.20, 0.0, 0.45)`` G, a mid-northern-latitude field; None to omit.
* **Attitude** (an AHRS output, optional noise): zyx Euler angles and the unit
  quaternion (w, x, y, z) of the body-to-NED rotation (Fossen 2021, eq. 2.18 and
  2.69).

All noise comes from one ``numpy.random.Generator`` seeded by the caller; each sample
draws the same count of normals, so a run is reproducible for a seed.
:meth:`SensorConfig.noiseless` gives exact readings for tests.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np

from ipi_mav.errors import ConfigError
from ipi_mav.mavlink.pressure import (
    ATMOSPHERE_HPA,
    GRAVITY_M_S2,
    SEAWATER_DENSITY_KG_M3,
    depth_to_pressure_hpa,
)
from ipi_mav.validate import finite, finite_tuple, in_range, nonnegative
from sim.kinematics import (
    Quat,
    Vec3,
    euler_to_quaternion,
    gravity_body_m_s2,
    ned_to_body,
    quaternion_to_euler,
)

__all__ = [
    "SensorConfig",
    "SensorSample",
    "Sensors",
    "euler_to_quaternion",
    "gravity_body_m_s2",
    "ned_to_body",
    "quaternion_to_euler",
]

@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Noise, bias and quantization of the simulated sensors (module docstring for defaults).

    Parameters
    ----------
    pressure_noise_std_hpa
        White noise on absolute pressure, hPa (= mbar), >= 0. Default 0.2.
    pressure_bias_hpa
        Constant offset added to absolute pressure, hPa. Default 0.
    pressure_resolution_hpa
        Output quantum, hPa, >= 0 (0 = none). Default 0.1.
    atmosphere_hpa, water_density_kg_m3, gravity_m_s2
        Constants of the depth-to-pressure conversion (:mod:`ipi_mav.mavlink.pressure`).
    temperature_c
        Water temperature reported with the pressure, °C. Default 10.
    gyro_noise_std_rad_s, gyro_bias_rad_s
        Gyro white noise (rad/s, >= 0; default 1e-3) and bias (3, body axes).
    accel_noise_std_m_s2, accel_bias_m_s2
        Accelerometer white noise (m/s², >= 0; default 0.02) and bias (3, body axes).
    mag_field_ned_gauss
        Earth field in NED, gauss, or None for no magnetometer. Default (0.2, 0, 0.45).
    mag_noise_std_gauss
        Magnetometer white noise, gauss, >= 0. Default 0.002.
    attitude_noise_std_rad
        White noise on each Euler angle of the AHRS output, rad, >= 0. Default 1e-3.
    """

    pressure_noise_std_hpa: float = 0.2
    pressure_bias_hpa: float = 0.0
    pressure_resolution_hpa: float = 0.1
    atmosphere_hpa: float = ATMOSPHERE_HPA
    water_density_kg_m3: float = SEAWATER_DENSITY_KG_M3
    gravity_m_s2: float = GRAVITY_M_S2
    temperature_c: float = 10.0
    gyro_noise_std_rad_s: float = 1e-3
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)
    accel_noise_std_m_s2: float = 0.02
    accel_bias_m_s2: Vec3 = (0.0, 0.0, 0.0)
    mag_field_ned_gauss: Vec3 | None = (0.20, 0.0, 0.45)
    mag_noise_std_gauss: float = 0.002
    attitude_noise_std_rad: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("pressure_noise_std_hpa", "pressure_resolution_hpa", "gyro_noise_std_rad_s",
                     "accel_noise_std_m_s2", "mag_noise_std_gauss", "attitude_noise_std_rad"):
            nonnegative(name, getattr(self, name))
        finite("pressure_bias_hpa", self.pressure_bias_hpa, "hPa")
        in_range("temperature_c", self.temperature_c, -2.0, 40.0, "°C (liquid water)")
        finite_tuple("gyro_bias_rad_s", self.gyro_bias_rad_s, 3, "rad/s")
        finite_tuple("accel_bias_m_s2", self.accel_bias_m_s2, 3, "m/s²")
        if self.mag_field_ned_gauss is not None:
            finite_tuple("mag_field_ned_gauss", self.mag_field_ned_gauss, 3, "gauss")
        # range checks of the three physical constants, with their own messages
        depth_to_pressure_hpa(0.0, atmosphere_hpa=self.atmosphere_hpa,
                              density_kg_m3=self.water_density_kg_m3,
                              gravity_m_s2=self.gravity_m_s2)

    @classmethod
    def noiseless(cls) -> SensorConfig:
        """Exact readings: no noise, no bias, no quantization (magnetometer kept)."""
        return cls(pressure_noise_std_hpa=0.0, pressure_resolution_hpa=0.0,
                   gyro_noise_std_rad_s=0.0, accel_noise_std_m_s2=0.0, mag_noise_std_gauss=0.0,
                   attitude_noise_std_rad=0.0)

    @property
    def is_noiseless(self) -> bool:
        """True when no sample draws random numbers."""
        return (self.pressure_noise_std_hpa == 0.0 and self.gyro_noise_std_rad_s == 0.0
                and self.accel_noise_std_m_s2 == 0.0 and self.mag_noise_std_gauss == 0.0
                and self.attitude_noise_std_rad == 0.0)


class SensorSample(NamedTuple):
    """One sensor reading, in the units of PX4's ``HIL_SENSOR`` (immutable).

    A named tuple rather than a frozen dataclass: the sim builds one per exchange step,
    and a tuple is built several times faster.

    Attributes
    ----------
    time_usec
        Sim time of the sample, µs (``HIL_SENSOR.time_usec``).
    abs_pressure_hpa
        Absolute pressure, hPa (depth through :func:`ipi_mav.mavlink.pressure.pressure_to_depth_m`).
    temperature_c
        Water temperature, °C.
    gyro_body_rad_s
        Angular rates (p, q, r), body axes, rad/s.
    accel_body_m_s2
        Specific force (acceleration minus gravity), body axes, m/s²; (0, 0, −g) at rest.
    mag_body_gauss
        Magnetic field in body axes, gauss, or None without a magnetometer.
    euler_rad
        AHRS attitude (φ, θ, ψ), rad, zyx convention.
    quaternion
        The same attitude as a unit quaternion (w, x, y, z), body to NED: computed when
        read (HIL_SENSOR carries no attitude, so the sim's exchange never needs it).
    """

    time_usec: int
    abs_pressure_hpa: float
    temperature_c: float
    gyro_body_rad_s: Vec3
    accel_body_m_s2: Vec3
    mag_body_gauss: Vec3 | None
    euler_rad: Vec3

    @property
    def quaternion(self) -> Quat:
        """:attr:`euler_rad` as a unit quaternion (w, x, y, z), body to NED."""
        phi, theta, psi = self.euler_rad
        return euler_to_quaternion(phi, theta, psi)


class Sensors:
    """Turns true state into a :class:`SensorSample` with seeded noise.

    Parameters
    ----------
    config
        Noise, bias and quantization; default :class:`SensorConfig()`.
    seed
        Seed of the ``numpy.random.default_rng`` that draws every noise value.

    Notes
    -----
    The 13 standard normals of each sample are the next 13 of the generator's stream, in
    sample order (pressure, gyro x/y/z, accel x/y/z, mag x/y/z, attitude φ/θ/ψ). They are
    drawn in blocks of :attr:`BLOCK_SAMPLES` samples (one ``standard_normal`` call per
    block instead of one per sample); numpy's ``Generator.standard_normal(size=k·n)`` gives
    the same numbers as k calls of size n, so the noise values do not depend on the block
    size (tested). :meth:`snapshot` / :meth:`restore` capture the generator and the block.
    """

    _DRAWS = 13  # pressure 1, gyro 3, accel 3, mag 3, attitude 3
    #: Samples of noise drawn per generator call.
    BLOCK_SAMPLES = 64

    __slots__ = (
        "_ab",
        "_as",
        "_at",
        "_atm",
        "_block",
        "_config",
        "_gb",
        "_gs",
        "_i",
        "_mag_ned",
        "_ms",
        "_noiseless",
        "_pbias",
        "_pstd",
        "_res",
        "_rho_g",
        "_rng",
        "_rng_state",
        "_temp",
    )

    def __init__(self, config: SensorConfig | None = None, *, seed: int = 0) -> None:
        self._config = cfg = config if config is not None else SensorConfig()
        self._rng = np.random.default_rng(seed)
        self._noiseless = cfg.is_noiseless
        # the constants were validated by SensorConfig; same arithmetic order as
        # ipi_mav.mavlink.pressure.depth_to_pressure_hpa, so a noiseless reading round-trips exactly
        self._rho_g = cfg.water_density_kg_m3 * cfg.gravity_m_s2
        # the configuration as plain floats/tuples (read once per sample)
        self._atm = float(cfg.atmosphere_hpa)
        self._pbias = float(cfg.pressure_bias_hpa)
        self._pstd = float(cfg.pressure_noise_std_hpa)
        self._res = float(cfg.pressure_resolution_hpa)
        self._temp = cfg.temperature_c
        self._gs = float(cfg.gyro_noise_std_rad_s)
        self._gb = cfg.gyro_bias_rad_s
        self._as = float(cfg.accel_noise_std_m_s2)
        self._ab = cfg.accel_bias_m_s2
        mf = cfg.mag_field_ned_gauss
        self._mag_ned: Vec3 | None = (None if mf is None
                                      else (float(mf[0]), float(mf[1]), float(mf[2])))
        self._ms = float(cfg.mag_noise_std_gauss)
        self._at = float(cfg.attitude_noise_std_rad)
        # noise block (a list never mutated once drawn) and the index of the next value
        self._block: list[float] = [0.0] * self._DRAWS if self._noiseless else []
        self._i = 0
        # the generator's state since the block was drawn (it draws nothing in between)
        self._rng_state: Mapping[str, Any] = self._rng.bit_generator.state

    @property
    def config(self) -> SensorConfig:
        """The configuration this model was built with."""
        return self._config

    def snapshot(self) -> object:
        """An opaque copy of the noise state (generator, drawn block, position in it).

        Cheap: the generator's state is read once per block drawn, not per snapshot.
        """
        return (self._rng_state, self._block, self._i)

    def restore(self, snapshot: object) -> None:
        """Return to a :meth:`snapshot` of this object: the same noise follows again."""
        state, block, i = cast(tuple[Mapping[str, Any], list[float], int], snapshot)
        if block is not self._block:  # a block was drawn since: the generator moved on
            self._rng.bit_generator.state = state
            self._rng_state = state
        self._block, self._i = block, i

    def _noise(self) -> list[float]:
        """This sample's 13 standard normals (zeros when noiseless)."""
        block = self._block
        if self._noiseless:
            return block
        i = self._i
        if i >= len(block):
            rng = self._rng
            block = rng.standard_normal(self._DRAWS * self.BLOCK_SAMPLES).tolist()
            self._block = block
            self._rng_state = rng.bit_generator.state
            i = 0
        j = self._i = i + self._DRAWS
        return block[i:j]

    def sample(
        self,
        *,
        time_usec: int,
        depth_m: float,
        euler_rad: Vec3,
        rates_body_rad_s: Vec3,
        specific_force_body_m_s2: Vec3,
    ) -> SensorSample:
        """Read every sensor once.

        Parameters
        ----------
        time_usec
            Sim time, µs, >= 0.
        depth_m
            True depth of the pressure port, m, positive down; < 0 reads the atmosphere.
        euler_rad
            True attitude (φ, θ, ψ), rad.
        rates_body_rad_s
            True body rates (p, q, r), rad/s.
        specific_force_body_m_s2
            True specific force in body axes, m/s² (acceleration minus gravity).
        """
        phi, theta, psi = euler_rad
        p, q, r = rates_body_rad_s
        f0, f1, f2 = specific_force_body_m_s2
        return self.read(int(time_usec), depth_m, phi, theta, psi, p, q, r, f0, f1, f2)

    def read(self, time_usec: int, depth_m: float, phi: float, theta: float, psi: float,
             p: float, q: float, r: float, f0: float, f1: float, f2: float) -> SensorSample:
        """:meth:`sample` with the true values as positional floats (the sim's hot path).

        Arguments: sim time (µs, an int), depth (m), attitude φ, θ, ψ (rad), body rates
        p, q, r (rad/s), specific force in body axes (m/s²).
        """
        # drawn first: a rejected sample still uses its noise
        n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11, n12 = self._noise()
        if not math.isfinite(depth_m):
            raise ConfigError(f"depth_m={depth_m!r} is invalid: must be finite")
        pressure = (self._atm + self._rho_g * (depth_m if depth_m > 0.0 else 0.0) / 100.0
                    + self._pbias + self._pstd * n0)
        res = self._res
        if res > 0.0:
            pressure = math.floor(pressure / res + 0.5) * res
        if pressure < 0.0:
            pressure = 0.0
        gs, gb = self._gs, self._gb
        gyro = (p + gb[0] + gs * n1, q + gb[1] + gs * n2, r + gb[2] + gs * n3)
        as_, ab = self._as, self._ab
        accel = (f0 + ab[0] + as_ * n4, f1 + ab[1] + as_ * n5, f2 + ab[2] + as_ * n6)
        mag: Vec3 | None = None
        field = self._mag_ned
        if field is not None:
            mb = ned_to_body(field, phi, theta, psi)
            ms = self._ms
            mag = (mb[0] + ms * n7, mb[1] + ms * n8, mb[2] + ms * n9)
        at = self._at
        a0, a1, a2 = phi + at * n10, theta + at * n11, psi + at * n12
        return SensorSample(time_usec, pressure, self._temp, gyro, accel, mag, (a0, a1, a2))
