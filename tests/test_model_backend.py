"""The two NPS AUV II backends: numba-compiled and pure Python agree, each is deterministic,
and the selection (SimConfig.model_backend, IPI_MAV_MODEL, availability) behaves as documented."""

from __future__ import annotations

import hashlib
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.errors import ConfigError, SimulationError
from sim.core import ActuatorCommand, LoadDisturbance, SimConfig, SimCore
from sim.environment import Environment
from sim.vehicles.npsauv import model_backend
from sim.vehicles.npsauv.dynamics import initial_state, rhs
from sim.vehicles.npsauv.dynamics_fast import FastNpsAuv, KernelConstants
from sim.vehicles.npsauv.model_backend import make_model, resolve_model_backend
from sim.vehicles.npsauv.params import NpsAuvParams

REPO = Path(__file__).resolve().parents[1]

numba_only = pytest.mark.skipif(not model_backend.numba_available(),
                                reason="numba is not installed (optional backend)")

_ENVS = [
    None,
    Environment(current_ned_m_s=(0.3, -0.2, 0.05),
                tau_ext_body=(20.0, -5.0, 60.0, 3.0, -40.0, 8.0)),
    Environment(rho_kg_m3=1000.0),
]


def _random_cases(rng: np.random.Generator, n: int) -> list[tuple[list[float], list[float]]]:
    """States and inputs spread over the flight envelope (attitude, rates, planes, rpm)."""
    cases = []
    for _ in range(n):
        x = [float(v) for v in (
            rng.normal(0, 50), rng.normal(0, 50), rng.uniform(0, 100),
            rng.uniform(-0.6, 0.6), rng.uniform(-0.8, 0.8), rng.uniform(-3.1, 3.1),
            rng.uniform(-0.5, 2.0), rng.normal(0, 0.3), rng.normal(0, 0.3),
            rng.normal(0, 0.2), rng.normal(0, 0.2), rng.normal(0, 0.2))]
        u = [float(v) for v in (*rng.uniform(-0.35, 0.35, 4), rng.uniform(-1500, 1500))]
        cases.append((x, u))
    return cases


def _jit(params: NpsAuvParams) -> model_backend.VehicleModel:
    from sim.vehicles.npsauv.dynamics_jit import JitNpsAuv

    return JitNpsAuv(params)


@numba_only
@pytest.mark.parametrize("convention", ["fossen", "mss2024"])
@pytest.mark.parametrize("hold_u", [True, False])
def test_numba_step_and_rhs_match_the_python_kernel(convention: str, hold_u: bool) -> None:
    """Same arithmetic, so the same result to round-off per step (in practice bit for bit);
    and both are the reference model (numpy sim.vehicles.npsauv.dynamics.rhs) to 1e-11."""
    params = NpsAuvParams(hold_u=hold_u, convention=convention)  # type: ignore[arg-type]
    py, nb = FastNpsAuv(params), _jit(params)
    rng = np.random.default_rng(8)
    for env in _ENVS:
        for x, u in _random_cases(rng, 40):
            a = py.rk4_step(0.0, x, u, 0.01, env)
            b = nb.rk4_step(0.0, x, u, 0.01, env)
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15)
            da, db = py.rhs(0.0, x, u, env), nb.rhs(0.0, x, u, env)
            np.testing.assert_allclose(db, da, rtol=1e-12, atol=1e-15)
            ref = rhs(0.0, np.array(x), np.array(u), params, env if env is not None else
                      Environment())
            np.testing.assert_allclose(db, ref, rtol=1e-11, atol=1e-11)


@numba_only
def test_numba_trajectory_is_bit_identical_to_python() -> None:
    """Over 20 s of an excited manoeuvre (turning, rolling, all planes, free surge, current
    and load) the two backends give the same floats. This is what lets a lockstep run's
    outputs not depend on the backend (docs: sim.vehicles.npsauv.model_backend); if a platform's
    compiler
    or libm breaks it, that claim must become "to round-off"."""
    params = NpsAuvParams(hold_u=False)
    env = _ENVS[1]
    py, nb = FastNpsAuv(params), _jit(params)
    x = [0.0, 0.0, 20.0, 0.15, -0.1, 0.3, 1.2, 0.1, 0.05, 0.05, -0.04, 0.06]
    y = list(x)
    yaw_rate_max = 0.0
    for k in range(2000):
        u = [0.2 * math.sin(k / 90), -0.15, 0.1, -0.05, 900.0 + 300 * math.cos(k / 300)]
        x = py.rk4_step(0.0, x, u, 0.01, env)
        y = nb.rk4_step(0.0, y, u, 0.01, env)
        yaw_rate_max = max(yaw_rate_max, abs(x[11]))
    assert y == x
    # it did manoeuvre: turned both ways, changed depth and speed
    assert yaw_rate_max > 0.05 and abs(x[2] - 20.0) > 0.5 and abs(x[6] - 1.2) > 0.05, x


@numba_only
def test_numba_accepts_ints_and_numpy_scalars() -> None:
    params = NpsAuvParams()
    nb = _jit(params)
    x = [float(v) for v in initial_state(params, depth_m=10.0)]
    u = [0.0, 0.05, 0.0, 0.0, 600.0]
    ref = nb.rk4_step(0.0, x, u, 0.01)
    x_mixed: list[float] = [int(v) if v == int(v) else np.float64(v) for v in x]
    assert nb.rk4_step(0, x_mixed, [0, 0.05, 0, 0, 600], 0.01) == ref
    assert all(type(v) is float for v in ref)


@numba_only
def test_numba_raises_the_same_singularity_error() -> None:
    params = NpsAuvParams()
    x = [float(v) for v in initial_state(params)]
    x[4] = math.pi / 2  # pitch exactly 90 deg: the zyx kinematics are singular
    msgs = []
    for model in (FastNpsAuv(params), _jit(params)):
        with pytest.raises(SimulationError, match="singular") as exc:
            model.rk4_step(0.0, x, [0.0] * 5, 0.01)
        msgs.append(str(exc.value))
        with pytest.raises(SimulationError, match="singular"):
            model.rhs(0.0, x, [0.0] * 5)
    assert msgs[0] == msgs[1]


@numba_only
def test_the_coefficient_layout_fits_kernel_constants() -> None:
    """deriv unpacks its constants by position from a tuple (Python) or the head of the
    coefficient array (numba): the array layout must hold exactly KernelConstants' fields."""
    from sim.vehicles.npsauv import dynamics_jit

    assert KernelConstants._fields[-1] == "stations"
    assert len(KernelConstants._fields) - 1 == dynamics_jit._N_CONST


@numba_only
def test_the_cached_step_is_pinned_to_the_deriv_source() -> None:
    """numba keys _rk4's cache by sim/vehicles/npsauv/dynamics_jit.py alone, but _rk4 carries the
    code of
    sim.vehicles.npsauv.dynamics_fast.deriv: after any edit of deriv, DERIV_SOURCE_SHA256 must be
    updated
    (which also invalidates the stale cache file)."""
    from sim.vehicles.npsauv import dynamics_jit

    assert dynamics_jit.deriv_source_sha256() == dynamics_jit.DERIV_SOURCE_SHA256, (
        "sim.vehicles.npsauv.dynamics_fast.deriv changed: set DERIV_SOURCE_SHA256 in "
        "sim/vehicles/npsauv/dynamics_jit.py to "
        f"{dynamics_jit.deriv_source_sha256()!r}")


def _flight_digest(backend: str, seed: int) -> str:
    """sha256 of every sensor sample, every truth state and the final state of a flight."""
    core = SimCore(SimConfig(seed=seed, surge="free", model_backend=backend,  # type: ignore[arg-type]
                             environment=Environment(current_ned_m_s=(0.1, 0.05, 0.0)),
                             disturbance=LoadDisturbance(start_s=2.0, stern_offset_rad=0.02)))
    assert core.model_backend == backend
    h = hashlib.sha256()
    for k in range(1500):
        h.update(repr(core.sensors()).encode())
        h.update(repr(core.truth()).encode())
        core.set_command(ActuatorCommand(rudder_rad=0.1 * math.sin(k / 100),
                                         stern_rad=0.1 * math.cos(k / 150), prop_rpm=800.0))
        core.advance(0.01 if k % 5 else 0.03)
    h.update(repr(core.state_vector().tolist()).encode())
    return h.hexdigest()


@pytest.mark.parametrize("backend", ["python", pytest.param("numba", marks=numba_only)])
def test_each_backend_is_bit_reproducible(backend: str) -> None:
    assert _flight_digest(backend, 4) == _flight_digest(backend, 4)
    assert _flight_digest(backend, 4) != _flight_digest(backend, 5)  # the seed matters


@numba_only
def test_simcore_outputs_do_not_depend_on_the_backend() -> None:
    assert _flight_digest("numba", 9) == _flight_digest("python", 9)


_CHILD = """
import hashlib, sys
from sim.core import ActuatorCommand, SimConfig, SimCore
core = SimCore(SimConfig(seed=2, model_backend="numba"))
h = hashlib.sha256()
for k in range(300):
    h.update(repr(core.sensors()).encode())
    core.set_command(ActuatorCommand(stern_rad=0.1, rudder_rad=0.05, prop_rpm=700.0))
    core.advance(0.01)
print(core.model_backend, h.hexdigest())
"""


def _child_flight_in_python() -> str:
    """The digest _CHILD prints, flown here with the Python backend."""
    core = SimCore(SimConfig(seed=2, model_backend="python"))
    h = hashlib.sha256()
    for _ in range(300):
        h.update(repr(core.sensors()).encode())
        core.set_command(ActuatorCommand(stern_rad=0.1, rudder_rad=0.05, prop_rpm=700.0))
        core.advance(0.01)
    return h.hexdigest()


@numba_only
def test_concurrent_cold_compiles_share_the_cache_safely(tmp_path: Path) -> None:
    """Two processes compile into one empty numba cache at the same time, a third loads
    what they wrote: all three fly the same bytes, the same as the Python backend."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"),
           "PYTHONPATH": str(REPO)}
    env.pop("IPI_MAV_MODEL", None)
    cmd = [sys.executable, "-c", _CHILD]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=240)
        assert p.returncode == 0, err
        outs.append(out.split())
    assert list((tmp_path / "numba-cache").rglob("*.nbi")), "nothing was cached"
    warm = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120, check=True)
    outs.append(warm.stdout.split())
    assert outs == [["numba", _child_flight_in_python()]] * 3


_STALE_CHILD = """
import hashlib, logging
logging.basicConfig(level=logging.WARNING)
from sim.vehicles.npsauv import dynamics_jit
dynamics_jit.DERIV_SOURCE_SHA256 = "0" * 64  # as if deriv had been edited since
""" + _CHILD


@numba_only
def test_a_changed_deriv_is_compiled_without_the_cache(tmp_path: Path) -> None:
    """When deriv's source no longer matches the pinned hash, the RK4 step is compiled
    fresh (a warning says so), not loaded from a cache that may hold the old equations;
    it still flies the Python backend's bytes."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"),
           "PYTHONPATH": str(REPO)}
    env.pop("IPI_MAV_MODEL", None)
    out = subprocess.run([sys.executable, "-c", _STALE_CHILD], env=env, capture_output=True,
                         text=True, timeout=240, check=True)
    assert "compiling the RK4 step without numba's cache" in out.stderr
    cached = sorted(p.name for p in (tmp_path / "numba-cache").rglob("*.nbi"))
    assert cached and all("deriv" in name for name in cached), cached  # no _rk4 file
    assert out.stdout.split() == ["numba", _child_flight_in_python()]


# ---------------------------------------------------------------- selection


def test_explicit_choice_wins_over_the_environment_variable() -> None:
    env = {"IPI_MAV_MODEL": "numba"}
    assert resolve_model_backend("python", environ=env) == "python"
    assert isinstance(make_model(NpsAuvParams(), "python", environ=env), FastNpsAuv)


def test_auto_reads_the_environment_variable_then_availability(
        monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_model_backend("auto", environ={"IPI_MAV_MODEL": " Python "}) == "python"
    monkeypatch.setattr(model_backend, "numba_available", lambda: True)
    assert resolve_model_backend("auto", environ={}) == "numba"
    assert resolve_model_backend("auto", environ={"IPI_MAV_MODEL": "auto"}) == "numba"
    monkeypatch.setattr(model_backend, "numba_available", lambda: False)
    assert resolve_model_backend("auto", environ={}) == "python"


def test_numba_requested_but_missing_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(model_backend, "numba_available", lambda: False)
    with pytest.raises(ConfigError, match=r"numba is not installed.*IPI_MAV_MODEL=python"):
        resolve_model_backend("numba", environ={})
    with pytest.raises(ConfigError, match="numba is not installed"):
        resolve_model_backend("auto", environ={"IPI_MAV_MODEL": "numba"})


@pytest.mark.parametrize(("requested", "environ", "name"), [
    ("fortran", {}, "model_backend"),
    ("auto", {"IPI_MAV_MODEL": "jit"}, "IPI_MAV_MODEL"),
])
def test_unknown_backend_names_the_setting(requested: str, environ: dict[str, str],
                                           name: str) -> None:
    with pytest.raises(ConfigError, match=f"{name}=.*must be one of"):
        resolve_model_backend(requested, environ=environ)  # type: ignore[arg-type]


def test_simconfig_rejects_an_unknown_backend() -> None:
    with pytest.raises(ConfigError, match="model_backend='gpu'"):
        SimConfig(model_backend="gpu")  # type: ignore[arg-type]


def test_auto_falls_back_to_python_when_numba_breaks(monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    """An installed numba that fails to import must not stop an "auto" run; explicit
    "numba" must say what failed."""
    monkeypatch.setattr(model_backend, "numba_available", lambda: True)
    # import raises ImportError
    monkeypatch.setitem(sys.modules, "sim.vehicles.npsauv.dynamics_jit", None)
    with caplog.at_level(logging.WARNING, logger="sim.vehicles.npsauv.model_backend"):
        model = make_model(NpsAuvParams(), "auto", environ={})
    assert isinstance(model, FastNpsAuv)
    assert "using the pure-Python model" in caplog.text
    with pytest.raises(ImportError):
        make_model(NpsAuvParams(), "numba", environ={})


def test_ipdt_vehicle_has_no_model_backend() -> None:
    assert SimCore(SimConfig(vehicle="ipdt")).model_backend is None


# ------------------------------------------------- the sim process's default


@pytest.mark.parametrize(("lockstep", "duration_s", "expected"), [
    (True, 60.0, "auto"),       # long enough to earn back numba's import
    (True, 3000.0, "auto"),
    (True, 59.9, "python"),     # too short
    (True, None, "python"),     # open-ended: a process for ground stations
    (False, 600.0, "python"),   # real time: numba's speed buys nothing
])
def test_the_process_default_takes_numba_for_long_lockstep_flights(
        monkeypatch: pytest.MonkeyPatch, lockstep: bool, duration_s: float | None,
        expected: str) -> None:
    monkeypatch.setattr(model_backend, "numba_available", lambda: True)
    assert model_backend.default_process_backend(
        lockstep=lockstep, duration_s=duration_s, environ={}) == expected
    assert model_backend.NUMBA_DEFAULT_MIN_S == 60.0


def test_the_process_default_without_numba_or_with_the_environment_variable(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(model_backend, "numba_available", lambda: False)
    assert model_backend.default_process_backend(
        lockstep=True, duration_s=600.0, environ={}) == "python"
    # IPI_MAV_MODEL decides whenever it is set, for any flight
    env = {"IPI_MAV_MODEL": "python"}
    assert model_backend.default_process_backend(
        lockstep=False, duration_s=None, environ=env) == "auto"
    assert resolve_model_backend("auto", environ=env) == "python"


@pytest.mark.parametrize(("duration_s", "lockstep", "expected"), [
    (60.0, True, "auto"), (20.0, True, "python"), (600.0, False, "python")])
def test_run_specs_and_the_sim_command_line_share_the_default(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, duration_s: float, lockstep: bool,
        expected: str) -> None:
    """``ipi-mav run``'s specs (``flight_configs``) and ``ipi-mav sim``'s options pick the
    backend by the same rule; an explicit choice wins in both."""
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.cli import build_parser
    from ipi_mav.commands import sim as sim_command
    from ipi_mav.experiments.specs import RunSpec, flight_configs

    monkeypatch.delenv("IPI_MAV_MODEL", raising=False)
    monkeypatch.setattr(model_backend, "numba_available", lambda: True)
    spec = RunSpec(schedule=parse_depth_steps("0:20"), duration_s=duration_s,
                   lockstep=lockstep)
    assert flight_configs(spec, work=tmp_path).sim.process.sim.model_backend == expected
    explicit = RunSpec(schedule=parse_depth_steps("0:20"), duration_s=duration_s,
                       lockstep=lockstep, model_backend="python")
    assert flight_configs(explicit, work=tmp_path).sim.process.sim.model_backend == "python"
    argv = ["--duration-s", str(duration_s), *(() if lockstep else ("--realtime",))]
    args = build_parser().parse_args(["sim", *argv])
    assert sim_command.setup_from_args(args).process.sim.model_backend == expected
