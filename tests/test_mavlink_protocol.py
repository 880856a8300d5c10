"""The MAVLink vehicle seen by a pymavlink client: parameters, DISTANCE_SENSOR, stream rates, failsafe, garbage."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from genome_export.params import compare_parameters, genome_parameters
from sim_bridge.control.modes import FlightMode
from sim_helpers import command, recv, vehicles
from spoc_fleet.core.behaviour import world_bearing
from spoc_fleet.core.genome import genome_arrays
from spoc_fleet.core.sensing import cone_ranges

GCS = 245


@pytest.fixture
def sim(ref3, mission):
    with vehicles(ref3, mission, GCS) as make:
        yield make


def read_all_params(conn, sysid):
    conn.mav.param_request_list_send(sysid, 1)
    got, count = {}, None
    end = time.monotonic() + 5.0
    while time.monotonic() < end and (count is None or len(got) < count):
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None:
            got[m.param_id] = (m.param_value, m.param_type, m.param_index)
            count = m.param_count
    assert count is not None and len(got) == count, f"read {len(got)} of {count} parameters"
    return got




@pytest.fixture
def quiet_sim(ref3, mission):
    with vehicles(ref3, mission, GCS, streams_hz=None) as make:  # REQUEST_DATA_STREAM would rewrite SR2_/MAV3_
        yield make


@pytest.mark.parametrize("firmware", ["copter-4.5", "copter-4.7"])
def test_params_are_exactly_the_exported_stock_file(quiet_sim, ref3, mission, firmware):
    rt, (c0, c1) = quiet_sim("ardupilot", firmware=firmware)
    for sysid, conn in ((1, c0), (2, c1)):
        got = read_all_params(conn, sysid)
        expected = genome_parameters(ref3, mission, "ardupilot", firmware, sysid=sysid)
        assert compare_parameters(expected, {k: v[0] for k, v in got.items()}) == []
        assert set(got) == {p.name for p in expected}  # exactly the file, nothing more
        assert {k: v[1] for k, v in got.items()} == {p.name: p.mav_type for p in expected}
        ids = ("MAV_SYSID", "MAV_GCS_SYSID") if firmware == "copter-4.7" else ("SYSID_THISMAV", "SYSID_MYGCS")
        assert got[ids[0]][0] == sysid and got[ids[1]][0] == sysid
        assert sorted(v[2] for v in got.values()) == list(range(len(got)))
    # read one by name, and set one: the vehicle echoes the stored value
    c0.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    m = recv(c0, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT")
    assert m.param_value == pytest.approx(1.0)
    name, value = ("PILOT_TKO_ALT_M", 2.5) if firmware == "copter-4.7" else ("PILOT_TKOFF_ALT", 250.0)  # m / cm
    c0.mav.param_set_send(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)
    m = recv(c0, "PARAM_VALUE", cond=lambda m: m.param_id == name)
    assert m.param_value == value and rt.vehicles[0].takeoff_alt_m == pytest.approx(2.5)
    c0.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    time.sleep(0.3)
    assert rt.vehicles[0].stats["params_unknown"] == 1


def test_px4_identity_encodes_integer_params_bytewise(sim, ref3, mission):
    rt, (c0,) = sim("px4", n=1)
    hb = recv(c0, "HEARTBEAT")
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
    got = read_all_params(c0, 1)
    func = got["SWARM_AP_FUNC"]
    assert func[1] == mav.MAV_PARAM_TYPE_INT8
    raw = np.float32(func[0]).tobytes()
    assert int.from_bytes(raw[:1], "little", signed=True) == 2  # AR III, packed bit for bit
    assert got["MIS_TAKEOFF_ALT"][0] == pytest.approx(mission.scenario.takeoff_altitude_m)


def test_distance_sensors_match_the_sensing_implementation(sim, ref3, noiseless):
    """PX4 identity: one DISTANCE_SENSOR per enabled genome sensor, custom orientation with a quaternion (the
    ArduPilot identity's instance table is tested in test_firmware_semantics.py)."""
    n = 5
    rt, conns = sim("px4", n=n, mission_=noiseless)
    enabled = [i for i, s in enumerate(ref3.sensors) if s.enabled]
    readings = {}
    end = time.monotonic() + 5.0
    while time.monotonic() < end and len(readings) < len(enabled):
        m = recv(conns[0], "DISTANCE_SENSOR")
        readings[m.id] = m
    assert sorted(readings) == enabled
    # the copters stand still on the ground: compute what the sensing implementation says for their poses
    pos, yaw = rt.world.positions_ned(), rt.world.yaws_rad()
    genes = genome_arrays([ref3], noiseless)
    true_m, det = cone_ranges(pos[None], world_bearing(yaw[None], genes.yaw_rad), genes.half_fov_rad[:, None],
                              genes.range_m[:, None], genes.enabled[:, None], noiseless.vehicle.frame_radius_m,
                              noiseless.sensors.min_reading_m)
    assert det[0, 0].sum() >= 2  # the leader at the centre sees some of the circle
    for idx, m in readings.items():
        s = ref3.sensors[idx]
        assert m.orientation == mav.MAV_SENSOR_ROTATION_CUSTOM
        assert m.type == mav.MAV_DISTANCE_SENSOR_ULTRASOUND
        assert m.max_distance == round(s.range_m * 100)
        assert m.min_distance == round(noiseless.sensors.min_reading_m * 100)
        assert m.horizontal_fov == pytest.approx(math.radians(s.fov_deg), rel=1e-6)
        q = m.quaternion
        assert 2 * math.atan2(q[3], q[0]) % (2 * math.pi) == pytest.approx(s.yaw_rad % (2 * math.pi), abs=1e-6)
        assert abs(m.current_distance - true_m[0, 0, idx] * 100) <= 1.0, f"sensor {idx}"


def test_set_message_interval_is_honoured(sim):
    rt, (c0,) = sim("ardupilot", n=1)
    assert command(c0, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 20_000) == \
        mav.MAV_RESULT_ACCEPTED  # 50 Hz
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 1.0:
        if c0.recv_match(type="ATTITUDE", blocking=True, timeout=0.1) is not None:
            n += 1
    assert 35 <= n <= 60, n
    assert command(c0, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1) == \
        mav.MAV_RESULT_ACCEPTED
    time.sleep(0.2)
    while c0.recv_match(type="ATTITUDE", blocking=False) is not None:
        pass
    time.sleep(0.5)
    assert c0.recv_match(type="ATTITUDE", blocking=False) is None
    c0.mav.mission_request_list_send(1, 1)
    assert recv(c0, "MISSION_COUNT").count == 0  # a ground station's mission download ends at once
    assert command(c0, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mav.MAV_RESULT_UNSUPPORTED
    assert command(c0, 1, mav.MAV_CMD_DO_FLIGHTTERMINATION, 1) == mav.MAV_RESULT_UNSUPPORTED
    c0.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                             0, 0)
    assert recv(c0, "AUTOPILOT_VERSION").capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST


def test_arm_is_refused_with_a_reason_when_the_copter_is_flying(sim):
    rt, (c0,) = sim("ardupilot", n=1, speed=4.0)
    assert command(c0, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == mav.MAV_RESULT_DENIED  # not GUIDED
    assert command(c0, 1, mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
    assert command(c0, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == mav.MAV_RESULT_DENIED  # not armed
    assert command(c0, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert command(c0, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == mav.MAV_RESULT_ACCEPTED
    recv(c0, "LOCAL_POSITION_NED", 10.0, lambda m: m.z < -1.0)
    assert command(c0, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_DENIED  # flying, not forced
    assert any("Disarm" in t and "land first" in t for t in c0.texts), c0.texts


def test_setpoint_timeout_brakes_and_holds(sim):
    """PX4 identity: acceleration setpoints (type_mask 3135) steer the copter in OFFBOARD; when they stop for 0.5 s
    it brakes and holds in AUTO.LOITER (ArduPilot's GUID_TIMEOUT is in test_firmware_semantics.py)."""
    rt, (c0,) = sim("px4", n=1, speed=4.0)
    assert command(c0, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert command(c0, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == mav.MAV_RESULT_ACCEPTED
    up = recv(c0, "LOCAL_POSITION_NED", 30.0, lambda m: m.z < -1.0 and abs(m.vz) < 0.2)
    for _ in range(3):
        c0.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0,
                                                  0.0, 0.0, 0.0, 0, 0)
    assert command(c0, 1, mav.MAV_CMD_DO_SET_MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED  # OFFBOARD
    t_end = time.monotonic() + 0.5  # 2 s of sim time at 1 m/s^2 east
    while time.monotonic() < t_end:
        c0.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0,
                                                  0.0, 1.0, 0.0, 0, 0)
        time.sleep(0.02)
    m = recv(c0, "LOCAL_POSITION_NED", 3.0, lambda m: m.time_boot_ms >= up.time_boot_ms + 1500)
    assert m.vy > 1.0 and abs(m.vx) < 0.3
    recv(c0, "STATUSTEXT", 3.0, lambda m: "Setpoint timeout" in m.text)
    stopped = recv(c0, "LOCAL_POSITION_NED", 10.0, lambda m: math.hypot(m.vx, m.vy) < 0.1)
    # it holds: the first sample under 0.1 m/s is the brake overshoot's turning point, from which the copter goes
    # back onto its hold point (measured: 0.29 m back over 2 s at up to 0.4 m/s, gusts on) and stays there
    held = [stopped]
    while held[-1].time_boot_ms < stopped.time_boot_ms + 3000:
        held.append(recv(c0, "LOCAL_POSITION_NED", 3.0))
    assert max(math.hypot(q.x - stopped.x, q.y - stopped.y) for q in held) < 0.5
    assert max(math.hypot(q.vx, q.vy) for q in held) < 0.8  # measured 0.40 (the return); it flew at 1.9 m/s
    assert rt.vehicles[0].stats["setpoint_timeouts"] == 1
    assert recv(c0, "HEARTBEAT").custom_mode == 50593792  # AUTO.LOITER


def _frame(msg, sysid=GCS):
    return msg.pack(mav.MAVLink(None, srcSystem=sysid, srcComponent=190))


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_garbage_never_crashes_the_vehicle_and_is_counted(sim, autopilot):
    rt, (c0,) = sim(autopilot, n=1)
    v = rt.vehicles[0]
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", v.port)
    rnd = np.random.default_rng(7)
    good = _frame(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    unknown = bytearray(_frame(mav.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)))
    unknown[7:10] = (60001).to_bytes(3, "little")  # a message id no dialect knows
    nan = float("nan")
    weird = [
        mav.MAVLink_command_long_message(1, 1, cmd, 0, nan, math.inf, -math.inf, nan, nan, nan, nan)
        for cmd in (400, 22, 21, 176, 511, 512, 520, 410, 12345)
    ] + [
        mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 8, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_param_request_read_message(1, 1, b"x", 9999),
        mav.MAVLink_param_set_message(1, 1, b"FENCE_TYPE", nan, 2),
        mav.MAVLink_set_mode_message(1, 1, 123456),
    ]
    for _ in range(300):
        out.sendto(rnd.bytes(int(rnd.integers(1, 300))), addr)
    time.sleep(0.2)  # let the vehicle drain the burst (a socket buffer holds a few hundred datagrams)
    for k in range(1, len(good)):
        out.sendto(good[:k], addr)  # every truncation of a valid frame
    out.sendto(bytes(unknown), addr)
    out.sendto(b"\xfd" * 50 + bytes(rnd.bytes(20)), addr)
    time.sleep(0.2)
    for w in weird:
        out.sendto(_frame(w), addr)
    out.close()
    time.sleep(0.5)
    assert rt.error is None and rt._thread.is_alive()
    st = v.stats
    assert st["bad_frames"] > 0 and st["truncated_frames"] > 0 and st["unknown_messages"] >= 1
    assert st["unsupported_commands"] >= 1
    if autopilot == "ardupilot":  # on the ground, not in GUIDED, ArduPilot ignores every setpoint unread
        assert st["setpoints_outside_guided"] == 2
    else:
        assert st["setpoints_not_finite"] == 1 and st["setpoints_unsupported_frame"] == 1
    assert rt.world.vehicles[0].state().armed is False  # no truncated arm command got through
    # and it still works (after the ACKs of the weird commands above)
    while c0.recv_match(blocking=False) is not None:
        pass
    hold = v.identity.custom_mode(FlightMode.HOLD)
    c0.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold)  # the NaN NAV_LAND left it in LAND
    recv(c0, "HEARTBEAT", 3.0, lambda m: m.custom_mode == hold)
    assert command(c0, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED, (c0.texts, v.mode)
    assert recv(c0, "HEARTBEAT", 3.0, lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert recv(c0, "SYS_STATUS").errors_comm > 0
