"""NPS AUV II right-hand side and RK4 step compiled with numba: the optional fast backend.

numba compiles :func:`sim.vehicles.npsauv.dynamics_fast.deriv`, the very function the pure-Python
backend calls (so there is one source of the equations; read
:mod:`sim.vehicles.npsauv.dynamics_fast`
and the reference :func:`sim.vehicles.npsauv.dynamics.rhs` for the model, the state and input
layout,
hold-u mode and the singularity guards), and an RK4 step around it: one whole step
(four right-hand-side evaluations) is a single compiled call. A test asserts that both
backends agree bit for bit over random states, inputs, both sign conventions, both
surge modes, currents and external loads, and over whole flights.

Compilation and its cache
-------------------------
Importing this module imports numba (about 0.3 s; with the compiled step loaded, numba
and its LLVM library add about 80-100 MB of shared, file-backed pages and about 35 MB of
private memory to the process: a sim process's peak RSS goes from about 45 to about
165 MB); nothing is compiled at import. The first :class:`JitNpsAuv` of a process
compiles :func:`_rk4` (a few seconds) or, normally, loads it from numba's on-disk
cache (``cache=True``: ``sim/__pycache__/dynamics_fast.deriv-*.nbi|nbc`` and
``dynamics_jit._rk4-*`` next to the sources, or numba's user-wide cache directory where
that is not writable). numba writes cache files through a temporary file and an atomic
rename, so sweep workers that compile at the same time are safe (each may compile;
every one loads a complete file). numba keys each cache file by its own source file's
modification time, numba's version and the CPU; ``_rk4`` also carries ``deriv``'s code,
from the other file, so :data:`DERIV_SOURCE_SHA256` pins the ``deriv`` source it was
cached against (on a mismatch it is compiled without the cache). Every constant the
compiled code depends on is passed in at run time (the coefficient array), never baked
in.

Determinism
-----------
No ``fastmath`` (no reassociation, no fused multiply-add contraction), the same
expression order as the Python kernel, and ``error_model="numpy"`` (no division can
reach zero: every divisor is guarded as in the Python kernel), so a step is a pure
function of its inputs and a run is bit-reproducible run to run.

Use :func:`sim.vehicles.npsauv.model_backend.make_model` to pick a backend; this module raises
``ImportError`` when numba is not installed.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import inspect
import logging
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipi_mav.errors import ConfigError
from sim.environment import Environment
from sim.vehicles.npsauv.dynamics_fast import KernelInputs, deriv, singular_error
from sim.vehicles.npsauv.params import NpsAuvParams

__all__ = ["JitNpsAuv"]

# numba has no type information: import it as a plain module (an ImportError here means
# "numba is not installed", which sim.vehicles.npsauv.model_backend turns into the pure-Python
# backend).
numba: Any = importlib.import_module("numba")

_log = logging.getLogger(__name__)

_N_CONST = 142
# coefficient array layout: [constants (142) | current NED (3) | tau_ext body (6) |
# U_EPS_M_S, COS_THETA_MIN, rpm -> rad/s | cross-flow stations (n)]: deriv's k | env | stations
_I_ENV = _N_CONST
_I_STATIONS = _N_CONST + 12

#: SHA-256 of the source of :func:`sim.vehicles.npsauv.dynamics_fast.deriv` that the cached
#: ``_rk4`` and
#: ``_rhs`` were written against. numba keys a cache file by its own source file only, and
#: the compiled ``_rk4`` carries ``deriv``'s machine code from another file, so a change
#: there would not reach a cached ``_rk4``. Where the hash differs, the two are compiled
#: without the cache (correct, slower to start) and a test fails until this is updated
#: (which also changes this file, so numba drops the stale cache).
DERIV_SOURCE_SHA256 = "b652af265162b0de4d5a284433926cc7d39c3d2d09190bc9b6cce48db0cfc7c1"


def deriv_source_sha256() -> str:
    """SHA-256 (hex) of the source text of :func:`sim.vehicles.npsauv.dynamics_fast.deriv` (""
    without source)."""
    try:
        source = inspect.getsource(deriv)
    except (OSError, TypeError):  # installed without .py files: never trust the cache
        return ""
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


def _rk4(x: Any, u: Any, coef: Any, h: float) -> Any:
    """One classical RK4 step: the new state (12) and the singular pitch (NaN when regular).

    The arithmetic of :meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step` (``_axpy`` for
    the
    stage states, ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``); numba-compiled (``_rk4_jit``).
    """
    z = math.nan
    hh = 0.5 * h
    k, e, st = coef[:_I_ENV], coef[_I_ENV:_I_STATIONS], coef[_I_STATIONS:]
    a, bad = _deriv_jit(x, u, k, e, st)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x2 = (x[0] + hh * a[0], x[1] + hh * a[1], x[2] + hh * a[2], x[3] + hh * a[3],
          x[4] + hh * a[4], x[5] + hh * a[5], x[6] + hh * a[6], x[7] + hh * a[7],
          x[8] + hh * a[8], x[9] + hh * a[9], x[10] + hh * a[10], x[11] + hh * a[11])
    b, bad = _deriv_jit(x2, u, k, e, st)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x3 = (x[0] + hh * b[0], x[1] + hh * b[1], x[2] + hh * b[2], x[3] + hh * b[3],
          x[4] + hh * b[4], x[5] + hh * b[5], x[6] + hh * b[6], x[7] + hh * b[7],
          x[8] + hh * b[8], x[9] + hh * b[9], x[10] + hh * b[10], x[11] + hh * b[11])
    c, bad = _deriv_jit(x3, u, k, e, st)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    x4 = (x[0] + h * c[0], x[1] + h * c[1], x[2] + h * c[2], x[3] + h * c[3],
          x[4] + h * c[4], x[5] + h * c[5], x[6] + h * c[6], x[7] + h * c[7],
          x[8] + h * c[8], x[9] + h * c[9], x[10] + h * c[10], x[11] + h * c[11])
    d, bad = _deriv_jit(x4, u, k, e, st)
    if bad == bad:
        return (z, z, z, z, z, z, z, z, z, z, z, z, bad)
    h6 = h / 6.0
    return (x[0] + h6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0]),
            x[1] + h6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1]),
            x[2] + h6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2]),
            x[3] + h6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3]),
            x[4] + h6 * (a[4] + 2.0 * b[4] + 2.0 * c[4] + d[4]),
            x[5] + h6 * (a[5] + 2.0 * b[5] + 2.0 * c[5] + d[5]),
            x[6] + h6 * (a[6] + 2.0 * b[6] + 2.0 * c[6] + d[6]),
            x[7] + h6 * (a[7] + 2.0 * b[7] + 2.0 * c[7] + d[7]),
            x[8] + h6 * (a[8] + 2.0 * b[8] + 2.0 * c[8] + d[8]),
            x[9] + h6 * (a[9] + 2.0 * b[9] + 2.0 * c[9] + d[9]),
            x[10] + h6 * (a[10] + 2.0 * b[10] + 2.0 * c[10] + d[10]),
            x[11] + h6 * (a[11] + 2.0 * b[11] + 2.0 * c[11] + d[11]),
            z)


def _rhs(x: Any, u: Any, coef: Any) -> Any:
    """The state derivative (12) and the singular pitch (NaN when regular), as one tuple."""
    a, bad = _deriv_jit(x, u, coef[:_I_ENV], coef[_I_ENV:_I_STATIONS], coef[_I_STATIONS:])
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], bad)


_T = numba.types
_F8 = numba.float64
_STATE = _T.UniTuple(_F8, 12)
_INPUT = _T.UniTuple(_F8, 5)
_OUT = _T.UniTuple(_F8, 13)
_COEF = _F8[::1]
_SIGNATURES = {"rk4": _OUT(_STATE, _INPUT, _COEF, _F8), "rhs": _OUT(_STATE, _INPUT, _COEF)}

# dispatchers, made on first use (nothing is compiled at import); _rk4 and _rhs call the
# module global _deriv_jit, which numba resolves when it compiles them
_deriv_jit: Any = None
_compiled: dict[str, Callable[..., tuple[float, ...]]] = {}
#: numba options; "cache": True is added on first use unless numba has no cache directory
_OPTIONS: dict[str, Any] = {"error_model": "numpy", "nogil": True}


@contextlib.contextmanager
def _without_scipy_blas() -> Iterator[None]:
    """Keep numba from importing ``scipy.linalg`` while it loads its CPU target.

    When scipy is installed, numba's first compilation (or cache load) in a process
    imports ``scipy.linalg.cython_blas`` only to find a BLAS for ``np.dot`` and friends,
    which this kernel does not use: about 0.4 s of the start-up of every sim process.
    Marking the module absent for that moment makes numba skip BLAS support. Done only
    when ``scipy.linalg`` is not loaded yet (otherwise the cost is paid and numba finds it
    as usual); the entry is removed afterwards, so scipy imports normally later. The
    side effect: numba code compiled later in the same process has no BLAS-backed
    ``np.dot``/``np.linalg`` (nothing in ipi-mav uses them).
    """
    name = "scipy.linalg.cython_blas"
    if "scipy.linalg" in sys.modules or name in sys.modules:
        yield
        return
    sys.modules[name] = None  # type: ignore[assignment]
    try:
        yield
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]


def _compiled_fn(name: str) -> Callable[..., tuple[float, ...]]:
    """The compiled ``_rk4`` or ``_rhs`` (compiled, or loaded from the cache, on first use)."""
    global _deriv_jit
    fn = _compiled.get(name)
    if fn is None:
        with _without_scipy_blas():
            if _deriv_jit is None:
                try:  # (lazy dispatcher: this compiles nothing yet)
                    _deriv_jit = numba.njit(cache=True, **_OPTIONS)(deriv)
                    _OPTIONS["cache"] = True
                except RuntimeError:  # numba found no writable cache directory
                    _deriv_jit = numba.njit(**_OPTIONS)(deriv)
                if _OPTIONS.get("cache") and deriv_source_sha256() != DERIV_SOURCE_SHA256:
                    _log.warning("sim.vehicles.npsauv.dynamics_fast.deriv changed since "
                                 "DERIV_SOURCE_SHA256 in sim/vehicles/npsauv/dynamics_jit.py was "
                                 "set: compiling the RK4 step without numba's cache (update the "
                                 "constant)")
                    _OPTIONS["cache"] = False
            py_fn = _rk4 if name == "rk4" else _rhs
            fn = numba.njit(_SIGNATURES[name], **_OPTIONS)(py_fn)
        assert fn is not None
        _compiled[name] = fn
    return fn


def coefficient_array(k: Sequence[float], env: Sequence[float],
                      stations: Sequence[float]) -> NDArray[np.float64]:
    """The compiled step's float64 input: :func:`sim.vehicles.npsauv.dynamics_fast.deriv`'s k, env
    and
    stations (:class:`sim.vehicles.npsauv.dynamics_fast.KernelInputs`) end to end."""
    if len(k) != _N_CONST:
        raise ConfigError(
            f"sim.vehicles.npsauv.dynamics_fast.KernelConstants has {len(k)} constants before "
            f"'stations', sim/vehicles/npsauv/dynamics_jit.py's coefficient layout {_N_CONST}: "
            "update _N_CONST"
        )
    values = [float(v) for v in (*k, *env, *stations)]
    return np.ascontiguousarray(values, dtype=np.float64)


class JitNpsAuv:
    """The NPS AUV II stepped by numba-compiled code (same interface as ``FastNpsAuv``).

    Parameters
    ----------
    params : NpsAuvParams
        Fixed for the object's life. Coefficient arrays for other environments (water
        density, current, external load) are built on first use and cached.

    Notes
    -----
    :meth:`rhs` has the semantics of :func:`sim.vehicles.npsauv.dynamics.rhs` and returns a list
    of 12
    floats; :meth:`rk4_step` is one classical RK4 step, the arithmetic of
    :meth:`sim.vehicles.npsauv.dynamics_fast.FastNpsAuv.rk4_step`. The first instance in a process
    compiles the step or loads it from numba's cache (module docstring). Inputs are
    converted to float64 (ints and numpy scalars are accepted).
    """

    __slots__ = ("_inputs", "_last_coef", "_last_prep", "_rk4", "params")

    #: Which implementation this is (:mod:`sim.vehicles.npsauv.model_backend`).
    backend = "numba"

    def __init__(self, params: NpsAuvParams) -> None:
        if not isinstance(params, NpsAuvParams):
            raise ConfigError(f"JitNpsAuv needs NpsAuvParams, got {type(params).__name__}")
        self.params = params
        # the bound method: called directly (an instance's __call__ goes through a slot)
        self._inputs = KernelInputs(params).__call__
        self._last_prep: tuple[tuple[float, ...], ...] | None = None
        self._last_coef: NDArray[np.float64] | None = None
        self._rk4 = _compiled_fn("rk4")

    def _coef(self, env: Environment | None) -> NDArray[np.float64]:
        prep = self._inputs(env)
        if prep is self._last_prep and self._last_coef is not None:
            return self._last_coef
        coef = coefficient_array(*prep)
        self._last_prep, self._last_coef = prep, coef
        return coef

    def rhs(self, t_s: float, x: Sequence[float], u: Sequence[float],
            env: Environment | None = None) -> list[float]:
        """State derivative (12 floats); see :func:`sim.vehicles.npsauv.dynamics.rhs`.

        ``x`` has 12 entries, ``u`` 5 (``[delta_r, delta_s, delta_bp, delta_bs]`` rad,
        ``n`` rpm); a wrong length raises ``TypeError``.
        """
        out = _compiled_fn("rhs")(tuple(x), tuple(u), self._coef(env))
        bad = out[12]
        if bad == bad:
            raise singular_error(bad)
        return list(out[:12])

    def rk4_step(self, t_s: float, x: Sequence[float], u: Sequence[float], dt_s: float,
                 env: Environment | None = None) -> list[float]:
        """One RK4 step of ``dt_s`` (s) with ``u`` held; returns the new state (list)."""
        out = self._rk4(tuple(x), tuple(u), self._coef(env), dt_s)
        bad = out[12]
        if bad == bad:
            raise singular_error(bad)
        return list(out[:12])
