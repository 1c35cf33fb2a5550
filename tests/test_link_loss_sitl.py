"""Issue 7: 20 % random loss and reordering on the simulator link, through real processes.

``ipi-mav run`` with ``--link-*`` options puts ``ipi-mav link`` between
``ipi-mav autopilot`` and ``ipi-mav sim``: three OS processes on ports the
kernel chose (port 0 + ready files). The NPS AUV II flies a 5 m depth step
(20 -> 25 m) through a link that loses 20 % of the datagrams each way and, in
real time, reorders 20 % of the rest; the same run through the same link
without loss is the reference. The loop must stay stable (it settles inside
the 2 % band and stays there, the stern plane never saturates) and the
degradation must stay within physical bounds (overshoot within 2 points, IAE
within 5 %, settling within 10 s).

Why the bounds are tight: the depth loop runs at 10 Hz against an 11.5 s
dead time; a lost sensor message costs one exchange period, a lost or stale
actuator command is replaced by the held previous one, so the loss is a tiny
extra, random delay (docs/reliability.md gives the measured figures). The
exchange here is 20 Hz, so every second sensor message is a control update
and a loss does cost a controller sample.

Real time runs at a x20 speed-up (a user's choice: lockstep through a lossy
real-time link would stall on the sim's timeouts; the link's lockstep mode
instead answers a lost sensor message itself, tested below, deterministic).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from timekeeping import LATE_SLEEP_S, fmt, realtime_run_problem, sleep_lateness_s

from ipi_mav.autopilot.runlog import RunLog
from ipi_mav.autopilot.schedule import parse_depth_steps
from ipi_mav.cli import main
from ipi_mav.experiments.runner import LinkSpec, RunSpec, link_argv

_STEP = ("--depth-steps", "0:20,5:25", "--duration-s", "170", "--sim-rate-hz", "20",
         "--no-plot")
_TARGET_M, _STEP_M, _STEP_T_S, _END_S = 25.0, 5.0, 5.0, 170.0


def _run(out: Path, *opts: str) -> dict[str, Any]:
    """One ``ipi-mav run`` as a user types it; its summary plus tail statistics of the depth."""
    code = main(["run", *_STEP, "--out", str(out), *opts])
    s: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert code == 0, s.get("reason")
    (step,) = [st for st in s["steps"] if st["step_time_s"] == _STEP_T_S]
    log = RunLog.from_csv(out / "run.csv")
    depth = np.where(np.isfinite(log.true_depth_m), log.true_depth_m, log.depth_m)
    tail = depth[log.time_s > _END_S - 10.0]
    assert np.all(np.diff(log.time_s) > 0.0)  # reordering never sends the log back in time
    return {"summary": s, "step": step, "tail_mean_m": float(tail.mean()),
            "tail_std_m": float(tail.std()), "samples": len(log)}


def _assert_stable(r: dict[str, Any]) -> None:
    st, s = r["step"], r["summary"]
    assert st["settling_time_s"] is not None  # entered the 2 % band and stayed
    assert st["settling_time_s"] < _END_S - _STEP_T_S
    assert abs(r["tail_mean_m"] - _TARGET_M) < 0.02 * _STEP_M
    assert r["tail_std_m"] < 0.05  # steady at the target: no limit cycle
    assert 0.0 < st["overshoot_pct"] < 15.0
    assert s["peak_stern_deg"] < 20.0 and s["saturated_fraction"] == 0.0


def _assert_bounded(clean: dict[str, Any], lossy: dict[str, Any]) -> None:
    a, b = clean["step"], lossy["step"]
    assert abs(b["overshoot_pct"] - a["overshoot_pct"]) < 2.0
    assert b["iae"] == pytest.approx(a["iae"], rel=0.05)
    assert abs(b["settling_time_s"] - a["settling_time_s"]) < 10.0
    assert abs(b["rise_time_s"] - a["rise_time_s"]) < 5.0


def _binomial_ok(k: int, n: int, p: float) -> bool:
    return abs(k - n * p) < 5.0 * math.sqrt(n * p * (1.0 - p))


def _figures(name: str, r: dict[str, Any]) -> str:
    st, link = r["step"], r["summary"]["link"]
    return (f"{name}: overshoot {fmt(st['overshoot_pct'], '.2f')} %, IAE "
            f"{fmt(st['iae'], '.2f')} m s, settling {fmt(st['settling_time_s'], '.1f')} s, "
            f"rise {fmt(st['rise_time_s'], '.1f')} s; up "
            f"{link['up']['packets_in']} in / {link['up']['dropped']} lost / "
            f"{link['up']['reordered']} reordered, down {link['down']['packets_in']} / "
            f"{link['down']['dropped']} / {link['down']['reordered']}; stale actuators "
            f"{r['summary'].get('sim_stale_actuators')}")


@pytest.mark.integration
def test_realtime_20pct_loss_and_reordering_through_the_link_process(tmp_path: Path) -> None:
    """In real time the physics depends on the machine keeping time: when an assertion fails
    and the runs' own pacing statistics (or a sleep probe) show it did not, the pair is
    flown again once, then the test skips with the measured reason (issue 14 item 9)."""
    reasons = []
    for attempt in (1, 2):
        late_before_s = sleep_lateness_s()
        problem = ""
        try:
            clean, lossy = _realtime_pair(tmp_path / f"attempt{attempt}")
            problem = "; ".join(p for p in (
                realtime_run_problem(clean["summary"], speedup=20.0, rate_hz=20.0),
                realtime_run_problem(lossy["summary"], speedup=20.0, rate_hz=20.0)) if p)
            _check_realtime_pair(clean, lossy)
            return
        except AssertionError as exc:
            late_s = max(late_before_s, sleep_lateness_s())
            if late_s > LATE_SLEEP_S:
                problem = "; ".join(p for p in (problem, f"sleeps {1e3 * late_s:.1f} ms late")
                                    if p)
            if not problem:
                raise  # the machine kept time: a real failure
            reasons.append(f"attempt {attempt}: {problem} ({str(exc).splitlines()[0][:120]})")
    pytest.skip("the machine did not keep time (load): " + " | ".join(reasons))


def _realtime_pair(root: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    rt = ("--realtime", "--speedup", "20")
    clean = _run(root / "clean", *rt, "--link-delay-ms", "0")
    lossy = _run(root / "lossy", *rt, "--link-loss", "0.2", "--link-reorder", "0.2")
    print("\n" + _figures("real time x20, no loss", clean))
    print(_figures("real time x20, 20 % loss + 20 % reorder", lossy))
    return clean, lossy


def _check_realtime_pair(clean: dict[str, Any], lossy: dict[str, Any]) -> None:
    # the impairment was real, in both directions, at the rates asked
    for name in ("up", "down"):
        d = lossy["summary"]["link"][name]
        assert d["packets_in"] > 1000
        assert _binomial_ok(d["dropped_loss"], d["packets_in"], 0.2), d
        assert _binomial_ok(d["reordered"], d["packets_in"] - d["dropped"], 0.2), d
        c = clean["summary"]["link"][name]
        assert c["dropped"] == 0 and c["reordered"] == 0
    # commands overtaken by newer ones reach the sim late and are ignored as stale
    assert lossy["summary"]["sim_stale_actuators"] > 0
    assert clean["summary"]["sim_stale_actuators"] == 0
    assert lossy["summary"]["link"]["mode"] == "realtime"
    for r in (clean, lossy):
        _assert_stable(r)
    _assert_bounded(clean, lossy)


@pytest.mark.integration
def test_lockstep_20pct_loss_through_the_link_process_is_stable_and_reproducible(
        tmp_path: Path) -> None:
    clean = _run(tmp_path / "clean", "--link-delay-ms", "0")
    lossy = _run(tmp_path / "lossy", "--link-loss", "0.2")
    again = _run(tmp_path / "again", "--link-loss", "0.2")
    print("\n" + _figures("lockstep, no loss", clean))
    print(_figures("lockstep, 20 % loss", lossy))
    lk = lossy["summary"]["link"]
    assert lk["mode"] == "lockstep"
    # lockstep impairs the HIL exchange only: one HIL_SENSOR and one answer per step
    steps = lk["lockstep"]["sensor_steps"]
    assert steps > 3000
    assert _binomial_ok(lk["down"]["dropped_loss"], steps, 0.2), lk["down"]
    assert lk["up"]["dropped_loss"] > 0.1 * steps
    for r in (clean, lossy):
        _assert_stable(r)
    _assert_bounded(clean, lossy)
    # the link's lockstep core answers a lost sensor message itself: no timeouts, and the
    # same seed gives the same flight, bit for bit
    assert lossy["summary"]["sim_timeouts"] == 0
    ak = again["summary"]["link"]
    assert ak["lockstep"]["sensor_steps"] == steps  # (re-sends at start-up are wall-timed)
    assert [ak[d]["dropped_loss"] for d in ("up", "down")] == [
        lk[d]["dropped_loss"] for d in ("up", "down")]
    for name in ("run.csv", "truth.csv"):
        assert (tmp_path / "lossy" / name).read_bytes() == (tmp_path / "again" / name).read_bytes()
    assert (tmp_path / "lossy" / "run.csv").read_bytes() != (
        tmp_path / "clean" / "run.csv").read_bytes()


def test_link_options_map_to_the_link_emulator_in_sim_time() -> None:
    sched = parse_depth_steps("0:20")
    rt = RunSpec(schedule=sched, duration_s=10.0, lockstep=False, speedup=10.0,
                 link=LinkSpec(delay_s=0.05, jitter_s=0.01, loss=0.2, reorder=0.2, seed=7))
    argv = link_argv(rt, forward_port=5, ready_path=Path("r"), stats_path=Path("s"))

    def opt(name: str) -> str:
        return argv[argv.index(name) + 1]

    assert opt("--mode") == "realtime" and opt("--seed") == "7"
    assert float(opt("--delay-ms")) == pytest.approx(5.0)  # 50 ms of sim time at x10
    assert float(opt("--jitter-ms")) == pytest.approx(1.0)
    assert float(opt("--reorder-delay-ms")) == pytest.approx(1.5)  # 1.5 periods / 10
    assert opt("--loss") == "0.2" and opt("--reorder") == "0.2"
    assert opt("--listen") == "udpin:127.0.0.1:0"  # the kernel picks the port
    assert opt("--forward") == "udpout:127.0.0.1:5"
    ls = RunSpec(schedule=sched, duration_s=10.0, seed=3, sim_rate_hz=20.0,
                 link=LinkSpec(delay_s=0.05, loss=0.2))
    argv = link_argv(ls, forward_port=5, ready_path=Path("r"), stats_path=Path("s"))
    assert opt("--mode") == "lockstep" and opt("--step-s") == repr(0.05)
    assert float(opt("--delay-ms")) == pytest.approx(50.0) and opt("--seed") == "3"
    assert "--reorder" not in argv


@pytest.mark.parametrize(("opts", "words"), [
    (["--link-reorder", "0.2"], "--realtime"),  # nothing to reorder in lockstep
    (["--link-loss", "1.5"], "loss"),
    (["--link-delay-ms", "-1"], "delay_s"),
    (["--cpu", "banana"], "--cpu"),
    (["--cpu", "4096"], "--cpu 4096"),
])
def test_bad_link_and_cpu_options_are_refused_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], opts: list[str],
        words: str) -> None:
    code = main(["run", "--depth-steps", "0:20", "--out", str(tmp_path / "o"), *opts])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and words in err
    assert not (tmp_path / "o").exists()


def test_a_reordered_sample_in_the_first_second_is_dropped_and_a_restart_is_not() -> None:
    """In real time the autopilot drops a sensor sample the link made overtake (no answer, no
    reset), even one many periods old (a sim catching up after a slow start sends a burst),
    but a simulator that starts again from t = 0 still resets the run; in lockstep, where
    nothing is reordered, a step back in the first second is a restart."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from ipi_mav.autopilot.core import AutopilotConfig, AutopilotCore
    from ipi_mav.mavlink.pressure import depth_to_pressure_hpa

    def sensor(t_s: float) -> Any:
        return mavlink2.MAVLink_hil_sensor_message(
            round(t_s * 1e6), 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.45,
            depth_to_pressure_hpa(20.0), 0.0, 0.0, 10.0, 0x1FFF, 0)

    core = AutopilotCore(AutopilotConfig(lockstep=False), schedule=parse_depth_steps("0:20"))
    for t in (0.0, 0.05, 0.1, 0.2, 0.25, 0.55):
        assert len(core.handle(sensor(t))) == 1
    assert core.handle(sensor(0.15)) == []  # overtaken by 8 periods at 20 Hz: dropped
    assert core.stats.stale_sensors == 1 and core.stats.sim_resets == 0
    assert core.sim_time_us == 550_000
    for t in (1.0, 2.0, 3.0):
        core.handle(sensor(t))
    assert len(core.handle(sensor(0.0))) == 1  # back to t = 0 from 3 s: a restart
    assert core.stats.sim_resets == 1 and core.sim_time_us == 0
    lockstep = AutopilotCore(AutopilotConfig(lockstep=True), schedule=parse_depth_steps("0:20"))
    for t in (0.0, 0.05, 0.1, 0.0):
        assert len(lockstep.handle(sensor(t))) == 1
    assert lockstep.stats.sim_resets == 1
