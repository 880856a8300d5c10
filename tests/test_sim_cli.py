"""`spoc-fleet sim`: the URL lines, clean shutdown on SIGINT/SIGTERM, bad input; the runtime leaves nothing behind."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from sim_bridge.runtime import SimConfig, SimRuntime
from sim_helpers import free_tcp_port, free_udp_base, world_factory

SPOC = [sys.executable, "-m", "spoc_fleet"]


@pytest.fixture
def genome_file(tmp_path, ref3):
    p = tmp_path / "g.json"
    p.write_text(ref3.to_json())
    return p


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_prints_urls_serves_mavlink_and_stops_cleanly(genome_file, sig):
    base, zport = free_udp_base(2), free_tcp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + 1}", source_system=245)
    proc = subprocess.Popen(SPOC + ["sim", "--copters", "2", "--genome", str(genome_file), "--base-port", str(base),
                                    "--fleet", "clitest", "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        assert lines == [f"copter 0: udpin://0.0.0.0:{base}", f"copter 1: udpin://0.0.0.0:{base + 1}"]
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and conn.target_system == 2  # copter 1 is system 2
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=15)
    finally:
        conn.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "stopped at sim time" in err and "Traceback" not in err
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # the Zenoh port is free again
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", zport))


@pytest.mark.parametrize("args,field", [
    (["--copters", "0"], "--copters"),
    (["--autopilot", "inav"], "--autopilot"),
    (["--base-port", "80"], "--base-port"),
    (["--speed", "-1"], "--speed"),
    (["--fleet", "Bad/Name"], "--fleet"),
    (["--zenoh-listen", "localhost"], "--zenoh-listen"),
    (["--lockstep-grace", "0"], "--lockstep-grace"),
    (["--lockstep", "--no-zenoh"], "--lockstep"),
    (["--copters", "2", "--sysids", "3,3"], "--sysids"),  # one distinct MAVLink system id per copter
    (["--copters", "2", "--sysids", "3"], "--sysids"),
    (["--copters", "2", "--sysids", "3,256"], "--sysids"),
    (["--copters", "2", "--sysids", "3,five"], "--sysids"),
])
def test_sim_bad_input_exits_2_with_the_field(genome_file, args, field):
    r = subprocess.run(SPOC + ["sim", "--genome", str(genome_file), "--duration", "0.1"] + args,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert field in r.stderr and "Traceback" not in r.stderr


def test_sim_without_genome_exits_2():
    r = subprocess.run(SPOC + ["sim"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--genome" in r.stderr


def test_runtime_close_leaves_no_thread_or_socket(ref3, mission):
    zport = free_tcp_port()
    rt = SimRuntime(ref3, mission, SimConfig(n_copters=3, base_port=free_udp_base(3), fleet="closetest",
                                             zenoh_listen=(f"tcp/127.0.0.1:{zport}",)), world_factory=world_factory())
    ports = [v.port for v in rt.vehicles]
    rt.start()
    end = time.monotonic() + 20.0  # the first step loads the compiled controller
    while rt.steps < 10 and time.monotonic() < end:
        time.sleep(0.05)
    assert rt.steps >= 10
    rt.close()
    rt.close()  # idempotent
    assert not [t for t in threading.enumerate() if t.name == "spoc-sim"]
    assert all(v.sock.fileno() == -1 for v in rt.vehicles)
    for p in ports:  # every vehicle's UDP port can be bound again
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("0.0.0.0", p))
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", zport))


def test_duration_runs_that_much_sim_time_as_fast_as_possible(ref3, mission):
    with SimRuntime(ref3, mission, SimConfig(n_copters=2, base_port=free_udp_base(2), speed=0.0, zenoh=False),
                    world_factory=world_factory()) as rt:
        t0 = time.monotonic()
        rt.run(2.0)
        assert rt.world.time_s == pytest.approx(2.0, abs=rt.world.dt_s)
        assert rt.steps == 400 and time.monotonic() - t0 < 30


def test_fly_hands_the_world_only_firmwares_the_world_accepts(tmp_path):
    """`fly --sim --firmware F` starts `spoc-fleet sim --firmware F`: the world takes the fork's file and every
    stock firmware (a bad --copters is then the only complaint, before anything starts)."""
    from pathlib import Path

    from spoc_fleet.core.rangefinders import FIRMWARES

    genome = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"
    for fw in FIRMWARES:
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "sim", "--firmware", fw, "--copters", "0",
                            "--genome", str(genome), "--no-zenoh"], capture_output=True, text=True, cwd=tmp_path,
                           timeout=120)
        assert r.returncode == 2 and "--copters" in r.stderr and "--firmware" not in r.stderr, (fw, r.stderr)
