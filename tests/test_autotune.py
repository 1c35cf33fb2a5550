"""Auto-tune over MAVLink (issue 18), in memory: GcsCore + AutopilotCore on an IPDT plant.

The plant is an exact ``Kp e^{-ds}/s`` (the NPS AUV II's identified values), so what the
experiment identifies can be checked to a tight tolerance; the start/abort rules, the
announcements and the parameter writes go through real MAVLink bytes (pymavlink). The
whole-vehicle checks (through ``ipi-mav up`` and the simulator, with link delays) are in
``tests/test_autotune_sitl.py``.

The ACK follows ArduPlane's ``handle_MAV_CMD_DO_AUTOTUNE_ENABLE``
(ArduPlane/GCS_Mavlink.cpp: ACCEPTED at once, the tune reported as it runs); a start that
is not possible now is FAILED with the reason as STATUSTEXT, a bad param1 DENIED.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from gcs_harness import IpdtRig, M, of_type

from ipi_mav.autopilot.autotune import AutotunePhase
from ipi_mav.autopilot.autotune_fit import fit_ipdt_record
from ipi_mav.errors import ConfigError

ATUNE = M.MAV_CMD_DO_AUTOTUNE_ENABLE


class Rig(IpdtRig):
    """IPDT plant (gain ``kp``, dead time ``dead_s``) <-> autopilot <-> GcsCore <-> codec."""

    def texts(self) -> list[str]:
        return [m.text for m in of_type(self.sent, "STATUSTEXT")]


def ready(**kw: Any) -> Rig:
    r = Rig(**kw)
    r.fly(1.0)
    assert r.command(M.MAV_CMD_DO_SET_MODE, 1, 2).result == M.MAV_RESULT_ACCEPTED
    assert r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(30.0)
    return r


def gains(r: Rig) -> tuple[float, float, float, float]:
    ctl = r.ap.controller
    return (ctl.kc, ctl.ti_s, r.params.get("IPI_KP"), r.params.get("IPI_DEAD_T"))  # type: ignore[attr-defined]


@pytest.mark.parametrize("method", [0, 1])
def test_autotune_identifies_an_ipdt_plant_and_retunes(method: int) -> None:
    # the vehicle flies Kp 0.40 / d 15 s while its parameters say 0.5888 / 11.47
    r = ready(kp=0.40, dead_s=15.0, params={"ATUN_METHOD": method, "IPI_WN": 0.0,
                                            "IPI_K": 0.16})
    old = gains(r)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(700.0, until_idle=True)
    texts = r.texts()
    done = [t for t in texts if t.startswith("Autotune: done")]
    assert done, texts
    kp, d = r.params.get("IPI_KP"), r.params.get("IPI_DEAD_T")
    # exact plant: the dead time is the plant's plus the sampling (a 0.05 s sensor step,
    # the 10 Hz loop's hold): within 0.2 s; Kp within 1 %
    assert kp == pytest.approx(0.40, rel=0.01)
    assert d == pytest.approx(15.0, abs=0.2)
    assert r.params.get("ATUN_OLD_KP") == old[2] and r.params.get("ATUN_OLD_DEAD_T") == old[3]
    r.fly(1.0)
    t = r.ap.depth_config.tuning()
    assert r.ap.controller.kc == pytest.approx(t.kc) and r.ap.depth_config.dead_time_s == d  # type: ignore[attr-defined]
    assert f"Kc={t.kc:.3g}" in done[0] and f"Ti={t.ti_s:.3g}" in done[0]
    phases = [m.value for m in of_type(r.sent, "NAMED_VALUE_FLOAT") if m.name == "ATUN_PH"]
    assert phases[0] == AutotunePhase.TRIM and phases[-1] == AutotunePhase.DONE
    nvf = {m.name: m.value for m in of_type(r.sent, "NAMED_VALUE_FLOAT")}
    assert nvf["ATUN_KP"] == pytest.approx(kp) and nvf["ATUN_D"] == pytest.approx(d)
    # one STATUSTEXT per phase, each beginning "Autotune:"
    assert sum(1 for x in texts if x.startswith("Autotune:")) >= 4
    # the re-engaged loop holds the depth it started at
    r.fly(300.0)
    assert r.depth_m == pytest.approx(20.0, abs=0.1)


def test_refusals_say_why() -> None:
    r = Rig()
    r.fly(1.0)
    ack = r.command(ATUNE, 1)  # MANUAL, disarmed
    assert ack.result == M.MAV_RESULT_FAILED
    assert any("Autotune: refused: not armed" in t for t in r.texts())
    assert r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_FAILED
    assert any("ALT_HOLD only (mode MANUAL)" in t for t in r.texts())
    assert r.command(ATUNE, 2).result == M.MAV_RESULT_DENIED
    assert r.command(ATUNE, 0).result == M.MAV_RESULT_ACCEPTED  # nothing to abort
    assert any("Autotune: not running" in t for t in r.texts())
    assert not r.state.autotune.active


def test_already_running_is_refused() -> None:
    r = ready()
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_FAILED
    assert any("already running" in t for t in r.texts())


def _abort_case(r: Rig, action: str) -> None:
    if action == "command":
        assert r.command(ATUNE, 0).result == M.MAV_RESULT_ACCEPTED
    elif action == "mode":
        assert r.command(M.MAV_CMD_DO_SET_MODE, 1, 0).result == M.MAV_RESULT_ACCEPTED
    elif action == "failsafe":  # what every failsafe does: latch through the commander
        r.state.commander.latch_failsafe("gcs", "GCS heartbeat lost", 2)
    elif action == "band":
        r.depth_m += 3.0  # a disturbance pushes the vehicle out of the 2 m band


@pytest.mark.parametrize(("action", "reason"), [
    ("command", "aborted by ground station"), ("mode", "mode changed to STABILIZE"),
    ("failsafe", "failsafe gcs"), ("band", "band violation")])
def test_aborts_restore_the_gains_exactly(action: str, reason: str) -> None:
    r = ready(kp=0.40, dead_s=15.0)
    old = gains(r)
    old_params = dict(r.params.values)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(40.0)  # into the doublet
    assert r.state.autotune.phase is AutotunePhase.PULSE_UP
    _abort_case(r, action)
    r.fly(1.0)
    assert not r.state.autotune.active
    assert any(t.startswith("Autotune: failed: " + reason) for t in r.texts()), r.texts()
    assert gains(r) == old  # bit for bit
    assert dict(r.params.values) == old_params
    if action in ("command", "band", "failsafe"):  # still in ALT_HOLD: the loop is back
        n = len(r.sterns)
        r.fly(5.0)
        assert r.ap.controller.enabled  # type: ignore[attr-defined]
        assert max(abs(b - a) for a, b in zip(r.sterns[n - 1:], r.sterns[n:],
                                               strict=False)) < 0.01  # bumpless


def test_timeout_aborts() -> None:
    r = ready(params={"ATUN_TMAX_S": 60.0})
    old = gains(r)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(100.0, until_idle=True)
    assert any("Autotune: failed: timeout" in t for t in r.texts())
    assert gains(r) == old


def test_refused_tuning_changes_nothing() -> None:
    """The identified model is written through ParamStore.set: a Kp whose gains the tuning
    rule refuses (here a huge Kc from a tiny Kp) leaves every parameter as it was."""
    r = ready(kp=0.0002, dead_s=5.0, params={"ATUN_BAND_M": 0.2})
    old_params = dict(r.params.values)
    assert r.command(ATUNE, 1).result == M.MAV_RESULT_ACCEPTED
    r.fly(700.0, until_idle=True)
    r.fly(1.0)
    assert any(t.startswith("Autotune: failed") for t in r.texts()), r.texts()
    assert dict(r.params.values) == old_params


def test_fit_recovers_an_exact_ipdt_from_any_input() -> None:
    t = np.arange(0.0, 300.0, 0.1)
    rng = np.random.default_rng(1)
    u = np.repeat(rng.choice([-0.03, 0.03], size=30), 100) + 0.01
    kp, d, trim = 0.7, 6.3, 0.01
    f = np.concatenate(([0.0], np.cumsum((np.interp(t - d, t, u, left=u[0]) - trim)[:-1] * 0.1)))
    y = 5.0 + kp * f
    fit = fit_ipdt_record(t, u, y, fit_from_s=0.0, max_dead_time_s=30.0)
    assert fit.kp == pytest.approx(kp, rel=2e-3)
    assert fit.dead_time_s == pytest.approx(d, abs=0.06)
    assert fit.trim_rad == pytest.approx(trim, abs=1e-4)
    with pytest.raises(ConfigError, match="did not move"):
        fit_ipdt_record(t, np.zeros_like(t), y, fit_from_s=0.0, max_dead_time_s=30.0)
    with pytest.raises(ConfigError, match="finite"):
        fit_ipdt_record(t, u, y * math.nan, fit_from_s=0.0, max_dead_time_s=30.0)


def test_sweep_axis_autotune_and_up_link_options() -> None:
    from ipi_mav.cli import build_parser
    from ipi_mav.commands.run import link_from_args
    from ipi_mav.experiments.sweep.axes import axis_named
    from ipi_mav.experiments.sweep.point import SweepPoint

    assert axis_named("autotune").parse("on") == "on"
    with pytest.raises(ConfigError, match="autotune"):
        axis_named("autotune").parse("maybe")
    off = SweepPoint(vehicle="npsauv")
    assert off.key() == SweepPoint(vehicle="npsauv", autotune="off").key()
    with pytest.raises(ConfigError, match="too early for autotune=on"):
        SweepPoint(vehicle="npsauv", autotune="on").resolved()
    on = SweepPoint(vehicle="npsauv", autotune="on", step_time_s=400.0)
    assert on.key() != SweepPoint(vehicle="npsauv", step_time_s=400.0).key()
    args = build_parser().parse_args(["up", "--link-delay-ms", "1000", "--link-loss", "0.1"])
    link = link_from_args(args)
    assert (link.delay_s, link.loss) == (1.0, 0.1)
    assert link_from_args(build_parser().parse_args(["up"])) is None


def test_up_refuses_a_bad_link_option_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from ipi_mav.cli import main

    assert main(["up", "--link-delay-ms", "-5", "--gcs", "udpin:127.0.0.1:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ipi-mav up: error: link delay_s=-0.005 is invalid: valid range [0, 600] s"]


def test_sweep_autotune_rows_predict_from_the_identified_model(tmp_path: Any) -> None:
    """An ``autotune = "on"`` row's pred_* are the model axis' plant under the gains tuned
    on what the auto-tune identified, not the fixed tuning (issue 18)."""
    from ipi_mav.experiments.sweep import Measurement, SweepPoint, evaluate_point

    kp, d = 0.5723, 12.89  # what the auto-tune identified through a 2 s loop delay

    def flown(point: SweepPoint, work: Any) -> Measurement:
        t = np.arange(0.0, 700.0, 0.5)
        sp = np.where(t >= 400.0, 30.0, 20.0)
        y = 20.0 + 10.0 * np.clip((t - 400.0) / 60.0, 0.0, 1.0)
        return Measurement(metrics={"overshoot_pct": 0.0, "autotune_kp": kp,
                                    "autotune_dead_time_s": d},
                           time_s=t, depth_m=y, setpoint_m=sp, run_dir=str(work))

    common: dict[str, Any] = dict(vehicle="npsauv", model="linear", step_time_s=400.0,
                                  duration_s=700.0, k=0.16, link_delay_s=2.0, step_m=10.0,
                                  sim_rate_hz=20.0)
    on = evaluate_point(SweepPoint(autotune="on", **common), tmp_path / "on", flown)
    off = evaluate_point(SweepPoint(**common), tmp_path / "off", flown)
    # the linear plant does not depend on model_kp / model_dead_time_s, only the gains do:
    # an off point tuned by hand on the identified values is the same prediction
    by_hand = evaluate_point(SweepPoint(model_kp=kp, model_dead_time_s=d, **common),
                             tmp_path / "hand", flown)
    assert on["status"] == "ok" and on["autotune_dead_time_s"] == d
    for col in ("pred_overshoot_pct", "pred_iae", "pred_settling_s", "pred_peak_stern_deg"):
        assert on[col] == pytest.approx(by_hand[col], rel=1e-12), col
    # the fixed tuning (Kc 0.0702, not 0.0632) is a different loop
    assert abs(on["pred_iae"] - off["pred_iae"]) > 1.0
    assert abs(on["pred_overshoot_pct"] - off["pred_overshoot_pct"]) > 0.3
