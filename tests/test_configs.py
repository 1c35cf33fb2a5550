"""Typed configs, one way: every field of every config survives config -> JSON -> config, and
a RunSpec reaches the programs whole (issue 13: ``stern_rate_limit_rad_s`` was lost on the way
through command lines, in ``run_sitl`` and ``run_inprocess`` alike)."""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import socket
import typing
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ipi_mav import configfile
from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.autopilot.schedule import (
    DepthSchedule,
    DepthStep,
    SpeedSchedule,
    SpeedStep,
    parse_depth_steps,
    parse_speed_steps,
)
from ipi_mav.autopilot.setup import AutopilotSetup
from ipi_mav.autopilot.shell import AutopilotProcConfig
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.specs import LinkSpec, RunSpec, flight_configs
from ipi_mav.link.core import DirectionConfig, LinkConfig
from ipi_mav.link.setup import LinkSetup
from ipi_mav.link.shell import LinkProcessConfig
from ipi_mav.mavlink.endpoint import Endpoint
from sim.setup import SimSetup

#: The setups the programs read (``--config``) and the run's own spec: everything below
#: them (SimProcessConfig, SimConfig, NpsAuvParams, SensorConfig, SitlConfig, AutopilotConfig
#: and its loops, AutopilotProcConfig, LinkProcessConfig, LinkConfig, DirectionConfig,
#: Endpoint, DepthSchedule, LinkSpec, ...) is reached through their fields.
ROOTS: tuple[type, ...] = (SimSetup, AutopilotSetup, LinkSetup, RunSpec)

_SCHEDULE = parse_depth_steps("0:20,60:30")


def _free_port() -> int:
    """A UDP port the kernel had free (the configs only carry it; no socket is kept)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_SIM_PORT, _FORWARD_PORT = _free_port(), _free_port()
#: Valid instances of the classes that have fields without defaults.
_BASES: dict[type, Any] = {
    Endpoint: Endpoint("udpout", "127.0.0.1", _SIM_PORT),
    LinkProcessConfig: LinkProcessConfig(listen=Endpoint("udpin"),
                                         forward=Endpoint("udpout", port=_FORWARD_PORT),
                                         link=LinkConfig()),
    DepthStep: DepthStep(0.0, 20.0),
    SpeedStep: SpeedStep(0.0, 0.8),
    SpeedSchedule: SpeedSchedule((SpeedStep(0.0, 0.8), SpeedStep(100.0, 1.5))),
    DepthSchedule: _SCHEDULE,
    RunSpec: RunSpec(schedule=_SCHEDULE, duration_s=30.0),
    AutopilotProcConfig: AutopilotProcConfig(sim=Endpoint("udpout", "127.0.0.1", _SIM_PORT)),
    LinkSetup: LinkSetup(process=LinkProcessConfig(listen=Endpoint("udpin"),
                                                   forward=Endpoint("udpout", port=_FORWARD_PORT),
                                                   link=LinkConfig())),
}
#: Fields that can only change together with another (the class's cross-field rules).
_COMPANIONS: dict[tuple[type, str], dict[str, Any]] = {
    (DepthLoopConfig, "k"): {"wn_rad_s": None},
    (LinkConfig, "mode"): {"step_s": 0.01},
    (DirectionConfig, "reorder"): {"reorder_delay_s": 0.01},
}


def _classes(root: type, seen: dict[type, None] | None = None) -> dict[type, None]:
    seen = {} if seen is None else seen
    if root in seen:
        return seen
    seen[root] = None
    for tp in typing.get_type_hints(root).values():
        for t in (tp, *typing.get_args(tp), *(a for x in typing.get_args(tp)
                                              for a in typing.get_args(x))):
            if isinstance(t, type) and dataclasses.is_dataclass(t):
                _classes(t, seen)
    return seen


ALL_CLASSES = list({c: None for r in ROOTS for c in _classes(r)})


def _base(cls: type) -> Any:
    return _BASES[cls] if cls in _BASES else cls()


def _same(a: object, b: object) -> bool:
    """Equality, with NaN equal to NaN and the types compared too."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == b  # type: ignore[arg-type]
    if isinstance(a, tuple):
        assert isinstance(b, tuple)
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if dataclasses.is_dataclass(a):
        return all(_same(getattr(a, f.name), getattr(b, f.name))
                   for f in dataclasses.fields(a) if f.init)
    return a == b


_FLOATS = st.one_of(st.floats(-1e3, 1e3), st.floats(0.0, 1.0), st.floats(),
                    st.sampled_from([0.0, 1e-3, 0.01, 0.5, 1.0, 2.0, 10.0, math.inf, math.nan]))
_TEXT = st.text(st.characters(codec="utf-8"), max_size=12)


def _values(tp: Any) -> st.SearchStrategy[Any]:
    """Candidate values of a field of type ``tp`` (valid or not: the class decides)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, __import__("types").UnionType):
        return st.one_of([_values(a) for a in args])
    if origin is typing.Literal:
        return st.sampled_from(args)
    if tp is type(None):
        return st.none()
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return configs(tp)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(_values(args[0]), max_size=4).map(tuple)
        return st.tuples(*[_values(a) for a in args])
    if tp is bool:
        return st.booleans()
    if tp is int:
        return st.one_of(st.integers(-2, 300), st.integers(-2**40, 2**40))
    if tp is float:
        return _FLOATS
    if tp is str:
        return st.one_of(_TEXT, st.sampled_from(["udpin:127.0.0.1:0", "udpout:127.0.0.1:9",
                                                 "npsauv", "ipdt", "auto", "none"]))
    if tp is Path:
        return _TEXT.filter(bool).map(Path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return st.sampled_from(list(tp))
    raise AssertionError(f"no strategy for {tp!r}")


def _schedules() -> st.SearchStrategy[DepthSchedule]:
    times = st.lists(st.floats(0.0, 1e5), min_size=1, max_size=5, unique=True).map(sorted)
    return times.flatmap(lambda ts: st.lists(st.floats(0.0, 1000.0), min_size=len(ts),
                                             max_size=len(ts)).map(
        lambda ds: DepthSchedule(tuple(DepthStep(t, d) for t, d in zip(ts, ds, strict=True)))))


@st.composite
def _config(draw: st.DrawFn, cls: type) -> Any:
    """A valid ``cls``: its base with fields changed one at a time, each change kept when the
    class accepts it (so cross-field rules hold whatever is drawn)."""
    obj = _base(cls)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for name in draw(st.lists(st.sampled_from(names), max_size=len(names))):
        value = draw(_values(hints[name]))
        try:
            obj = dataclasses.replace(obj, **{name: value})
        except (ConfigError, TypeError, ValueError, OverflowError):
            continue
    return obj


def configs(cls: type) -> st.SearchStrategy[Any]:
    if cls is DepthSchedule:
        return _schedules()
    return _config(cls)


def _round_trip(config: object) -> object:
    text = configfile.dumps(config)
    json.loads(text)  # strict JSON: no NaN / Infinity tokens
    assert "NaN" not in text.replace('"NaN"', "")
    return configfile.loads(type(config), text)


@pytest.mark.parametrize("cls", ALL_CLASSES, ids=lambda c: c.__name__)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_every_config_survives_json(cls: type, data: st.DataObject) -> None:
    config = data.draw(configs(cls))
    back = _round_trip(config)
    assert _same(back, config)
    if not any(isinstance(v, float) and math.isnan(v) for v in _leaves(config)):
        assert configfile.dumps(back) == configfile.dumps(config)
        assert back == config


def _leaves(obj: object) -> list[object]:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return [x for f in dataclasses.fields(obj) if f.init
                for x in _leaves(getattr(obj, f.name))]
    if isinstance(obj, tuple):
        return [x for v in obj for x in _leaves(v)]
    return [obj]


_PROBES: dict[Any, tuple[Any, ...]] = {
    float: (0.5, 0.01, 1.0, 2.0, 0.1, 1e-3, 20.0, 0.25, 1.5, -0.5, 7.0, 100.0, 50.0, 200.0,
            0.002),
    int: (2, 1, 0, -1, 3, 7, 255, 4561),
    bool: (True, False),
    str: ("udpout:127.0.0.1:9", "udpin:127.0.0.1:0", "ipdt", "other", "auto"),
    Path: (Path("/tmp/x.json"),),
}


def _probes(tp: Any) -> tuple[Any, ...]:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, __import__("types").UnionType):
        return tuple(v for a in args for v in _probes(a))
    if origin is typing.Literal:
        return args
    if tp is type(None):
        return (None,)
    if tp is DepthSchedule:
        return (parse_depth_steps("0:5,10:15.5"),)
    if tp == tuple[DepthStep, ...]:
        return (parse_depth_steps("0:5,10:15.5").steps,)
    if tp is SpeedSchedule:
        return (parse_speed_steps("0:0.8,100:1.5"),)
    if tp == tuple[SpeedStep, ...]:
        return (parse_speed_steps("0:0.6,50:1.2").steps,)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return tuple(_variants(tp))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return ((), tuple(_probes(args[0])[:2]))
        return tuple(tuple(_probes(a)[i % len(_probes(a))] for a in args) for i in range(3))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tuple(tp)
    return _PROBES[tp]


def _variants(cls: type) -> list[Any]:
    """A few valid instances of ``cls`` different from its base, one field changed each."""
    out = []
    base = _base(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if not f.init or any(isinstance(t, type) and dataclasses.is_dataclass(t)
                             for t in (tp, *typing.get_args(tp))):
            continue
        for v in _probes(tp):
            try:
                obj = dataclasses.replace(base, **{f.name: v})
            except (ConfigError, TypeError, ValueError):
                continue
            if obj != base:
                out.append(obj)
                break
        if len(out) >= 2:
            break
    return out


@pytest.mark.parametrize("cls", ALL_CLASSES, ids=lambda c: c.__name__)
def test_every_field_is_written_and_read(cls: type) -> None:
    """Field by field: a valid non-default value of each survives (and none is unreachable)."""
    base = _base(cls)
    assert _round_trip(base) == base
    hints = typing.get_type_hints(cls)
    unreached = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        for v in _probes(hints[f.name]):
            try:
                obj = dataclasses.replace(base, **{f.name: v,
                                                   **_COMPANIONS.get((cls, f.name), {})})
            except (ConfigError, TypeError, ValueError):
                continue
            if not _same(getattr(obj, f.name), getattr(base, f.name)):
                back = _round_trip(obj)
                assert _same(getattr(back, f.name), getattr(obj, f.name)), f.name
                assert back == obj, f.name
                break
        else:
            unreached.append(f.name)
    assert unreached == []


def test_non_finite_floats_are_strings_in_the_file() -> None:
    data = configfile.to_data(DepthLoopConfig())
    assert data["stern_rate_limit_rad_s"] is None
    sched = configfile.to_data(DepthSchedule((DepthStep(0.0, 20.0),)))
    assert sched == {"steps": [{"time_s": 0.0, "depth_m": 20.0}]}
    assert configfile.from_data(float, "Infinity") == math.inf
    assert math.isnan(configfile.from_data(float, "NaN"))
    assert configfile.to_data(-math.inf, float) == "-Infinity"


@pytest.mark.parametrize(("text", "match"), [
    ('{"config": {"depth": {"zeta": "0.7"}}}', r"config\.depth\.zeta: expected float"),
    ('{"config": {"depth": {"kp": 1.0}}}', r"config\.depth\.kp: unknown field"),
    ('{"armed": 1}', r"armed: expected bool"),
    ('{"mode": 99}', r"mode: 99 is not one of"),
    ('{"process": {"sim": {"kind": "tcp", "port": 5}}}', r"process\.sim\.kind: 'tcp'"),
    ('{"process": {"sim": {"kind": "udpout", "port": 0}}}', r"process\.sim: endpoint port"),
    ('{"schedule": {"steps": []}}', r"schedule: depth schedule steps=\(\) is empty"),
    ('{"config": {"depth": {"rate_hz": -1}}}',
     r"config\.depth: rate_hz must be > 0 \(finite\), got -1\.0"),
    ('[1]', r"expected AutopilotSetup"),
    ('{', r"not a JSON config"),
])
def test_bad_files_name_the_field(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        configfile.loads(AutopilotSetup, text)


def test_a_missing_required_field_is_named() -> None:
    with pytest.raises(ConfigError, match=r"process: missing"):
        configfile.loads(LinkSetup, "{}")
    with pytest.raises(ConfigError, match=r"config file .*nope\.json"):
        configfile.read(LinkSetup, "/nonexistent/nope.json")


def test_overlay_takes_what_the_options_change() -> None:
    base = AutopilotSetup(armed=False, gcs=(f"udpout:127.0.0.1:{_free_port()}",))
    default = AutopilotSetup()
    changed = dataclasses.replace(default, config=dataclasses.replace(
        default.config, depth=DepthLoopConfig(zeta=0.9)))
    out = configfile.overlay(base, default, changed)
    assert out.armed is False and out.gcs == base.gcs and out.config.depth.zeta == 0.9


# ----------------------------------------------------------------- the RunSpec, whole

_LOSSY = RunSpec(schedule=parse_depth_steps("0:20,0.5:60"), duration_s=2.0, vehicle="ipdt",
                 sim_rate_hz=20.0, depth_loop=DepthLoopConfig(stern_rate_limit_rad_s=0.05))


def test_flight_configs_carry_the_whole_depth_loop(tmp_path: Path) -> None:
    spec = dataclasses.replace(_LOSSY, link=LinkSpec(delay_s=0.1, loss=0.1))
    f = flight_configs(spec, work=tmp_path)
    assert f.autopilot.config.depth == spec.depth_loop
    assert f.autopilot.config.depth.stern_rate_limit_rad_s == 0.05
    assert f.link is not None and f.link.process.link.up.loss == 0.1
    for setup in (f.sim, f.autopilot, f.link):
        assert configfile.loads(type(setup), configfile.dumps(setup)) == setup


def _core_depth_config(monkeypatch: pytest.MonkeyPatch) -> list[DepthLoopConfig]:
    """Record the depth loop of every autopilot core built in this process."""
    from ipi_mav.autopilot import setup as ap_setup

    seen: list[DepthLoopConfig] = []
    real = ap_setup.build_core

    def spy(setup: AutopilotSetup) -> Any:
        core = real(setup)
        seen.append(core.config.depth)
        return core

    monkeypatch.setattr(ap_setup, "build_core", spy)
    return seen


def test_stern_rate_limit_reaches_the_inprocess_core(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from ipi_mav.experiments.inprocess import run_inprocess

    seen = _core_depth_config(monkeypatch)
    run_inprocess(_LOSSY, tmp_path, plot=False)
    assert [d.stern_rate_limit_rad_s for d in seen] == [0.05]


def _max_stern_rate(run_csv: Path) -> float:
    """The largest stern-plane slew between control updates in a run.csv [rad/s]."""
    from ipi_mav.autopilot.runlog import RunLog

    log = RunLog.from_csv(run_csv)
    t, stern = list(log.time_s), list(log.stern_rad)
    return max(float(abs(b - a) / (tb - ta)) for a, b, ta, tb in zip(stern, stern[1:], t, t[1:],
                                                                  strict=False))


@pytest.mark.integration
def test_stern_rate_limit_reaches_the_autopilot_process(tmp_path: Path) -> None:
    """Through ``run_sitl`` (real processes, a short lockstep run): the autopilot process
    builds its core from the setup file the runner wrote, so its stern command slews at
    0.05 rad/s at most (without the limit the same step slews far faster)."""
    from ipi_mav.experiments.inprocess import run_inprocess
    from ipi_mav.experiments.runner import run_sitl

    limited = run_sitl(_LOSSY, tmp_path / "limited", plot=False)
    assert _max_stern_rate(limited.csv_path) <= 0.05 * (1 + 1e-9)
    free = run_inprocess(dataclasses.replace(_LOSSY, depth_loop=DepthLoopConfig()),
                         tmp_path / "free", plot=False)
    assert _max_stern_rate(free.csv_path) > 0.06
    # the in-process flight of the same spec flies the same bytes
    same = run_inprocess(_LOSSY, tmp_path / "inprocess", plot=False)
    assert same.csv_path.read_bytes() == limited.csv_path.read_bytes()
