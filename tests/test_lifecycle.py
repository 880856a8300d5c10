"""No worker outlives its parent: SIGKILL evolve, campaign or explore while its pool works, and every
process it started is gone (issue #12: before, two pool workers were still alive 4.5 minutes later)."""

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
from evolution_helpers import campaign_file

from spoc_fleet.lifecycle import WATCH_PERIOD_S


def _descendants_once_working(proc, n, deadline_s=240.0):
    """Wait until the CLI has n live descendants (its pool) that have used CPU (they are evaluating)."""
    parent = psutil.Process(proc.pid)
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and proc.poll() is None:
        try:
            kids = [k for k in parent.children(recursive=True) if k.is_running()]
            if len(kids) >= n and all(sum(k.cpu_times()[:2]) > 0.05 for k in kids):
                return kids
        except psutil.NoSuchProcess:
            pass
        time.sleep(0.05)
    pytest.fail(f"no pool of {n} working processes appeared (exit {proc.poll()}): {proc.stderr.read()[-2000:]}")


def _kill_and_expect_no_survivor(argv):
    proc = subprocess.Popen([sys.executable, "-m", "spoc_fleet", *map(str, argv)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    kids = []
    try:
        kids = _descendants_once_working(proc, 2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        # the kernel's death signal is immediate; the watchdog needs a period; 30 s covers any machine load
        gone, alive = psutil.wait_procs(kids, timeout=30 + 2 * WATCH_PERIOD_S)
        assert not alive, [(p.pid, p.cmdline()) for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
        for k in kids:  # survivors of a failed run: by their pid, nothing else
            try:
                k.kill()
            except psutil.NoSuchProcess:
                pass


@pytest.fixture
def long_mission(tmp_path, short_mission):
    p = tmp_path / "m.toml"
    p.write_text(short_mission.with_changes(scenario={"swarm_size": 4, "swarm_phase_s": 20.0}).to_toml())
    return p


def test_sigkill_of_evolve_leaves_no_worker(tmp_path, long_mission):
    _kill_and_expect_no_survivor(["evolve", "--out", tmp_path / "e", "--mission", long_mission, "--swarm", "4",
                                  "--generations", "500", "--population", "64", "--workers", "2"])


def test_sigkill_of_campaign_leaves_no_worker(tmp_path, short_mission):
    m = short_mission.with_changes(scenario={"swarm_size": 4, "swarm_phase_s": 20.0})
    camp = campaign_file(tmp_path, m, "generations = 500\npopulation = 64\nswarm_size = 4",
                         'ar_function = ["I", "III"]')
    _kill_and_expect_no_survivor(["campaign", camp, "--out", tmp_path / "c", "--workers", "2"])


def test_sigkill_of_explore_leaves_no_worker(tmp_path, long_mission):
    f = tmp_path / "explore.toml"
    f.write_text(f'schema = "spoc.explore/1"\nmission = "{long_mission}"\n[evolution]\nswarm_size = 4\ncycle = 50\n'
                 '[grid]\npopulation = [40, 64]\nmutation_rate = [0.2, 0.4]\n')
    _kill_and_expect_no_survivor(["explore", f, "--out", tmp_path / "x", "--workers", "2"])


def test_a_pool_worker_ends_when_its_parent_dies_without_the_kernel_signal():
    """The watchdog alone (as off Linux, or when the forking thread is gone): a grandchild whose parent dies."""
    code = ("import os, sys, time\n"
            "from spoc_fleet import lifecycle\n"
            "lifecycle.set_parent_death_signal = lambda sig=None: False\n"
            "parent = os.getpid()\n"
            "pid = os.fork()\n"
            "if pid == 0:\n"
            "    lifecycle.die_with_parent(parent)\n"
            "    time.sleep(120)\n"
            "    os._exit(0)\n"
            "print(pid, flush=True)\n"
            "time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = psutil.Process(int(proc.stdout.readline()))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        gone, alive = psutil.wait_procs([child], timeout=30)
        assert not alive
    finally:
        proc.kill()
        if child is not None and child.is_running():
            child.kill()


def test_a_lockstep_peer_runs_sched_batch_and_what_it_starts_too():
    """The real-firmware world's peers (`fly --sim --arducopter`: firmwares, agents) are started SCHED_BATCH, so a
    peer woken by the world never preempts it; threads and children inherit it. Other children run as usual."""
    from spoc_fleet.fly.launcher import Children

    kids = Children(None)
    code = "import os, subprocess, sys; print(os.sched_getscheduler(0), subprocess.run([sys.executable, '-c', " \
           "'import os; print(os.sched_getscheduler(0))'], capture_output=True, text=True).stdout.strip())"
    try:
        batch = kids.start("peer", [sys.executable, "-c", code], batch=True)
        plain = kids.start("plain", [sys.executable, "-c", code])
        out_b, out_p = batch.communicate(timeout=60)[0].split(), plain.communicate(timeout=60)[0].split()
    finally:
        kids.stop()
    assert out_b == [str(os.SCHED_BATCH).encode()] * 2  # (Children reads bytes)
    assert out_p == [str(os.SCHED_OTHER).encode()] * 2
