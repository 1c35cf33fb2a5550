"""Physics of the NPS AUV II model (reference and fast implementations)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.vehicles.npsauv.dynamics import (
    initial_state,
    mass_matrix,
    rhs,
    rpm_for_speed,
    speed_for_rpm,
)
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
from sim.vehicles.npsauv.params import HydroCoefficients, NpsAuvParams

SEED = 3


def _run(model: FastNpsAuv, x0: list[float] | np.ndarray, u: list[float], t_end_s: float,
         dt_s: float = 0.02, env: Environment | None = None) -> np.ndarray:
    x = [float(a) for a in x0]
    out = [x]
    for k in range(round(t_end_s / dt_s)):
        x = model.rk4_step(k * dt_s, x, u, dt_s, env)
        out.append(x)
    return np.array(out)


# ----------------------------------------------------------------- mass matrix


def test_mass_matrix_matches_the_published_numbers() -> None:
    """Reference note §2.2: M = M_RB + M_A at rho = 1025 (kg, kg m, kg m^2)."""
    m = mass_matrix(NpsAuvParams())
    np.testing.assert_allclose(np.diag(m), [6023, 9640, 23760, 4181, 50020, 20870], rtol=3e-4)
    assert m[0, 4] == pytest.approx(332, abs=0.5)
    assert m[1, 3] == pytest.approx(-381, abs=0.5)
    assert m[1, 5] == pytest.approx(-485, abs=0.5)
    assert m[2, 4] == pytest.approx(2750, abs=0.5)
    assert m[3, 4] == pytest.approx(13.6, abs=0.05)
    assert m[4, 5] == pytest.approx(13.6, abs=0.05)
    assert m[3, 5] == pytest.approx(86.5, abs=0.05)
    np.testing.assert_allclose(m, m.T, atol=1e-9)  # symmetric
    assert np.all(np.linalg.eigvalsh(m) > 0)  # positive definite: kinetic energy > 0


def test_propeller_self_propulsion_speed() -> None:
    """u = 0.012 n (rad/s): 636.6 rpm for 0.8 m/s, 1300 rpm -> 1.63 m/s (reference §2.2)."""
    assert rpm_for_speed(0.8) == pytest.approx(636.6, abs=0.05)
    assert speed_for_rpm(1300.0) == pytest.approx(1.634, abs=0.001)
    assert speed_for_rpm(rpm_for_speed(1.3)) == pytest.approx(1.3, rel=1e-15)


# ----------------------------------------------------------------- equilibrium


@pytest.mark.parametrize("hold_u", [True, False])
def test_straight_level_flight_at_neutral_buoyancy_is_an_equilibrium(hold_u: bool) -> None:
    params = NpsAuvParams(hold_u=hold_u)
    x = initial_state(params, depth_m=25.0, heading_rad=0.7)
    n = 0.0 if hold_u else rpm_for_speed(0.8, params)
    xd = rhs(0.0, x, [0.0, 0.0, 0.0, 0.0, n], params)
    np.testing.assert_allclose(xd[6:], 0.0, atol=1e-12)  # no acceleration
    assert xd[2] == pytest.approx(0.0, abs=1e-15)       # no depth change
    assert math.hypot(xd[0], xd[1]) == pytest.approx(0.8, rel=1e-15)


def test_free_surge_settles_at_the_propeller_speed() -> None:
    """From 0.5 m/s at 636.6 rpm the vehicle accelerates towards u = k n = 0.8 m/s."""
    params = NpsAuvParams(hold_u=False)
    model = FastNpsAuv(params)
    traj = _run(model, initial_state(params, speed_m_s=0.5), [0, 0, 0, 0, rpm_for_speed(0.8)],
                300.0, dt_s=0.05)
    u = traj[:, 6]
    assert np.all(np.diff(u) > 0)  # monotone: a first-order-like surge response
    assert u[-1] == pytest.approx(0.8, abs=0.01)
    # Accelerating pitches the hull only slightly: the thrust acts at CO, 0.061 m above the
    # CG (M15 = m zG couples surge and pitch), and BG rights it.
    assert np.abs(traj[:, 4]).max() < 1e-3


# ----------------------------------------------------------------- control signs


def test_stern_planes_dive_and_bow_planes_climb() -> None:
    """delta_s > 0 dives nose down. Bow planes > 0 lift the bow (nose up at first) and climb,
    but the Munk moment of the resulting heave velocity outweighs their own moment, so the
    steady pitch ends slightly nose down (docs/npsauv.md §4 gives both by hand)."""
    params = NpsAuvParams(u_hold_m_s=0.8)
    model = FastNpsAuv(params)
    x0 = initial_state(params, depth_m=30.0)
    dive = _run(model, x0, [0, math.radians(5), 0, 0, 0], 60.0)
    climb = _run(model, x0, [0, 0, math.radians(5), math.radians(5), 0], 60.0)
    assert dive[-1, 2] > 31.0 and dive[-1, 4] < 0  # deeper, nose down
    assert climb[-1, 2] < 29.8                    # shallower
    assert climb[:, 4].max() > 1e-3 and climb[-1, 4] < 0


def test_positive_rudder_turns_to_port() -> None:
    params = NpsAuvParams()
    traj = _run(FastNpsAuv(params), initial_state(params), [math.radians(10), 0, 0, 0, 0], 30.0)
    assert traj[-1, 11] < 0 and traj[-1, 5] < -0.1  # r < 0, heading decreasing


def test_rudder_mirror_symmetry() -> None:
    """+-delta_r give mirror-image motion: v, p, r, phi, psi, E flip; u, w, q, theta, D don't.

    Exact for a port/starboard-symmetric body; the published products of inertia
    Ixy = Iyz = -13.58 kg m^2 are the only asymmetry of the model, and small.
    """
    mirror = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1], dtype=float)
    dr = math.radians(15)
    for params, tol in ((NpsAuvParams(ixy_kg_m2=0.0, iyz_kg_m2=0.0), 1e-12),
                        (NpsAuvParams(), 0.02)):
        model = FastNpsAuv(params)
        x0 = initial_state(params, depth_m=10.0)
        plus = _run(model, x0, [dr, 0, 0, 0, 0], 40.0)
        minus = _run(model, x0, [-dr, 0, 0, 0, 0], 40.0)
        scale = np.max(np.abs(plus), axis=0) + 1e-9
        err = np.max(np.abs(plus - minus * mirror) / scale, axis=0)
        assert abs(plus[-1, 11]) > 0.01  # it really turns
        lateral = [1, 5, 7, 9, 11]       # E, psi, v, p, r
        assert np.max(err[lateral]) < tol, err


# ----------------------------------------------------------------- environment


@pytest.mark.parametrize("hold_u", [True, False])
def test_uniform_current_only_carries_the_vehicle_along(hold_u: bool) -> None:
    """Galilean invariance: in a uniform current the motion through the water is unchanged
    and the track over ground is the still-water track plus v_c t (also while turning)."""
    params = NpsAuvParams(hold_u=hold_u)
    model = FastNpsAuv(params)
    v_c = (0.3, -0.2, 0.05)
    env = Environment(current_ned_m_s=v_c)
    u = [math.radians(10), math.radians(3), 0, 0, 0 if hold_u else rpm_for_speed(0.8)]
    calm = _run(model, initial_state(params, depth_m=20.0), u, 40.0)
    drift = _run(model, initial_state(params, depth_m=20.0, env=env), u, 40.0, env=env)
    t = np.arange(calm.shape[0]) * 0.02
    np.testing.assert_allclose(drift[:, :3], calm[:, :3] + np.outer(t, v_c), atol=1e-6)
    np.testing.assert_allclose(drift[:, 3:6], calm[:, 3:6], atol=1e-8)
    assert abs(calm[-1, 5]) > 0.3  # the test really turned


def test_at_rest_in_the_water_the_vehicle_drifts_with_the_current() -> None:
    params = NpsAuvParams(hold_u=False)
    env = Environment(current_ned_m_s=(0.4, 0.3, 0.0))
    x = initial_state(params, depth_m=5.0, speed_m_s=0.0, heading_rad=0.5, env=env)
    xd = rhs(0.0, x, [0, 0, 0, 0, 0], params, env)
    np.testing.assert_allclose(xd[:3], [0.4, 0.3, 0.0], atol=1e-15)
    np.testing.assert_allclose(xd[3:], 0.0, atol=1e-15)


def test_density_and_external_load_act_as_buoyancy_disturbances() -> None:
    params = NpsAuvParams()
    x = initial_state(params, depth_m=5.0)
    u = [0.0] * 5
    assert rhs(0.0, x, u, params, Environment(rho_kg_m3=1030.0))[8] < 0  # denser: rises
    assert rhs(0.0, x, u, params, Environment(rho_kg_m3=1020.0))[8] > 0  # lighter: sinks
    down = rhs(0.0, x, u, params, Environment(tau_ext_body=(0, 0, 200.0, 0, 0, 0)))
    assert down[8] > 0
    # heave acceleration per newton: the (M^-1)_ww entry of the 5x5 held-surge block
    minv = np.linalg.inv(mass_matrix(params)[1:, 1:])
    assert down[8] == pytest.approx(200.0 * minv[1, 1], rel=1e-12)


# ----------------------------------------------------------------- energy


def _energy(params: NpsAuvParams, x: np.ndarray) -> float:
    nu = x[6:]
    kinetic = 0.5 * nu @ mass_matrix(params) @ nu
    zg_w = params.r_g_m[2] * params.weight_n
    potential = -zg_w * math.cos(x[4]) * math.cos(x[3])  # BG pendulum, W = B
    return float(kinetic + potential)


def test_fossen_rigid_body_terms_conserve_energy_mss2024_signs_do_not() -> None:
    """With the water switched off (all hydrodynamic coefficients, drag and propeller zero)
    the body is a free rigid pendulum: kinetic + BG potential energy is conserved by the
    Newton-Euler terms (C_RB skew-symmetric). The MSS 2024 sign flips of the heave term and
    of (Iz - Ix) p r inject energy. This is why the default convention is Fossen's."""
    dry = HydroCoefficients(**{f.name: 0.0 for f in dataclasses.fields(HydroCoefficients)})
    drifts = {}
    for conv in ("fossen", "mss2024"):
        params = NpsAuvParams(hydro=dry, crossflow_cdy=0.0, crossflow_cdz=0.0,
                              axial_drag_cd0=0.0, hold_u=False, convention=conv)
        x0 = np.array([0, 0, 10, 0.3, -0.2, 0.1, 1.0, 0.2, -0.3, 0.2, 0.15, -0.25])
        traj = _run(FastNpsAuv(params), x0, [0, 0, 0, 0, 0], 20.0, dt_s=0.01)
        e = np.array([_energy(params, row) for row in traj])
        drifts[conv] = float(np.max(np.abs(e - e[0])) / abs(e[0]))
    assert drifts["fossen"] < 1e-9, drifts
    assert drifts["mss2024"] > 1e-3, drifts


# ----------------------------------------------------------------- guards


def test_rhs_is_finite_in_the_guarded_regions() -> None:
    params = NpsAuvParams(hold_u=False)
    model = FastNpsAuv(params)
    for u_m_s, n_rpm in ((0.0, 800.0), (0.0, -1500.0), (1e-12, 1500.0), (0.8, -1500.0),
                         (-0.5, 1500.0), (0.0, 0.0)):
        x = initial_state(params, speed_m_s=u_m_s)
        a = rhs(0.0, x, [0.1, 0.1, 0.1, 0.1, n_rpm], params)
        b = model.rhs(0.0, list(x), [0.1, 0.1, 0.1, 0.1, n_rpm])
        assert np.all(np.isfinite(a)), (u_m_s, n_rpm)
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12)
    # forward thrust at rest accelerates forward; reverse thrust backward
    x0 = initial_state(params, speed_m_s=0.0)
    assert rhs(0.0, x0, [0, 0, 0, 0, 600.0], params)[6] > 0
    assert rhs(0.0, x0, [0, 0, 0, 0, -600.0], params)[6] < 0


# ----------------------------------------------------------------- fast == reference


@pytest.mark.parametrize("convention", ["fossen", "mss2024"])
@pytest.mark.parametrize("hold_u", [True, False])
@pytest.mark.parametrize("general_geometry", [False, True])
def test_fast_matches_reference_to_round_off(convention: str, hold_u: bool,
                                             general_geometry: bool) -> None:
    rng = np.random.default_rng(SEED)
    # general_geometry: CG and CB off the axes, not neutral, 7 strips (exercises every term)
    extra: dict[str, object] = {} if not general_geometry else {
        "r_g_m": (0.05, -0.02, 0.061), "r_b_m": (0.01, 0.015, -0.02), "weight_n": 53600.0,
        "crossflow_strips": 7,
    }
    params = NpsAuvParams(convention=convention, hold_u=hold_u, **extra)  # type: ignore[arg-type]
    model = FastNpsAuv(params)
    scale = np.array([50, 50, 50, 0.5, 0.5, 3, 1, 0.3, 0.3, 0.2, 0.2, 0.2])
    worst = 0.0
    for i in range(150):
        x = rng.normal(size=12) * scale
        x[6] += 1.0
        u = np.r_[rng.uniform(-0.35, 0.35, 4), rng.uniform(-1500, 1500)]
        c = [float(a) for a in rng.normal(size=3) * 0.3]
        t = [float(a) for a in rng.normal(size=6) * 100]
        env = None if i % 3 == 0 else Environment(
            current_ned_m_s=(c[0], c[1], c[2]),
            tau_ext_body=(t[0], t[1], t[2], t[3], t[4], t[5]),
            rho_kg_m3=float(rng.uniform(1000, 1030)),
        )
        ref = rhs(0.0, x, u, params, env)
        fast = np.array(model.rhs(0.0, [float(a) for a in x], [float(a) for a in u], env))
        # componentwise relative error, floored at 1e-6 of the largest term of its group
        floor = np.r_[np.full(6, np.max(np.abs(ref[:6]))), np.full(6, np.max(np.abs(ref[6:])))]
        err = np.max(np.abs(fast - ref) / (np.abs(ref) + 1e-6 * floor))
        worst = max(worst, float(err))
    assert worst < 1e-11, worst  # observed 5e-14 .. 1.5e-12 over seeds


# ----------------------------------------------------------------- validation


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"mass_override_kg": -1.0}, "mass_override_kg"),
    ({"mass_override_kg": math.nan}, "mass_override_kg"),
    ({"length_m": 0.0}, "length_m"),
    ({"length_m": -5.3}, "length_m"),
    ({"weight_n": math.nan}, "weight_n"),
    ({"buoyancy_n": math.inf}, "buoyancy_n"),
    ({"rho_kg_m3": 0.0}, "rho_kg_m3"),
    ({"ixx_kg_m2": -1.0}, "ixx_kg_m2"),
    ({"ixy_kg_m2": 1e6}, "inertia tensor"),
    ({"r_g_m": (0.0, math.nan, 0.061)}, "r_g_m"),
    ({"deflection_limit_rad": 0.0}, "deflection_limit_rad"),
    ({"deflection_limit_rad": math.pi / 2}, "deflection_limit_rad"),
    ({"deflection_limit_rad": -0.1}, "deflection_limit_rad"),
    ({"deflection_limit_rad": math.nan}, "deflection_limit_rad"),
    ({"prop_limit_rpm": 0.0}, "prop_limit_rpm"),
    ({"u_hold_m_s": 0.0}, "u_hold_m_s"),
    ({"crossflow_strips": 0}, "crossflow_strips"),
    ({"convention": "healey"}, "convention"),
    ({"hold_u": 1}, "hold_u"),
])
def test_bad_params_raise_config_error_naming_the_field(kwargs: dict[str, object],
                                                        field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        NpsAuvParams(**kwargs)  # type: ignore[arg-type]


def test_bad_hydro_coefficient_and_environment_raise() -> None:
    with pytest.raises(ConfigError, match="Muw"):
        HydroCoefficients(Muw=math.nan)
    with pytest.raises(ConfigError, match="current_ned_m_s"):
        Environment(current_ned_m_s=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="tau_ext_body"):
        Environment(tau_ext_body=(0, 0, math.inf, 0, 0, 0))
    with pytest.raises(ConfigError, match="rho_kg_m3"):
        Environment(rho_kg_m3=-1.0)
    with pytest.raises(ConfigError, match="shape"):
        rhs(0.0, np.zeros(11), np.zeros(5), NpsAuvParams())


def test_derived_mass_follows_weight() -> None:
    p = NpsAuvParams()
    assert p.mass_kg == pytest.approx(53400 / 9.81)
    assert dataclasses.replace(p, weight_n=60000.0).mass_kg == pytest.approx(60000 / 9.81)
    assert NpsAuvParams(mass_override_kg=5454.54).mass_kg == 5454.54
