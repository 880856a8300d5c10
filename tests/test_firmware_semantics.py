"""Conformance: the simulated ArduPilot Copter does what ArduPilot's source says, seen over real UDP with pymavlink.

One test per behaviour; each names the ArduPilot source it was written from (ArduPilot master, the files
and commits cited in sim_bridge/mavlink/ardupilot.py). Times are checked in the vehicle's sim time, from the
stamps in its own messages (time_boot_ms, TIMESYNC), so a loaded machine cannot make them fail; wall time only
bounds how long a test waits.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_helpers import command, recv, vehicles
from spoc_fleet.core.rangefinders import rangefinder_instances

GCS = 255  # a ground station with ArduPilot's default SYSID_MYGCS
ACCEL_ONLY = 3135  # MAVSDK Offboard::set_acceleration_ned (offboard_impl.cpp send_acceleration_ned): yaw ignored
GUIDED, LOITER, LAND = 4, 5, 9
REAL32, INT8 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8


@pytest.fixture
def sim(ref3, mission):
    """The ArduPilot vehicle with the spoc-fork firmware's parameters over ArduPilot's defaults (SR2_*, SYSID_MYGCS);
    the stock copter-4.x files are tested in test_stock_firmware_companion_link_names_follow_the_firmware."""
    with vehicles(ref3, mission, GCS, streams_hz=None) as make:  # ask for nothing: what a companion port gets
        yield lambda *a, **kw: make(*a, **{"firmware": "spoc-fork", **kw})


def set_param(conn, sysid, name, value, mav_type):
    conn.mav.param_set_send(sysid, 1, name.encode(), float(value), mav_type)
    recv(conn, "PARAM_VALUE", 10.0, lambda m: m.param_id == name and abs(m.param_value - value) < 1e-6)


def reboot(conn, sysid):
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and the rebooted vehicle's first HEARTBEAT (what is read at boot is read)."""
    assert command(conn, sysid, mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    recv(conn, "HEARTBEAT", 30.0, lambda m: m.get_srcComponent() == 1)


def interval(conn, sysid, msg_id, hz):
    assert command(conn, sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, timeout=10.0) == \
        mav.MAV_RESULT_ACCEPTED


def sim_time_s(conn, sysid):
    """The vehicle's sim time now (TIMESYNC's tc1), so waits and timeouts are measured on its clock."""
    ts1 = time.monotonic_ns()
    conn.mav.timesync_send(0, ts1)
    return recv(conn, "TIMESYNC", 10.0, lambda m: m.ts1 == ts1 and m.tc1 != 0).tc1 * 1e-9


def take_off(conn, sysid, alt_m=3.0):
    """GUIDED, arm, NAV_TAKEOFF (ArduPilot's order, PROTOCOLS.md) and wait until it hovers there."""
    interval(conn, sysid, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20)
    interval(conn, sysid, mav.MAVLINK_MSG_ID_ATTITUDE, 20)
    assert command(conn, sysid, mav.MAV_CMD_DO_SET_MODE, 1, GUIDED, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(conn, sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(conn, sysid, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, timeout=10.0) == \
        mav.MAV_RESULT_ACCEPTED
    return recv(conn, "LOCAL_POSITION_NED", 90.0, lambda m: abs(m.z + alt_m) < 0.15 and abs(m.vz) < 0.15)


def accel(conn, sysid, a_ned, mask=ACCEL_ONLY, frame=mav.MAV_FRAME_LOCAL_NED):
    conn.mav.set_position_target_local_ned_send(0, sysid, 1, frame, mask, 0, 0, 0, 0, 0, 0, *a_ned, 0, 0)


def spacing_ms(conn, msg_type, n=6):
    """The smallest gap between consecutive stamps of `msg_type` (ms of the vehicle's clock; a lost datagram only
    widens a gap, so the smallest is the stream's interval)."""
    stamps = [recv(conn, msg_type, 10.0).time_boot_ms for _ in range(n)]
    return min(b - a for a, b in zip(stamps, stamps[1:]))


def stream_until(conns_accels, done, wall_s=90.0, period_s=0.05):
    """Send each (conn, sysid, a_ned) setpoint every 50 ms (MAVSDK's SEND_INTERVAL_S) until done() is true."""
    end = time.monotonic() + wall_s
    while not done():
        assert time.monotonic() < end, "condition not reached while streaming setpoints"
        for conn, sysid, a in conns_accels:
            accel(conn, sysid, a)
        time.sleep(period_s)


def test_nothing_streams_on_the_companion_port_until_asked(sim, ref3):
    """GCS_MAVLINK_Parameters::var_info (ArduCopter/GCS_Mavlink.cpp): every SRn_* rate defaults to 0, so only
    HEARTBEAT (GCS_MAVLINK::update_send, 1 Hz) comes; SET_MESSAGE_INTERVAL (GCS_Common.cpp
    handle_command_set_message_interval), SRn_* (STREAM_POSITION_msgs ...) and REQUEST_DATA_STREAM
    (handle_request_data_stream) switch streams on."""
    rt, (c0,) = sim(n=1)
    seen = set()
    beats = 0
    end = time.monotonic() + 60.0
    while beats < 4:  # three heartbeat periods = 3 s of the vehicle's time
        assert time.monotonic() < end
        m = c0.recv_match(blocking=True, timeout=1.0)
        if m is not None:
            seen.add(m.get_type())
            beats += m.get_type() == "HEARTBEAT"
    assert seen == {"HEARTBEAT"}, seen
    set_param(c0, 1, "SR2_POSITION", 5, mav.MAV_PARAM_TYPE_INT16)  # 5 Hz of GLOBAL_POSITION_INT + LOCAL_POSITION_NED
    assert spacing_ms(c0, "LOCAL_POSITION_NED") == pytest.approx(200, abs=10)
    recv(c0, "GLOBAL_POSITION_INT", 10.0)
    c0.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 4, 1)  # ATTITUDE at 4 Hz
    assert spacing_ms(c0, "ATTITUDE") == pytest.approx(250, abs=10)
    c0.mav.param_request_read_send(1, 1, b"SR2_EXTRA1", -1)
    assert recv(c0, "PARAM_VALUE", 10.0, lambda m: m.param_id == "SR2_EXTRA1").param_value == 4


def test_distance_sensor_one_per_rangefinder_instance(sim, ref3, noiseless):
    """GCS_MAVLINK::send_distance_sensor (GCS_Common.cpp): per rangefinder instance, id = instance - 1,
    orientation = RNGFNDn_ORIENT, FOV 0, no quaternion; instance 1 is the downward altitude sonar (ORIENT 25)."""
    rt, conns = sim(n=5, mission_=noiseless)
    c0 = conns[0]
    table = rangefinder_instances(ref3, "spoc-fork")
    interval(c0, 1, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 10)
    got = {}
    end = time.monotonic() + 30.0
    while len(got) < len(table):
        assert time.monotonic() < end, sorted(got)
        m = recv(c0, "DISTANCE_SENSOR", 10.0)
        got[m.id] = m
    assert sorted(got) == [r.mavlink_id for r in table] == list(range(len(table)))
    v = rt.vehicles[0]
    for r in table:
        m = got[r.mavlink_id]
        assert m.orientation == r.orient
        assert m.horizontal_fov == 0 and m.vertical_fov == 0 and list(m.quaternion) == [0, 0, 0, 0]
        assert m.type == mav.MAV_DISTANCE_SENSOR_ULTRASOUND
        if r.gene is None:
            assert r.instance == 1 and m.orientation == 25 and m.current_distance <= 5  # standing on the ground
        else:
            s = ref3.sensors[r.gene]
            assert m.max_distance == round(s.range_m * 100)
            assert abs(m.current_distance - v.ranges_m[r.gene] * 100) <= 1.0  # the copters stand still
    assert any(got[r.mavlink_id].current_distance < got[r.mavlink_id].max_distance for r in table[1:])


def test_proximity_from_rangefinders_sends_sectors(sim, ref3, noiseless):
    """PRX1_TYPE = 4: GCS_MAVLINK::send_distance_sensor leaves out the horizontal rangefinders (ORIENT <= 7) and
    send_proximity() sends one DISTANCE_SENSOR per 45 deg sector, id 10 + sector, orientation = sector, type
    LASER, only for sectors that have had a valid reading (AP_Proximity_RangeFinder: nearest reading wins).
    PRX1_TYPE is read at boot (RebootRequired): set, then reboot."""
    rt, conns = sim(n=5, mission_=noiseless)
    c0 = conns[0]
    set_param(c0, 1, "PRX1_TYPE", 4, INT8)
    reboot(c0, 1)
    interval(c0, 1, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 10)
    table = rangefinder_instances(ref3, "spoc-fork")
    v = rt.vehicles[0]
    expected = {}
    for r in table[1:]:
        d, mx = float(v.ranges_m[r.gene]), ref3.sensors[r.gene].range_m
        if d < mx:
            expected[r.orient] = min(d, expected.get(r.orient, math.inf))
    assert expected, "the leader in the middle of the circle sees its neighbours"
    got = {}
    end = time.monotonic() + 30.0
    while set(got) != {0} | {10 + s for s in expected}:
        assert time.monotonic() < end, (sorted(got), sorted(expected))
        m = recv(c0, "DISTANCE_SENSOR", 10.0)
        assert m.id in {0} | set(range(10, 18)), m.id  # never a horizontal instance's own id
        got[m.id] = m
    assert got[0].orientation == 25
    for s, d in expected.items():
        m = got[10 + s]
        assert m.orientation == s and m.type == mav.MAV_DISTANCE_SENSOR_LASER
        assert abs(m.current_distance - d * 100) <= 1.0


def test_heading_follows_the_velocity_unless_wp_yaw_behavior_is_0(sim):
    """ModeGuided::set_yaw_state without yaw -> AutoYaw::set_mode_to_default (ArduCopter/autoyaw.cpp
    default_mode): WP_YAW_BEHAVIOR 2 (default) -> LOOK_AT_NEXT_WP = AC_PosControl's yaw along the desired
    velocity once it exceeds 5 % of WPNAV_SPEED; 0 -> HOLD. Stream 3135 with a = (0, 1, 0): copter 1
    (WP_YAW_BEHAVIOR = 2, ArduPilot's default) turns to 90 deg, copter 2 (0, as exported) keeps its heading."""
    rt, (c0, c1) = sim(n=2)
    c1.mav.param_request_read_send(2, 1, b"WP_YAW_BEHAVIOR", -1)
    assert recv(c1, "PARAM_VALUE", 10.0, lambda m: m.param_id == "WP_YAW_BEHAVIOR").param_value == 0  # exported
    set_param(c0, 1, "WP_YAW_BEHAVIOR", 2, INT8)
    take_off(c0, 1)
    take_off(c1, 2)
    yaw1_0 = recv(c1, "ATTITUDE", 10.0).yaw
    last = {}

    def turned():
        for c, k in ((c0, 0), (c1, 1)):
            while (m := c.recv_match(type="ATTITUDE", blocking=False)) is not None:
                last[k] = m
        return 0 in last and abs(math.degrees(last[0].yaw) - 90.0) < 5.0

    stream_until([(c0, 1, (0.0, 1.0, 0.0)), (c1, 2, (0.0, 1.0, 0.0))], turned)
    v1 = recv(c1, "LOCAL_POSITION_NED", 10.0)
    assert v1.vy > 0.5  # copter 2 flew east too, at the same acceleration
    assert abs(math.degrees(last[1].yaw - yaw1_0)) < 2.0, math.degrees(last[1].yaw - yaw1_0)


@pytest.mark.parametrize("guid_timeout_s", [3.0, 1.0])  # ArduPilot's default, the exported value
def test_guided_keeps_the_last_acceleration_for_guid_timeout_then_stops_in_guided(sim, guid_timeout_s):
    """ModeGuided::accel_control_run (ArduCopter/mode_guided.cpp): the last acceleration target stays applied
    until get_timeout_ms() = MAX(GUID_TIMEOUT, 0.1) s (default 3 s) without a new one; then velocity and
    acceleration targets are zeroed: the copter stops, still in GUIDED. Measured on the vehicle's clock."""
    rt, (c0,) = sim(n=1)
    timeout_s = guid_timeout_s
    set_param(c0, 1, "GUID_TIMEOUT", guid_timeout_s, REAL32)
    take_off(c0, 1)
    interval(c0, 1, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 50)
    stream_until([(c0, 1, (0.5, 0.0, 0.0))],
                 lambda: recv(c0, "POSITION_TARGET_LOCAL_NED", 10.0).afx == pytest.approx(0.5))
    accel(c0, 1, (0.5, 0.0, 0.0))
    t_last = sim_time_s(c0, 1)  # the vehicle's time when it read the last setpoint (same datagram burst)
    applied = recv(c0, "POSITION_TARGET_LOCAL_NED", 10.0, lambda m: m.time_boot_ms >= (t_last + 0.5) * 1000)
    assert applied.afx == pytest.approx(0.5)  # still applying the last acceleration after it stopped coming
    zero = recv(c0, "POSITION_TARGET_LOCAL_NED", 60.0, lambda m: m.afx == 0.0)
    assert zero.time_boot_ms / 1000.0 - t_last == pytest.approx(timeout_s, abs=0.1)
    stopped = recv(c0, "LOCAL_POSITION_NED", 60.0, lambda m: math.hypot(m.vx, m.vy) < 0.05)
    assert stopped.time_boot_ms > zero.time_boot_ms
    assert recv(c0, "HEARTBEAT", 10.0).custom_mode == GUIDED


def test_unsupported_frame_or_force_stops_at_once_and_setpoints_need_guided(sim):
    """GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned (ArduCopter/GCS_Mavlink.cpp): outside
    GUIDED setpoints are ignored; an unsupported frame or the force bit -> mode_guided.init(true): stop at once.
    MAVSDK's offboard stop asks for LOITER (system_impl.cpp flight_mode_to_ardupilot_copter_mode: Hold)."""
    rt, (c0,) = sim(n=1)
    take_off(c0, 1)
    interval(c0, 1, mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 50)
    for bad in (dict(frame=mav.MAV_FRAME_GLOBAL), dict(mask=ACCEL_ONLY | (1 << 9))):
        stream_until([(c0, 1, (0.5, 0.0, 0.0))],
                     lambda: recv(c0, "POSITION_TARGET_LOCAL_NED", 10.0).afx == pytest.approx(0.5))
        accel(c0, 1, (0.5, 0.0, 0.0), **bad)
        t_bad = sim_time_s(c0, 1)
        zero = recv(c0, "POSITION_TARGET_LOCAL_NED", 10.0, lambda m: m.time_boot_ms >= t_bad * 1000)
        assert zero.afx == 0.0, bad  # stopped at once, not after GUID_TIMEOUT
    assert command(c0, 1, mav.MAV_CMD_DO_SET_MODE, 1, LOITER, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert recv(c0, "HEARTBEAT", 10.0, lambda m: m.custom_mode == LOITER)
    here = recv(c0, "LOCAL_POSITION_NED", 10.0)
    t_end = sim_time_s(c0, 1) + 2.0
    stream_until([(c0, 1, (2.0, 0.0, 0.0))], lambda: sim_time_s(c0, 1) > t_end)
    later = recv(c0, "LOCAL_POSITION_NED", 10.0)
    assert math.hypot(later.x - here.x, later.y - here.y) < 0.3  # LOITER holds: setpoints do nothing
    assert rt.vehicles[0].stats["setpoints_outside_guided"] > 10


def test_gcs_failsafe_lands_when_sysid_mygcs_heartbeats_stop(sim):
    """ArduCopter/events.cpp failsafe_gcs_check: with FS_GCS_ENABLE = 5 (land), once HEARTBEATs from SYSID_MYGCS
    have been seen, none for FS_GCS_TIMEOUT s while flying -> LAND. Heartbeats from other systems do not count."""
    rt, (c0,) = sim(n=1)
    set_param(c0, 1, "FS_GCS_ENABLE", 5, INT8)  # FS_GCS_TIMEOUT stays ArduPilot's 5 s: a busy host cannot trip it
    take_off(c0, 1)
    other = mav.MAVLink(None, srcSystem=42, srcComponent=190)

    def beat():
        c0.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    t_until = sim_time_s(c0, 1) + 3.0
    while True:  # 3 s of heartbeats from the GCS: no failsafe
        beat()
        t_last = sim_time_s(c0, 1)  # at most one physics step after the vehicle read that heartbeat
        if t_last >= t_until:
            break
        time.sleep(0.2)
    assert recv(c0, "HEARTBEAT", 10.0).custom_mode == GUIDED
    end = time.monotonic() + 60.0
    while True:  # only a stranger's heartbeats from now on
        c0.write(other.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(other))
        m = c0.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.custom_mode == LAND:
            break
        assert time.monotonic() < end, "no GCS failsafe"
    assert sim_time_s(c0, 1) - t_last >= 5.0 - 0.01
    assert rt.vehicles[0].stats["gcs_failsafes"] == 1


def test_stock_firmware_companion_link_names_follow_the_firmware(ref3, mission):
    """copter-4.7 spells the companion's stream rates MAV3_* (SERIAL2 = MAVLink channel 2 = the group "3") and the
    GCS id MAV_GCS_SYSID; the vehicle streams what the exported file asks (MAV3_POSITION 10 Hz) and its GCS
    failsafe watches MAV_GCS_SYSID (= the copter's own id: the agent)."""
    with vehicles(ref3, mission, 1, streams_hz=None) as make:  # pymavlink as system 1 = copter 1's agent
        rt, (c0,) = make(n=1, firmware="copter-4.7")
        v = rt.vehicles[0]
        assert (v.stream_prefix, v.gcs_sysid_param) == ("MAV3_", "MAV_GCS_SYSID")
        a = recv(c0, "LOCAL_POSITION_NED", 10.0)
        b = recv(c0, "LOCAL_POSITION_NED", 10.0)
        assert b.time_boot_ms - a.time_boot_ms == pytest.approx(100, abs=10)  # MAV3_POSITION = 10 Hz, exported
        set_param(c0, 1, "MAV3_POSITION", 0, mav.MAV_PARAM_TYPE_INT16)
        end = time.monotonic() + 30.0
        while v._gcs_heartbeat_s is None:  # a heartbeat from MAV_GCS_SYSID counts for the failsafe
            assert time.monotonic() < end, "the vehicle never counted the agent's heartbeat"
            c0.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.1)


def test_gcs_id_and_heartbeat_loss_follow_ardupilot():
    """GCS::sysid_is_gcs (GCS.cpp, 4.7): the GCS id, or the range up to MAV_GCS_SYSID_HI when that is above it;
    the failsafe's loss is judged on both clocks (the vehicle's sim time and the heartbeat sender's wall time)."""
    from sim_bridge.mavlink.ardupilot import gcs_heartbeat_lost
    from spoc_fleet.core.fc_params import is_gcs_sysid

    old = {"SYSID_MYGCS": 3}
    assert is_gcs_sysid(old, "SYSID_MYGCS", 3) and not is_gcs_sysid(old, "SYSID_MYGCS", 255)
    assert is_gcs_sysid({}, "SYSID_MYGCS", 255)  # ArduPilot's default: a ground station
    new = {"MAV_GCS_SYSID": 3, "MAV_GCS_SYSID_HI": 0}
    assert [s for s in (1, 2, 3, 4, 255) if is_gcs_sysid(new, "MAV_GCS_SYSID", s)] == [3]
    wide = {"MAV_GCS_SYSID": 3, "MAV_GCS_SYSID_HI": 5}
    assert [s for s in (2, 3, 4, 5, 6) if is_gcs_sysid(wide, "MAV_GCS_SYSID", s)] == [3, 4, 5]
    assert not gcs_heartbeat_lost(8.0, 1.0, 5.0)  # --speed 8: 1 s of wall time between MAVSDK's beats
    assert not gcs_heartbeat_lost(1.0, 8.0, 5.0)  # a stalled world: its sim time stood still
    assert gcs_heartbeat_lost(5.1, 5.1, 5.0)


def test_stock_copter_watches_only_its_own_agents_heartbeats(ref3, mission):
    """Copter 3 of a fleet (`--sysids 3`), stock copter-4.5 file: SYSID_MYGCS = 3 = its agent (component 191).
    Heartbeats of a ground station (QGC, system 255) and of another copter's agent (system 1, MAVSDK's old
    companion preset) never arm or feed its GCS failsafe; its own agent's do (GCS_Common.cpp handle_heartbeat)."""
    with vehicles(ref3, mission, 255, streams_hz=None) as make:  # pymavlink as QGC
        rt, (c0,) = make(n=1, firmware="copter-4.5", sysids=(3,))
        v = rt.vehicles[0]
        assert (v.sysid, v.params.get("SYSID_THISMAV"), v.params.get("SYSID_MYGCS")) == (3, 3, 3)
        assert v.params.get("FS_GCS_ENABLE") == 5
        other = mav.MAVLink(None, srcSystem=1, srcComponent=191)
        own = mav.MAVLink(None, srcSystem=3, srcComponent=191)
        t_end = sim_time_s(c0, 3) + 2.0
        while sim_time_s(c0, 3) < t_end:  # 2 s of sim time of strangers' heartbeats
            c0.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            c0.write(other.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                     .pack(other))
            time.sleep(0.1)
        assert v._gcs_heartbeat_s is None  # the failsafe has not seen its GCS: none of these counted
        end = time.monotonic() + 30.0
        while v._gcs_heartbeat_s is None:
            assert time.monotonic() < end, "the vehicle never counted its own agent's heartbeat"
            c0.write(own.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                     .pack(own))
            time.sleep(0.1)


def test_agent_names_a_flight_controller_whose_failsafe_would_not_watch_it():
    """The agent's preflight check on the parameters it read: the GCS id must be the agent's own."""
    from spoc_fleet.fly.agent import gcs_failsafe_mismatch

    assert gcs_failsafe_mismatch({"FS_GCS_ENABLE": 5, "SYSID_MYGCS": 3}, 3) == ""
    assert gcs_failsafe_mismatch({"FS_GCS_ENABLE": 5, "MAV_GCS_SYSID": 2, "MAV_GCS_SYSID_HI": 4}, 3) == ""
    assert gcs_failsafe_mismatch({"FS_GCS_ENABLE": 0, "SYSID_MYGCS": 255}, 3) == ""  # no failsafe to watch it
    why = gcs_failsafe_mismatch({"FS_GCS_ENABLE": 5, "SYSID_MYGCS": 255}, 3)
    assert "watches system 255" in why and "speaks as system 3" in why and "--sysid 255" in why
