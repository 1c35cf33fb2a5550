"""Parameters of the NPS AUV II six-degree-of-freedom model.

The vehicle is the Naval Postgraduate School AUV II of Healey & Lienard
(1993), *Multivariable sliding mode control for autonomous diving and steering
of unmanned underwater vehicles*, IEEE J. Oceanic Eng. 18(3):327-339, as
transcribed in T. I. Fossen's MSS toolbox (``CRAFT/AUV/models/npsauv.m``).
Every number below is from ``shared/reference/npsauv-model.md`` §2.3-§2.4;
the equations that use them are in :mod:`sim.vehicles.npsauv.dynamics` and ``docs/npsauv.md``.

Sign convention (``convention``)
--------------------------------
The current MSS file (2024 rewrite, cross-flow Z sign corrected 2025-06-05)
differs from Fossen's Newton-Euler rigid-body equations in two terms: the
whole heave rigid-body term ``+m(uq - vp + zG(p^2+q^2))`` and the pitch term
``(Iz - Ix)pr`` carry the opposite sign, and its cross-flow pitch integrand is
``-x c (w + xq)/U`` where a drag that opposes the local velocity gives
``+x c (w - xq)/U``.

* ``"fossen"`` (default): the rigid-body terms as derived from Newton-Euler
  about the body origin (Fossen 2021, Ch. 3, Newton-Euler about CO) and cross-flow
  strip forces that oppose the local cross-flow velocity everywhere. These are
  the physically derived equations; the 1994 MSS file (1994 - April 2024) also
  had Fossen's rigid-body signs. The two 2024 sign changes sit exactly where the
  restoring terms were moved out of the Z and M lines into ``gvect``, which
  makes them look like transcription slips rather than modelling choices.
* ``"mss2024"``: the signs of the current MSS file, for comparison with it.

Both conventions use the same coefficients, mass matrix, restoring forces,
propeller model and the same 10-strip midpoint quadrature for the cross-flow
integrals (MSS sums 11 end-point-inclusive samples weighted ``L/10``).

Units are in the field names; the prime (non-dimensional) hydrodynamic
coefficients are dimensionless and are scaled by ``q_k = rho L^k / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, finite_tuple, nonnegative, positive
from ipi_mav.vehicles import NPSAUV_II

__all__ = ["Convention", "HydroCoefficients", "NpsAuvParams"]

Convention = Literal["fossen", "mss2024"]
_CONVENTIONS: tuple[str, ...] = ("fossen", "mss2024")


@dataclass(frozen=True)
class HydroCoefficients:
    """Prime hydrodynamic derivatives of the NPS AUV II (Healey & Lienard 1993).

    Each value multiplies the velocity/deflection product its name spells
    (e.g. ``Muw`` * u w) times the prime scale ``q_k = rho L^k / 2`` that makes
    it a force or moment (reference note §2.4, table column "scale"). Names
    ending in ``dot`` are acceleration derivatives and enter the added-mass
    matrix; names ending in ``n`` are multiplied by the propeller wake factor
    epsilon; ``*db`` coefficients apply to each bow plane (MSS ``*db2``).
    """

    # X (surge)
    Xudot: float = -7.6e-3
    Xvv: float = 5.3e-2
    Xww: float = 1.7e-1
    Xvr: float = 2.0e-2
    Xwq: float = -2.0e-1
    Xvp: float = -3.0e-3
    Xqq: float = -1.5e-2
    Xrr: float = 4.0e-3
    Xpr: float = 7.5e-4
    Xpp: float = 7.0e-3
    Xqds: float = 2.5e-2
    Xqdb: float = -1.3e-3
    Xrdr: float = -1.0e-3
    Xvdr: float = 1.7e-3
    Xwds: float = 4.6e-2
    Xwdb: float = 5.0e-3
    Xdsds: float = -1.0e-2
    Xdrdr: float = -1.0e-2
    Xqdsn: float = 2.0e-3
    Xwdsn: float = 3.5e-3
    Xdsdsn: float = -1.6e-3
    # Y (sway)
    Yvdot: float = -5.5e-2
    Ypdot: float = 1.2e-4
    Yrdot: float = 1.2e-3
    Yv: float = -1.0e-1
    Yvw: float = 6.8e-2
    Yp: float = 3.0e-3
    Yr: float = 3.0e-2
    Yvq: float = 2.4e-2
    Ywp: float = 2.3e-1
    Ywr: float = -1.9e-2
    Ypq: float = 4.0e-3
    Yqr: float = -6.5e-3
    Ydr: float = 2.7e-2
    # Z (heave)
    Zwdot: float = -2.4e-1
    Zqdot: float = -6.8e-3
    Zw: float = -3.0e-1
    Zvv: float = -6.8e-2
    Zq: float = -1.4e-1
    Zvp: float = -4.8e-2
    Zvr: float = 4.5e-2
    Zpp: float = 1.3e-4
    Zpr: float = 6.7e-3
    Zrr: float = -7.4e-3
    Zds: float = -7.3e-2
    Zdb: float = -1.3e-2
    Zqn: float = -2.9e-3
    Zwn: float = -5.1e-3
    Zdsn: float = -1.0e-2
    # K (roll)
    Kvdot: float = 1.2e-4
    Kpdot: float = -1.0e-3
    Krdot: float = -3.4e-5
    Kv: float = 3.1e-3
    Kvw: float = -1.9e-1
    Kp: float = -1.1e-2
    Kr: float = -8.4e-4
    Kvq: float = -5.1e-3
    Kwp: float = -1.3e-4
    Kwr: float = 1.4e-2
    Kpq: float = -6.9e-5
    Kqr: float = 1.7e-2
    Kdb: float = 0.0
    Kpn: float = -5.7e-4
    Kprop: float = 0.0
    # M (pitch)
    Mwdot: float = -6.8e-3
    Mqdot: float = -1.7e-2
    Muw: float = 1.0e-1
    Mvv: float = -2.6e-2
    Muq: float = -6.8e-2
    Mvp: float = 1.2e-3
    Mvr: float = 1.7e-2
    Mpp: float = 5.3e-5
    Mpr: float = 5.0e-3
    Mrr: float = 2.9e-3
    Mds: float = -4.1e-2
    Mdb: float = 3.5e-3
    Mqn: float = -1.6e-3
    Mwn: float = -2.9e-3
    Mdsn: float = -5.2e-3
    # N (yaw)
    Nvdot: float = 1.2e-3
    Npdot: float = -3.4e-5
    Nrdot: float = -3.4e-3
    Nv: float = -7.4e-3
    Nvw: float = -2.7e-2
    Np: float = -8.4e-4
    Nr: float = -1.6e-2
    Nvq: float = -1.0e-2
    Nwp: float = -1.7e-2
    Nwr: float = 7.4e-3
    Npq: float = -2.1e-2
    Nqr: float = 2.7e-3
    Ndr: float = -1.3e-2
    Nprop: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            finite(f"HydroCoefficients.{f.name}", getattr(self, f.name))


@dataclass(frozen=True)
class NpsAuvParams:
    """Physical constants and options of the NPS AUV II model.

    Defaults are the current MSS ``npsauv.m`` values (reference note §2.3):
    L = 5.3 m, W = B = 53 400 N (neutrally buoyant), m = W/g = 5443.4 kg,
    rho = 1025 kg/m^3, r_G = (0, 0, 0.061) m below the centre of buoyancy
    (the body origin), block-shaped cross-flow section 0.53 m x 0.53 m.

    Parameters
    ----------
    length_m : float
        Hull length L (m); the prime scale length.
    weight_n, buoyancy_n : float
        Weight W and buoyancy B (N) at ``rho_kg_m3``. ``W == B`` is neutral.
    gravity_m_s2 : float
        g (m/s^2), used for the mass ``W/g``.
    mass_override_kg : float or None
        Rigid-body mass (kg). ``None`` (default) derives ``m = W/g`` (MSS 2024+);
        the 1994 MSS file used 5454.54 kg. Read the effective mass from
        :attr:`mass_kg`.
    rho_kg_m3 : float
        Water density (kg/m^3) the buoyancy refers to; an
        :class:`~sim.environment.Environment` may override the water density,
        in which case buoyancy scales with it (fixed displaced volume).
    r_g_m, r_b_m : tuple of 3 float
        Centre of gravity and of buoyancy in body axes (m, x fwd, y stbd,
        z down) relative to the body origin CO.
    ixx_kg_m2 ... ixz_kg_m2 : float
        Inertia tensor about CO (kg m^2), in Fossen's sign convention
        ``I_o = [[Ix, -Ixy, -Ixz], [-Ixy, Iy, -Iyz], [-Ixz, -Iyz, Iz]]``.
    crossflow_cdy, crossflow_cdz : float
        Cross-flow drag coefficients (-) in sway and heave.
    crossflow_height_m, crossflow_width_m : float
        Strip height h (for sway) and width b (for heave) (m).
    crossflow_strips : int
        Number of midpoint strips for the cross-flow integrals over the hull.
    axial_drag_cd0 : float
        C_d0 (-), prime axial drag, times ``q2 u^2`` (propeller model).
    prop_advance_m_rad : float
        k in the propeller ratio ``eta_p = k n / u`` (m/rad; n in rad/s);
        the self-propulsion speed is ``u = k n``.
    prop_thrust_coeff : float
        c in ``C_t = (c/2) L^2 eta_p |eta_p|`` (-), the wake-factor model.
    hydro : HydroCoefficients
        The prime hydrodynamic derivatives.
    deflection_limit_rad : float
        Control-surface deflection limit (rad), in (0, pi/2); default 20 deg.
        Used by the actuator model (``sim.actuators``), not clipped by ``rhs``.
    prop_limit_rpm : float
        Shaft-speed limit (rpm), > 0; default 1500.
    hold_u : bool
        True: the surge speed through the water is held at ``u_hold_m_s``
        (a perfect speed loop: the surge equation is dropped, the 5x5 lower
        block of M is solved and the propeller wake factor is 0). False: free
        surge driven by the propeller.
    u_hold_m_s : float
        Held surge speed through the water (m/s), > 0 (the paper: 0.8).
    convention : {"fossen", "mss2024"}
        Sign convention, see the module docstring.
    """

    length_m: float = 5.3
    weight_n: float = 53400.0
    buoyancy_n: float = 53400.0
    gravity_m_s2: float = 9.81
    mass_override_kg: float | None = None
    rho_kg_m3: float = 1025.0
    r_g_m: tuple[float, float, float] = (0.0, 0.0, 0.061)
    r_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ixx_kg_m2: float = 2038.0
    iyy_kg_m2: float = 13587.0
    izz_kg_m2: float = 13587.0
    ixy_kg_m2: float = -13.58
    iyz_kg_m2: float = -13.58
    ixz_kg_m2: float = -13.58
    crossflow_cdy: float = 0.5
    crossflow_cdz: float = 0.6
    crossflow_height_m: float = 0.53
    crossflow_width_m: float = 0.53
    crossflow_strips: int = 10
    axial_drag_cd0: float = 0.00385
    prop_advance_m_rad: float = 0.012
    prop_thrust_coeff: float = 0.008
    hydro: HydroCoefficients = field(default_factory=HydroCoefficients)
    deflection_limit_rad: float = NPSAUV_II.plane_limit_rad
    prop_limit_rpm: float = NPSAUV_II.prop_max_rpm
    hold_u: bool = True
    u_hold_m_s: float = 0.8
    convention: Convention = "fossen"

    def __post_init__(self) -> None:
        for name in ("length_m", "weight_n", "gravity_m_s2", "rho_kg_m3",
                     "ixx_kg_m2", "iyy_kg_m2", "izz_kg_m2", "prop_advance_m_rad",
                     "prop_limit_rpm"):
            positive(f"NpsAuvParams.{name}", getattr(self, name))
        for name in ("buoyancy_n", "crossflow_cdy", "crossflow_cdz", "crossflow_height_m",
                     "crossflow_width_m", "axial_drag_cd0", "prop_thrust_coeff"):
            nonnegative(f"NpsAuvParams.{name}", getattr(self, name))
        for name in ("ixy_kg_m2", "iyz_kg_m2", "ixz_kg_m2"):
            finite(f"NpsAuvParams.{name}", getattr(self, name))
        if self.mass_override_kg is not None:
            positive("NpsAuvParams.mass_override_kg", self.mass_override_kg, "kg")
        finite_tuple("NpsAuvParams.r_g_m", self.r_g_m, 3, "m")
        finite_tuple("NpsAuvParams.r_b_m", self.r_b_m, 3, "m")
        if (isinstance(self.crossflow_strips, bool) or not isinstance(self.crossflow_strips, int)
                or self.crossflow_strips < 1):
            raise ConfigError(
                f"NpsAuvParams.crossflow_strips must be an integer >= 1, "
                f"got {self.crossflow_strips!r}"
            )
        if not isinstance(self.hydro, HydroCoefficients):
            raise ConfigError(
                f"NpsAuvParams.hydro must be a HydroCoefficients, got {type(self.hydro).__name__}"
            )
        lim = finite("NpsAuvParams.deflection_limit_rad", self.deflection_limit_rad, "rad")
        if not 0.0 < lim < math.pi / 2:
            raise ConfigError(
                f"NpsAuvParams.deflection_limit_rad must be in (0, pi/2) rad "
                f"(0..90 deg exclusive), got {self.deflection_limit_rad!r}"
            )
        if not isinstance(self.hold_u, bool):
            raise ConfigError(f"NpsAuvParams.hold_u must be a bool, got {self.hold_u!r}")
        positive("NpsAuvParams.u_hold_m_s", self.u_hold_m_s, "m/s")
        if self.convention not in _CONVENTIONS:
            raise ConfigError(
                f"NpsAuvParams.convention must be one of {_CONVENTIONS}, got {self.convention!r}"
            )
        # The inertia tensor about CO must be positive definite (Sylvester).
        ix, iy, iz = self.ixx_kg_m2, self.iyy_kg_m2, self.izz_kg_m2
        ixy, iyz, ixz = self.ixy_kg_m2, self.iyz_kg_m2, self.ixz_kg_m2
        d2 = ix * iy - ixy * ixy
        d3 = (ix * (iy * iz - iyz * iyz) + ixy * (-ixy * iz - iyz * ixz)
              - ixz * (ixy * iyz + iy * ixz))
        if not (d2 > 0.0 and d3 > 0.0):
            raise ConfigError(
                "NpsAuvParams inertia tensor (ixx..ixz_kg_m2) must be positive definite; "
                f"got Ix={ix}, Iy={iy}, Iz={iz}, Ixy={ixy}, Iyz={iyz}, Ixz={ixz}"
            )

    @property
    def mass_kg(self) -> float:
        """Rigid-body mass (kg): ``mass_override_kg`` if given, else ``W/g``."""
        if self.mass_override_kg is not None:
            return float(self.mass_override_kg)
        return self.weight_n / self.gravity_m_s2

    @property
    def prop_limit_rad_s(self) -> float:
        """Shaft-speed limit in rad/s."""
        return self.prop_limit_rpm * 2.0 * math.pi / 60.0
