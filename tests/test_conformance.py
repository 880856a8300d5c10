"""Conformance: the same scripted exchanges against the simulated ArduPilot (`sim_bridge.mavlink`, stock copter-4.7
file) and the real ArduCopter SITL (V4.7.0-dev, its companion port TELEM2), over pymavlink. Where they differed, the
simulated vehicle was changed (arm refusals: MAV_RESULT_FAILED and "Arm: <MODE> mode not armable"; LAND accepted on
the ground). Tolerances are stated per check; times are the vehicle's own (time_boot_ms)."""

from __future__ import annotations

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


@dataclass
class Fc:
    kind: str  # "sim" or "sitl"
    conn: object
    sysid: int = 1


@pytest.fixture(params=["sim", pytest.param("sitl", marks=pytest.mark.slow)])  # each sitl case boots a SITL
def fc(request, ref3, mission, tmp_path):
    if request.param == "sim":
        with vehicles(ref3, mission, GCS, streams_hz=None) as make:
            _, (c,) = make("ardupilot", n=1, firmware="copter-4.7")
            yield Fc("sim", c)
        return
    arducopter, parm = request.getfixturevalue("arducopter"), request.getfixturevalue("arducopter_defaults")
    with ready_sitl(arducopter, parm, tmp_path / "fc", {"WP_YAW_BEHAVIOR": 0}) as (s, _pilot):
        c = mavutil.mavlink_connection(s.pymavlink_url(2), source_system=GCS, dialect="ardupilotmega")
        try:
            assert c.wait_heartbeat(timeout=30) is not None
            yield Fc("sitl", c)
        finally:
            c.close()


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
