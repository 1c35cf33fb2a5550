"""``--scheduler``: the same sweep on a Dask distributed cluster (a local one on loopback)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ipi_mav.errors import LinkError
from ipi_mav.experiments.sweep import parse_set, run_sweep

distributed = pytest.importorskip("distributed")

from test_sweep import SHORT, stepping_executor  # noqa: E402  (tests dir is on sys.path)


@pytest.fixture(scope="module")
def cluster() -> object:
    """Two worker processes; scheduler and workers on 127.0.0.1, random ports, no dashboard."""
    c = distributed.LocalCluster(host="127.0.0.1", n_workers=2, threads_per_worker=1,
                                 processes=True, dashboard_address=None)
    try:
        yield c
    finally:
        c.close()


def test_sweep_through_dask_equals_local(cluster: object, tmp_path: Path) -> None:
    address = cluster.scheduler_address  # type: ignore[attr-defined]
    assert address.startswith("tcp://127.0.0.1:")
    grid = parse_set([*SHORT, "duration_s=300", "link_delay_s=0,6,9.5,10.5"])
    remote = run_sweep(grid, tmp_path / "dask", executor=stepping_executor, scheduler=address)
    assert remote.ran == 4 and not remote.failed()
    local = run_sweep(grid, tmp_path / "local", executor=stepping_executor, workers=1)
    for key, row in local.rows.items():
        r = remote.rows[key]
        for col in ("iae", "overshoot_pct", "stable", "pred_iae", "dead_time_s"):
            assert r[col] == row[col], col
    assert [remote.rows[k]["stable"] for k in json.loads(
        (tmp_path / "dask" / "results.json").read_text())["points"]] == [True, True, True, False]
    meta = json.loads((tmp_path / "dask" / "results.json").read_text())
    assert meta["scheduler"] == address
    # resumable through the cluster too
    again = run_sweep(grid, tmp_path / "dask", executor=stepping_executor, scheduler=address)
    assert (again.ran, again.skipped) == (0, 4)


def test_unreachable_scheduler_fails_cleanly(tmp_path: Path) -> None:
    from ipi_mav.mavlink.transport import free_udp_port

    port = free_udp_port()  # nothing listens on TCP there (a fresh ephemeral port)
    with pytest.raises(LinkError, match="cannot connect"):
        run_sweep(parse_set(["vehicle=ipdt"]), tmp_path / "o", executor=stepping_executor,
                  scheduler=f"tcp://127.0.0.1:{port}", connect_timeout_s=2.0)
    assert not (tmp_path / "o").exists()  # nothing written


@pytest.mark.integration
def test_real_point_runs_on_a_dask_worker(cluster: object, tmp_path: Path) -> None:
    """The default executor (sim + link + autopilot processes) started from a Dask worker."""
    address = cluster.scheduler_address  # type: ignore[attr-defined]
    grid = parse_set(["vehicle=ipdt", "duration_s=60", "step_time_s=5", "sim_rate_hz=10",
                      "link_delay_s=2"])
    res = run_sweep(grid, tmp_path, scheduler=address)
    (row,) = res.rows.values()
    assert row["status"] == "ok", row["error"]
    assert row["dead_time_s"] == pytest.approx(8.0)
    assert (Path(row["run_dir"]) / "summary.json").exists()
    assert row["rise_s"] == pytest.approx(row["pred_rise_s"], abs=1.0)
