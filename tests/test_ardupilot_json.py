"""The ArduPilot JSON-SITL backend against a protocol peer that speaks as arducopter does, over real UDP."""

import json
import socket
import threading

import numpy as np
import pytest

from sim_bridge.ardupilot_json import (MAGIC_16, MAGIC_32, SERVO_16, SERVO_32, FinkenPhysics, JsonSitlBridge,
                                       MalformedPacket, bind_servo_socket, parse_servo_packet, quaternion_from_rpy,
                                       rotation_nb, serve)
from spoc_fleet.core.genome import reference_genome


@pytest.fixture
def server(mission):
    physics = FinkenPhysics(reference_genome("III"), mission, 1 / 400)
    bridge = JsonSitlBridge(physics)
    sock = bind_servo_socket(port=0)
    port = sock.getsockname()[1]
    stop = threading.Event()
    th = threading.Thread(target=serve, args=(bridge, sock), kwargs=dict(stop=stop.is_set, timeout_s=0.05),
                          daemon=True)
    th.start()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.settimeout(2.0)
    yield bridge, peer, ("127.0.0.1", port)
    stop.set()
    th.join(2)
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
    assert r["timestamp"] == pytest.approx(50 / 400)


def test_16_and_32_channel_packets_fly_the_finken_up(server):
    bridge, peer, addr = server
    for k in range(200):
        exchange(peer, addr, servo16(k, 1000))
    for k in range(200, 800):
        r = exchange(peer, addr, servo32(k, 1700))  # ArduPilot switched to 32 channels (SERVO_32_ENABLE)
    assert r["position"][2] < -1.0 and r["velocity"][2] < -1.0  # climbing: down is negative
    assert bridge.counts["step"] == 800


def test_resend_repeats_the_reply_without_stepping(server):
    bridge, peer, addr = server
    a = exchange(peer, addr, servo16(0, 1500))
    b = exchange(peer, addr, servo16(1, 1500))
    again = exchange(peer, addr, servo16(1, 1500))
    assert again == b and b["timestamp"] > a["timestamp"]
    assert bridge.counts["resend"] == 1 and bridge.counts["step"] == 2


def test_smaller_frame_count_resets_the_vehicle(server):
    bridge, peer, addr = server
    for k in range(300):
        r = exchange(peer, addr, servo16(k + 1000, 1800))
    assert r["position"][2] < -0.2
    r = exchange(peer, addr, servo16(0, 1000))
    assert bridge.counts["reset"] == 1
    assert r["timestamp"] == pytest.approx(1 / 400) and abs(r["position"][2]) < 0.01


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
    assert bridge.counts["malformed"] == len(bad)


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
    physics = FinkenPhysics(reference_genome("III"), mission, 1 / 400, others_ned=np.array([[3.0, 0.0, 0.0]]))
    r = physics.ranges_m()
    assert r[0] == pytest.approx(3.0 - mission.vehicle.frame_radius_m, abs=0.01)  # sensor 0 faces north
    assert r[1:] == [7.0] * 5
