"""Latency-vs-performance sweeps: a grid of ``run`` experiments, measured beside theory.

A sweep is the Cartesian product of values of named **axes**
(:data:`AXES`: link delay, jitter and loss, ``zeta``, ``k`` or ``wn``, speed,
setpoint step, vehicle, timing mode, ...). Each point is resolved
(:meth:`SweepPoint.resolved`: vehicle-dependent defaults filled in, settings
that do not apply to the point normalised away, so that equal experiments are
equal points), keyed by a stable hash of its parameters (:meth:`SweepPoint.key`),
and run by a **point executor**: a picklable callable ``(point, work_dir) ->
Measurement``. :func:`run_point_sitl` is one ``ipi-mav run``: simulator and
autopilot (and the link emulator when the point has link impairments) as OS
processes on their own free loopback ports. The default, :func:`run_point`, flies
a lockstep point in-process instead (:mod:`ipi_mav.experiments.inprocess`: the same cores,
MAVLink bytes, byte-identical results, one CPU per point) and a real-time point
as :func:`run_point_sitl` does. Tests inject their own executors.

For every point the row also gets the prediction of the identified IPDT model
with the total dead time (:mod:`ipi_mav.control.predict`: simulated metrics, critical
dead time, delay margin) and the measured response's stability verdict
(:func:`ipi_mav.control.predict.classify_stability`, rule in that module).

Results: ``OUT/results.json`` (metadata: versions of ipi-mav, pymavlink, numpy,
python; the grid; the rows keyed by point) and ``OUT/results.csv`` (one row per
point, columns :data:`CSV_COLUMNS`, unit-suffixed names), both rewritten
atomically (temp file + ``os.replace``) after every finished point. **Resuming**:
a rerun with the same ``OUT`` skips every point whose key already has a row with
``status == "ok"``; failed points are run again; rows of points that are not in
the current grid are kept (so a grid can be refined around a boundary without
losing earlier points). A failed point is a row with ``status = "failed"`` and
its ``error``, never dropped. Run artefacts of point KEY go to
``OUT/points/KEY/`` (``run.csv``, ``run.tlog``, ``truth.csv``, ``summary.json``;
``run.png`` with ``plots=True``).

Execution: in-process when ``workers == 1``, else a local process pool of
``workers`` processes (default: the usable cores; a lockstep point keeps one core
busy in-process, about one and a half as programs; worker i's points run on CPU
i % ncpu), or, with ``scheduler``, a
Dask distributed cluster (``pip install 'ipi-mav[dask]'``; imported lazily).
On a multi-machine cluster ``OUT`` must be on a file system the workers share
for the per-point artefacts; the rows themselves come back to the client.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import os
import platform
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from ipi_mav.errors import ConfigError, IpiMavError, LinkError
from ipi_mav.fileio import atomic_write_text

__all__ = [
    "AXES",
    "CSV_COLUMNS",
    "Axis",
    "Measurement",
    "PointExecutor",
    "SweepGrid",
    "SweepPoint",
    "SweepResult",
    "compare_at_dead_time",
    "evaluate_point",
    "link_argv",
    "link_spec",
    "load_grid_toml",
    "parse_set",
    "run_point",
    "run_point_sitl",
    "run_sweep",
    "stability_boundary",
]

#: Bumped when the meaning of a point's parameters changes (it enters every key).
KEY_SCHEMA = "ipi-mav-sweep-1"



# ----------------------------------------------------------------------------- axes


@dataclass(frozen=True)
class Axis:
    """One sweepable parameter.

    Parameters
    ----------
    name : str
        Axis name (``--set NAME=...``, TOML key, CSV column).
    kind : {"float", "int", "str"}
        Value type.
    help : str
        One line, with the unit.
    choices : tuple of str
        Allowed values of a ``str`` axis.
    lo, hi : float
        Allowed range of a numeric axis (``lo_open``/``hi_open``: exclusive ends).
    """

    name: str
    kind: str
    help: str
    choices: tuple[str, ...] = ()
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def valid(self) -> str:
        """The valid values, for error messages."""
        if self.kind == "str":
            return "one of " + ", ".join(self.choices)
        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        what = "an integer" if self.kind == "int" else "a number"
        return f"{what} in {lo}{self.lo:.10g}, {self.hi:.10g}{hi}"

    def check(self, value: object) -> str | float | int:
        """Validate a value (a parsed string or a TOML value) and return it typed.

        Raises
        ------
        ConfigError
            Naming the axis, the bad value and the valid values.
        """
        bad = ConfigError(f"axis {self.name}: bad value {value!r}; valid: {self.valid()}")
        if self.kind == "str":
            if not isinstance(value, str) or value not in self.choices:
                raise bad
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad
        if self.kind == "int":
            if isinstance(value, float) and not value.is_integer():
                raise bad
            out: float | int = int(value)
        else:
            out = float(value)
        if not math.isfinite(out):
            raise bad
        if (out < self.lo or (self.lo_open and out == self.lo)
                or out > self.hi or (self.hi_open and out == self.hi)):
            raise bad
        return out

    def parse(self, text: str) -> str | float | int:
        """Parse one command-line value (``--set NAME=v1,v2``) and validate it."""
        t = text.strip()
        if self.kind == "str":
            return self.check(t)
        try:
            value: float | int = int(t) if self.kind == "int" else float(t)
        except ValueError:
            raise ConfigError(
                f"axis {self.name}: bad value {t!r}; valid: {self.valid()}") from None
        return self.check(value)


_AXIS_LIST: tuple[Axis, ...] = (
    Axis("vehicle", "str", "simulated vehicle: npsauv (NPS AUV II) or ipdt (Kp e^-ds/s)",
         choices=("npsauv", "ipdt")),
    Axis("mode", "str", "timing: lockstep (deterministic) or realtime (wall clock x speedup)",
         choices=("lockstep", "realtime")),
    Axis("speedup", "float", "real-time speed-up factor (realtime only)", lo=0.0, hi=200.0,
         lo_open=True),
    Axis("link_delay_s", "float",
         "dead time the link adds to the loop, both directions together [s of sim time]",
         lo=0.0, hi=600.0),
    Axis("link_jitter_s", "float", "standard deviation of the link delay [s of sim time]",
         lo=0.0, hi=60.0),
    Axis("link_loss", "float", "per-datagram loss probability, each direction", lo=0.0,
         hi=1.0, hi_open=True),
    Axis("zeta", "float", "damping factor of Kadam's tuning (eq. (8))", lo=0.0, hi=10.0,
         lo_open=True),
    Axis("k", "float", "aggressiveness factor of eq. (11) (exclusive with wn_rad_s)", lo=0.0,
         hi=100.0, lo_open=True),
    Axis("wn_rad_s", "float", "natural frequency of the tuning [rad/s] (exclusive with k)",
         lo=0.0, hi=10.0, lo_open=True),
    Axis("speed_m_s", "float", "surge speed held (npsauv) [m/s]", lo=0.0, hi=3.0,
         lo_open=True),
    Axis("step_m", "float", "depth setpoint step [m] (positive: dive)", lo=-100.0, hi=100.0),
    Axis("step_time_s", "float", "sim time of the depth step [s]", lo=0.0, hi=1e4),
    Axis("initial_depth_m", "float", "depth the run starts (and holds before the step) [m]",
         lo=0.0, hi=900.0),
    Axis("duration_s", "float", "sim time flown [s]", lo=0.0, hi=1e5, lo_open=True),
    Axis("rate_hz", "float", "controller rate [Hz] (sim_rate_hz / rate_hz a whole number)",
         lo=0.0, hi=100.0, lo_open=True),
    Axis("sim_rate_hz", "float",
         "sim exchange rate [Hz] (HIL_SENSOR rate; lockstep delay resolution 1/sim_rate_hz; "
         "a divisor of the 100 Hz physics)", lo=1.0, hi=100.0),
    Axis("model_kp", "float",
         "Kp of the IPDT model the controller is tuned on [m/s per rad] (ipdt: also the plant)",
         lo=-100.0, hi=100.0),
    Axis("model_dead_time_s", "float",
         "d of the IPDT model the controller is tuned on [s] (ipdt: also the plant's)",
         lo=0.0, hi=600.0),
    Axis("seed", "int", "seed of the sensor noise and the link's random draws", lo=0,
         hi=2**31 - 1),
)

#: Every sweepable axis by name.
AXES: dict[str, Axis] = {a.name: a for a in _AXIS_LIST}


def _axis(name: str) -> Axis:
    axis = AXES.get(name)
    if axis is None:
        raise ConfigError(f"unknown axis {name!r}; valid axes: {', '.join(AXES)}")
    return axis


# ----------------------------------------------------------------------------- points


@dataclass(frozen=True)
class SweepPoint:
    """One experiment of a sweep; field meanings and units: :data:`AXES`.

    ``None`` means "the vehicle's default" (filled in by :meth:`resolved`):

    ======================  ===================  ================================
    field                   ``ipdt``             ``npsauv``
    ======================  ===================  ================================
    ``model_kp``            0.0506               identified, 0.5888 m/s per rad
    ``model_dead_time_s``   6.0                  identified, 11.47 s
    ``k`` / ``wn_rad_s``    k = 1                wn = 0.03 rad/s (paper's demo)
    ``step_m``              0.5 m                2 m
    ``duration_s``          900 s                1500 s
    ``speed_m_s``           (not used)           0.8 m/s
    ======================  ===================  ================================

    The default steps keep the stern plane inside its ±20° limit over the stable
    range (0.5 m: peak 17.8° at the ipdt's own d; 2 m: peak 3.9° on the NPS AUV II's
    model, 10 m would saturate it), so the measured metrics test the linear theory.
    """

    vehicle: str = "ipdt"
    mode: str = "lockstep"
    speedup: float | None = None
    link_delay_s: float = 0.0
    link_jitter_s: float = 0.0
    link_loss: float = 0.0
    zeta: float = 0.7
    k: float | None = None
    wn_rad_s: float | None = None
    speed_m_s: float | None = None
    step_m: float | None = None
    step_time_s: float = 10.0
    initial_depth_m: float = 20.0
    duration_s: float | None = None
    rate_hz: float = 10.0
    sim_rate_hz: float = 100.0
    model_kp: float | None = None
    model_dead_time_s: float | None = None
    seed: int = 0

    def resolved(self) -> SweepPoint:
        """Fill the vehicle defaults in and normalise what does not apply.

        Raises
        ------
        ConfigError
            ``k`` and ``wn_rad_s`` both given; a zero step; a step that would
            leave the surface; the step after the end of the run.
        """
        from ipi_mav.autopilot.core import NPSAUV_DEAD_TIME_S, NPSAUV_KP_M_S_PER_RAD

        p = self
        if p.k is not None and p.wn_rad_s is not None:
            raise ConfigError("axes k and wn_rad_s are exclusive: give one of them "
                              f"(got k={p.k!r}, wn_rad_s={p.wn_rad_s!r})")
        ipdt = p.vehicle == "ipdt"
        if p.model_kp is None:
            p = replace(p, model_kp=0.0506 if ipdt else NPSAUV_KP_M_S_PER_RAD)
        if p.model_dead_time_s is None:
            p = replace(p, model_dead_time_s=6.0 if ipdt else NPSAUV_DEAD_TIME_S)
        if p.k is None and p.wn_rad_s is None:
            p = replace(p, k=1.0) if ipdt else replace(p, wn_rad_s=0.03)
        if p.step_m is None:
            p = replace(p, step_m=0.5 if ipdt else 2.0)
        if p.duration_s is None:
            p = replace(p, duration_s=900.0 if ipdt else 1500.0)
        if ipdt:
            p = replace(p, speed_m_s=None)
        elif p.speed_m_s is None:
            p = replace(p, speed_m_s=0.8)
        if p.mode == "lockstep":
            p = replace(p, speedup=None)
        elif p.speedup is None:
            p = replace(p, speedup=1.0)
        assert p.step_m is not None and p.duration_s is not None
        if p.step_m == 0.0:
            raise ConfigError("axis step_m: bad value 0.0; valid: a non-zero step [m]")
        if p.initial_depth_m + p.step_m < 0.0:
            raise ConfigError(f"axis step_m: {p.step_m!r} from initial_depth_m="
                              f"{p.initial_depth_m!r} would leave the surface")
        if p.step_time_s >= p.duration_s:
            raise ConfigError(f"axis step_time_s: {p.step_time_s!r} is not before the end of "
                              f"the run (duration_s={p.duration_s!r})")
        if p.model_kp == 0.0:
            raise ConfigError("axis model_kp: bad value 0.0; valid: a non-zero gain")
        physics_us = 10_000  # the sim's physics step, 0.01 s
        period_us = 1e6 / p.sim_rate_hz
        if abs(period_us / physics_us - round(period_us / physics_us)) > 1e-9:
            raise ConfigError(f"axis sim_rate_hz: bad value {p.sim_rate_hz!r}; valid: 100 Hz "
                              "divided by a whole number (100, 50, 25, 20, 10, ...)")
        ratio = p.sim_rate_hz / p.rate_hz
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"axis rate_hz: bad value {p.rate_hz!r}; valid: sim_rate_hz="
                              f"{p.sim_rate_hz:g} Hz divided by a whole number")
        return p

    def params(self) -> dict[str, Any]:
        """The point's parameters (field -> value), as they enter the key."""
        return asdict(self)

    def key(self) -> str:
        """A stable 16-hex-digit key: SHA-256 of the resolved parameters in canonical JSON."""
        p = self.resolved().params()
        canon = json.dumps({"schema": KEY_SCHEMA, **{k: _canon(v) for k, v in p.items()}},
                           sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode("utf-8")).hexdigest()[:16]

    @property
    def sim_step_s(self) -> float:
        """The sim's exchange period, ``1 / sim_rate_hz`` [s]: a lockstep delay's resolution."""
        return 1.0 / self.sim_rate_hz

    @property
    def lockstep(self) -> bool:
        """True for a lockstep point."""
        return self.mode == "lockstep"

    def link_delay_applied_s(self) -> float:
        """The link delay as the experiment realises it, s of sim time.

        Lockstep: whole exchange periods, ``round(link_delay_s / h) * h`` with
        ``h = 1 / sim_rate_hz``;
        real time: ``link_delay_s`` (held to the wall clock as ``link_delay_s / speedup``).
        """
        if self.lockstep:
            h = self.sim_step_s
            return round(self.link_delay_s / h) * h
        return self.link_delay_s

    def has_link(self) -> bool:
        """Does the point need the link emulator (any impairment, or real-time)?"""
        return self.link_delay_s > 0.0 or self.link_jitter_s > 0.0 or self.link_loss > 0.0


def _canon(v: Any) -> Any:
    # ints and integral floats hash alike (TOML "8" and CLI "8.0" are the same point)
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


@dataclass(frozen=True)
class SweepGrid:
    """Axis name -> values; the points are their Cartesian product (first axis slowest).

    Build it with :meth:`from_mapping`, :func:`parse_set` or :func:`load_grid_toml`.
    """

    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> SweepGrid:
        """Validate ``{axis: value or list of values}`` (e.g. a TOML table).

        Raises
        ------
        ConfigError
            Unknown axis (message lists the valid ones), bad or empty value list.
        """
        axes: list[tuple[str, tuple[Any, ...]]] = []
        for name, raw in mapping.items():
            axis = _axis(str(name))
            values = list(raw) if isinstance(raw, list | tuple) else [raw]
            if not values:
                raise ConfigError(f"axis {name}: empty list of values; valid: {axis.valid()}")
            checked = tuple(dict.fromkeys(axis.check(v) for v in values))
            axes.append((axis.name, checked))
        return cls(tuple(axes))

    def merged(self, other: SweepGrid) -> SweepGrid:
        """This grid with ``other``'s axes replacing (or adding to) its own."""
        out = dict(self.axes)
        out.update(dict(other.axes))
        return SweepGrid(tuple(out.items()))

    def as_dict(self) -> dict[str, list[Any]]:
        """Axis -> list of values (for the metadata)."""
        return {name: list(values) for name, values in self.axes}

    def points(self) -> list[SweepPoint]:
        """The distinct resolved points, in grid order (duplicates after resolution dropped)."""
        names = [n for n, _ in self.axes]
        seen: dict[str, SweepPoint] = {}
        for combo in itertools.product(*(v for _, v in self.axes)):
            point = SweepPoint(**dict(zip(names, combo, strict=True))).resolved()
            seen.setdefault(point.key(), point)
        return list(seen.values())


def parse_set(items: Iterable[str]) -> SweepGrid:
    """Parse ``--set AXIS=v1,v2,...`` items (repeatable; a later one replaces an earlier axis).

    Raises
    ------
    ConfigError
        No ``=``, unknown axis, empty or bad value.
    """
    axes: dict[str, tuple[Any, ...]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected AXIS=v1,v2,...; valid axes: "
                              f"{', '.join(AXES)}")
        axis = _axis(name.strip())
        parts = [v for v in values.split(",") if v.strip()]
        if not parts:
            raise ConfigError(f"axis {axis.name}: no values; valid: {axis.valid()}")
        axes[axis.name] = tuple(dict.fromkeys(axis.parse(v) for v in parts))
    return SweepGrid(tuple(axes.items()))


def load_grid_toml(path: str | os.PathLike[str]) -> SweepGrid:
    """Read a grid from a TOML file: a ``[grid]`` table of ``axis = value or [values]``.

    Without a ``[grid]`` table the top-level keys are the axes. Example::

        [grid]
        vehicle = "ipdt"
        mode = "lockstep"
        link_delay_s = [8, 9, 9.5, 10, 10.5, 11, 12]

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML (with the parser's message), unknown axis, bad value.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"--grid {p}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--grid {p}: not valid TOML: {exc}") from None
    table = data.get("grid", data)
    if not isinstance(table, dict):
        raise ConfigError(f"--grid {p}: [grid] must be a table of axis = values")
    return SweepGrid.from_mapping(table)


# ----------------------------------------------------------------------------- execution


@dataclass(frozen=True, eq=False)
class Measurement:
    """What a point executor measured.

    Attributes
    ----------
    metrics : Mapping[str, float or None]
        ``rise_s``, ``settling_s``, ``overshoot_pct``, ``iae`` (m·s) of the step,
        and optionally ``peak_stern_deg``, ``latency_median_s``, ``latency_p99_s``
        (transport round trip, wall s), ``realtime_factor``, ``transport_delay_s``
        (the round trip in sim seconds, real time), ``link_delay_applied_s``.
    time_s, depth_m, setpoint_m : NDArray
        The response (sim s, m, m) for the stability rule.
    aborted : bool
        The run ended early because the vehicle left its valid range (unstable).
    run_dir : str
        Where the run's artefacts are ("" if none).
    """

    metrics: Mapping[str, Any]
    time_s: npt.NDArray[np.float64]
    depth_m: npt.NDArray[np.float64]
    setpoint_m: npt.NDArray[np.float64]
    aborted: bool = False
    run_dir: str = ""


#: ``executor(point, work_dir) -> Measurement``; picklable for the pool and Dask.
PointExecutor = Callable[[SweepPoint, Path], Measurement]

_MEASURED = ("rise_s", "settling_s", "overshoot_pct", "iae", "peak_stern_deg",
             "latency_median_s", "latency_p99_s", "realtime_factor")
_PREDICTED = ("pred_rise_s", "pred_settling_s", "pred_overshoot_pct", "pred_iae",
              "pred_stable", "pred_sim_stable", "pred_envelope_ratio", "pred_peak_stern_deg",
              "critical_dead_time_s", "critical_link_delay_s", "delay_margin_s",
              "sampling_delay_s")

#: Columns of ``results.csv``, in order (the axes, then results, then predictions).
CSV_COLUMNS: tuple[str, ...] = (
    "key", "status", "error",
    *(f.name for f in fields(SweepPoint)),
    "link_delay_applied_s", "transport_delay_s", "dead_time_s",
    "stable", "stability_reason", "envelope_ratio",
    *_MEASURED,
    *_PREDICTED,
    "wall_time_s", "run_dir",
)


def _num(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def evaluate_point(point: SweepPoint, out_dir: str | os.PathLike[str],
                   executor: PointExecutor | None = None) -> dict[str, Any]:
    """Run one point and return its result row (never raises for a failed run).

    The row has the point's parameters, ``status`` (``ok`` / ``failed``), ``error``,
    the measured metrics, the total ``dead_time_s``, the stability verdict and the
    prediction (:func:`ipi_mav.control.predict.predict_point`). The prediction is made even
    when the run fails (it needs no run); for a real-time point it uses the
    measured transport delay when there is one.
    """
    from ipi_mav.control.predict import classify_stability

    run = executor if executor is not None else run_point
    p = point.resolved()
    key = p.key()
    row: dict[str, Any] = {"key": key, **p.params(), "status": "failed", "error": ""}
    work = Path(out_dir) / "points" / key
    t0 = time.monotonic()
    meas: Measurement | None = None
    try:
        work.mkdir(parents=True, exist_ok=True)
        meas = run(p, work)
        row["status"] = "ok"
    except (IpiMavError, OSError, ValueError, RuntimeError) as exc:
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
    except Exception as exc:  # an executor bug: still a recorded row, with the trace's tail
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row["error"] = f"unexpected {tb}"[:500]
    row["wall_time_s"] = time.monotonic() - t0
    assert p.step_m is not None and p.duration_s is not None and p.model_kp is not None
    assert p.model_dead_time_s is not None
    # The loop's dead time beyond the plant's own d. Lockstep: the link's hold, whole
    # exchange periods (the link reports k). Real time: the simulator's measured transport
    # dead time (sim s from the sensor sample a command answers to the step it is applied
    # in), which includes the link's hold as the sim experienced it (a sim slower than
    # wall x speedup turns the same wall-clock hold into less sim time); the nominal link
    # delay when there is no measurement.
    link_applied: float | None = p.link_delay_applied_s() if p.lockstep else None
    transport = 0.0 if p.lockstep else p.link_delay_s
    if meas is not None:
        metrics = dict(meas.metrics)
        for name in _MEASURED:
            row[name] = _num(metrics.get(name))
        if p.lockstep:
            link_applied = _num(metrics.get("link_delay_applied_s")) or link_applied
        else:
            measured_t = _num(metrics.get("transport_delay_s"))
            if measured_t is not None:
                transport = measured_t
        row["run_dir"] = meas.run_dir
        if meas.aborted:
            row.update(stable=False, stability_reason="aborted", envelope_ratio=None)
        else:
            try:
                v = classify_stability(meas.time_s, meas.depth_m, meas.setpoint_m,
                                       step_time_s=p.step_time_s, step=p.step_m)
                row.update(stable=v.stable, stability_reason=v.reason,
                           envelope_ratio=_num(v.envelope_ratio))
            except ConfigError as exc:
                row.update(status="failed", error=f"stability rule: {exc}", stable=None)
    row["link_delay_applied_s"] = link_applied
    row["transport_delay_s"] = None if p.lockstep else transport
    dead = p.model_dead_time_s + (link_applied or 0.0) + transport
    row["dead_time_s"] = dead
    row.update(_prediction_columns(p, dead))
    return row


def _prediction_columns(p: SweepPoint, dead_time_s: float) -> dict[str, Any]:
    from ipi_mav.autopilot.core import DepthLoopConfig
    from ipi_mav.control.predict import predict_point

    assert p.model_kp is not None and p.model_dead_time_s is not None
    assert p.step_m is not None and p.duration_s is not None
    loop = DepthLoopConfig(kp_m_s_per_rad=p.model_kp, dead_time_s=p.model_dead_time_s,
                           zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k, rate_hz=p.rate_hz)
    try:
        pred = predict_point(loop.model(), loop.tuning(), dead_time_s=dead_time_s,
                             step=p.step_m, duration_s=p.duration_s - p.step_time_s,
                             rate_hz=p.rate_hz, u_limit=loop.stern_limit_rad)
    except ConfigError as exc:
        return {"pred_error": str(exc)}
    return {
        "pred_rise_s": _num(pred.rise_s), "pred_settling_s": _num(pred.settling_s),
        "pred_overshoot_pct": _num(pred.overshoot_pct), "pred_iae": _num(pred.iae),
        "pred_stable": pred.stable, "pred_sim_stable": pred.sim_stable,
        "pred_envelope_ratio": _num(pred.envelope_ratio),
        "pred_peak_stern_deg": _num(math.degrees(pred.peak_u_rad)),
        "critical_dead_time_s": pred.critical_dead_time_s,
        "critical_link_delay_s": pred.critical_link_delay_s,
        "delay_margin_s": pred.delay_margin_s, "sampling_delay_s": pred.sampling_delay_s,
    }


def link_spec(p: SweepPoint) -> Any:
    """The :class:`ipi_mav.experiments.runner.LinkSpec` of point ``p`` (None when it has no link).

    The link delay is split evenly over the two directions (``up``: autopilot ->
    sim, actuator commands; ``down``: sim -> autopilot, sensor messages), the
    jitter as ``link_jitter_s / sqrt(2)`` per direction (so the round trip's
    standard deviation is ``link_jitter_s``), the loss applies to each direction;
    the link's seed is the point's. The runner turns these sim-time figures into
    the link's options: lockstep ``--mode lockstep --step-s h`` (``h =
    1/sim_rate_hz``; the hold is ``round(link_delay_s / h)`` exchange periods),
    real time every delay divided by the speed-up (sim seconds to wall seconds).
    """
    from ipi_mav.experiments.runner import LinkSpec

    if not p.has_link():
        return None
    return LinkSpec(delay_s=0.5 * p.link_delay_s, jitter_s=p.link_jitter_s / math.sqrt(2.0),
                    loss=p.link_loss, seed=p.seed)


def link_argv(p: SweepPoint, *, forward_port: int, ready_path: Path, stats_path: Path
              ) -> list[str]:
    """Command line of the link emulator (``ipi-mav link``) for point ``p``
    (:func:`link_spec` through :func:`ipi_mav.experiments.runner.link_argv`)."""
    from ipi_mav.experiments import runner

    spec = _run_spec(p)
    if spec.link is None:
        raise ConfigError("link_argv: the point has no link impairment")
    return runner.link_argv(spec, forward_port=forward_port, ready_path=ready_path,
                            stats_path=stats_path)


def _run_spec(p: SweepPoint, *, cpu: int | str = "none") -> Any:
    from ipi_mav.autopilot.core import DepthLoopConfig
    from ipi_mav.autopilot.schedule import parse_depth_steps
    from ipi_mav.experiments import runner

    assert p.step_m is not None and p.duration_s is not None and p.model_kp is not None
    assert p.model_dead_time_s is not None
    d0, d1 = p.initial_depth_m, p.initial_depth_m + p.step_m
    schedule = parse_depth_steps(f"0:{d0!r},{p.step_time_s!r}:{d1!r}")
    loop = DepthLoopConfig(kp_m_s_per_rad=p.model_kp, dead_time_s=p.model_dead_time_s,
                           zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k, rate_hz=p.rate_hz)
    return runner.RunSpec(schedule=schedule, duration_s=p.duration_s, vehicle=p.vehicle,
                          lockstep=p.lockstep, speedup=p.speedup or 1.0, seed=p.seed,
                          depth_loop=loop, surge_speed_m_s=p.speed_m_s or 0.8,
                          initial_depth_m=p.initial_depth_m, sim_rate_hz=p.sim_rate_hz,
                          link=link_spec(p), cpu=cpu)


#: The CPU this sweep worker process pins its points to (set by the pool's initializer).
_WORKER_CPU: int | None = None


def _init_worker(counter: Any, cpus: Sequence[int]) -> None:
    """Pool initializer: worker i (in start order) pins its points to ``cpus[i % len]``."""
    global _WORKER_CPU
    with counter.get_lock():
        index = int(counter.value)
        counter.value += 1
    _WORKER_CPU = cpus[index % len(cpus)] if cpus else None


def run_point_sitl(point: SweepPoint, work_dir: Path, *, plot: bool = False) -> Measurement:
    """The real executor: one ``ipi-mav run`` of the point
    (:func:`ipi_mav.experiments.runner.run_sitl`).

    Schedule: hold ``initial_depth_m`` from t = 0, step to ``initial_depth_m +
    step_m`` at ``step_time_s``. When the point has a link impairment the link
    emulator (``ipi-mav link``, :func:`link_spec`) is a third process between
    autopilot and simulator; the runner starts the simulator on a port of the
    kernel's choice, the link forwarding to the port the simulator reports, and
    the autopilot pointed at the port the link reports (no port is picked
    beforehand, so parallel points cannot race for one). The link's statistics
    are in the run's ``summary.json`` under ``link``. Metrics are the run's
    ``summary.json`` (ground-truth depth); the latency is the simulator's
    measured round trip (sensor out -> echoed actuator in, wall s).

    In a local pool of several workers a lockstep point runs on its worker's CPU
    (see :func:`run_sweep`); in-process (``workers=1``), on Dask and in real time it
    is not pinned.
    ``plot``: also write ``run.png`` (off by default: a sweep point's figure is for
    humans, and matplotlib costs a large share of a short point's wall time).
    """
    from ipi_mav.experiments import runner

    p = point.resolved()
    assert p.duration_s is not None
    # real-time points are never pinned: their simulator and link busy-wait to the wall clock
    pin = _WORKER_CPU if _WORKER_CPU is not None and p.lockstep else None
    spec = _run_spec(p, cpu="none" if pin is None else pin)
    work_dir.mkdir(parents=True, exist_ok=True)
    result = runner.run_sitl(spec, work_dir, plot=plot, title=_title(p))
    return _measurement(p, result, work_dir)


def run_point(point: SweepPoint, work_dir: Path, *, plot: bool = False) -> Measurement:
    """The default executor: a lockstep point in this process, a real-time point as programs.

    A lockstep point is flown by :func:`ipi_mav.experiments.inprocess.run_inprocess`: the sim, link
    and autopilot cores of :func:`run_point_sitl`'s three programs, MAVLink bytes between
    them, no sockets. Its ``run.csv``, ``run.tlog``, ``truth.csv`` and metrics are byte
    for byte those of :func:`run_point_sitl` (a lockstep run depends on the message
    sequence alone), while it keeps one CPU busy instead of about one and a half, so
    workers scale with the cores. What it lacks is the wall-clock transport figures
    (``latency_median_s``, ``latency_p99_s``: no UDP round trip to measure), which do
    not enter a lockstep result. A real-time point needs the wall clock and the
    transport: :func:`run_point_sitl`.
    """
    p = point.resolved()
    if not p.lockstep:
        return run_point_sitl(p, work_dir, plot=plot)
    from ipi_mav.experiments.inprocess import run_inprocess

    if _WORKER_CPU is not None and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, {_WORKER_CPU})  # this worker flies the point itself
    work_dir.mkdir(parents=True, exist_ok=True)
    result = run_inprocess(_run_spec(p), work_dir, plot=plot, title=_title(p))
    return _measurement(p, result, work_dir)


def _title(p: SweepPoint) -> str:
    return f"sweep point {p.key()}: link {p.link_delay_s:g} s, {p.mode}"


def _measurement(p: SweepPoint, result: Any, work_dir: Path) -> Measurement:
    """The sweep's figures of one finished run (:class:`ipi_mav.experiments.runner.RunResult`)."""
    from ipi_mav.autopilot.runlog import RunLog

    assert p.duration_s is not None
    s = result.summary
    log = RunLog.from_csv(result.csv_path)
    has_truth = np.isfinite(log.true_depth_m)
    depth = np.where(has_truth, log.true_depth_m, log.depth_m)
    metrics: dict[str, Any] = {
        "rise_s": s.get("rise_s"), "settling_s": s.get("settling_s"),
        "overshoot_pct": s.get("overshoot_pct"), "iae": s.get("iae_m_s"),
        "peak_stern_deg": s.get("peak_stern_deg"), "realtime_factor": s.get("realtime_factor"),
    }
    lat = s.get("link_latency_us")
    if isinstance(lat, dict):
        med, p99 = _num(lat.get("median")), _num(lat.get("p99"))
        metrics["latency_median_s"] = None if med is None else med * 1e-6
        metrics["latency_p99_s"] = None if p99 is None else p99 * 1e-6
        if med is not None and not p.lockstep:
            metrics["transport_delay_s"] = med * 1e-6 * (p.speedup or 1.0)
    age = _num(s.get("actuator_age_median_us"))
    if age is not None and not p.lockstep:
        # the simulator's own measure (sim time from the sensor sample a command answers to
        # the step it is applied in): the transport dead time, link hold included
        metrics["transport_delay_s"] = age * 1e-6
    link_stats = s.get("link")
    if isinstance(link_stats, dict) and p.lockstep:
        with contextlib.suppress(KeyError, TypeError, ValueError):
            k_steps = link_stats["lockstep"]["k_steps"]
            metrics["link_delay_applied_s"] = int(k_steps) * p.sim_step_s
    end = float(log.time_s[-1]) if len(log) else 0.0
    aborted = end < p.duration_s - 1.0 - 2.0 / p.rate_hz
    return Measurement(metrics=metrics, time_s=np.asarray(log.time_s, dtype=np.float64),
                       depth_m=np.asarray(depth, dtype=np.float64),
                       setpoint_m=np.asarray(log.setpoint_m, dtype=np.float64),
                       aborted=aborted, run_dir=str(work_dir))


# ----------------------------------------------------------------------------- results


def _versions() -> dict[str, str]:
    from importlib import metadata

    from ipi_mav import __version__

    out = {"ipi-mav": __version__, "python": platform.python_version(),
           "numpy": np.__version__}
    for dist in ("pymavlink", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _json_clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_clean(x) for x in v]
    return v


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for row in rows:
        out = []
        for col in CSV_COLUMNS:
            v = row.get(col)
            if v is None:
                out.append("")
            elif isinstance(v, bool):
                out.append("true" if v else "false")
            elif isinstance(v, float):
                out.append(repr(v) if math.isfinite(v) else "")
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()


@dataclass
class SweepResult:
    """The rows of a sweep (``results.json``'s ``rows``, keyed by point) and its metadata."""

    out_dir: Path
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    ran: int = 0
    skipped: int = 0

    @property
    def json_path(self) -> Path:
        """``OUT/results.json``."""
        return self.out_dir / "results.json"

    @property
    def csv_path(self) -> Path:
        """``OUT/results.csv``."""
        return self.out_dir / "results.csv"

    def failed(self) -> list[dict[str, Any]]:
        """Rows with ``status != "ok"``."""
        return [r for r in self.rows.values() if r.get("status") != "ok"]

    @classmethod
    def load(cls, out_dir: str | os.PathLike[str]) -> SweepResult:
        """Read ``OUT/results.json`` (an empty result if there is none).

        Raises
        ------
        ConfigError
            The file exists but is not a sweep's results.
        """
        out = Path(out_dir)
        res = cls(out_dir=out)
        try:
            data = json.loads(res.json_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return res
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{res.json_path}: not a readable sweep result ({exc}); "
                              "move it away or choose another --out") from None
        rows = data.get("rows") if isinstance(data, dict) else None
        if not isinstance(rows, list):
            raise ConfigError(f"{res.json_path}: no 'rows' list; not a sweep result")
        res.meta = {k: v for k, v in data.items() if k != "rows"}
        res.rows = {str(r["key"]): dict(r) for r in rows if isinstance(r, dict) and "key" in r}
        return res

    def save(self) -> None:
        """Write ``results.json`` and ``results.csv`` atomically."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        rows = list(self.rows.values())
        payload = {**self.meta, "rows": rows}
        atomic_write_text(self.json_path, json.dumps(_json_clean(payload), indent=1) + "\n")
        atomic_write_text(self.csv_path, _csv_text(rows))


class _Progress:
    """A one-line progress report on a stream (``\\r``-rewritten on a terminal)."""

    def __init__(self, total: int, stream: IO[str] | None) -> None:
        self.total = total
        self.stream = stream
        self.done = 0
        self.failed = 0
        self.t0 = time.monotonic()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        if row.get("status") != "ok":
            self.failed += 1
        if self.stream is None:
            return
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        stable = row.get("stable")
        verdict = "" if stable is None else (" stable" if stable else " UNSTABLE")
        line = (f"sweep: {self.done}/{self.total} points ({self.failed} failed), "
                f"{elapsed:.0f} s, eta {eta:.0f} s; last {row.get('key')} "
                f"link {row.get('link_delay_s')} s {row.get('status')}{verdict}")
        end = "" if self.tty and self.done < self.total else "\n"
        self.stream.write(("\r" if self.tty else "") + line + end)
        self.stream.flush()


def default_workers() -> int:
    """Usable cores (``os.sched_getaffinity`` where available)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _iter_local(points: Sequence[SweepPoint], out_dir: Path, executor: PointExecutor | None,
                workers: int) -> Iterator[dict[str, Any]]:
    if workers == 1:
        for point in points:
            yield evaluate_point(point, out_dir, executor)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
    # worker i pins its (lockstep) points to usable CPU i % n, so that two parallel points
    # do not fight over one core while the other idles (nor migrate between them)
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(ctx.Value("i", 0), cpus)) as pool:
        pending: set[Future[dict[str, Any]]] = {
            pool.submit(evaluate_point, p, out_dir, executor) for p in points}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()


def _dask_client(scheduler: str, timeout_s: float) -> Any:
    try:
        import distributed
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'ipi-mav[dask]'") from None
    dist: Any = distributed  # untyped library
    try:
        return dist.Client(scheduler, timeout=timeout_s)
    except (OSError, ValueError) as exc:
        raise LinkError(f"--scheduler {scheduler}: cannot connect within {timeout_s:g} s "
                        f"({exc}); is the scheduler running?") from None


def _iter_dask(points: Sequence[SweepPoint], out_dir: Path, executor: PointExecutor | None,
               client: Any) -> Iterator[dict[str, Any]]:
    import distributed

    dist: Any = distributed
    futures = [client.submit(evaluate_point, p, out_dir, executor, pure=False) for p in points]
    for fut in dist.as_completed(futures):
        row: dict[str, Any] = fut.result()
        yield row


def run_sweep(
    grid: SweepGrid | Sequence[SweepPoint],
    out_dir: str | os.PathLike[str],
    *,
    executor: PointExecutor | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: IO[str] | None = None,
    connect_timeout_s: float = 30.0,
    plots: bool = False,
) -> SweepResult:
    """Run every point of ``grid`` not already done in ``out_dir``; save after each point.

    Parameters
    ----------
    grid : SweepGrid or sequence of SweepPoint
        The experiments.
    out_dir : path
        ``results.json``, ``results.csv`` and ``points/KEY/`` go here (created).
    executor : PointExecutor, optional
        Runs one point; default :func:`run_point` (lockstep points in-process, real-time
        points as programs; :func:`run_point_sitl` runs every point as programs; must be
        picklable when
        ``workers > 1`` or with ``scheduler``: a module-level function).
    workers : int, optional
        Local processes (default :func:`default_workers`); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``); the points run
        on its workers instead of locally.
    progress : text stream, optional
        Where the progress line goes (e.g. ``sys.stderr``); None: silent.
    connect_timeout_s : float
        Bound on connecting to the Dask scheduler, s.
    plots : bool
        With the default executor: also write each point's ``run.png`` (off by default).

    Returns
    -------
    SweepResult
        All rows in ``out_dir`` (earlier runs' included); ``ran`` / ``skipped`` counts.

    Raises
    ------
    ConfigError
        Bad grid, ``workers < 1``, unreadable earlier results, Dask not installed.
    LinkError
        The Dask scheduler cannot be reached within ``connect_timeout_s`` (nothing written).
    """
    points = grid.points() if isinstance(grid, SweepGrid) else [p.resolved() for p in grid]
    if executor is None and plots:
        import functools

        executor = functools.partial(run_point, plot=True)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be >= 1")
    out = Path(out_dir)
    result = SweepResult.load(out)
    client = _dask_client(scheduler, connect_timeout_s) if scheduler is not None else None
    try:
        return _run(points, grid, result, out, executor, workers, client, scheduler, progress)
    finally:
        if client is not None:
            client.close()


def _run(points: list[SweepPoint], grid: SweepGrid | Sequence[SweepPoint], result: SweepResult,
         out: Path, executor: PointExecutor | None, workers: int | None, client: Any,
         scheduler: str | None, progress: IO[str] | None) -> SweepResult:
    out.mkdir(parents=True, exist_ok=True)
    todo = [p for p in points if result.rows.get(p.key(), {}).get("status") != "ok"]
    result.skipped = len(points) - len(todo)
    result.meta = {
        "tool": "ipi-mav sweep",
        "versions": _versions(),
        "grid": grid.as_dict() if isinstance(grid, SweepGrid) else None,
        "points": [p.key() for p in points],
        "seeds": sorted({p.seed for p in points}),
        "key_schema": KEY_SCHEMA,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": " ".join(sys.argv),
        "scheduler": scheduler,
    }
    result.save()
    bar = _Progress(len(todo), progress)
    if todo:
        if client is not None:
            rows = _iter_dask(todo, out, executor, client)
        else:
            n = min(workers or default_workers(), len(todo))
            rows = _iter_local(todo, out, executor, n)
        for row in rows:
            result.rows[row["key"]] = row
            result.ran += 1
            result.save()
            bar.update(row)
    result.meta["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    result.save()
    return result


# ----------------------------------------------------------------------------- analysis


def _series_key(row: Mapping[str, Any], along: str) -> tuple[tuple[str, Any], ...]:
    skip = {along, "seed"}
    return tuple((f.name, row.get(f.name)) for f in fields(SweepPoint) if f.name not in skip)


def stability_boundary(rows: Iterable[Mapping[str, Any]], *, along: str = "link_delay_s"
                       ) -> list[dict[str, Any]]:
    """Where each series of rows goes unstable along ``along`` (default the link delay).

    A series is the rows that differ only in ``along`` (and the seed). For each,
    with the ``ok`` rows sorted by ``along``: the bracket is the last stable value
    before the first unstable one (by the stability rule, whose ``rho < 0.9``
    threshold leans towards "unstable"); the estimate is where ``log(envelope_ratio)``,
    interpolated linearly between consecutive oscillating (not settled) rows, first
    crosses 0 (``rho = 1``, the marginal loop), else the bracket's midpoint. Also
    returned: the predicted boundary (``critical_link_delay_s`` of the series' rows,
    along the link delay) and the relative difference.

    Returns
    -------
    list of dict
        Per series: ``series`` (the fixed parameters), ``stable_below``,
        ``unstable_from``, ``estimate``, ``predicted``, ``rel_error``, ``resolution``.
    """
    groups: dict[tuple[tuple[str, Any], ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        if row.get("status") == "ok" and row.get("stable") is not None:
            groups.setdefault(_series_key(row, along), []).append(row)
    out = []
    for series, grp in groups.items():
        grp = sorted(grp, key=lambda r: float(r[along]))
        lo = hi = None
        for a, b in itertools.pairwise(grp):
            if a["stable"] and not b["stable"]:
                lo, hi = a, b
                break
        pred = _num(grp[0].get("critical_link_delay_s")) if along == "link_delay_s" else None
        est: float | None = None
        if lo is not None and hi is not None:
            est = 0.5 * (float(lo[along]) + float(hi[along]))
            # refine: where log(rho) crosses 0 between consecutive oscillating rows (rho is
            # meaningless for a settled response: its envelopes are the noise)
            osc = [(float(r[along]), _num(r.get("envelope_ratio"))) for r in grp
                   if r.get("stability_reason") != "settled"]
            for (x0, r0), (x1, r1) in itertools.pairwise(osc):
                if r0 is not None and r1 is not None and 0.0 < r0 < 1.0 <= r1:
                    est = x0 + (x1 - x0) * (0.0 - math.log(r0)) / (math.log(r1) - math.log(r0))
                    break
        rel = None if (est is None or not pred) else (est - pred) / pred
        out.append({
            "series": dict(series),
            "stable_below": None if lo is None else lo[along],
            "unstable_from": None if hi is None else hi[along],
            "estimate": est, "predicted": pred, "rel_error": rel,
            "resolution": (1.0 / float(grp[0]["sim_rate_hz"])
                           if grp[0].get("mode") == "lockstep" else None),
            "all_stable": all(bool(r["stable"]) for r in grp),
            "all_unstable": not any(bool(r["stable"]) for r in grp),
        })
    return out


def compare_at_dead_time(reference: Iterable[Mapping[str, Any]],
                         rows: Iterable[Mapping[str, Any]], *,
                         metrics: Sequence[str] = ("overshoot_pct", "settling_s", "iae"),
                         ) -> list[dict[str, Any]]:
    """Compare ``rows`` (e.g. a real-time sweep) with ``reference`` (e.g. lockstep) at equal
    total dead time.

    For each ``ok`` row, each metric of the ``ok`` reference rows is interpolated
    linearly in ``dead_time_s`` (no extrapolation: ``None`` outside the reference's
    range, or where a bracketing value is missing) and the difference is reported.

    Returns
    -------
    list of dict
        Per row: ``key``, ``link_delay_s``, ``dead_time_s``, ``stable`` and, per
        metric, ``M``, ``ref_M`` and ``diff_M`` (``M - ref_M``).
    """
    ref = sorted((r for r in reference if r.get("status") == "ok"
                  and _num(r.get("dead_time_s")) is not None),
                 key=lambda r: float(r["dead_time_s"]))
    out = []
    for row in rows:
        if row.get("status") != "ok":
            continue
        d = float(row["dead_time_s"])
        item: dict[str, Any] = {"key": row.get("key"), "link_delay_s": row.get("link_delay_s"),
                                "dead_time_s": d, "stable": row.get("stable")}
        for name in metrics:
            val = _num(row.get(name))
            ref_val: float | None = None
            for a, b in itertools.pairwise(ref):
                xa, xb = float(a["dead_time_s"]), float(b["dead_time_s"])
                if xa <= d <= xb:
                    ya, yb = _num(a.get(name)), _num(b.get(name))
                    if ya is not None and yb is not None:
                        ref_val = ya if xb == xa else ya + (yb - ya) * (d - xa) / (xb - xa)
                    break
            item[name] = val
            item[f"ref_{name}"] = ref_val
            item[f"diff_{name}"] = (None if val is None or ref_val is None else val - ref_val)
        out.append(item)
    return out
