"""Evaluations on a real dask.distributed LocalCluster give the same archive as a local run."""

import subprocess
import sys

import pytest
from evolution_helpers import campaign_file

from spoc_fleet.evolution.archive import archive_path, content_digest
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep
from spoc_fleet.evolution.experiment import Experiment


@pytest.mark.slow
def test_dask_localcluster_equals_local(tmp_path, short_mission):
    from distributed import LocalCluster

    mfile = tmp_path / "short.toml"
    mfile.write_text(short_mission.to_toml())
    exp = Experiment(mission=str(mfile)).with_evolution(swarm_size=4, generations=3, population=12, seed=3)
    local = EvolutionRun.start(tmp_path / "local", exp)
    with Evaluator(workers=1) as ev:
        run_lockstep([local], ev)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask_run = EvolutionRun.start(tmp_path / "dask", exp)
        with Evaluator(scheduler=cluster.scheduler_address) as ev:
            assert ev.where.startswith("Dask tcp://")
            assert len(ev.chunks(dask_run.pending())) >= 2  # really spread over the workers
            run_lockstep([dask_run], ev)
        # and the command line, with --scheduler
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "evolve", "--out", str(tmp_path / "cli"),
                            "--mission", str(mfile), "--swarm", "4", "--generations", "3", "--population", "12",
                            "--seed", "3", "--scheduler", cluster.scheduler_address],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert "Dask tcp://" in r.stdout
    ref = content_digest(archive_path(tmp_path / "local"))
    assert content_digest(archive_path(tmp_path / "dask")) == ref
    assert content_digest(archive_path(tmp_path / "cli")) == ref


@pytest.mark.slow
def test_whole_experiments_as_dask_tasks_equal_lockstep(tmp_path, short_mission):
    from distributed import LocalCluster

    camp = campaign_file(tmp_path, short_mission, "generations = 3\npopulation = 6\nswarm_size = 3",
                         'ar_function = ["I", "III"]')
    base = [sys.executable, "-m", "spoc_fleet", "campaign", str(camp)]
    r = subprocess.run(base + ["--out", str(tmp_path / "lock"), "--workers", "1"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        r = subprocess.run(base + ["--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address,
                                   "--per-experiment"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "one task per experiment" in r.stdout and "done: ARIII 3 10" in r.stdout
    for folder in ("ARI-3-10", "ARIII-3-10"):
        assert content_digest(archive_path(tmp_path / "dask" / folder)) == \
            content_digest(archive_path(tmp_path / "lock" / folder))


def scheduler_error(tmp_path, addr):
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "evolve", "--out", str(tmp_path / "x"),
                        "--generations", "1", "--scheduler", addr], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x" / "archive.sqlite").exists()  # checked before any work
    return r.stderr


def test_bad_scheduler_address_is_exit_2(tmp_path):
    assert "tcp://HOST:8786" in scheduler_error(tmp_path, "localhost:8786")


@pytest.mark.slow
def test_unreachable_scheduler_is_exit_2(tmp_path):
    assert "no Dask scheduler" in scheduler_error(tmp_path, "tcp://127.0.0.1:9")
