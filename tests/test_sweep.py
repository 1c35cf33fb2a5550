"""Sweep machinery: grid parsing/validation, stable keys, execution, resume, failure rows,
atomic results, the stability boundary, the CLI; plus one real lockstep point through the
link emulator (integration).

The injected executor (:func:`stepping_executor`) flies the I + PI against the
simulator package's own stepping IPDT plant (``sim.vehicles.ipdt.IpdtPlant``: exact ZOH
delay line, stepped at 0.05 s, the controller every 2nd step), an
implementation independent of the loop simulator the predictions use, so the
measured-vs-predicted agreement it shows is a real check of both and of the
pipeline that compares them.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.autopilot.core import DepthLoopConfig
from ipi_mav.cli import main
from ipi_mav.control.ipi import IpiController
from ipi_mav.control.metrics import step_metrics
from ipi_mav.errors import ConfigError, SimulationError
from ipi_mav.experiments.sweep import (
    AXES,
    CSV_COLUMNS,
    Measurement,
    SweepPoint,
    SweepResult,
    evaluate_point,
    link_argv,
    load_grid_toml,
    parse_set,
    run_sweep,
    stability_boundary,
)

PHYSICS_DT_S = 0.05  # the plant steps twice per 10 Hz control period


def stepping_executor(point: SweepPoint, work: Path) -> Measurement:
    """Fly the point against ``sim.vehicles.ipdt.IpdtPlant`` with the total dead time, behind
    the simulator's first-order actuator lag (0.1 s; its step mean exact, as sim.core)."""
    from sim.vehicles.ipdt import IpdtPlant

    p = point.resolved()
    assert p.step_m is not None and p.duration_s is not None
    assert p.model_kp is not None and p.model_dead_time_s is not None
    loop = DepthLoopConfig(kp_m_s_per_rad=p.model_kp, dead_time_s=p.model_dead_time_s,
                           zeta=p.zeta, wn_rad_s=p.wn_rad_s, k=p.k, rate_hz=p.rate_hz)
    ctrl = IpiController(loop.ipi_config())
    plant = IpdtPlant(kp=p.model_kp, dead_time_s=p.model_dead_time_s + p.link_delay_applied_s(),
                      dt_s=PHYSICS_DT_S, initial_output=p.initial_depth_m)
    per = round(1.0 / (p.rate_hz * PHYSICS_DT_S))
    n = round(p.duration_s / PHYSICS_DT_S)
    ts, ys, rs = [], [], []
    u = act = 0.0
    lag = math.exp(-PHYSICS_DT_S / 0.1)
    mean_of = 0.1 / PHYSICS_DT_S * (1.0 - lag)  # mean of (act - u) over a step / (act0 - u)
    ctrl.reset(output=0.0, measurement=p.initial_depth_m)
    y = p.initial_depth_m
    for i in range(n + 1):
        t = i * PHYSICS_DT_S
        r = p.initial_depth_m + (p.step_m if t >= p.step_time_s - 1e-9 else 0.0)
        if i % per == 0:
            u = float(ctrl.step(y, r, per * PHYSICS_DT_S).u)
            ts.append(t)
            ys.append(y)
            rs.append(r)
        mean = u + (act - u) * mean_of
        act = u + (act - u) * lag
        y = plant.step(mean)
    t_arr, y_arr, r_arr = np.array(ts), np.array(ys), np.array(rs)
    sel = t_arr >= p.step_time_s
    m = step_metrics(t_arr[sel], y_arr[sel], setpoint=p.initial_depth_m + p.step_m,
                     step_time_s=p.step_time_s, initial_value=p.initial_depth_m)
    return Measurement(metrics={"rise_s": m.rise_time_s, "settling_s": m.settling_time_s,
                                "overshoot_pct": m.overshoot_pct, "iae": m.iae},
                       time_s=t_arr, depth_m=y_arr, setpoint_m=r_arr, run_dir=str(work))


def failing_executor(point: SweepPoint, work: Path) -> Measurement:
    """Fails the 9 s point, flies the others."""
    if point.link_delay_s == 9.0:
        raise SimulationError("autopilot (pid 1) exited with code 3: injected failure")
    return stepping_executor(point, work)


def counting_executor(point: SweepPoint, work: Path) -> Measurement:
    """Checks that results.json was saved after every earlier point, then flies the point."""
    out = work.parent.parent
    done = json.loads((out / "results.json").read_text())["rows"]
    calls = out / "calls.txt"
    prev = calls.read_text().splitlines() if calls.exists() else []
    # every point before this one has its row on disk already (atomic save after each)
    assert len([r for r in done if r["key"] in prev]) == len(prev)
    calls.write_text("\n".join([*prev, point.key()]) + "\n")
    return stepping_executor(point, work)


SHORT = ["vehicle=ipdt", "duration_s=450", "sim_rate_hz=10"]


# ----------------------------------------------------------------------------- grid


def test_unknown_axis_names_it_and_the_valid_ones() -> None:
    with pytest.raises(ConfigError) as e:
        parse_set(["link_delay=1,2"])
    msg = str(e.value)
    assert "link_delay" in msg and "link_delay_s" in msg and "vehicle" in msg
    with pytest.raises(ConfigError, match="axis vehicle: bad value 'auv'; valid: one of npsauv"):
        parse_set(["vehicle=auv"])
    with pytest.raises(ConfigError, match=r"axis link_loss: bad value 1.0; valid: a number in "
                                          r"\[0, 1\)"):
        parse_set(["link_loss=1"])
    with pytest.raises(ConfigError, match="axis seed"):
        parse_set(["seed=1.5"])
    with pytest.raises(ConfigError, match="expected AXIS=v1,v2"):
        parse_set(["vehicle"])


def test_parse_set_toml_and_merge(tmp_path: Path) -> None:
    g = parse_set(["vehicle=ipdt", "link_delay_s=0,2,4,8", "zeta=0.7,1"])
    assert g.as_dict() == {"vehicle": ["ipdt"], "link_delay_s": [0.0, 2.0, 4.0, 8.0],
                           "zeta": [0.7, 1.0]}
    pts = g.points()
    assert len(pts) == 8 and pts[0].link_delay_s == 0.0 and pts[0].zeta == 0.7
    toml = tmp_path / "grid.toml"
    toml.write_text('[grid]\nvehicle = "ipdt"\nlink_delay_s = [0, 2, 4, 8]\nzeta = [0.7, 1]\n')
    t = load_grid_toml(toml)
    assert [p.key() for p in t.points()] == [p.key() for p in pts]  # TOML ints == CLI floats
    merged = t.merged(parse_set(["link_delay_s=1"]))
    assert merged.as_dict()["link_delay_s"] == [1.0] and len(merged.points()) == 2
    toml.write_text("[grid]\nlink_delay_s = [1, 'x']\n")
    with pytest.raises(ConfigError, match="axis link_delay_s: bad value 'x'"):
        load_grid_toml(toml)
    toml.write_text("[grid\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_grid_toml(toml)


def test_resolution_normalises_and_dedupes() -> None:
    # speedup means nothing in lockstep, speed nothing for the ipdt vehicle: one point each
    g = parse_set(["vehicle=ipdt", "mode=lockstep,realtime", "speedup=5,10", "speed_m_s=0.5,1"])
    pts = g.points()
    assert [(p.mode, p.speedup) for p in pts] == [("lockstep", None), ("realtime", 5.0),
                                                  ("realtime", 10.0)]
    npsauv = SweepPoint(vehicle="npsauv").resolved()
    assert npsauv.wn_rad_s == 0.03 and npsauv.k is None and npsauv.speed_m_s == 0.8
    assert npsauv.model_kp == pytest.approx(0.5888) and npsauv.step_m == 2.0
    ipdt = SweepPoint(vehicle="ipdt").resolved()
    assert (ipdt.k, ipdt.model_kp, ipdt.model_dead_time_s) == (1.0, 0.0506, 6.0)
    with pytest.raises(ConfigError, match="exclusive"):
        SweepPoint(k=1.0, wn_rad_s=0.03).resolved()
    with pytest.raises(ConfigError, match="axis rate_hz"):
        SweepPoint(rate_hz=3.0).resolved()
    with pytest.raises(ConfigError, match="axis sim_rate_hz"):
        SweepPoint(sim_rate_hz=30.0).resolved()
    with pytest.raises(ConfigError, match="axis step_time_s"):
        SweepPoint(step_time_s=1000.0, duration_s=900.0).resolved()


def test_keys_are_stable_and_distinguish_points() -> None:
    a = SweepPoint(vehicle="ipdt", link_delay_s=8.0)
    assert a.key() == SweepPoint(vehicle="ipdt", link_delay_s=8).key()
    assert a.key() == a.resolved().key() == SweepPoint(vehicle="ipdt", link_delay_s=8.0,
                                                       k=1.0).key()  # the default, explicit
    assert a.key() != SweepPoint(vehicle="ipdt", link_delay_s=8.5).key()
    assert a.key() != SweepPoint(vehicle="ipdt", link_delay_s=8.0, seed=1).key()
    # a regression constant: the key must not change between versions or runs
    assert SweepPoint().key() == "33e67e3ab3d4658c"


def test_lockstep_delay_is_whole_exchange_periods() -> None:
    p = SweepPoint(link_delay_s=9.54, sim_rate_hz=10.0)
    assert p.link_delay_applied_s() == pytest.approx(9.5)
    assert SweepPoint(link_delay_s=9.54).link_delay_applied_s() == pytest.approx(9.54)
    argv = link_argv(p.resolved(), forward_port=5, ready_path=Path("r"), stats_path=Path("s"))
    assert argv[argv.index("--delay-ms") + 1] == repr(0.5 * 9.54 * 1e3)
    assert argv[argv.index("--step-s") + 1] == repr(0.1)
    rt = SweepPoint(link_delay_s=10.0, mode="realtime", speedup=20.0, link_jitter_s=2.0)
    argv = link_argv(rt.resolved(), forward_port=5, ready_path=Path("r"), stats_path=Path("s"))
    assert float(argv[argv.index("--delay-ms") + 1]) == pytest.approx(250.0)  # 10/2/20 s
    assert float(argv[argv.index("--jitter-ms") + 1]) == pytest.approx(2000 / 20 / math.sqrt(2))
    assert "--step-s" not in argv


# ----------------------------------------------------------------------------- execution


def _rows_by_delay(res: SweepResult) -> dict[float, dict[str, object]]:
    return {float(r["link_delay_s"]): r for r in res.rows.values()}


def test_sweep_finds_the_predicted_boundary_and_agrees_with_theory(tmp_path: Path) -> None:
    grid = parse_set([*SHORT, "link_delay_s=0,8,9.5,10.5,12"])
    res = run_sweep(grid, tmp_path, executor=stepping_executor, workers=1)
    assert res.ran == 5 and not res.failed()
    rows = _rows_by_delay(res)
    for d, r in rows.items():
        assert r["dead_time_s"] == pytest.approx(6.0 + d)
        # the sampled loop (hold at 10 Hz, the simulator's 0.1 s actuator lag, the delay
        # exact): 0.1 s below the continuous closed form 16.0697 - 6 - 0.05 s = 10.02 s
        assert r["critical_link_delay_s"] == pytest.approx(9.9166, abs=1e-3)
        assert r["pred_unstable_loop"] == ("depth" if d > 9.9166 else "none")
        assert r["unstable_loop"] == ("depth" if d > 10.0 else "none")
        # measured stability (envelope rule) agrees with the margin theory away from it
        assert r["stable"] is (d < 10.0) and r["pred_stable"] is (d < 10.0)
    for d in (0.0, 8.0):  # stable: independent plant == loop simulator (same sampled loop)
        r = rows[d]
        assert r["overshoot_pct"] == pytest.approx(r["pred_overshoot_pct"], abs=0.2)
        assert r["iae"] == pytest.approx(r["pred_iae"], rel=0.01)
        assert r["settling_s"] == pytest.approx(r["pred_settling_s"], abs=0.5)
    (b,) = stability_boundary(res.rows.values())
    assert (b["stable_below"], b["unstable_from"]) == (9.5, 10.5)
    assert b["estimate"] == pytest.approx(b["predicted"], rel=0.10)
    # the files: a CSV row per point with the documented columns, JSON metadata
    with open(tmp_path / "results.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 5 and tuple(table[0]) == CSV_COLUMNS
    for col in ("link_delay_s", "dead_time_s", "stable", "overshoot_pct", "settling_s", "iae",
                "pred_overshoot_pct", "pred_settling_s", "pred_iae", "pred_stable",
                "delay_margin_s"):
        assert col in CSV_COLUMNS
    meta = json.loads((tmp_path / "results.json").read_text())
    assert set(meta["versions"]) >= {"ipi-mav", "pymavlink", "numpy", "python"}
    assert meta["grid"]["link_delay_s"] == [0.0, 8.0, 9.5, 10.5, 12.0]
    assert meta["seeds"] == [0]


def test_failed_point_is_recorded_and_rerun_resumes(tmp_path: Path) -> None:
    grid = parse_set([*SHORT, "duration_s=200", "link_delay_s=0,9,11"])
    first = run_sweep(grid, tmp_path, executor=failing_executor, workers=1)
    assert first.ran == 3
    (bad,) = first.failed()
    assert bad["link_delay_s"] == 9.0 and "injected failure" in bad["error"]
    assert bad["status"] == "failed" and bad["pred_stable"] is True  # theory still given
    with open(tmp_path / "results.csv", newline="") as fh:
        assert [r["status"] for r in csv.DictReader(fh)].count("failed") == 1
    second = run_sweep(grid, tmp_path, executor=counting_executor, workers=1)
    assert (second.ran, second.skipped) == (1, 2) and not second.failed()
    assert (tmp_path / "calls.txt").read_text().split() == [bad["key"]]
    third = run_sweep(parse_set([*SHORT, "duration_s=200", "link_delay_s=0,9,11,12"]), tmp_path,
                      executor=counting_executor, workers=1)
    assert (third.ran, third.skipped) == (1, 3) and len(third.rows) == 4


def test_results_saved_after_every_point(tmp_path: Path) -> None:
    grid = parse_set([*SHORT, "duration_s=150", "link_delay_s=0,1,2"])
    run_sweep(grid, tmp_path, executor=counting_executor, workers=1)
    assert len((tmp_path / "calls.txt").read_text().split()) == 3
    assert not list(tmp_path.glob(".results.*"))  # no temp file left behind


def test_local_process_pool(tmp_path: Path) -> None:
    grid = parse_set([*SHORT, "duration_s=150", "link_delay_s=0,3"])
    res = run_sweep(grid, tmp_path, executor=stepping_executor, workers=2)
    assert res.ran == 2 and not res.failed()
    serial = evaluate_point(grid.points()[1], tmp_path / "serial", stepping_executor)
    assert res.rows[serial["key"]]["iae"] == serial["iae"]  # same numbers in a worker process


def test_executor_bug_is_a_failed_row(tmp_path: Path) -> None:
    def broken(point: SweepPoint, work: Path) -> Measurement:
        raise KeyError("oops")

    row = evaluate_point(SweepPoint(duration_s=100.0), tmp_path, broken)
    assert row["status"] == "failed" and "KeyError" in row["error"]


def test_boundary_reports_no_transition() -> None:
    rows = [{"status": "ok", "stable": True, "link_delay_s": d, "mode": "lockstep",
             "sim_rate_hz": 100.0, "critical_link_delay_s": 10.0, "envelope_ratio": 0.5}
            for d in (1.0, 2.0)]
    (b,) = stability_boundary(rows)
    assert b["estimate"] is None and b["all_stable"] and b["resolution"] == 0.01


# ----------------------------------------------------------------------------- CLI


def test_cli_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    assert main(["sweep", "--set", "delay=1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown axis 'delay'" in err[0] and "link_delay_s" in err[0]
    assert main(["sweep", "--set", "zeta=-1", "--out", str(tmp_path / "o")]) == 2
    assert "axis zeta: bad value -1.0" in capsys.readouterr().err
    assert main(["sweep", "--set", "k=1", "--set", "wn_rad_s=0.1", "--out",
                 str(tmp_path / "o")]) == 2
    assert "exclusive" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written on bad input
    assert main(["sweep"]) == 2
    assert main(["sweep", "--list-axes"]) == 0
    assert set(AXES) <= set(capsys.readouterr().out.split())


def test_cli_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    grid = parse_set([*SHORT, "duration_s=250", "link_delay_s=0,9.5,10.5"])
    run_sweep(grid, tmp_path, executor=stepping_executor, workers=1)
    assert main(["sweep", "--plot", str(tmp_path)]) == 0
    png = tmp_path / "sweep.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert main(["sweep", "--plot", str(tmp_path / "nothing")]) == 2
    assert "no sweep results" in capsys.readouterr().err


# ----------------------------------------------------------------------------- real


@pytest.mark.integration
def test_real_lockstep_point_through_the_link(tmp_path: Path) -> None:
    """One ``ipi-mav run`` of the ipdt vehicle with the lockstep link emulator holding 4 s."""
    point = SweepPoint(vehicle="ipdt", link_delay_s=4.0, duration_s=100.0, step_time_s=5.0,
                       sim_rate_hz=10.0)
    row = evaluate_point(point, tmp_path)
    assert row["status"] == "ok", row["error"]
    assert row["link_delay_applied_s"] == pytest.approx(4.0)  # 40 exchange periods
    assert row["dead_time_s"] == pytest.approx(10.0)
    stats = json.loads((Path(row["run_dir"]) / "link.json").read_text())
    assert stats["lockstep"]["k_steps"] == 40
    # the SITL (noisy pressure depth in the loop, ground truth measured) against the theory
    assert row["overshoot_pct"] == pytest.approx(row["pred_overshoot_pct"], abs=2.0)
    assert row["iae"] == pytest.approx(row["pred_iae"], rel=0.05)
    assert row["rise_s"] == pytest.approx(row["pred_rise_s"], abs=1.0)


def test_compare_at_dead_time_interpolates_the_reference() -> None:
    from ipi_mav.experiments.sweep import compare_at_dead_time

    ref = [{"status": "ok", "dead_time_s": d, "iae": 10.0 + d, "overshoot_pct": None}
           for d in (6.0, 8.0, 10.0)]
    rows = [{"status": "ok", "key": "a", "dead_time_s": 7.5, "iae": 18.0, "overshoot_pct": 1.0},
            {"status": "ok", "key": "b", "dead_time_s": 11.0, "iae": 1.0},
            {"status": "failed", "key": "c", "dead_time_s": 7.0}]
    a, b = compare_at_dead_time(ref, rows, metrics=("iae", "overshoot_pct"))
    assert a["ref_iae"] == pytest.approx(17.5) and a["diff_iae"] == pytest.approx(0.5)
    assert a["ref_overshoot_pct"] is None and a["diff_overshoot_pct"] is None
    assert b["ref_iae"] is None  # no extrapolation


def _late_sim_executor(point: SweepPoint, work: Path) -> Measurement:
    """A real-time run whose sim reported 7.4 s of transport dead time for a 9.5 s link."""
    m = stepping_executor(SweepPoint(vehicle="ipdt", link_delay_s=7.4, duration_s=450.0,
                                     sim_rate_hz=10.0), work)
    return Measurement(metrics={**m.metrics, "transport_delay_s": 7.4}, time_s=m.time_s,
                       depth_m=m.depth_m, setpoint_m=m.setpoint_m, run_dir=str(work))


def test_realtime_dead_time_is_the_measured_transport(tmp_path: Path) -> None:
    p = SweepPoint(vehicle="ipdt", mode="realtime", speedup=10.0, link_delay_s=9.5,
                   duration_s=450.0, sim_rate_hz=10.0)
    row = evaluate_point(p, tmp_path, _late_sim_executor)
    assert row["transport_delay_s"] == 7.4 and row["link_delay_applied_s"] is None
    assert row["dead_time_s"] == pytest.approx(13.4)  # not 6 + 9.5: what the sim lived with
    assert row["iae"] == pytest.approx(row["pred_iae"], rel=0.01)  # prediction at 13.4 s
