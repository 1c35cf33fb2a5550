"""``ipi-mav tune``: JSON and table output, consistency with the library, bad input."""

from __future__ import annotations

import json

import pytest

from ipi_mav.cli import main
from ipi_mav.control.analysis import loop_margins, max_stable_k
from ipi_mav.control.ipdt import PAPER_BENCHMARK
from ipi_mav.control.tuning import tune_ipi

BASE = ["tune", "--kp", "0.0506", "--dead-time", "6", "--zeta", "0.7"]


def test_json_for_the_paper_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*BASE, "--k", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    t = tune_ipi(PAPER_BENCHMARK, zeta=0.7, k=1.0)
    m = loop_margins(PAPER_BENCHMARK, kc=t.kc, ti_s=t.ti_s)
    for key in ("kc", "ti_s", "wn_rad_s", "ts_s", "delay_margin_s", "phase_margin_deg"):
        assert key in out
    assert out["kc"] == t.kc and out["ti_s"] == t.ti_s and out["wn_rad_s"] == t.wn_rad_s
    assert out["ts_s"] == pytest.approx(6.0 / 0.0506)
    assert out["phase_margin_deg"] == m.phase_margin_deg
    assert out["delay_margin_s"] == m.delay_margin_s
    assert out["gain_crossover_rad_s"] == m.gain_crossover_rad_s
    assert out["critical_dead_time_s"] == pytest.approx(6.0 + m.delay_margin_s)
    assert out["max_stable_k"] == max_stable_k(PAPER_BENCHMARK, zeta=0.7)
    assert out["stable"] is True
    assert out["inputs"] == {
        "kp": 0.0506, "dead_time_s": 6.0, "zeta": 0.7, "k": 1.0, "wn_rad_s": None,
    }


def test_wn_form_and_zero_dead_time_json_is_strict(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["tune", "--kp", "0.7918", "--dead-time", "0", "--zeta", "0.7", "--wn", "0.03"]
    assert main([*argv, "--json"]) == 0
    text = capsys.readouterr().out
    assert "Infinity" not in text and "NaN" not in text
    out = json.loads(text)
    assert out["ts_s"] is None and out["k"] is None
    assert out["max_stable_k"] is None  # unbounded: every k form is undefined at d = 0
    assert out["kc"] == pytest.approx(2 * 0.7 * 0.03 / 0.7918)


def test_human_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*BASE, "--k", "1"]) == 0
    out = capsys.readouterr().out
    assert "delay margin" in out and "phase margin" in out and "10.0697" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["tune", "--kp", "0", "--dead-time", "6", "--zeta", "0.7", "--k", "1"],
        ["tune", "--kp", "0.05", "--dead-time", "-1", "--zeta", "0.7", "--k", "1"],
        ["tune", "--kp", "0.05", "--dead-time", "6", "--zeta", "0", "--k", "1"],
        ["tune", "--kp", "0.05", "--dead-time", "6", "--zeta", "nan", "--k", "1"],
        ["tune", "--kp", "0.05", "--dead-time", "6", "--zeta", "0.7", "--k", "-1"],
        ["tune", "--kp", "0.05", "--dead-time", "0", "--zeta", "0.7", "--k", "1"],
    ],
)
def test_bad_values_give_one_line_and_exit_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ipi-mav tune: error:")


@pytest.mark.parametrize(
    "extra", [[], ["--k", "1", "--wn", "0.03"], ["--k", "one"]]
)
def test_usage_errors_exit_2(extra: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*BASE, *extra])
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()  # one line, pointing at --help
    assert len(lines) == 1 and lines[0].startswith("ipi-mav tune: error:")
    assert "ipi-mav tune --help" in lines[0]


def test_vehicle_models_json(capsys: pytest.CaptureFixture[str]) -> None:
    """``--vehicle npsauv --model M``: the sampled loop's margins on each model (issue 16)."""
    out = {}
    for model in ("tangent", "ipdt-lag", "linear"):
        assert main(["tune", "--vehicle", "npsauv", "--speed-m-s", "0.8", "--zeta", "0.7",
                     "--wn", "0.03", "--model", model, "--json"]) == 0
        out[model] = json.loads(capsys.readouterr().out)
    for rep in out.values():
        assert {"kc", "ti_s", "phase_margin_deg", "delay_margin_s",
                "heading_delay_margin_s"} <= set(rep)
        assert rep["ti_s"] == pytest.approx(2 * 0.7 / 0.03)
        assert rep["kc"] == pytest.approx(2 * 0.7 * 0.03 / rep["kp"])
    # the tangent model is the conservative one; lag and linear agree within 2 %
    assert out["tangent"]["delay_margin_s"] < out["ipdt-lag"]["delay_margin_s"]
    assert out["ipdt-lag"]["delay_margin_s"] == pytest.approx(out["linear"]["delay_margin_s"],
                                                              rel=0.02)
    # the heading hold tolerates less link delay than the depth loop
    assert 0 < out["linear"]["heading_delay_margin_s"] < out["linear"]["delay_margin_s"]
    assert out["ipdt-lag"]["lag_s"] > 0 and out["tangent"]["lag_s"] is None


@pytest.mark.parametrize("argv", [
    ["tune", "--vehicle", "npsauv", "--kp", "0.5", "--zeta", "0.7", "--wn", "0.03"],
    ["tune", "--zeta", "0.7", "--wn", "0.03"],
    ["tune", "--vehicle", "npsauv", "--speed-m-s", "-1", "--zeta", "0.7", "--wn", "0.03"],
])
def test_vehicle_bad_input_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ipi-mav tune: error:")
