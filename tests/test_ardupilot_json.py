"""The ArduPilot JSON-SITL backend against a protocol peer that speaks as arducopter does, over real UDP."""

import json
import socket
import threading

import numpy as np
import pytest

import time

from sim_bridge.ardupilot_json import (MAGIC_16, MAGIC_32, SERVO_16, SERVO_32, MalformedPacket, parse_servo_packet,
                                       quaternion_from_rpy, rotation_nb)
from sim_bridge.json_world import JsonWorld, JsonWorldRuntime, rangefinder_genes
from spoc_fleet.core.genome import reference_genome

RATE = 800  # the world's frame rate: the reply's timestamp advances by 1/800 whatever frame_rate the packet says


@pytest.fixture
def server(mission):
    """A one-copter JSON world (sim_bridge.json_world) serving a protocol peer that speaks as arducopter does."""
    g = reference_genome("III")
    world = JsonWorld(g, mission.with_changes(scenario={"swarm_size": 1}), 1,
                      rangefinder_genes=rangefinder_genes(g, "copter-4.7"))
    rt = JsonWorldRuntime(world)
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.settimeout(2.0)
    yield world.links[0].counts, peer, ("127.0.0.1", world.ports[0])
    rt.stop()
    th.join(2)
    rt.close()
    peer.close()
    assert not th.is_alive()


def exchange(peer, addr, packet):
    peer.sendto(packet, addr)
    data = peer.recv(65536)
    assert data.startswith(b"\n") and data.endswith(b"\n")
    return json.loads(data)


def servo16(count, pwm=1000, rate=400):
    return SERVO_16.pack(MAGIC_16, rate, count, *([pwm] * 4 + [1000] * 12))


def servo32(count, pwm=1000, rate=400):
    return SERVO_32.pack(MAGIC_32, rate, count, *([pwm] * 4 + [1000] * 28))


def test_reply_has_every_required_field_and_rest_reads_gravity(server):
    bridge, peer, addr = server
    r = exchange(peer, addr, servo16(0))
    for key in ("timestamp", "imu", "position", "velocity", "quaternion"):
        assert key in r
    assert set(r["imu"]) == {"gyro", "accel_body"}
    assert all(f"rng_{i}" in r for i in range(1, 7))
    for k in range(1, 50):
        r = exchange(peer, addr, servo16(k))
    assert r["imu"]["accel_body"][2] == pytest.approx(-9.80665, abs=0.05)  # at rest: specific force up
    assert r["timestamp"] == pytest.approx(50 / RATE)


def test_16_and_32_channel_packets_fly_the_finken_up(server):
    bridge, peer, addr = server
    for k in range(200):
        exchange(peer, addr, servo16(k, 1000))
    for k in range(200, 800):
        r = exchange(peer, addr, servo32(k, 1700))  # ArduPilot switched to 32 channels (SERVO_32_ENABLE)
    assert r["position"][2] < -1.0 and r["velocity"][2] < -1.0  # climbing: down is negative
    assert bridge["frames"] == 800


def test_resend_repeats_a_lost_reply_once_without_stepping(server):
    bridge, peer, addr = server
    a = exchange(peer, addr, servo16(0, 1500))
    b = exchange(peer, addr, servo16(1, 1500))
    peer.sendto(servo16(1, 1500), addr)  # at once: our reply is on its way, a second copy would be read as a frame
    peer.settimeout(0.3)
    with pytest.raises(socket.timeout):
        peer.recv(65536)
    peer.settimeout(2.0)
    time.sleep(0.6)  # SIM_JSON re-sends after 1 s without a reply: then the reply was lost, answer again
    again = exchange(peer, addr, servo16(1, 1500))
    assert again == b and b["timestamp"] > a["timestamp"]
    assert bridge["resend"] == 2 and bridge["frames"] == 2 and bridge["reanswered"] == 1


def test_resends_read_late_and_back_to_back_are_not_answered_again(server):
    """A stand of over 1 s wall leaves the firmware's re-sends of its frame in the world's socket; a slow machine
    reads them well after the answer went out. Answered again, the firmware would read the copy as its next frame's
    answer and run a frame behind the world from then on (CI, session 8: a copter that never settled at 5 m)."""
    bridge, peer, addr = server
    exchange(peer, addr, servo16(0, 1500))
    b = exchange(peer, addr, servo16(1, 1500))
    time.sleep(0.7)
    for _ in range(3):
        peer.sendto(servo16(1, 1500), addr)
    peer.settimeout(0.3)
    with pytest.raises(socket.timeout):
        peer.recv(65536)
    peer.settimeout(2.0)
    assert bridge["resend"] == 3 and bridge.get("reanswered", 0) == 0
    c = exchange(peer, addr, servo16(2, 1500))
    assert c["timestamp"] == pytest.approx(b["timestamp"] + 1 / RATE)


def test_a_restarted_firmware_flies_on_in_the_same_world(server):
    """A reboot re-executes SITL (frame_count from 0): the world's clock and the copter go on (the firmware takes
    the jump in timestamp as no time step, SIM_JSON.cpp recv_fdm), as a real flight controller rebooting on the
    ground finds the copter where it stands."""
    bridge, peer, addr = server
    for k in range(300):
        r = exchange(peer, addr, servo16(k + 1000, 1800))
    assert r["position"][2] < -0.2
    r2 = exchange(peer, addr, servo16(0, 1000))
    assert bridge["reset"] == 1
    assert r2["timestamp"] == pytest.approx(301 / RATE) and r2["position"][2] < -0.2


def test_malformed_packets_are_dropped_counted_and_harmless(server):
    bridge, peer, addr = server
    rng = np.random.default_rng(0)
    bad = [b"", b"\x00" * 39, rng.bytes(40), SERVO_16.pack(MAGIC_32, 400, 1, *[1500] * 16),
           SERVO_32.pack(MAGIC_16, 400, 1, *[1500] * 32), SERVO_16.pack(MAGIC_16, 0, 1, *[1500] * 16),
           servo16(3)[:-1], rng.bytes(1000)]
    for pkt in bad:
        peer.sendto(pkt, addr)
    peer.settimeout(0.3)
    with pytest.raises(socket.timeout):
        peer.recv(65536)
    peer.settimeout(2.0)
    assert exchange(peer, addr, servo16(0))["timestamp"] > 0  # still serving
    assert bridge["malformed"] == len(bad)


def test_parse_names_the_problem():
    with pytest.raises(MalformedPacket, match="bytes"):
        parse_servo_packet(b"abc")
    with pytest.raises(MalformedPacket, match="magic"):
        parse_servo_packet(SERVO_16.pack(1, 400, 0, *[0] * 16))
    p = parse_servo_packet(servo32(7, 1234))
    assert p.frame_count == 7 and p.pwm_us[:4] == (1234,) * 4 and len(p.pwm_us) == 32


def test_quaternion_and_rotation_agree():
    rpy = (0.1, -0.2, 2.5)
    w, x, y, z = quaternion_from_rpy(*rpy)
    q_rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(q_rot, rotation_nb(*rpy), atol=1e-12)


def test_rangefinders_see_another_copter(mission):
    """rng_1 is RNGFND1, the altitude sonar; rng_2.. the exported instances' genome sensors (instance 2 = sensor 0,
    facing north), from the world's sonar sample (with its noise)."""
    g = reference_genome("III")
    genes = rangefinder_genes(g, "copter-4.7")
    assert genes[0] is None and genes[1] == 0
    w = JsonWorld(g, mission.with_changes(scenario={"swarm_size": 2}), 2, rangefinder_genes=genes,
                  initial_positions_ned=[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    try:
        w.ranges.sample(0.0, w.positions_ned(), w.yaws_rad())
        w.sampled()
        r = json.loads("{" + w._rng_text[0].lstrip(",") + "}")
        assert r["rng_1"] == pytest.approx(0.05, abs=0.02)
        assert r["rng_2"] == pytest.approx(3.0 - mission.vehicle.frame_radius_m, abs=0.3)
        assert r["rng_4"] == pytest.approx(g.sensors[genes[3]].range_m)  # sees nothing: its range
    finally:
        w.close()
