"""Parameter table, store, persistence and the PARAM_* protocol (ipi_mav.autopilot.params)."""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import pytest
from gcs_harness import GcsLink, M, of_type, texts

from ipi_mav.autopilot.params import (
    PARAM_SPECS,
    ParamSpec,
    ParamStore,
    load_param_file,
    tuning_error,
)
from ipi_mav.errors import ConfigError


def f32(v: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", v))[0])


def test_table_names_fit_the_wire_and_defaults_are_valid() -> None:
    names = [s.name for s in PARAM_SPECS]
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 for n in names)
    for s in PARAM_SPECS:
        assert s.check(s.default) == "", s.name
    assert tuning_error(ParamStore().values) == ""


def test_ardusub_names_and_types_where_ardusub_has_them() -> None:
    by_name = {s.name: s for s in PARAM_SPECS}
    expect = {"ARMING_CHECK": M.MAV_PARAM_TYPE_INT32, "FS_GCS_ENABLE": M.MAV_PARAM_TYPE_INT8,
              "FS_GCS_TIMEOUT": M.MAV_PARAM_TYPE_REAL32, "FS_PILOT_INPUT": M.MAV_PARAM_TYPE_INT8,
              "FS_PILOT_TIMEOUT": M.MAV_PARAM_TYPE_REAL32, "SURFACE_DEPTH": M.MAV_PARAM_TYPE_REAL32,
              "PILOT_SPEED_UP": M.MAV_PARAM_TYPE_INT16, "SYSID_MYGCS": M.MAV_PARAM_TYPE_INT16}
    for name, ptype in expect.items():
        assert by_name[name].param_type == ptype, name
    for name in ("IPI_ZETA", "IPI_WN", "IPI_K", "IPI_KP", "IPI_DEAD_T", "IPI_RATE_HZ",
                 "IPI_LIM_DEG", "FS_DEPTH_MAX"):
        assert name in by_name
    assert by_name["SURFACE_DEPTH"].default == -10.0  # cm, ArduSub's default


@pytest.mark.parametrize("kwargs, match", [
    (dict(name="A" * 17), "1..16"),
    (dict(name="lower"), "A-Z"),
    (dict(param_type=7), "param_type"),
    (dict(minimum=2.0, maximum=1.0), "range"),
    (dict(default=5.0), "out of range"),
    (dict(param_type=M.MAV_PARAM_TYPE_INT8, minimum=0.5), "whole numbers"),
    (dict(param_type=M.MAV_PARAM_TYPE_INT8, maximum=300.0, default=0.0), "whole numbers"),
])
def test_param_spec_validation(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = dict(name="X", param_type=M.MAV_PARAM_TYPE_REAL32, default=0.0,
                                   minimum=0.0, maximum=1.0)
    base.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        ParamSpec(**base)  # type: ignore[arg-type]


def test_set_checks_range_type_and_finiteness_and_never_raises() -> None:
    s = ParamStore()
    assert s.set("FS_GCS_ENABLE", 3).accepted
    for bad in (5, -1, 2.5, math.nan, math.inf):
        r = s.set("FS_GCS_ENABLE", bad)
        assert not r.accepted and r.value == 3.0 and "FS_GCS_ENABLE" in r.reason
    assert "out of range [0, 4]" in s.set("FS_GCS_ENABLE", 9).reason
    assert not s.set("NO_SUCH", 1).accepted
    r = s.set("IPI_ZETA", 0.1)
    assert r.accepted and r.value == f32(0.1) and s.get("IPI_ZETA") == f32(0.1)
    with pytest.raises(ConfigError, match="unknown parameter"):
        s.get("NO_SUCH")


@pytest.mark.parametrize(("name", "default", "good", "bad"), [
    ("FS_PRESS_ACTION", 2.0, 1.0, (3.0, -1.0, 1.5)),
    ("FS_PRESS_XTOL", 1.0, 0.0, (-0.1, 51.0)),
    ("FS_SURF_PITCH", 15.0, 20.0, (4.9, 30.5, math.nan)),
    ("FS_SURF_MARGIN", 1.5, 2.0, (0.9, 3.1)),
    ("FS_SURF_TMAX", 1200.0, 900.0, (9.0, 3601.0)),
])
def test_depth_sensor_failsafe_params_defaults_and_ranges(name: str, default: float, good: float,
                                                          bad: tuple[float, ...]) -> None:
    s = ParamStore()
    assert s.get(name) == default
    assert s.set(name, good).accepted
    for value in bad:  # refused: the stored value (echoed in PARAM_VALUE) is unchanged
        r = s.set(name, value)
        assert not r.accepted and r.value == good and name in r.reason


def test_param_request_list_gives_every_index_once_with_the_count() -> None:
    link = GcsLink()
    replies = link.send(M.MAVLink_param_request_list_message(1, 1))
    # paced (ipi_mav.gcs.param_list): the first batch at once, the rest on the next ticks
    for k in range(1, 10):
        replies += link.tick(0.01 * k)
    values = of_type(replies, "PARAM_VALUE")
    n = len(PARAM_SPECS)
    assert len(values) == n
    assert sorted(v.param_index for v in values) == list(range(n))
    assert {v.param_count for v in values} == {n}
    for v in values:
        spec = PARAM_SPECS[v.param_index]
        assert v.param_id == spec.name and v.param_type == spec.param_type
        # C-cast: an INT parameter's value is the number itself as a float.
        assert v.param_value == f32(spec.default)


def test_read_by_name_and_by_index_as_mavproxy_fills_gaps() -> None:
    link = GcsLink()
    by_name = link.send(M.MAVLink_param_request_read_message(1, 1, b"FS_GCS_ENABLE", -1))
    (v,) = of_type(by_name, "PARAM_VALUE")
    assert (v.param_id, v.param_value, v.param_type) == ("FS_GCS_ENABLE", 2.0,
                                                         M.MAV_PARAM_TYPE_INT8)
    idx = v.param_index
    by_index = link.send(M.MAVLink_param_request_read_message(1, 1, b"", idx))
    (w,) = of_type(by_index, "PARAM_VALUE")
    assert w.param_id == "FS_GCS_ENABLE" and w.param_index == idx
    full16 = link.send(M.MAVLink_param_request_read_message(1, 1, b"FS_PILOT_TIMEOUT", -1))
    assert of_type(full16, "PARAM_VALUE")[0].param_id == "FS_PILOT_TIMEOUT"  # exactly 16


def test_unknown_name_or_index_gets_a_statustext_not_a_value() -> None:
    link = GcsLink()
    r = link.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    assert of_type(r, "PARAM_VALUE") == [] and texts(r) == ["Unknown parameter NO_SUCH"]
    r = link.send(M.MAVLink_param_request_read_message(1, 1, b"", 999))
    assert of_type(r, "PARAM_VALUE") == [] and "out of range" in texts(r)[0]


def test_param_set_echoes_new_value_or_unchanged_value_with_reason() -> None:
    link = GcsLink()
    rev = link.state.params_revision
    # MAVProxy sends REAL32 as param_type even for INT params: the stored type wins.
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 4.0,
                                              M.MAV_PARAM_TYPE_REAL32))
    (v,) = of_type(r, "PARAM_VALUE")
    assert (v.param_value, v.param_type) == (4.0, M.MAV_PARAM_TYPE_INT8)
    assert link.state.params_revision == rev + 1
    assert link.state.params["FS_GCS_ENABLE"] == 4.0
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 7.0, 9))
    (v,) = of_type(r, "PARAM_VALUE")
    assert v.param_value == 4.0
    assert texts(r) == ["FS_GCS_ENABLE refused: 7 out of range [0, 4]"]
    assert link.state.params_revision == rev + 1
    r = link.send(M.MAVLink_param_set_message(1, 1, b"IPI_ZETA", math.nan, 9))
    assert of_type(r, "PARAM_VALUE")[0].param_value == f32(0.7) and "not finite" in texts(r)[0]
    r = link.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9))
    assert of_type(r, "PARAM_VALUE") == [] and texts(r) == ["Unknown parameter NO_SUCH"]
    # Setting the same value again is echoed but is not a change.
    r = link.send(M.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 4.0, 9))
    assert of_type(r, "PARAM_VALUE")[0].param_value == 4.0
    assert link.state.params_revision == rev + 1


def test_param_set_to_another_system_is_ignored() -> None:
    link = GcsLink()
    r = link.send(M.MAVLink_param_set_message(2, 1, b"FS_GCS_ENABLE", 4.0, 9))
    assert r == [] and link.core.params.get("FS_GCS_ENABLE") == 2.0


def test_persistence_is_atomic_and_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "ipi.parm"
    s = ParamStore(path=path)
    assert not path.exists()  # nothing changed yet
    assert s.set("IPI_ZETA", 0.9).accepted and s.set("FS_GCS_ENABLE", 0).accepted
    assert sorted(os.listdir(tmp_path)) == ["ipi.parm"]  # no temporary left behind
    text = path.read_text()
    assert "FS_GCS_ENABLE    0\n" in text
    loaded = load_param_file(path)
    assert set(loaded) == {p.name for p in PARAM_SPECS}
    again = ParamStore(path=path)
    assert again.get("IPI_ZETA") == f32(0.9) and again.get("FS_GCS_ENABLE") == 0.0
    # A refused set does not touch the file.
    before = path.read_bytes()
    assert not again.set("IPI_ZETA", -1.0).accepted
    assert path.read_bytes() == before


def test_saved_file_wins_over_overrides_and_unknown_names_are_kept_aside(tmp_path: Path) -> None:
    path = tmp_path / "p.parm"
    path.write_text("# comment\nIPI_ZETA 0.8\nOLD_PARAM, 3\n\n")
    s = ParamStore(path=path, overrides={"IPI_ZETA": 0.6, "IPI_DEAD_T": 3.0})
    assert s.get("IPI_ZETA") == f32(0.8) and s.get("IPI_DEAD_T") == 3.0
    assert s.ignored == ["OLD_PARAM"]


@pytest.mark.parametrize("content, match", [
    ("IPI_ZETA\n", "expected 'NAME VALUE'"),
    ("IPI_ZETA abc\n", "not a number"),
])
def test_bad_parameter_file_is_a_config_error_naming_the_line(tmp_path: Path, content: str,
                                                               match: str) -> None:
    path = tmp_path / "bad.parm"
    path.write_text("# header\n" + content)
    with pytest.raises(ConfigError, match=match):
        ParamStore(path=path)


def test_an_out_of_range_file_value_is_refused_and_the_rest_loads(tmp_path: Path) -> None:
    """Issue 14: a bad entry is refused (reported), the vehicle starts with the rest."""
    path = tmp_path / "bad.parm"
    path.write_text("# header\nIPI_ZETA 99\nFS_GCS_TIMEOUT 7\n")
    s = ParamStore(path=path)
    assert s.get("IPI_ZETA") == ParamStore().get("IPI_ZETA") and s.get("FS_GCS_TIMEOUT") == 7.0
    assert len(s.refused) == 1 and "IPI_ZETA" in s.refused[0] and "out of range" in s.refused[0]


def test_bad_overrides_and_unwritable_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown parameter"):
        ParamStore(overrides={"NOPE": 1.0})
    with pytest.raises(ConfigError, match="IPI_RATE_HZ"):
        ParamStore(overrides={"IPI_RATE_HZ": 0.0})
    with pytest.raises(ConfigError, match="does not exist"):
        ParamStore(path=tmp_path / "missing_dir" / "p.parm")
    gone = tmp_path / "gone"
    gone.mkdir()
    s = ParamStore(path=gone / "p.parm")
    gone.rmdir()  # the directory disappears while running: the set is refused, not half-done
    r = s.set("IPI_ZETA", 0.9)
    assert not r.accepted and "cannot write parameter file" in r.reason
    assert s.get("IPI_ZETA") == f32(0.7)


def test_tuning_error_explains_inconsistent_tuning() -> None:
    v = dict(ParamStore().values)
    assert tuning_error({**v, "IPI_WN": 0.0, "IPI_K": 0.0}) == (
        "IPI_WN and IPI_K are both 0: set one of them")
    assert "kp" in tuning_error({**v, "IPI_KP": 0.0})
    assert "k form" in tuning_error({**v, "IPI_WN": 0.0, "IPI_K": 0.5, "IPI_DEAD_T": 0.0})
    assert tuning_error({**v, "IPI_WN": 0.0, "IPI_K": 0.5}) == ""
    assert "missing" in tuning_error({})


def test_preflight_storage_writes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "p.parm"
    link = GcsLink(params=ParamStore(path=path))
    r = link.command(M.MAV_CMD_PREFLIGHT_STORAGE, 1)
    assert [(a.command, a.result) for a in of_type(r, "COMMAND_ACK")] == [
        (M.MAV_CMD_PREFLIGHT_STORAGE, M.MAV_RESULT_ACCEPTED)]
    assert path.exists()
    r = GcsLink().command(M.MAV_CMD_PREFLIGHT_STORAGE, 1)
    assert of_type(r, "COMMAND_ACK")[0].result == M.MAV_RESULT_FAILED
