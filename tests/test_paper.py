"""``ipi-mav paper``: the Table, the zeta/k search and the figures (quick mode for speed)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from ipi_mav.cli import main
from ipi_mav.control.ipdt import PAPER_BENCHMARK
from ipi_mav.control.metrics import step_metrics
from ipi_mav.errors import ConfigError
from ipi_mav.experiments.paper import FIGURE_FILES, PAPER_TABLE, run_paper

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    out = tmp_path_factory.mktemp("paper") / "nested" / "out"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["paper", "--out", str(out), "--quick"])
    return out, code, buf.getvalue()


def test_paper_writes_every_file(quick_out: tuple[Path, int, str]) -> None:
    out, code, stdout = quick_out
    assert code == 0
    for name in ("table.csv", "table.md", "table.json", "search.csv", *FIGURE_FILES):
        data = (out / name).read_bytes()
        assert data, name
        if name.endswith(".png"):
            assert data.startswith(PNG_MAGIC), name
    assert not list(out.glob(".*.tmp")), "temporary files left behind"
    assert "Proposed I + PI" in stdout and "formula not found" in stdout


def test_table_json_has_the_paper_values_and_ours(quick_out: tuple[Path, int, str]) -> None:
    out, _, _ = quick_out
    table = json.loads((out / "table.json").read_text())
    rows = table["rows"]
    assert [r["method"] for r in rows] == [p.method for p in PAPER_TABLE]
    for row, paper in zip(rows, PAPER_TABLE, strict=True):
        for key in ("rise_s", "settling_s", "overshoot_pct"):
            assert key in row
        assert row["paper_rise_s"] == paper.rise_s
        assert row["paper_settling_s"] == paper.settling_s
        assert row["paper_overshoot_pct"] == paper.overshoot_pct
    ipi = rows[0]
    assert ipi["status"].startswith("reproduced")
    # The I + PI row is simulated, and (even with the coarse search) close to the paper's.
    assert ipi["rise_s"] == pytest.approx(18.91, rel=0.1)
    assert ipi["settling_s"] == pytest.approx(60.10, rel=0.1)
    assert ipi["overshoot_pct"] == pytest.approx(7.68, abs=1.5)
    assert ipi["diff_rise_s"] == pytest.approx(ipi["rise_s"] - 18.91)
    # Peers without a formula carry no invented numbers.
    for row in rows[1:]:
        assert row["status"] == "formula not found"
        assert row["rise_s"] is None and row["settling_s"] is None
    s = table["ipi_search"]
    assert s["quick"] is True and s["n_grid"] > 10 and s["n_refine"] > 0
    assert 0.3 < s["zeta"] < 1.5 and 0.2 < s["k"] < 4.0


def test_table_row_is_what_the_stated_tuning_gives(quick_out: tuple[Path, int, str]) -> None:
    """Re-simulate the reported zeta/k independently: the row must follow from them."""
    from ipi_mav.control.ipi import IpiConfig, IpiController
    from ipi_mav.control.loopsim import simulate_ipdt_loop
    from ipi_mav.control.tuning import tune_ipi

    out, _, _ = quick_out
    table = json.loads((out / "table.json").read_text())
    s = table["ipi_search"]
    tuning = tune_ipi(PAPER_BENCHMARK, zeta=s["zeta"], k=s["k"])
    assert tuning.kc == pytest.approx(s["kc"]) and tuning.ti_s == pytest.approx(s["ti_s"])
    res = simulate_ipdt_loop(
        PAPER_BENCHMARK,
        IpiController(IpiConfig(kc=tuning.kc, ti_s=tuning.ti_s)),
        t_end_s=300.0,
        dt_s=table["simulation"]["dt_s"],
    )
    m = step_metrics(res.time_s, res.y, setpoint=1.0)
    row = table["rows"][0]
    assert row["rise_s"] == pytest.approx(m.rise_time_s)
    assert row["settling_s"] == pytest.approx(m.settling_time_s)
    assert row["overshoot_pct"] == pytest.approx(m.overshoot_pct)


def test_csv_and_search_csv_are_readable(quick_out: tuple[Path, int, str]) -> None:
    out, _, _ = quick_out
    with (out / "table.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4
    assert rows[0]["method"] == "Proposed I + PI" and rows[0]["paper_rise_s"] == "18.9100"
    assert rows[1]["rise_s"] == "" and rows[1]["status"] == "formula not found"
    with (out / "search.csv").open() as fh:
        points = list(csv.DictReader(fh))
    assert {p["stage"] for p in points} == {"grid", "refine"}
    finite = [float(p["cost"]) for p in points if p["cost"]]
    assert min(finite) == pytest.approx(
        json.loads((out / "table.json").read_text())["ipi_search"]["cost_rms_relative_error"],
        rel=0.5,
    )
    assert all(math.isfinite(c) for c in finite)


def test_dead_time_mismatch_beyond_critical_is_reported_unstable(
    quick_out: tuple[Path, int, str],
) -> None:
    out, _, _ = quick_out
    table = json.loads((out / "table.json").read_text())
    d_crit = table["critical_dead_time_s"]
    for row in table["dead_time_mismatch"]:
        assert row["stable"] == (row["real_dead_time_s"] < d_crit)


def test_out_is_a_file_is_a_one_line_config_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "afile"
    target.write_text("x")
    with pytest.raises(ConfigError, match="not a directory"):
        run_paper(target, quick=True)
    # on the command line it is refused up front as a file-system error: exit 3 (issue 14)
    assert main(["paper", "--out", str(target), "--quick"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a directory" in err[0]
    assert target.read_text() == "x"


def test_bad_dt_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="dt_s"):
        run_paper(tmp_path, dt_s=0.0)


def test_auv_section_is_produced(quick_out: tuple[Path, int, str]) -> None:
    """The AUV section (quick: two speeds, 120 s flights): identification figure and fits,
    the paper's Kp = 0.7918 beside the identified Kp, both flown on the 6-DOF model."""
    from ipi_mav.experiments.paper.auv import AUV_FILES, PAPER_AUV_KP, QUICK_SPEEDS

    out, _, stdout = quick_out
    for name in (*AUV_FILES, "auv.json", "auv.md", "auv.csv", "auv_identification.csv"):
        data = (out / name).read_bytes()
        assert data, name
        if name.endswith(".png"):
            assert data.startswith(PNG_MAGIC), name
    auv = json.loads((out / "auv.json").read_text())
    assert auv == json.loads((out / "table.json").read_text())["auv"]
    assert auv["quick"] is True
    assert [r["speed_m_s"] for r in auv["identification"]] == list(QUICK_SPEEDS)
    at08 = next(r for r in auv["identification"] if r["speed_m_s"] == 0.8)["fits"]
    assert set(at08) == {"tangent", "ipdt-lsq", "ipdt-lag"}
    assert at08["tangent"]["kp"] == pytest.approx(0.5888, abs=1e-4)
    assert at08["ipdt-lag"]["lag_s"] > 0.0
    paper, ours = auv["cases"]
    assert paper["kp_m_s_per_rad"] == PAPER_AUV_KP
    assert ours["kp_m_s_per_rad"] == at08["tangent"]["kp"]
    for case in (paper, ours):  # eq. (10): Kc = 2 zeta wn / Kp, Ti = 2 zeta / wn
        assert case["kc_rad_per_m"] == pytest.approx(2 * 0.7 * 0.03 / case["kp_m_s_per_rad"])
        assert case["ti_s"] == pytest.approx(2 * 0.7 / 0.03)
        summary = json.loads((out / "auv_runs" / case["run_dir"] / "summary.json").read_text())
        assert summary["vehicle"] == "npsauv" and summary["duration_s"] == 120.0
        assert case["rise_s"] == summary["steps"][0]["rise_time_s"]
        assert case["overshoot_pct"] == summary["steps"][0]["overshoot_pct"]
    # the gains give the designed damping on the identified plant only for the identified Kp
    assert ours["zeta_on_plant"] == pytest.approx(0.7)
    assert paper["zeta_on_plant"] == pytest.approx(0.7 * math.sqrt(0.5888 / PAPER_AUV_KP),
                                                   rel=1e-3)
    assert paper["overshoot_pct"] > ours["overshoot_pct"]  # the less damped loop
    with (out / "auv.csv").open() as fh:
        assert [r["key"] for r in csv.DictReader(fh)] == ["paper_kp", "identified_kp"]
    assert "paper's Kp = 0.7918" in stdout and "Kp(u)" in stdout


def test_no_auv_skips_the_section(tmp_path: Path) -> None:
    report = run_paper(tmp_path, quick=True, dt_s=0.1, auv=False)
    assert report.auv is None and not (tmp_path / "auv.json").exists()
    assert "auv" not in json.loads((tmp_path / "table.json").read_text())
