"""`campaign --scheduler` (pipebolt/campaign_dask.py): the same report on a dask.distributed
LocalCluster (two worker processes, on loopback) as in local processes for the same seed; a
scheduler that is not there, or has no worker, is one clear error and exit 2, not a hang."""

from __future__ import annotations

import subprocess
import sys

import pytest
from distributed import LocalCluster
from helpers import free_port

from pipebolt.campaign import CampaignSpec, run_campaign
from pipebolt.campaign_dask import ClusterError, connect
from pipebolt.settings import load_config

SPEC = CampaignSpec(trials=3, seed=7, cross_thread_fraction=0.34)
CLUSTER = {
    "host": "127.0.0.1",
    "protocol": "tcp://",
    "dashboard_address": None,
    "threads_per_worker": 1,
}


def _without_wall_times(report: dict) -> dict:
    out = {k: v for k, v in report.items() if k not in ("wall_time_s", "rows")}
    out["rows"] = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in report["rows"]]
    return out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_same_report_on_a_cluster_as_in_local_processes() -> None:
    app = load_config()
    with LocalCluster(n_workers=2, processes=True, **CLUSTER) as cluster:
        seen: list[int] = []
        on_cluster = run_campaign(
            app, SPEC, scheduler=cluster.scheduler_address, progress=lambda n, t, r: seen.append(n)
        )
    local = run_campaign(app, SPEC, workers=2)
    assert seen == [1, 2, 3]
    assert on_cluster["trials"] == local["trials"] == SPEC.trials
    assert on_cluster["results"] == local["results"]
    assert on_cluster["search_time_s"] == local["search_time_s"]  # median and p95, exactly
    assert on_cluster["injected_cross_thread"] == local["injected_cross_thread"]
    assert _without_wall_times(on_cluster) == _without_wall_times(local)
    assert on_cluster["results"]  # something ran
    assert on_cluster["search_time_s"]["median"] is not None


@pytest.mark.timeout(60)
def test_an_unreachable_scheduler_is_one_line_and_exit_2() -> None:
    address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    cmd = [sys.executable, "-m", "pipebolt.cli", "campaign", "--trials", "1"]
    p = subprocess.run([*cmd, "--scheduler", address], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    assert p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert f"cannot reach the Dask scheduler at {address}" in lines[0]
    assert "dask scheduler" in lines[0]


@pytest.mark.timeout(60)
def test_a_scheduler_without_workers_is_an_error() -> None:
    with (
        LocalCluster(n_workers=0, processes=False, **CLUSTER) as cluster,
        pytest.raises(
            ClusterError, match=r"has no worker after 0\.5 s; start them with `dask worker"
        ),
        connect(cluster.scheduler_address, "config/robots/rgm6", worker_timeout_s=0.5),
    ):
        pass


@pytest.mark.timeout(60)
def test_a_worker_without_the_robot_model_is_an_error() -> None:
    with (
        LocalCluster(n_workers=1, processes=False, **CLUSTER) as cluster,
        pytest.raises(ClusterError, match="has no config/robots/none"),
        connect(cluster.scheduler_address, "config/robots/none"),
    ):
        pass


def test_workers_and_scheduler_together_are_refused() -> None:
    cmd = [sys.executable, "-m", "pipebolt.cli", "campaign", "--workers", "2"]
    p = subprocess.run([*cmd, "--scheduler", "tcp://127.0.0.1:1"], capture_output=True, text=True)
    assert p.returncode == 2 and "--workers counts local processes" in p.stderr
