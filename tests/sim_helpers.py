"""Shared by the MAVLink / Zenoh / sim CLI tests: free ports and a running world."""

from __future__ import annotations

import contextlib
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


@contextlib.contextmanager
def vehicles(genome, mission, gcs_sysid: int, streams_hz: int | None = 10):
    """`make(autopilot, n, speed, mission_, genome)` -> (SimRuntime, pymavlink connections), closed on exit.

    ArduPilot streams nothing over the companion port until asked; `streams_hz` asks for every stream group at
    that rate with REQUEST_DATA_STREAM (what MAVProxy and ground stations do); None asks for nothing."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from sim_bridge.runtime import SimConfig, SimRuntime

    made = []

    def make(autopilot="ardupilot", n=2, speed=1.0, mission_=None, genome_=None, **config):
        base = free_udp_base(n)
        rt = SimRuntime(genome_ or genome, mission_ or mission,
                        SimConfig(n_copters=n, autopilot=autopilot, base_port=base, speed=speed, zenoh=False,
                                  **config), world_factory=world_factory())
        made.append(rt)
        conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + i}", source_system=gcs_sysid,
                                            dialect="ardupilotmega") for i in range(n)]
        made.extend(conns)
        rt.start()
        # past the first sonar sample: compiled code (controller, cone sensing) is loaded, so no wait below
        # includes a numba compile on a cold cache
        wait_sim_time(rt, 0.3, timeout_s=600.0)
        for i, c in enumerate(conns):
            assert c.wait_heartbeat(timeout=30) is not None
            if streams_hz is not None:
                c.mav.request_data_stream_send(i + 1, 1, mav.MAV_DATA_STREAM_ALL, streams_hz, 1)
        return rt, conns

    try:
        yield make
    finally:
        for x in made:
            x.close()


def recv(conn, types, timeout=3.0, cond=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=types, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {types} within {timeout} s")


def command(conn, sysid, cmd, *params, timeout=3.0):
    """Send a COMMAND_LONG and return the ACK's result; STATUSTEXTs seen meanwhile land in `conn.texts`."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    if not hasattr(conn, "texts"):
        conn.texts = []

    def is_ack(m):
        if m.get_type() == "STATUSTEXT":
            conn.texts.append(m.text)
            return False
        return m.command == cmd
    return recv(conn, ["COMMAND_ACK", "STATUSTEXT"], timeout, is_ack).result
