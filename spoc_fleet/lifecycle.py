"""Every process the project starts ends when its parent dies, however the parent dies (kill -9 included).

Two guards, because neither is enough alone: Linux's PR_SET_PDEATHSIG (prctl(2)) makes the kernel send SIGKILL
the moment the parent goes, and it survives exec, so it also covers the `fly` children; but it is tied to the
parent *thread* that forked and does not exist off Linux, so pool workers also run a watchdog thread that ends
the process once its parent pid changes (it was reparented). Stdlib only: the companion install uses it too.
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
WATCH_PERIOD_S = 0.5


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send `sig` to this process when its parent dies; False where that is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux
        return False


def preexec_die_with_parent() -> None:
    """`subprocess.Popen(preexec_fn=...)`: the child (and what it execs) gets SIGKILL when the parent dies."""
    set_parent_death_signal()


def preexec_batch_die_with_parent(nice: int = 0) -> None:
    """`preexec_die_with_parent`, and the child runs SCHED_BATCH (sched(7)): woken, it does not preempt the running
    process but waits for a free core or the tick; its share of the CPU is the same. For the real-firmware world's
    peers (the firmwares, the agents and their mavsdk_server): the world's frame loop is the critical path, and each
    firmware its reply woke, each agent its telemetry woke, took the world's core until it was done
    (bench/realfw_fly.py --profile: the 7 replies of a frame took 650 us, 230 with this). Any user may lower their
    own process's policy; where it is not available the child runs as usual. `nice`: that much nicer as well (the
    agents: between two stands their work waits for nobody, the world's and the firmwares' does)."""
    set_parent_death_signal()
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        if nice:
            os.nice(nice)
    except (AttributeError, OSError):
        pass


def die_with_parent(parent_pid: int | None = None) -> None:
    """Pool-worker initializer: end this process when `parent_pid` (default: the current parent) dies."""
    parent = os.getppid() if parent_pid is None else parent_pid
    set_parent_death_signal()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(parent,), name="die-with-parent", daemon=True).start()


def _watch(parent: int) -> None:
    stop = threading.Event()
    while not stop.wait(WATCH_PERIOD_S):
        if os.getppid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
