"""Issue 14, item 1: a tuning is validated by the gains it produces (in memory).

One rule (:func:`ipi_mav.control.tuning.gains_error`, applied by ``tune_ipi``) for
the command line, the parameter protocol and a loaded ``--params`` file: a PARAM_SET
that would give gains beyond the bound is answered with the unchanged PARAM_VALUE
and a STATUSTEXT, nothing is persisted, the controller keeps its gains; the
telemetry packs whatever it carries.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from gcs_harness import GcsLink
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_failsafe import Rig

from ipi_mav.autopilot.params import ParamStore, tuning_error
from ipi_mav.autopilot.vehicle_state import Telemetry
from ipi_mav.control.ipdt import IpdtModel
from ipi_mav.control.tuning import KC_MAX_RAD_PER_M, gains_error, tune_ipi
from ipi_mav.errors import ConfigError
from ipi_mav.gcs.telemetry import FLT32_MAX, TELEMETRY
from ipi_mav.mavlink.codec import MavCodec

M = mavlink2
BAD = [("IPI_KP", 1e-45), ("IPI_KP", 1e-30), ("IPI_KP", 0.0), ("IPI_KP", -0.0),
       ("IPI_WN", -0.0), ("IPI_WN", 0.0), ("IPI_WN", 1e-45)]


@pytest.mark.parametrize(("name", "value"), BAD)
def test_param_set_of_a_bad_tuning_is_refused_and_not_persisted(
        tmp_path: Path, name: str, value: float) -> None:
    path = tmp_path / "vehicle.parm"
    link = GcsLink(params=ParamStore(path=path))
    before = dict(link.core.params.values)
    replies = link.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
    (echo,) = [r for r in replies if r.get_type() == "PARAM_VALUE"]
    assert echo.param_id == name and echo.param_value == before[name]
    texts = [r.text for r in replies if r.get_type() == "STATUSTEXT"]
    assert any(name in t and "refused" in t for t in texts), texts
    assert dict(link.core.params.values) == before
    assert not path.exists()  # nothing persisted
    assert tuning_error(link.core.params.values) == ""


@pytest.mark.parametrize(("name", "value"), BAD[:5])
def test_the_flying_controller_keeps_its_gains(name: str, value: float) -> None:
    rig = Rig()
    kc, ti = rig.ap.depth_config.tuning().kc, rig.ap.depth_config.tuning().ti_s
    for _ in range(5):
        rig.step()
    rig.gcs.handle(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9), 0.3)
    for _ in range(20):
        rig.step()
    t = rig.ap.depth_config.tuning()
    assert (t.kc, t.ti_s) == (kc, ti)
    assert not any("tuning rejected" in getattr(m, "text", "") for m in rig.received)
    assert all(abs(s) < 1.0 for s in rig.sterns)


def test_a_good_tuning_change_is_still_accepted(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.parm"
    link = GcsLink(params=ParamStore(path=path))
    replies = link.send(M.MAVLink_param_set_message(1, 1, b"IPI_KP", 0.5, 9))
    (echo,) = [r for r in replies if r.get_type() == "PARAM_VALUE"]
    assert echo.param_value == pytest.approx(0.5)
    assert path.exists()


def test_minus_zero_is_stored_as_zero() -> None:
    store = ParamStore(overrides={"IPI_K": 1.0})
    assert store.set("IPI_WN", -0.0).accepted  # the k form: wn derived from IPI_K
    assert str(store.get("IPI_WN")) == "0.0"


def test_the_gain_rule() -> None:
    assert gains_error(0.053, 46.7) == ""
    assert "Kc" in gains_error(KC_MAX_RAD_PER_M * 1.01, 46.7)
    assert "Kc" in gains_error(0.0, 46.7)
    assert "Ti" in gains_error(0.05, 1e6)
    assert "finite" in gains_error(float("inf"), 1.0)
    with pytest.raises(ConfigError, match="tuning refused"):
        tune_ipi(IpdtModel(kp=1e-45, dead_time_s=2.0), zeta=0.7, wn_rad_s=0.03)
    tune_ipi(IpdtModel(kp=0.0506, dead_time_s=6.0), zeta=0.7, k=1.0)  # the paper's benchmark


def test_a_bad_params_file_is_refused_entry_by_entry(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.parm"
    path.write_text("IPI_KP 1e-45\nFS_GCS_TIMEOUT 7\nSURFACE_DEPTH 5\nIPI_ZETA 0.9\n")
    store = ParamStore(path=path)
    assert store.get("FS_GCS_TIMEOUT") == 7.0
    assert store.get("IPI_KP") == ParamStore().get("IPI_KP")
    assert store.get("IPI_ZETA") == ParamStore().get("IPI_ZETA")  # the tuning goes together
    assert store.get("SURFACE_DEPTH") == ParamStore().get("SURFACE_DEPTH")
    assert len(store.refused) == 2 and "IPI_KP" in store.refused[1]


def test_a_params_file_switching_to_the_k_form_loads(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.parm"
    path.write_text("IPI_WN 0\nIPI_K 1\n")
    store = ParamStore(path=path)
    assert (store.get("IPI_WN"), store.get("IPI_K"), store.refused) == (0.0, 1.0, [])


def test_telemetry_never_fails_to_pack() -> None:
    link = GcsLink()
    tel = Telemetry(valid=True, setpoint_m=1e43, ff_i=-1e300, fb_p=float("inf"), fb_i=2.0)
    codec = MavCodec(system_id=1, component_id=1)
    for kind in ("NAMED_VALUE_FLOAT", "PID_TUNING"):
        for msg in TELEMETRY[kind].build(link.core, tel, 1.0, True):
            codec.encode(msg)  # raised OverflowError before the guard
    assert link.core.telemetry_clipped == 4
    assert FLT32_MAX < 3.41e38


def test_overrides_are_judged_together_so_the_k_form_can_be_set() -> None:
    # the k form of a DepthLoopConfig (params_from_depth_loop) sets IPI_WN = 0 and IPI_K
    # in one go; one at a time, IPI_WN = 0 beside the default IPI_K = 0 would be refused
    from ipi_mav.autopilot.config import DepthLoopConfig
    from ipi_mav.gcs.port import params_from_depth_loop

    k_form = params_from_depth_loop(DepthLoopConfig(kp_m_s_per_rad=0.0506, dead_time_s=6.0,
                                                    wn_rad_s=None, k=1.0))
    assert k_form["IPI_WN"] == 0.0 and k_form["IPI_K"] == 1.0
    store = ParamStore(overrides=k_form)
    assert store.get("IPI_WN") == 0.0 and store.get("IPI_K") == 1.0
    # a group that gives a refused tuning is still refused, naming the parameters
    with pytest.raises(ConfigError, match="IPI_K, IPI_WN"):
        ParamStore(overrides={"IPI_WN": 0.0, "IPI_K": 0.0})
