"""`spoc-fleet sim --backend ardupilot-json`: a real process serving the JSON-SITL physics to a UDP peer."""

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time

import pytest

from sim_bridge.ardupilot_json import BASE_PORT, MAGIC_16, MAX_INSTANCE, SERVO_16, launch_line
from spoc_fleet.core.genome import reference_genome


def free_instance() -> int:
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        i = rnd.randrange(1000, MAX_INSTANCE)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", BASE_PORT + 10 * i))
                return i
            except OSError:
                continue
    raise RuntimeError("no free instance port")


@pytest.fixture
def genome_file(tmp_path):
    p = tmp_path / "g.json"
    p.write_text(reference_genome("III").to_json())
    return p


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "spoc_fleet", "sim", "--backend", "ardupilot-json", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def read_launch(proc, timeout_s=60.0):
    """The two start-up lines (the process prints them once it listens)."""
    lines, t0 = [], time.monotonic()
    while len(lines) < 2 and time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
    return "".join(lines)


def test_serves_a_packet_and_stops_on_sigterm(genome_file):
    inst = free_instance()
    proc = start("--genome", genome_file, "--instance", inst)
    try:
        out = read_launch(proc)
        assert f"udp 127.0.0.1:{BASE_PORT + 10 * inst}" in out and launch_line(inst) in out, (out, proc.stderr.read())
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.settimeout(10.0)
        replies = []
        for count in range(3):  # the motors at 1000 us: the FINken stands on its feet
            peer.sendto(SERVO_16.pack(MAGIC_16, 400, count, *([1000] * 16)), ("127.0.0.1", BASE_PORT + 10 * inst))
            replies.append(json.loads(peer.recv(65536)))
        peer.close()
        assert replies[-1]["timestamp"] == pytest.approx(3 / 800)  # the world's frame rate, whatever the packet says
        assert {"imu", "position", "velocity", "quaternion", "rng_1", "rng_6"} <= set(replies[-1])
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=15)
        err = proc.stderr.read()
        assert rc == 0, err
        # 3 packets, 4 frames: the reply to the 4th went out with the 3rd's (the second frame of a JSBSim step needs
        # nothing its packet carries, sim_bridge.json_world.JsonWorld.reply_with_next), as with the 2nd and the 1st
        assert "stopped at sim time 0.005 s" in err and '"frames": 4' in err and '"ahead": 2' in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sigint_also_stops_it(genome_file):
    proc = start("--genome", genome_file, "--instance", free_instance())
    try:
        assert "start ArduPilot with" in read_launch(proc)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0
        assert "stopped at sim time 0.000 s" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("args, needle", [
    (["--instance", "-1"], "--instance"),
    (["--instance", str(MAX_INSTANCE + 1)], "--instance"),
    ([], "--genome"),
    (["--backend", "gazebo"], "--backend"),
])
def test_bad_input_exits_2(genome_file, args, needle):
    full = (["--genome", str(genome_file)] if needle != "--genome" else []) + args
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "sim", "--backend", "ardupilot-json", *full],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_busy_port_exits_2(genome_file):
    inst = free_instance()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", BASE_PORT + 10 * inst))
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "sim", "--backend", "ardupilot-json", "--genome",
                            str(genome_file), "--instance", str(inst)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "not free" in r.stderr, r.stderr
