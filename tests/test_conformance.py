"""Conformance: the same scripted exchanges against the simulated ArduPilot (`sim_bridge.mavlink`, stock copter-4.7
file) and the real ArduCopter SITL (V4.7.0-dev, its companion port TELEM2), over pymavlink and MAVSDK: the idle link
and SET_MESSAGE_INTERVAL, arm refusals and their texts, PARAM_SET/READ, DISTANCE_SENSOR ids and orientations,
offboard stop -> BRAKE and landing -> LAND, parameters over a reboot (refused while armed; kept; boot-only
rangefinder types applied after it; a new system id). Where they differed, the simulated vehicle was changed (arm refusals:
MAV_RESULT_FAILED and "Arm: <MODE> mode not armable"; LAND accepted on the ground; a disarm keeps the mode, so a
landing ends in LAND; the reboot, UNSUPPORTED before, now ACCEPTED and done as the real one does it). Tolerances are stated per check; times are the vehicle's own (time_boot_ms). The real cases
are slow (each boots a SITL and waits for its EKF)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from arducopter_flight import ready_sitl
from sim_helpers import command, recv, vehicles

GCS = 255
MODES = {"GUIDED": 4, "LAND": 9, "BRAKE": 17}
IDLE_LINK = {"HEARTBEAT", "TIMESYNC", "STATUSTEXT"}  # what an idle companion link may carry before any request
# GCS_MAVLINK_Parameters::var_info stream groups; SERIAL2 (TELEM2) is MAVLink channel 2, its rates MAV3_* in 4.7
STREAM_GROUPS = ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "PARAMS",
                 "ADSB")


# the real SITL: heading held, and the two MaxBotix I2C sonars SITL simulates (0x70, 0x71) as a downward altitude
# sonar (ORIENT 25) and a forward one (ORIENT 0)
SITL_VALUES = {"WP_YAW_BEHAVIOR": 0, "RNGFND1_TYPE": 2, "RNGFND1_ADDR": 0x70, "RNGFND1_ORIENT": 25,
               "RNGFND2_TYPE": 2, "RNGFND2_ADDR": 0x71, "RNGFND2_ORIENT": 0}


@dataclass
class Fc:
    kind: str  # "sim" or "sitl"
    conn: object
    sysid: int = 1
    url: str | None = None  # the real SITL's TCP port: a reboot drops the link, this connects again


@pytest.fixture(params=["sim", pytest.param("sitl", marks=pytest.mark.slow)])  # each sitl case boots a SITL
def fc(request, ref3, mission, tmp_path):
    if request.param == "sim":
        with vehicles(ref3, mission, GCS, streams_hz=None) as make:
            _, (c,) = make("ardupilot", n=1, firmware="copter-4.7")
            yield Fc("sim", c)
        return
    arducopter, parm = request.getfixturevalue("arducopter"), request.getfixturevalue("arducopter_defaults")
    with ready_sitl(arducopter, parm, tmp_path / "fc", SITL_VALUES) as (s, _pilot):
        c = mavutil.mavlink_connection(s.pymavlink_url(2), source_system=GCS, dialect="ardupilotmega")
        fc = Fc("sitl", c, url=s.pymavlink_url(2))
        try:
            assert c.wait_heartbeat(timeout=30) is not None
            yield fc
        finally:
            fc.conn.close()  # a reboot replaced the connection


def spacing_ms(conn, msg_type, n=6):
    stamps = [recv(conn, msg_type, 10.0).time_boot_ms for _ in range(n)]
    return min(b - a for a, b in zip(stamps, stamps[1:]))


def set_mode(fc: Fc, name: str) -> None:
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_DO_SET_MODE, 1, MODES[name], timeout=10.0) == \
        mav.MAV_RESULT_ACCEPTED, (fc.kind, name, getattr(fc.conn, "texts", []))
    recv(fc.conn, "HEARTBEAT", 10.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == MODES[name])


def test_streams_only_on_request(fc):
    """GCS_MAVLINK_Parameters (MAVn_* / SRn_*): with every rate 0 (ArduPilot's default) an idle companion link
    carries HEARTBEAT (and TIMESYNC, STATUSTEXT) only; SET_MESSAGE_INTERVAL switches one on. Tolerance: the
    interval to 10 % (20 ms of 200)."""
    for group in STREAM_GROUPS:  # the exported file sets the companion's rates: back to ArduPilot's default 0
        fc.conn.mav.param_set_send(fc.sysid, 1, f"MAV3_{group}".encode(), 0.0, mav.MAV_PARAM_TYPE_INT16)
    drain_until = time.monotonic() + 2.0  # what was sent before (boot, the rates above) is not the idle link
    while time.monotonic() < drain_until:
        fc.conn.recv_match(blocking=True, timeout=0.2)
    seen, beats = set(), 0
    end = time.monotonic() + 60.0
    while beats < 4:
        assert time.monotonic() < end
        m = fc.conn.recv_match(blocking=True, timeout=1.0)
        if m is not None:
            seen.add(m.get_type())
            beats += m.get_type() == "HEARTBEAT"
    assert "HEARTBEAT" in seen and seen <= IDLE_LINK, (fc.kind, seen)
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 2e5,
                   timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert spacing_ms(fc.conn, "LOCAL_POSITION_NED") == pytest.approx(200, abs=20), fc.kind


@pytest.mark.parametrize("mode", ["BRAKE", "LAND"])
def test_arming_is_refused_in_brake_and_land_with_the_firmwares_words(fc, mode):
    """AP_Arming_Copter::arm_checks: "<MODE> mode not armable" (prefixed "Arm: " while arming), and
    handle_command_component_arm_disarm answers MAV_RESULT_FAILED; in GUIDED the same copter arms. Exact text."""
    set_mode(fc, mode)
    fc.conn.texts = []
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_FAILED
    deadline = time.monotonic() + 3.0
    while f"Arm: {mode} mode not armable" not in fc.conn.texts and time.monotonic() < deadline:
        m = fc.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            fc.conn.texts.append(m.text)
    assert f"Arm: {mode} mode not armable" in fc.conn.texts, (fc.kind, fc.conn.texts)
    set_mode(fc, "GUIDED")
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, timeout=10.0) == mav.MAV_RESULT_ACCEPTED


def test_parameter_set_and_get(fc):
    """PARAM_SET answers with the stored PARAM_VALUE (its own type: WP_YAW_BEHAVIOR is INT8), PARAM_REQUEST_READ by
    name returns it. Exact values."""
    c = fc.conn
    for value in (2.0, 0.0):
        c.mav.param_set_send(fc.sysid, 1, b"WP_YAW_BEHAVIOR", value, mav.MAV_PARAM_TYPE_INT8)
        echo = recv(c, "PARAM_VALUE", 10.0, lambda m: m.param_id == "WP_YAW_BEHAVIOR")
        assert (echo.param_value, echo.param_type) == (value, mav.MAV_PARAM_TYPE_INT8), fc.kind
        c.mav.param_request_read_send(fc.sysid, 1, b"WP_YAW_BEHAVIOR", -1)
        assert recv(c, "PARAM_VALUE", 10.0, lambda m: m.param_id == "WP_YAW_BEHAVIOR").param_value == value


@pytest.fixture(params=["sim", pytest.param("sitl", marks=pytest.mark.slow)])
def companion_url(request, ref3, mission, tmp_path):
    """A MAVSDK connection URL of an ArduPilot copter's companion port, nothing else connected to it."""
    if request.param == "sim":
        from sim_bridge.runtime import SimConfig, SimRuntime
        from sim_helpers import free_udp_base, wait_sim_time, world_factory

        base = free_udp_base(1)
        rt = SimRuntime(ref3, mission, SimConfig(n_copters=1, base_port=base, zenoh=False),
                        world_factory=world_factory())
        try:
            rt.start()
            wait_sim_time(rt, 0.3, timeout_s=600.0)
            yield "sim", f"udpin://0.0.0.0:{base}"
        finally:
            rt.close()
        return
    arducopter, parm = request.getfixturevalue("arducopter"), request.getfixturevalue("arducopter_defaults")
    with ready_sitl(arducopter, parm, tmp_path / "fc", {"WP_YAW_BEHAVIOR": 0}) as (s, _pilot):
        yield "sitl", s.url(2)


def test_offboard_stop_leaves_brake_and_a_landing_leaves_land(companion_url):
    """MAVSDK 4.1 as the agent uses it: arm, take off (MAVSDK switches to GUIDED), offboard start (GUIDED) and
    stop -> ArduCopter is in BRAKE (17, not LOITER); land -> after touchdown and the auto-disarm it stays in LAND
    (9): neither is armable, which is why the agent switches to GUIDED first. Exact mode numbers."""
    import asyncio
    import json

    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    kind, url = companion_url
    modes: list[int] = []
    w = asyncio.wait_for

    async def until(cond, timeout_s, what):
        end = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < end, f"{kind}: {what} not within {timeout_s} s (modes {modes[-5:]})"
            await asyncio.sleep(0.1)

    async def scenario():
        m = Mavsdk(Configuration.create_manual(1, 191, True))
        try:
            await w(m.add_any_connection(url), 10.0)
            system = await w(m.first_autopilot(timeout_s=30.0), 35.0)
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            state = {"in_air": False, "armed": False}

            async def heartbeats():
                async for msg in MavlinkDirectAsync(system).subscribe_message("HEARTBEAT"):
                    if msg.component_id == 1:
                        modes.append(int(json.loads(msg.fields_json)["custom_mode"]))

            async def flags():
                async def air():
                    async for a in tel.subscribe_in_air():
                        state["in_air"] = bool(a)

                async def armed():
                    async for a in tel.subscribe_armed():
                        state["armed"] = bool(a)
                await asyncio.gather(air(), armed())
            tasks = [asyncio.create_task(heartbeats()), asyncio.create_task(flags())]
            try:
                for name, hz in (("position_velocity_ned", 10.0), ("in_air", 5.0), ("health", 2.0)):
                    await w(getattr(tel, f"set_rate_{name}")(hz), 5.0)
                await w(act.set_takeoff_altitude(2.0), 5.0)
                await w(act.arm(), 10.0)
                await w(act.takeoff(), 10.0)
                await until(lambda: state["in_air"], 60.0, "in the air")
                await asyncio.sleep(3.0)  # climbing: offboard from a hover-ish state
                await w(off.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0)), 5.0)
                await w(off.start(), 10.0)
                await until(lambda: modes and modes[-1] == 4, 10.0, "GUIDED")
                await asyncio.sleep(1.0)
                await w(off.stop(), 10.0)
                await until(lambda: modes and modes[-1] != 4, 10.0, "leaving GUIDED")
                after_stop = modes[-1]
                await w(act.land(), 10.0)
                await until(lambda: not state["armed"], 90.0, "landed and disarmed")
                await asyncio.sleep(1.5)
                return after_stop, modes[-1]
            finally:
                for t in tasks:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)
        finally:
            m.destroy()

    after_stop, after_landing = asyncio.run(scenario())
    assert after_stop == MODES["BRAKE"], (kind, after_stop)
    assert after_landing == MODES["LAND"], (kind, after_landing)


def read_param(fc: Fc, name: str, timeout_s: float = 2.0) -> float | None:
    fc.conn.mav.param_request_read_send(fc.sysid, 1, name.encode(), -1)
    try:
        return recv(fc.conn, "PARAM_VALUE", timeout_s, lambda m: m.param_id == name).param_value
    except AssertionError:
        return None  # the vehicle has no such parameter


def test_distance_sensor_ids_and_orientations(fc):
    """GCS_Common.cpp send_distance_sensor: one DISTANCE_SENSOR per rangefinder instance, id = instance - 1,
    orientation = its RNGFNDn_ORIENT; with PRX1_TYPE 4 (proximity from rangefinders) the horizontal ones come as
    sectors instead (send_proximity: id 10 + sector, orientation = sector, LASER, once a sector has a reading).
    Only on request. The expected ids come from the vehicle's own parameters. Exact."""
    from spoc_fleet.core.rangefinders import instance_suffix

    prx = read_param(fc, "PRX1_TYPE")
    orient = {}
    for k in range(1, 11):
        kind = read_param(fc, f"RNGFND{instance_suffix(k)}_TYPE")
        if kind:
            orient[k - 1] = read_param(fc, f"RNGFND{instance_suffix(k)}_ORIENT")
    expected = {i for i, o in orient.items() if not (prx == 4 and o < 8)}
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1e5,
                   timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    seen: dict[int, object] = {}
    end = time.monotonic() + 10.0
    while time.monotonic() < end and not expected <= set(seen):
        m = fc.conn.recv_match(type="DISTANCE_SENSOR", blocking=True, timeout=0.5)
        if m is not None:
            seen[m.id] = m
    assert 0 in expected and expected <= set(seen), (fc.kind, sorted(expected), sorted(seen))
    for i, m in seen.items():
        if i >= 10 and prx == 4:
            assert m.orientation == i - 10 and m.type == mav.MAV_DISTANCE_SENSOR_LASER, (fc.kind, i, m)
        else:
            assert m.orientation == orient[i], (fc.kind, i, m.orientation)
    assert seen[0].orientation == 25  # the downward altitude sonar is instance 1


def set_param(fc: Fc, name: str, value: float, mav_type: int) -> None:
    fc.conn.mav.param_set_send(fc.sysid, 1, name.encode(), value, mav_type)
    recv(fc.conn, "PARAM_VALUE", 10.0, lambda m: m.param_id == name and abs(m.param_value - value) < 1e-6)


def hover(fc: Fc, alt_m: float = 3.0) -> None:
    """GUIDED, arm, NAV_TAKEOFF (ArduPilot's order) and wait until it hovers, still, at `alt_m`."""
    c, sysid = fc.conn, fc.sysid
    for msg_id in (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE):
        assert command(c, sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 5e4, timeout=10.0) == \
            mav.MAV_RESULT_ACCEPTED
    set_mode(fc, "GUIDED")
    assert command(c, sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(c, sysid, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m, timeout=10.0) == \
        mav.MAV_RESULT_ACCEPTED
    recv(c, "LOCAL_POSITION_NED", 90.0, lambda m: abs(m.z + alt_m) < 0.2 and abs(m.vz) < 0.15
         and math.hypot(m.vx, m.vy) < 0.15)


def fly_east(fc: Fc, seconds: float, accel_mps2: float = 1.0, on_msg=None):
    """Acceleration-only setpoints (type_mask 3135) east at 20 Hz for `seconds` of the vehicle's time; returns the
    last LOCAL_POSITION_NED seen (every message read is also given to `on_msg`)."""
    c, sysid = fc.conn, fc.sysid
    first = recv(c, "LOCAL_POSITION_NED", 5.0)
    last = first
    while last.time_boot_ms < first.time_boot_ms + seconds * 1000:
        c.mav.set_position_target_local_ned_send(0, sysid, 1, mav.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0,
                                                 0.0, accel_mps2, 0.0, 0, 0)
        time.sleep(0.05)
        while (m := c.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=False)) is not None:
            if m.get_type() == "LOCAL_POSITION_NED":
                last = m
            if on_msg is not None:
                on_msg(m)
    return last


@pytest.mark.parametrize("behaviour", [0, 2])
def test_heading_under_wp_yaw_behavior(fc, behaviour):
    """autoyaw.cpp default_mode: a setpoint without yaw (MAVSDK's 3135) holds the heading under WP_YAW_BEHAVIOR 0
    and turns the nose along the velocity under 2 (look ahead: once above ~1 m/s). Flying east (90 deg) for 4 s at
    0.5 m/s^2. Tolerances: under 0 the yaw stays within 5 deg of the hover heading; under 2 it ends within 20 deg
    of east."""
    set_param(fc, "WP_YAW_BEHAVIOR", float(behaviour), mav.MAV_PARAM_TYPE_INT8)
    hover(fc)
    yaws: list[float] = []
    start_yaw = recv(fc.conn, "ATTITUDE", 5.0).yaw
    fly_east(fc, 4.0, 0.5, lambda m: yaws.append(m.yaw) if m.get_type() == "ATTITUDE" else None)
    end_yaw = recv(fc.conn, "ATTITUDE", 5.0).yaw

    def off_deg(a, b):
        return abs(math.degrees(math.remainder(a - b, 2 * math.pi)))
    if behaviour == 0:
        assert max(off_deg(y, start_yaw) for y in yaws + [end_yaw]) < 5.0, (fc.kind, start_yaw, end_yaw)
    else:
        assert off_deg(start_yaw, math.pi / 2) > 45.0, (fc.kind, math.degrees(start_yaw))  # it had to turn
        assert off_deg(end_yaw, math.pi / 2) < 20.0, (fc.kind, math.degrees(end_yaw))
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_NAV_LAND, timeout=10.0) == mav.MAV_RESULT_ACCEPTED


def test_guid_timeout_keeps_the_last_acceleration_then_stops_in_guided(fc):
    """ModeGuided::accel_control_run: an acceleration target (type_mask 3135, what MAVSDK's set_acceleration_ned
    sends) is kept until GUID_TIMEOUT s after the last setpoint, then the targets are zeroed and the copter stops,
    still in GUIDED. Tolerances: 1.5 s after the last setpoint (inside a 3 s GUID_TIMEOUT) it is not slower than at
    the last setpoint; 6 s after the timeout it moves at under 0.5 m/s; the mode is GUIDED throughout."""
    c, sysid = fc.conn, fc.sysid
    set_param(fc, "GUID_TIMEOUT", 3.0, mav.MAV_PARAM_TYPE_REAL32)
    hover(fc)
    last = fly_east(fc, 1.0)
    stop_ms, v_stop = last.time_boot_ms, math.hypot(last.vx, last.vy)
    assert v_stop > 0.5, (fc.kind, v_stop)  # it followed the setpoints
    kept = recv(c, "LOCAL_POSITION_NED", 10.0, lambda m: m.time_boot_ms >= stop_ms + 1500)
    assert math.hypot(kept.vx, kept.vy) >= v_stop - 0.05, (fc.kind, v_stop, kept)
    stopped = recv(c, "LOCAL_POSITION_NED", 20.0, lambda m: m.time_boot_ms >= stop_ms + 9000)
    assert math.hypot(stopped.vx, stopped.vy) < 0.5, (fc.kind, stopped)
    hb = recv(c, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1)
    assert hb.custom_mode == MODES["GUIDED"], (fc.kind, hb.custom_mode)
    assert command(c, sysid, mav.MAV_CMD_NAV_LAND, timeout=10.0) == mav.MAV_RESULT_ACCEPTED


# ---- parameter set / get / reboot ---------------------------------------------------------------------------------
REBOOT = mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
STABILIZE = 0


def heartbeat(fc: Fc, timeout_s: float = 5.0):
    return recv(fc.conn, "HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1)


def link_dropped(conn, timeout_s: float) -> bool:
    """Read the real SITL's TCP link until the firmware closes it (EOF); False if it stays open `timeout_s`."""
    import select

    sock, end = conn.port, time.monotonic() + timeout_s
    sock.setblocking(False)
    while time.monotonic() < end:
        if select.select([sock], [], [], 0.05)[0]:
            try:
                if not sock.recv(65536):
                    return True
            except OSError:
                return True
    return False


def reboot(fc: Fc) -> float:
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 1) to an idle copter: ACCEPTED, then the vehicle is gone and comes
    back; returns the seconds from the ACK to the rebooted firmware's first HEARTBEAT. The real SITL re-executes and
    drops its TCP links (connect again); the simulated vehicle is silent on its UDP socket meanwhile."""
    assert command(fc.conn, fc.sysid, REBOOT, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED, fc.kind
    t_ack = time.monotonic()
    if fc.kind == "sitl":
        assert link_dropped(fc.conn, 10.0), "the real SITL kept its link after a reboot"
        fc.conn.close()
        end = time.monotonic() + 60.0
        while True:
            assert time.monotonic() < end, "the real SITL did not come back within 60 s"
            try:
                c = mavutil.mavlink_connection(fc.url, source_system=GCS, dialect="ardupilotmega", autoreconnect=False)
            except OSError:  # not listening yet
                time.sleep(0.05)
                continue
            try:
                if c.wait_heartbeat(timeout=0.5) is not None:
                    fc.conn = c
                    break
            except OSError:  # accepted by the old process in its last 0.2 s, then reset by its exec
                pass
            c.close()
    else:
        heartbeat(fc, 30.0)  # the first since the ACK: nothing is sent while it reboots
    return time.monotonic() - t_ack


def distance_sensor_ids(fc: Fc, seconds: float = 3.0) -> dict[int, int]:
    """id -> orientation of the DISTANCE_SENSORs that arrive within `seconds` (asked for at 10 Hz first)."""
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1e5,
                   timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    drain_until = time.monotonic() + 0.5  # what was on the way before
    while time.monotonic() < drain_until:
        fc.conn.recv_match(blocking=True, timeout=0.1)
    seen: dict[int, int] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = fc.conn.recv_match(type="DISTANCE_SENSOR", blocking=True, timeout=0.2)
        if m is not None:
            seen[m.id] = m.orientation
    return seen


def test_reboot_is_refused_while_armed(fc):
    """GCS_Common.cpp handle_preflight_reboot: "refuse reboot when armed" (MAV_RESULT_FAILED, no text), checked
    before param1 (so param1 0 is FAILED too, UNSUPPORTED once disarmed); the copter stays armed in GUIDED. Exact."""
    set_mode(fc, "GUIDED")
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(fc.conn, fc.sysid, REBOOT, 1, timeout=10.0) == mav.MAV_RESULT_FAILED, fc.kind
    assert command(fc.conn, fc.sysid, REBOOT, 0, timeout=10.0) == mav.MAV_RESULT_FAILED, fc.kind
    time.sleep(1.5)  # a reboot would have dropped the link by now (the real SITL: 0.2 s)
    hb = heartbeat(fc)
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == MODES["GUIDED"], (fc.kind, hb)
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    assert command(fc.conn, fc.sysid, REBOOT, 0, timeout=10.0) == mav.MAV_RESULT_UNSUPPORTED, fc.kind


def test_parameters_survive_a_reboot_and_boot_only_ones_apply_after_it(fc):
    """PARAM_SET, reboot, read back, as a ground station loading a file does. The reboot: ACK ACCEPTED, the vehicle
    gone, back disarmed in STABILIZE as the same system, every parameter kept, the SET_MESSAGE_INTERVAL rates gone,
    time_boot_ms counting from the reboot. RNGFND1_TYPE (the downward sonar, DISTANCE_SENSOR id 0): set to 0 it
    stops at once; set back it sends again only after the next reboot (drivers are found at boot). Tolerances: the
    first HEARTBEAT 0.5-30 s after the ACK (the real SITL: 1.2 s idle; the sim: ardupilot.REBOOT_S = 1.2 s);
    time_boot_ms after the reboot at most the wall time since the ACK + 0.5 s; values exact."""
    c = fc.conn
    for group in STREAM_GROUPS:  # no stream but what the test asks for (ArduPilot's default 0; kept over reboots)
        c.mav.param_set_send(fc.sysid, 1, f"MAV3_{group}".encode(), 0.0, mav.MAV_PARAM_TYPE_INT16)
    rng_type = read_param(fc, "RNGFND1_TYPE")
    assert rng_type and read_param(fc, "RNGFND1_ORIENT") == 25, fc.kind
    assert 0 in distance_sensor_ids(fc), fc.kind
    set_param(fc, "GUID_TIMEOUT", 2.5, mav.MAV_PARAM_TYPE_REAL32)
    set_param(fc, "RNGFND1_TYPE", 0.0, mav.MAV_PARAM_TYPE_INT8)
    assert 0 not in distance_sensor_ids(fc), f"{fc.kind}: a rangefinder set to TYPE 0 kept sending"
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5,
                   timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    before_ms = recv(fc.conn, "ATTITUDE", 5.0).time_boot_ms

    t0 = time.monotonic()
    gap_s = reboot(fc)
    assert 0.5 <= gap_s <= 30.0, (fc.kind, gap_s)
    hb = heartbeat(fc)
    assert (hb.get_srcSystem(), hb.custom_mode, hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) == \
        (fc.sysid, STABILIZE, 0), (fc.kind, hb)
    assert read_param(fc, "GUID_TIMEOUT") == 2.5 and read_param(fc, "RNGFND1_TYPE") == 0, fc.kind
    assert read_param(fc, "MAV3_EXTRA1") == 0, fc.kind
    assert fc.conn.recv_match(type="ATTITUDE", blocking=True, timeout=2.0) is None, \
        f"{fc.kind}: the ATTITUDE rate asked before the reboot outlived it"
    assert command(fc.conn, fc.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5,
                   timeout=10.0) == mav.MAV_RESULT_ACCEPTED
    after_ms = recv(fc.conn, "ATTITUDE", 5.0).time_boot_ms
    assert after_ms < before_ms and after_ms <= (time.monotonic() - t0) * 1000 + 500, (fc.kind, before_ms, after_ms)

    assert 0 not in distance_sensor_ids(fc), fc.kind
    set_param(fc, "RNGFND1_TYPE", rng_type, mav.MAV_PARAM_TYPE_INT8)
    assert read_param(fc, "RNGFND1_TYPE") == rng_type
    assert 0 not in distance_sensor_ids(fc), f"{fc.kind}: a rangefinder enabled without a reboot sent"
    reboot(fc)
    assert distance_sensor_ids(fc).get(0) == 25, fc.kind


def test_a_new_system_id_applies_at_once_and_after_a_reboot(fc):
    """GCS::update_send copies MAV_SYSID into the MAVLink system id every loop: the PARAM_VALUE confirming it comes
    from the new id, heartbeats follow, a reboot keeps it. Exact ids."""
    c = fc.conn
    c.mav.param_set_send(fc.sysid, 1, b"MAV_SYSID", 3.0, mav.MAV_PARAM_TYPE_INT16)
    echo = recv(c, "PARAM_VALUE", 10.0, lambda m: m.param_id == "MAV_SYSID")
    assert (echo.param_value, echo.get_srcSystem()) == (3.0, 3), fc.kind
    fc.sysid = 3
    assert recv(c, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1).get_srcSystem() == 3, fc.kind
    reboot(fc)
    assert heartbeat(fc).get_srcSystem() == 3, fc.kind
    set_param(fc, "MAV_SYSID", 1.0, mav.MAV_PARAM_TYPE_INT16)
    fc.sysid = 1
    assert recv(fc.conn, "HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1 and m.get_srcSystem() == 1)
