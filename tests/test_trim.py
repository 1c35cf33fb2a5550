"""Trim, linearisation and the steady dive: the simulator against the hand derivation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError, SimulationError
from sim.environment import Environment
from sim.integrate import rk4_step
from sim.vehicles.npsauv.dynamics import mass_matrix, prime_scales, rhs
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv
from sim.vehicles.npsauv.params import NpsAuvParams
from sim.vehicles.npsauv.trim import dive_rate_gain, linearize, steady_dive, trim_level

STEP_RAD = 0.03491  # the paper's 2 deg stern-plane step


def _run(model: FastNpsAuv, x0: np.ndarray, u: list[float] | np.ndarray, t_end_s: float,
         dt_s: float = 0.02) -> np.ndarray:
    x = [float(a) for a in x0]
    uu = [float(a) for a in u]
    out = [x]
    for k in range(round(t_end_s / dt_s)):
        x = model.rk4_step(k * dt_s, x, uu, dt_s)
        out.append(x)
    return np.array(out)


# ------------------------------------------------------------------- level trim


@pytest.mark.parametrize("hold_u", [True, False])
def test_level_trim_at_neutral_buoyancy_stays_level(hold_u: bool) -> None:
    """Zero planes, zero pitch; 60 s at held (or propeller) speed: depth and pitch constant."""
    params = NpsAuvParams(hold_u=hold_u)
    trim = trim_level(params, depth_m=10.0)
    assert trim.pitch_rad == pytest.approx(0.0, abs=1e-12)
    assert trim.stern_plane_rad == pytest.approx(0.0, abs=1e-12)
    traj = _run(FastNpsAuv(params), trim.x, trim.u, 60.0)
    assert np.max(np.abs(traj[:, 2] - 10.0)) < 1e-9
    assert np.max(np.abs(traj[:, 4])) < 1e-12
    assert np.max(np.abs(traj[:, 6] - 0.8)) < 1e-9  # and the speed holds


@pytest.mark.parametrize("hold_u", [True, False])
def test_trim_of_a_heavy_vehicle_flies_level(hold_u: bool) -> None:
    """100 N negatively buoyant: the trim finds pitch, heave and stern plane that hold depth."""
    params = NpsAuvParams(weight_n=53500.0, hold_u=hold_u)
    trim = trim_level(params, depth_m=10.0)
    assert trim.residual < 1e-9
    # nose up, so the hull's own lift (Z'w u w with w > 0) carries the extra weight
    assert trim.pitch_rad > 0 and trim.heave_m_s > 0
    traj = _run(FastNpsAuv(params), trim.x, trim.u, 60.0)
    assert np.max(np.abs(traj[:, 2] - 10.0)) < 1e-4
    assert np.max(np.abs(traj[:, 4] - trim.pitch_rad)) < 1e-6


def test_trim_beyond_the_plane_limits_is_refused() -> None:
    """2 kN heavy at 0.5 m/s: the planes would have to exceed 20 deg, so there is no trim."""
    with pytest.raises(SimulationError, match="limits"):
        trim_level(NpsAuvParams(weight_n=55400.0, u_hold_m_s=0.5))


def test_trim_rejects_inconsistent_requests() -> None:
    with pytest.raises(ConfigError, match="u_hold_m_s"):
        trim_level(NpsAuvParams(), speed_m_s=1.2)
    with pytest.raises(ConfigError, match="current"):
        trim_level(NpsAuvParams(), env=Environment(current_ned_m_s=(0.1, 0.0, 0.0)))


# ------------------------------------------------------------------- steady dive


def test_hand_derived_gain_at_the_papers_speed() -> None:
    """Kp = -(Z'ds/Z'w) u - q3 u^3 (M'ds - M'uw Z'ds/Z'w) / (zG W): by hand, 0.589 at 0.8 m/s."""
    p = NpsAuvParams()
    _, q3, _, _ = prime_scales(5.3, 1025.0)
    by_hand = -0.8 * 0.073 / 0.3 + q3 * 0.8**3 * (0.041 + 0.1 * 0.073 / 0.3) / (0.061 * 53400)
    assert dive_rate_gain(p, 0.8) == pytest.approx(by_hand, rel=1e-12)
    assert dive_rate_gain(p, 0.8) == pytest.approx(0.5889, abs=1e-4)


@pytest.mark.parametrize(("speed", "t_end", "dt"), [(0.8, 250.0, 0.05), (1.5, 320.0, 0.05)])
def test_simulated_steady_dive_matches_the_hand_derivation(speed: float, t_end: float,
                                                           dt: float) -> None:
    params = NpsAuvParams(u_hold_m_s=speed)
    model = FastNpsAuv(params)
    trim = trim_level(params, depth_m=20.0)
    u = trim.u.copy()
    u[1] += STEP_RAD
    traj = _run(model, trim.x, u, t_end, dt)
    d_dot = model.rhs(0.0, list(traj[-1]), list(u))[2]
    exact = steady_dive(params, stern_plane_rad=STEP_RAD)
    assert d_dot == pytest.approx(exact.depth_rate_m_s, rel=2e-5)
    assert traj[-1, 4] == pytest.approx(exact.pitch_rad, rel=2e-5)
    assert traj[-1, 8] == pytest.approx(exact.heave_m_s, rel=2e-5)
    # the first-order (IPDT) gain is within the small-angle/cross-flow corrections
    assert d_dot == pytest.approx(dive_rate_gain(params) * STEP_RAD, rel=3e-3)
    # the same from the depth record: slope over the last 20 s
    n = round(20.0 / dt)
    assert (traj[-1, 2] - traj[-1 - n, 2]) / 20.0 == pytest.approx(d_dot, rel=1e-4)


def test_stern_plane_authority_reverses_at_low_speed() -> None:
    """Below u* = sqrt((Z'ds/Z'w) zG W / (q3 (M'uw Z'ds/Z'w - M'ds))) ~ 0.40 m/s the BG moment
    wins: a positive stern plane makes the vehicle climb, as the hand formula predicts."""
    params = NpsAuvParams(u_hold_m_s=0.3)
    assert dive_rate_gain(params) < 0
    model = FastNpsAuv(params)
    trim = trim_level(params, depth_m=20.0)
    traj = _run(model, trim.x, [0.0, STEP_RAD, 0.0, 0.0, 0.0], 400.0, 0.05)
    d_dot = model.rhs(0.0, list(traj[-1]), [0.0, STEP_RAD, 0.0, 0.0, 0.0])[2]
    assert d_dot < 0
    assert d_dot == pytest.approx(steady_dive(params, stern_plane_rad=STEP_RAD).depth_rate_m_s,
                                  rel=1e-3)
    assert traj[-1, 2] < 20.0


def test_steady_dive_does_not_depend_on_the_sign_convention() -> None:
    """The disputed terms (m u q, (Iz - Ix) p r, the w q cross-flow term) vanish at q = p = 0,
    so the identified Kp is the same under both conventions; only the transient differs."""
    res = {}
    for conv in ("fossen", "mss2024"):
        params = NpsAuvParams(u_hold_m_s=0.8, convention=conv)
        model = FastNpsAuv(params)
        trim = trim_level(params, depth_m=20.0)
        traj = _run(model, trim.x, [0.0, STEP_RAD, 0.0, 0.0, 0.0], 300.0, 0.05)
        res[conv] = (model.rhs(0.0, list(traj[-1]), [0.0, STEP_RAD, 0.0, 0.0, 0.0])[2],
                     traj[round(10 / 0.05), 2])
    assert res["fossen"][0] == pytest.approx(res["mss2024"][0], rel=1e-5)
    assert res["fossen"][1] != pytest.approx(res["mss2024"][1], rel=1e-4)


# ------------------------------------------------------------------- linearisation


def _analytic_vertical_jacobian(params: NpsAuvParams) -> tuple[np.ndarray, np.ndarray]:
    """A, B at level trim (held speed) written from the coefficient tables by hand.

    Force derivatives (N per unit) of the Z and M equations at w = q = theta = 0:
      dZ/dw = q2 Z'w u,  dZ/dq = q3 Z'q u + m u (rigid body, Fossen),  dZ/dtheta = 0 (W = B)
      dM/dw = q3 M'uw u, dM/dq = q4 M'uq u,  dM/dtheta = -zG W
      dZ/dds = q2 Z'ds u^2, dM/dds = q3 M'ds u^2; per bow plane q2 Z'db u^2, q3 M'db u^2
    Every other force derivative vanishes at the trim point. The accelerations are
    M5^-1 times these (M5: the lower 5x5 block of M, which couples pitch to roll and
    yaw through the products of inertia).
    """
    c = params.hydro
    u = params.u_hold_m_s
    q2, q3, q4, _ = prime_scales(params.length_m, params.rho_kg_m3)
    m = params.mass_kg
    zgw = params.r_g_m[2] * params.weight_n
    rb = m * u if params.convention == "fossen" else -m * u
    # rows: Y, Z, K, M, N ; columns of x: theta(4), w(8), q(10) ; of u: ds(1), dbp(2), dbs(3)
    f_x = np.zeros((5, 12))
    f_x[1, 8], f_x[1, 10] = q2 * c.Zw * u, q3 * c.Zq * u + rb
    f_x[3, 8], f_x[3, 10], f_x[3, 4] = q3 * c.Muw * u, q4 * c.Muq * u, -zgw
    f_u = np.zeros((5, 5))
    f_u[1, 1], f_u[3, 1] = q2 * c.Zds * u**2, q3 * c.Mds * u**2
    f_u[1, 2] = f_u[1, 3] = q2 * c.Zdb * u**2
    f_u[3, 2] = f_u[3, 3] = q3 * c.Mdb * u**2
    minv = np.linalg.inv(mass_matrix(params)[1:, 1:])
    a = np.zeros((12, 12))
    b = np.zeros((12, 5))
    a[7:12] = minv @ f_x
    b[7:12] = minv @ f_u
    return a, b


@pytest.mark.parametrize("convention", ["fossen", "mss2024"])
def test_linearisation_matches_the_hand_jacobian(convention: str) -> None:
    params = NpsAuvParams(convention=convention)  # type: ignore[arg-type]
    trim = trim_level(params, depth_m=10.0)
    lin = linearize(params, trim.x, trim.u)
    a_hand, b_hand = _analytic_vertical_jacobian(params)
    # vertical-plane columns (theta, w, q) and the plane inputs, velocity rows
    for col in (4, 8, 10):
        np.testing.assert_allclose(lin.a[7:12, col], a_hand[7:12, col], rtol=1e-6,
                                   atol=1e-9 * np.max(np.abs(a_hand[7:12, col])))
    for col in (1, 2, 3):
        np.testing.assert_allclose(lin.b[7:12, col], b_hand[7:12, col], rtol=1e-6,
                                   atol=1e-9 * np.max(np.abs(b_hand[7:12, col])))
    # kinematics: D_dot = -u theta + w, theta_dot = q
    assert lin.a[2, 4] == pytest.approx(-0.8, rel=1e-8)
    assert lin.a[2, 8] == pytest.approx(1.0, rel=1e-8)
    assert lin.a[4, 10] == pytest.approx(1.0, rel=1e-8)
    # the finite differences are converged: a 100x smaller step gives the same Jacobian
    fine = linearize(params, trim.x, trim.u, rel_step=1e-8)
    np.testing.assert_allclose(fine.a, lin.a, rtol=1e-5, atol=1e-9)


def test_straight_flight_is_stable_and_the_linear_model_gives_the_same_gain() -> None:
    params = NpsAuvParams()
    trim = trim_level(params, depth_m=10.0)
    lin = linearize(params, trim.x, trim.u)
    # integrators N, E, D, psi and the unread surge state are zero eigenvalues; all else stable
    eig = np.linalg.eigvals(lin.a)
    assert np.sum(np.abs(eig) < 1e-9) == 5
    assert np.all(eig.real[np.abs(eig) >= 1e-9] < -0.05)
    # steady state of the non-integrating states under a stern-plane step
    s = [3, 4, 7, 8, 9, 10, 11]  # phi, theta, v, w, p, q, r
    z = np.linalg.solve(lin.a[np.ix_(s, s)], -lin.b[s, 1])
    kp_lin = float(lin.a[2, s] @ z + lin.b[2, 1])
    assert kp_lin == pytest.approx(dive_rate_gain(params), rel=1e-6)


def test_linear_model_tracks_the_nonlinear_response_to_a_small_step() -> None:
    params = NpsAuvParams()
    trim = trim_level(params, depth_m=10.0)
    lin = linearize(params, trim.x, trim.u)
    du = np.zeros(5)
    du[1] = math.radians(0.5)

    def f_lin(t_s: float, dx: np.ndarray, dv: np.ndarray) -> np.ndarray:
        out: np.ndarray = lin.a @ dx + lin.b @ dv
        return out

    dt = 0.1
    dx = np.zeros(12)
    for k in range(600):
        dx = rk4_step(f_lin, k * dt, dx, du, dt)
    traj = _run(FastNpsAuv(params), trim.x, trim.u + du, 60.0, dt)
    depth_change = traj[-1, 2] - 10.0
    assert depth_change > 0.2
    assert dx[2] == pytest.approx(depth_change, rel=5e-3)
    assert dx[4] == pytest.approx(traj[-1, 4], rel=5e-3)
    # sanity on the reference rhs at the same point
    assert np.all(np.isfinite(rhs(0.0, traj[-1], trim.u + du, params)))


def test_free_surge_time_constant_is_the_published_68_s() -> None:
    """Free surge at the propeller speed: du/dt = -(2 q2 Cd0 u / M11) du, T ~ 68 s at 0.8 m/s
    (reference §2.2); the exact figure uses (M^-1)_11, which the surge-pitch coupling
    M15 = m zG changes only slightly."""
    params = NpsAuvParams(hold_u=False)
    trim = trim_level(params, depth_m=10.0)
    lin = linearize(params, trim.x, trim.u)
    q2, _, _, _ = prime_scales(params.length_m, params.rho_kg_m3)
    drag_slope = 2.0 * q2 * params.axial_drag_cd0 * 0.8  # N per m/s
    minv = np.linalg.inv(mass_matrix(params))
    assert lin.a[6, 6] == pytest.approx(-drag_slope * minv[0, 0], rel=1e-6)
    assert -1.0 / lin.a[6, 6] == pytest.approx(68.0, rel=0.02)
    # the propeller moves the surge speed: du_dot/dn > 0 (per rpm)
    assert lin.b[6, 4] > 0
