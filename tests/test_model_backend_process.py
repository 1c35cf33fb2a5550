"""The sim process's model backend: Python by default, numba when asked, same bytes either way.

``ipi-mav sim`` steps the NPS AUV II with the pure-Python kernel unless told
otherwise (``--model-backend`` or the ``IPI_MAV_MODEL`` environment variable,
which reaches the processes ``ipi-mav run`` starts); ``summary.json`` records
which one flew. Both backends are bit-identical (tests/test_model_backend.py),
so two lockstep runs that differ only in the backend write the same run.csv,
run.tlog and truth.csv.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ipi_mav.cli import main
from sim.vehicles.npsauv.model_backend import MODEL_BACKEND_ENV, numba_available

_RUN = ("run", "--depth-steps", "0:20,2:22", "--duration-s", "6", "--sim-rate-hz", "20",
        "--no-plot")


def _fly(out: Path) -> dict[str, object]:
    assert main([*_RUN, "--out", str(out)]) == 0
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


@pytest.mark.integration
def test_sim_process_uses_the_python_model_by_default(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MODEL_BACKEND_ENV, raising=False)
    assert _fly(tmp_path / "py")["sim_model_backend"] == "python"


@pytest.mark.integration
@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_ipi_mav_model_env_reaches_the_sim_process_and_changes_no_byte(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(MODEL_BACKEND_ENV, "python")
    assert _fly(tmp_path / "py")["sim_model_backend"] == "python"
    monkeypatch.setenv(MODEL_BACKEND_ENV, "numba")
    assert _fly(tmp_path / "nb")["sim_model_backend"] == "numba"
    for name in ("run.csv", "run.tlog", "truth.csv"):
        assert (tmp_path / "py" / name).read_bytes() == (tmp_path / "nb" / name).read_bytes(), name
