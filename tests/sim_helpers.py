"""Shared by the MAVLink / Zenoh / sim CLI tests: free ports and a running world."""

from __future__ import annotations

import time

from spoc_fleet.fly.launcher import free_tcp_port, free_udp_base  # noqa: F401  (one implementation, re-exported)


def world_factory():
    """The world class the tests fly: the real lockstep `sim_bridge.world.World` (JSBSim + flight controller)."""
    from sim_bridge.world import World

    return World


def wait_sim_time(rt, time_s: float, timeout_s: float = 30.0) -> None:
    """Block until the running world `rt` reaches `time_s` of sim time (its first step loads compiled code)."""
    end = time.monotonic() + timeout_s
    while rt.world.time_s < time_s:
        if time.monotonic() > end:
            raise AssertionError(f"sim time {rt.world.time_s:.2f} s did not reach {time_s} s in {timeout_s} s")
        time.sleep(0.02)
