"""The bench's result as text: issue 8's targets, the table, the Markdown, the JSON."""

from __future__ import annotations

import json
import math
from typing import Any

from ipi_mav.experiments.bench.ratios import issue19_rows, issue19_targets
from ipi_mav.fileio import json_clean

__all__ = ["format_markdown", "format_table", "targets", "to_json"]

#: The lockstep trials flown again on the other model step than the trial's default
#: (``lockstep_numba_*`` or ``lockstep_python_*``, ipi_mav.experiments.bench.lockstep).
_OTHER_BACKENDS = ("numba", "python")


def targets(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Issue 8's targets against the figures of this run."""
    link99 = max(v["p99"] for v in res["link_delay_error_us"].values())
    rows = {
        "lockstep_rtf >= 100": (res["lockstep_rtf"]["median"], 100.0, True),
        "lockstep cycle <= 3.5 raw RTT": (res["lockstep_cycle_over_raw"]["median"], 3.5, False),
        **({"lockstep_rtf >= 100, both processes pinned to one CPU": (
            res["lockstep_pinned_rtf"]["median"], 100.0, True)}
           if "lockstep_pinned_rtf" in res else {}),
        **({"lockstep_rtf >= 100, sim on the numba model": (
            res["lockstep_numba_rtf"]["median"], 100.0, True),
            "lockstep cycle <= 3.5 raw RTT, sim on the numba model": (
            res["lockstep_numba_cycle_over_raw"]["median"], 3.5, False)}
           if "lockstep_numba_rtf" in res else {}),
        "inprocess_rtf >= 1000": (res["inprocess_rtf"]["median"], 1000.0, True),
        "realtime period error p99 < 500 us": (res["realtime_period_error_us"]["p99"], 500.0,
                                               False),
        "link delay error p99 < 500 us (worst of 1/10/100 ms)": (link99, 500.0, False),
        "2 workers >= 1.8x sweep throughput": (res["sweep_per_min"]["speedup_2_over_1"], 1.8,
                                               True),
        **({"2 workers >= 1.8x, every point as programs": (
            res["sweep_programs_per_min"]["speedup_2_over_1"], 1.8, True)}
           if "sweep_programs_per_min" in res else {}),
        # the programs' processes on the Python model (sim, autopilot, the real-time sim,
        # the raw-floor echo); the bench process itself (in-process loops, with numba when
        # installed) and the sim on the numba step (the default of a lockstep flight of
        # 60 s or more) are reported beside them
        "max RSS per process < 150 MB (sim on the Python model, autopilot, echo)": (
            max(v for k, v in res["rss_mb"].items()
                if k not in ("children_max", "bench", "sim_numba")), 150.0, False),
        **({"RSS < 150 MB, sim on the numba model": (res["rss_mb"]["sim_numba"], 150.0, False)}
           if "sim_numba" in res["rss_mb"] else {}),
        # issue 19: "a sim process under 200 MB either way"
        "every program's process < 200 MB (either model step)": (
            max(v for k, v in res["rss_mb"].items() if k not in ("children_max", "bench")),
            200.0, False),
    }
    if "ratios" in res:
        rows.update(issue19_targets(res))
    out: dict[str, dict[str, Any]] = {}
    for name, (value, bound, at_least) in rows.items():
        met = bool(value >= bound) if at_least else bool(value < bound or value <= bound)
        out[name] = {"value": value, "target": bound, "met": met,
                     "ratio_to_target": value / bound}
    return out


# ----------------------------------------------------------------------------- the table


def format_table(res: dict[str, Any]) -> str:
    """The human-readable table of a :func:`~ipi_mav.experiments.bench.run_bench` result."""
    m = res["machine"]
    lines = [
        f"ipi-mav bench  {m['date_utc']}  {m['nproc']} cpus ({m['cpu_model']}), "
        f"Python {m['python']}, pymavlink {m['pymavlink']}",
        f"load average at start {res['load_avg_start'][0]:.2f}, at end "
        f"{res['load_avg_end'][0]:.2f}; wall {res['wall_time_s']:.1f} s"
        + ("  (quick)" if res["config"]["quick"] else ""),
        "",
        f"{'figure':<52} {'median':>10} {'p10':>10} {'p90':>10}",
        *_table_lockstep(res),
        *_table_inprocess_and_micro(res),
        "",
        f"{'distribution':<52} {'p50':>10} {'p99':>10} {'max':>10}",
        *_table_distributions(res),
        "",
        *[f"{a:<72} {b}" for a, b in issue19_rows(res)],
        *_table_sweep_rss_targets(res),
    ]
    return "\n".join(lines)


def _row(label: str, d: dict[str, Any], fmt: str = "10.1f") -> str:
    return f"{label:<52} {d['median']:{fmt}} {d['p10']:{fmt}} {d['p90']:{fmt}}"


def _drow(label: str, d: dict[str, Any]) -> str:
    return f"{label:<52} {d['p50']:10.1f} {d['p99']:10.1f} {d.get('max', math.nan):10.1f}"


def _table_lockstep(res: dict[str, Any]) -> list[str]:
    lines = [
        _row("raw UDP round trip, 2 processes [us]", res["raw_rtt_us"]),
        _row("lockstep over UDP, 100 Hz: sim s per wall s", res["lockstep_rtf"]),
        _row("lockstep cycle, mean [us]", res["lockstep_cycle_us"]),
        _row("lockstep cycle, median interval at the autopilot [us]",
             res["lockstep_cycle_median_interval_us"]),
        _row("lockstep cycle / raw round trip", res["lockstep_cycle_over_raw"], "10.2f"),
        _row("lockstep sensor->actuator round trip (sim) [us]", res["lockstep_sim_rtt_us"]),
        _row("lockstep CPU per cycle, both processes [us]", res["lockstep_cpu_per_cycle_us"]),
        _row("lockstep CPU per cycle in flight (shells' own) [us]",
             res["lockstep_cpu_in_flight_per_cycle_us"]),
        _row("lockstep CPU per cycle in flight: sim [us]", res["lockstep_sim_cpu_per_cycle_us"]),
        _row("lockstep CPU per cycle in flight: autopilot [us]",
             res["lockstep_ap_cpu_per_cycle_us"]),
    ]
    if "lockstep_nospin_rtf" in res:
        lines += [
            _row("lockstep, receive spin off: sim s per wall s", res["lockstep_nospin_rtf"]),
            _row("lockstep, spin off: sim CPU per cycle [us]",
                 res["lockstep_nospin_sim_cpu_per_cycle_us"]),
            _row("lockstep, spin off: autopilot CPU per cycle [us]",
                 res["lockstep_nospin_ap_cpu_per_cycle_us"]),
        ]
    for b in _OTHER_BACKENDS:
        if f"lockstep_{b}_rtf" not in res:
            continue
        lines += [
            _row(f"lockstep, sim on {b}: sim s per wall s", res[f"lockstep_{b}_rtf"]),
            _row(f"lockstep, sim on {b}: cycle / raw round trip",
                 res[f"lockstep_{b}_cycle_over_raw"], "10.2f"),
            _row(f"lockstep, sim on {b}: sim CPU per cycle [us]",
                 res[f"lockstep_{b}_sim_cpu_per_cycle_us"]),
            _row(f"lockstep, sim on {b}: autopilot CPU per cycle [us]",
                 res[f"lockstep_{b}_ap_cpu_per_cycle_us"]),
        ]
    if "lockstep_pinned_rtf" in res:
        lines += [
            _row("lockstep, both pinned to one CPU: sim s per wall s",
                 res["lockstep_pinned_rtf"]),
            _row("lockstep pinned: cycle / raw round trip",
                 res["lockstep_pinned_cycle_over_raw"], "10.2f"),
            _row("lockstep pinned: CPU per cycle [us]", res["lockstep_pinned_cpu_per_cycle_us"]),
        ]
    return lines


def _table_inprocess_and_micro(res: dict[str, Any]) -> list[str]:
    lines = [
        _row("in-process, codec bytes: sim s per wall s", res["inprocess_rtf"], "10.0f"),
        _row("in-process, message objects: sim s per wall s", res["inprocess_direct_rtf"],
             "10.0f"),
        _row("in-process, codec bytes: sim s per CPU s", res["inprocess_cpu_rtf"], "10.0f"),
        _row("in-process, message objects: sim s per CPU s", res["inprocess_direct_cpu_rtf"],
             "10.0f"),
    ]
    for key, label in (("inprocess_python_rtf", "in-process, Python model, bytes"),
                       ("inprocess_python_direct_rtf", "in-process, Python model, objects"),
                       ("inprocess_numba_rtf", "in-process, numba model, bytes"),
                       ("inprocess_numba_direct_rtf", "in-process, numba model, objects")):
        if key in res:
            lines.append(_row(f"{label}: sim s per wall s", res[key], "10.0f"))
    lines.append(_row("model RK4 step, fast scalar Python [us]", res["model_step_us"]))
    if "model_step_numba_us" in res:
        lines.append(_row("model RK4 step, numba [us]", res["model_step_numba_us"]))
    lines.append(_row("model RK4 step, numpy reference [us]", res["model_step_reference_us"]))
    for name, d in res["codec_us"].items():
        lines.append(_row(f"codec {name.replace('_', ' ')} [us]", d))
    return lines


def _table_distributions(res: dict[str, Any]) -> list[str]:
    ap = res["autopilot_latency_us"]
    lines = [
        _drow("raw round trip, all samples [us]", res["raw_rtt_us"]["samples"]),
        f"{'autopilot latency, process (sensor in->act out) [us]':<52} "
        f"{ap['p50']:10.1f} {ap['p99']:10.1f} {'-':>10}",
        _drow("autopilot latency, in-process [us]", res["autopilot_latency_inprocess_us"]),
        _drow("real time 100 Hz: period error [us]", res["realtime_period_error_us"]),
        _drow("real time 100 Hz: lateness vs schedule [us]", res["realtime_lateness_us"]),
        _drow("real time, sim spin window 5 ms: period error [us]",
              res["realtime_period_error_spin5ms_us"]),
    ]
    for d_name, d in res["link_delay_error_us"].items():
        lines.append(_drow(f"link emulator delay error, D = {d_name} [us]", d))
    return lines


def _table_sweep_rss_targets(res: dict[str, Any]) -> list[str]:
    sw = res["sweep_per_min"]
    lines = ["",
             f"sweep: {sw['workers_1']:.1f} experiments/min with 1 worker, "
             f"{sw['workers_2']:.1f} with 2 ({sw['speedup_2_over_1']:.2f}x); "
             f"{sw['points']} points of {sw['sim_s_per_point']:g} s sim, lockstep points "
             "in-process (the default executor)",
             *([f"sweep as programs: {sp_['workers_1']:.1f} experiments/min with 1 worker, "
                f"{sp_['workers_2']:.1f} with 2 ({sp_['speedup_2_over_1']:.2f}x); "
                f"{sp_['points']} points"] if (sp_ := res.get("sweep_programs_per_min"))
               else []),
             "peak RSS [MB]: " + ", ".join(f"{k} {v:.0f}" for k, v in res["rss_mb"].items()),
             "", "targets:"]
    for name, t in res["targets"].items():
        lines.append(f"  [{'met' if t['met'] else 'MISSED'}] {name}: {t['value']:.3g} "
                     f"({t['ratio_to_target']:.2f} x target)")
    return lines


# ----------------------------------------------------------------------------- Markdown


def format_markdown(res: dict[str, Any]) -> str:
    """The figures as a Markdown table (for the README), with the machine and the load."""
    m = res["machine"]
    la0, la1 = res["load_avg_start"], res["load_avg_end"]
    rows = [*_md_lockstep(res), *_md_inprocess_and_micro(res), *_md_latency_link_sweep(res),
            *issue19_rows(res)]
    out = [
        f"Measured {m['date_utc']} on {m['nproc']} vCPU ({m['cpu_model']}), Python "
        f"{m['python']}, pymavlink {m['pymavlink']}; load average {la0[0]:.2f} at the start, "
        f"{la1[0]:.2f} at the end (other jobs were running); "
        f"{res['config']['trials']} trials, median (p10–p90 over trials); one run of "
        f"{res['wall_time_s']:.0f} s.",
        "",
        "| figure | value |",
        "|---|---|",
        *[f"| {a} | {b} |" for a, b in rows],
        "",
        "| target | measured | met |",
        "|---|---|---|",
        *[f"| {name} | {t['value']:.3g} | {'yes' if t['met'] else 'no'} |"
          for name, t in res["targets"].items()],
    ]
    return "\n".join(out) + "\n"


def _sp(d: dict[str, Any], f: str = ".1f") -> str:
    return f"{d['median']:{f}} ({d['p10']:{f}}–{d['p90']:{f}})"


def _ds(d: dict[str, Any]) -> str:
    return f"{d['p50']:.1f} / {d['p99']:.1f}"


def _md_lockstep(res: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("raw UDP round trip, 2 Python processes (select + recvfrom) [µs]",
         _sp(res["raw_rtt_us"])),
        ("lockstep over UDP, NPS AUV II, 100 Hz: sim s per wall s", _sp(res["lockstep_rtf"])),
        ("lockstep cycle, mean = 1 / (100 Hz × RTF) [µs]", _sp(res["lockstep_cycle_us"])),
        ("lockstep cycle, median sensor interval at the autopilot [µs]",
         _sp(res["lockstep_cycle_median_interval_us"])),
        ("lockstep cycle / raw round trip (same run)",
         _sp(res["lockstep_cycle_over_raw"], ".2f")),
        ("lockstep CPU per cycle, sim + autopilot [µs]", _sp(res["lockstep_cpu_per_cycle_us"])),
        ("lockstep CPU per cycle in flight, each shell's own count [µs]",
         _sp(res["lockstep_cpu_in_flight_per_cycle_us"])),
        ("lockstep CPU per cycle in flight: sim / autopilot [µs]",
         f"{res['lockstep_sim_cpu_per_cycle_us']['median']:.0f} / "
         f"{res['lockstep_ap_cpu_per_cycle_us']['median']:.0f}"),
    ]
    if "lockstep_nospin_rtf" in res:
        rows += [
            ("lockstep, both programs' receive spin off (`--spin-max-us 0`): sim s per wall s",
             _sp(res["lockstep_nospin_rtf"])),
            ("lockstep, spin off: CPU per cycle in flight, sim / autopilot [µs]",
             f"{res['lockstep_nospin_sim_cpu_per_cycle_us']['median']:.0f} / "
             f"{res['lockstep_nospin_ap_cpu_per_cycle_us']['median']:.0f}"),
        ]
    for b in _OTHER_BACKENDS:
        if f"lockstep_{b}_rtf" not in res:
            continue
        rows += [
            (f"lockstep, sim on the {b} step (`--model-backend {b}`): sim s per wall s",
             _sp(res[f"lockstep_{b}_rtf"])),
            (f"lockstep, sim on {b}: cycle / raw round trip",
             _sp(res[f"lockstep_{b}_cycle_over_raw"], ".2f")),
            (f"lockstep, sim on {b}: CPU per cycle in flight, sim / autopilot [µs]",
             f"{res[f'lockstep_{b}_sim_cpu_per_cycle_us']['median']:.0f} / "
             f"{res[f'lockstep_{b}_ap_cpu_per_cycle_us']['median']:.0f}"),
        ]
    if "lockstep_pinned_rtf" in res:
        rows += [
            ("lockstep, sim + autopilot pinned to one CPU: sim s per wall s",
             _sp(res["lockstep_pinned_rtf"])),
            ("lockstep pinned: cycle / raw round trip",
             _sp(res["lockstep_pinned_cycle_over_raw"], ".2f")),
            ("lockstep pinned: CPU per cycle [µs]",
             _sp(res["lockstep_pinned_cpu_per_cycle_us"])),
            ("lockstep pinned: autopilot latency p50 / p99 [µs]",
             _ds(res["autopilot_latency_pinned_us"])),
        ]
    return rows


def _md_inprocess_and_micro(res: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("in-process, MAVLink bytes, no sockets: sim s per wall s",
         _sp(res["inprocess_rtf"], ".0f")),
        ("in-process, message objects: sim s per wall s",
         _sp(res["inprocess_direct_rtf"], ".0f")),
        ("in-process, MAVLink bytes: sim s per CPU s of the process",
         _sp(res["inprocess_cpu_rtf"], ".0f")),
        ("in-process, message objects: sim s per CPU s",
         _sp(res["inprocess_direct_cpu_rtf"], ".0f")),
    ]
    for key, label in (("inprocess_python_rtf", "Python model, MAVLink bytes"),
                       ("inprocess_python_direct_rtf", "Python model, message objects"),
                       ("inprocess_numba_rtf", "numba model, MAVLink bytes"),
                       ("inprocess_numba_direct_rtf", "numba model, message objects")):
        if key in res:
            rows.append((f"in-process, {label}: sim s per wall s", _sp(res[key], ".0f")))
    rows += [
        ("model RK4 step (10 ms, in a dive), fast scalar Python [µs]",
         _sp(res["model_step_us"])),
        *([("model RK4 step (10 ms, in a dive), numba [µs]", _sp(res["model_step_numba_us"]))]
          if "model_step_numba_us" in res else []),
        ("model RK4 step (10 ms), numpy reference [µs]",
         _sp(res["model_step_reference_us"], ".0f")),
    ]
    rows += [(f"codec {k.replace('_', ' ')} [µs]", _sp(v)) for k, v in res["codec_us"].items()]
    return rows


def _md_latency_link_sweep(res: dict[str, Any]) -> list[tuple[str, str]]:
    sw = res["sweep_per_min"]
    rows = [
        ("autopilot latency, sensor in → actuator out, p50 / p99 [µs]",
         _ds(res["autopilot_latency_us"])),
        ("real time 100 Hz: period error p50 / p99 [µs] (sim's default adaptive spin window)",
         _ds(res["realtime_period_error_us"])),
        ("real time 100 Hz: period error p50 / p99 [µs], `--realtime-spin-us 5000`",
         _ds(res["realtime_period_error_spin5ms_us"])),
    ]
    rows += [(f"link emulator delay error at {k}, p50 / p99 [µs]", _ds(v))
             for k, v in res["link_delay_error_us"].items()]
    rows += [
        ("sweep: experiments per minute, 1 / 2 workers (lockstep points in-process, the "
         "default executor)",
         f"{sw['workers_1']:.1f} / {sw['workers_2']:.1f} ({sw['speedup_2_over_1']:.2f}×)"),
        *([("sweep, every point as programs (`--executor processes`): 1 / 2 workers",
            f"{sp_['workers_1']:.1f} / {sp_['workers_2']:.1f} "
            f"({sp_['speedup_2_over_1']:.2f}×)")]
          if (sp_ := res.get("sweep_programs_per_min")) else []),
        ("peak RSS per process [MB]",
         ", ".join(f"{k} {v:.0f}" for k, v in res["rss_mb"].items() if k != "children_max")),
    ]
    return rows


# ----------------------------------------------------------------------------- JSON


def to_json(res: dict[str, Any]) -> str:
    """The result as JSON text (non-finite numbers as null; :func:`ipi_mav.fileio.json_clean`)."""
    return json.dumps(json_clean(res), indent=2) + "\n"
