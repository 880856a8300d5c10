"""What the simulated ArduPilot Copter does the way ArduPilot does it, driven by ArduPilot's own parameters.

Each function names the ArduPilot source it follows. Read from ArduPilot master (ArduCopter/mode_guided.cpp
@ 0013253, ArduCopter/autoyaw.cpp @ 030714a, libraries/GCS_MAVLink/GCS_Common.cpp, ArduCopter/GCS_Mavlink.cpp);
the logic has stood since Copter 4.1-4.2 and holds for the 4.5 / 4.6 the FINken runs.
The vehicle (`vehicle.py`) calls these; the PX4 identity does not.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from spoc_fleet.core.firmware import FIRMWARE

from .params import ParamEntry

REAL32, INT8, INT16 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16

# The companion computer sits on TELEM2 = SERIAL2, the third MAVLink port: its stream rates are SR2_*
# (ArduCopter/GCS_Mavlink.cpp, GCS_MAVLINK_Parameters::var_info: every SRn_* defaults to 0 = nothing streamed).
STREAM_PREFIX = "SR2_"



def companion_names(firmware: str) -> tuple[str, str]:
    """(stream-rate prefix of the companion's SERIAL2 link, GCS-id parameter) as `firmware` spells them."""
    from spoc_fleet.core.fc_params import COMPANION_SERIAL, Naming

    n = Naming(FIRMWARE[firmware].spells_like)  # the fork is a 4.x-era ArduPilot
    return n.stream_prefix(COMPANION_SERIAL), n.gcs_sysid


def sysid_param(firmware: str) -> str:
    """The vehicle's own system-id parameter as `firmware` spells it (MAV_SYSID in 4.7, SYSID_THISMAV before)."""
    from spoc_fleet.core.fc_params import Naming

    return Naming(FIRMWARE[firmware].spells_like).sysid


# MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as ArduPilot handles it (libraries/GCS_MAVLink/GCS_Common.cpp
# GCS_MAVLINK::handle_preflight_reboot, ArduPilot/ardupilot @ 0009b323): refused with MAV_RESULT_FAILED (no text)
# while armed unless COMMAND_INT.y (COMMAND_LONG param6) is this magic, checked before param1; param1 must be
# 1 (REBOOT_SHUTDOWN_ACTION_REBOOT) or 3 (reboot to the bootloader; SITL re-executes for both), else UNSUPPORTED;
# then the ACK, AP_Vehicle::reboot: 200 ms, and the process re-executes. Measured on the real ArduCopter SITL
# (V4.7.0-dev 90700977): ACK ACCEPTED in 5 ms, TCP links dropped 0.20 s after it, first HEARTBEAT 1.20-1.21 s after
# it, disarmed, STABILIZE, parameters kept, SET_MESSAGE_INTERVAL rates gone, time_boot_ms from 0 again.
FORCE_REBOOT_MAGIC = 20190226
REBOOT_ACTIONS = (1.0, 3.0)
REBOOT_S = 1.2  # wall seconds from the ACK to the first HEARTBEAT of the rebooted firmware (the measured 1.20-1.21 s)
# What ArduPilot reads only at boot, of what the simulated vehicle models: PRX1_TYPE (RebootRequired in apm.pdef.xml:
# the proximity backend is chosen in AP_Proximity::init) and each RNGFNDn_TYPE (not so marked, but drivers are
# detected in RangeFinder::init only: measured on the real SITL, a TYPE set from 0 to 2 sends no DISTANCE_SENSOR
# until a reboot, while a TYPE set to 0 stops that instance at once, RangeFinder::update "allow user to disable a
# rangefinder at runtime")
PROXIMITY_TYPE = "PRX1_TYPE"


def takeoff_param(firmware: str, identity) -> tuple[str, float]:
    """(parameter, its unit in m) of the take-off altitude a NAV_TAKEOFF without one climbs to
    (ModeGuided::do_user_takeoff_start via g.pilot_takeoff_alt): the identity's (PILOT_TKOFF_ALT in cm), except
    that stock 4.7 spells it PILOT_TKO_ALT_M, in m (Naming.takeoff_alt)."""
    from spoc_fleet.core.fc_params import STOCK_FIRMWARES, Naming

    if firmware in STOCK_FIRMWARES and Naming(firmware).metres:
        return Naming(firmware).takeoff_alt, 1.0
    return identity.takeoff_param, identity.takeoff_param_to_m


# The release a stock firmware's simulated vehicle reports in AUTOPILOT_VERSION: the one whose parameter facts it
# serves (core.firmware's rows). The fork keeps its identity's version.
STOCK_RELEASES = {n: f.release for n, f in FIRMWARE.items() if f.stock and f.release}


def flight_sw_version(firmware: str, identity) -> int:
    """AUTOPILOT_VERSION.flight_sw_version of a vehicle flying `firmware`: the stock release it stands for, else the
    identity's."""
    from .identity import _version  # identity.py reads this module's tables at import

    return _version(*STOCK_RELEASES[firmware]) if firmware in STOCK_RELEASES else identity.flight_sw_version


# Firmware defaults the behaviour below depends on; the exported parameters (served after these) override them.
# (name, default, type, where ArduPilot defines it)
FIRMWARE_DEFAULTS: tuple[tuple[str, float, int, str], ...] = (
    ("WP_YAW_BEHAVIOR", 2, INT8, "ArduCopter/Parameters.cpp: WP_YAW_BEHAVIOR_DEFAULT = LOOK_AT_NEXT_WP_EXCEPT_RTL"),
    ("GUID_TIMEOUT", 3.0, REAL32, "ArduCopter/Parameters.cpp g2.guided_timeout, default 3 s, range 0.1-5"),
    ("WPNAV_SPEED", 1000.0, REAL32, "libraries/AC_WPNav/AC_WPNav.h WPNAV_WP_SPEED 1000 cm/s"),
    ("PRX1_TYPE", 0, INT8, "libraries/AP_Proximity/AP_Proximity_Params.cpp: 0 = none, 4 = RangeFinder"),
    ("FS_GCS_ENABLE", 0, INT8, "ArduCopter/Parameters.cpp: 0 = disabled"),
    ("FS_GCS_TIMEOUT", 5.0, REAL32, "ArduCopter/Parameters.cpp g2.fs_gcs_timeout, 5 s"),
    ("SYSID_MYGCS", 255, INT16, "ArduCopter/Parameters.cpp: the GCS whose heartbeats the GCS failsafe watches"),
    (STREAM_PREFIX + "EXT_STAT", 0, INT16, "GCS_MAVLINK_Parameters: SYS_STATUS, ..."),
    (STREAM_PREFIX + "POSITION", 0, INT16, "GCS_MAVLINK_Parameters: GLOBAL_POSITION_INT, LOCAL_POSITION_NED"),
    (STREAM_PREFIX + "EXTRA1", 0, INT16, "GCS_MAVLINK_Parameters: ATTITUDE, ..."),
    (STREAM_PREFIX + "EXTRA3", 0, INT16, "GCS_MAVLINK_Parameters: DISTANCE_SENSOR, EKF_STATUS_REPORT, ..."),
)

# ArduCopter/GCS_Mavlink.cpp STREAM_*_msgs: which stream group (SRn_ parameter) a message belongs to.
# Messages in no group (EXTENDED_SYS_STATE, HOME_POSITION, POSITION_TARGET_LOCAL_NED here) come only when
# MAV_CMD_SET_MESSAGE_INTERVAL / REQUEST_MESSAGE ask for them.
STREAM_GROUPS: dict[str, tuple[int, ...]] = {
    "EXT_STAT": (mav.MAVLINK_MSG_ID_SYS_STATUS,),
    "POSITION": (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    "EXTRA1": (mav.MAVLINK_MSG_ID_ATTITUDE,),
    "EXTRA3": (mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT),
}
# REQUEST_DATA_STREAM's stream ids (MAV_DATA_STREAM_*) -> group (GCS_Common.cpp handle_request_data_stream)
DATA_STREAM_GROUPS = {mav.MAV_DATA_STREAM_EXTENDED_STATUS: "EXT_STAT", mav.MAV_DATA_STREAM_POSITION: "POSITION",
                      mav.MAV_DATA_STREAM_EXTRA1: "EXTRA1", mav.MAV_DATA_STREAM_EXTRA3: "EXTRA3"}

# libraries/AP_Proximity: PROXIMITY_SENSOR_ID_START 10, PROXIMITY_MAX_DIRECTION 8; PRX1_TYPE 4 = RangeFinder
PROXIMITY_SENSOR_ID_START = 10
PROXIMITY_MAX_DIRECTION = 8
PRX_TYPE_RANGEFINDER = 4

WP_YAW_NONE, WP_YAW_LOOK_AT_NEXT_WP, WP_YAW_EXCEPT_RTL, WP_YAW_LOOK_AHEAD = 0, 1, 2, 3
YAW_LOOK_AHEAD_MIN_SPEED_MPS = 1.0  # ArduCopter/config.h YAW_LOOK_AHEAD_MIN_SPEED 100 cm/s


def firmware_params() -> list[ParamEntry]:
    return [ParamEntry(name, float(value), mav_type) for name, value, mav_type, _src in FIRMWARE_DEFAULTS]


def gcs_heartbeat_lost(sim_age_s: float, wall_age_s: float, timeout_s: float) -> bool:
    """Copter::failsafe_gcs_check: no heartbeat from our GCS for FS_GCS_TIMEOUT. ArduPilot measures it on its own
    clock (AP_HAL::millis, the sim's time here); the agent's MAVSDK beats at 1 Hz of wall time. A simulated
    world runs faster (--speed k, lockstep at --speed 0) or slower than that, so the heartbeat is lost only once
    it is overdue on both clocks: a live agent never looks silent because the world ran fast, and a stalled world
    never lands a copter whose sim time stood still."""
    return sim_age_s > timeout_s and wall_age_s > timeout_s


def guided_timeout_s(params) -> float:
    """ModeGuided::get_timeout_ms(): MAX(GUID_TIMEOUT, 0.1) s without a velocity/acceleration target, then stop."""
    v = params.get("GUID_TIMEOUT")
    return max(3.0 if v is None else float(v), 0.1)


def auto_yaw_target(behaviour: int, vel_ne, wpnav_speed_cms: float, yaw_now_rad: float) -> float | None:
    """The heading GUIDED flies when the setpoint ignores yaw (MAVSDK's 3135), or None to hold it.

    ModeGuided::set_yaw_state (no yaw, no rate) -> AutoYaw::set_mode_to_default(false) -> default_mode():
    WP_YAW_BEHAVIOR 0 -> HOLD; 1, 2 -> LOOK_AT_NEXT_WP, whose yaw_cd() is AC_PosControl::get_yaw_cd(), set by
    calculate_yaw_and_rate_yaw() to the desired velocity's bearing once that exceeds 5 % of the horizontal
    speed limit (WPNAV_SPEED in GUIDED, ModeGuided::pva_control_start); 3 -> LOOK_AHEAD, the velocity's
    bearing above YAW_LOOK_AHEAD_MIN_SPEED. The sim takes the copter's velocity for ArduPilot's desired
    (kinematically integrated) velocity.
    """
    vn, ve = float(vel_ne[0]), float(vel_ne[1])
    speed = math.hypot(vn, ve)
    if behaviour == WP_YAW_NONE:
        return None
    if behaviour == WP_YAW_LOOK_AHEAD:
        threshold = YAW_LOOK_AHEAD_MIN_SPEED_MPS
    else:  # 1, 2 and unknown values (default branch of default_mode) -> LOOK_AT_NEXT_WP
        threshold = 0.05 * wpnav_speed_cms / 100.0
    if speed <= threshold:
        return None
    return math.atan2(ve, vn)


def proximity_sectors(readings) -> dict[int, float]:
    """AP_Proximity_RangeFinder: each horizontal rangefinder (ORIENT 0-7) fills its 45 deg sector, nearest
    reading wins; a reading at or beyond its max range is no obstacle. `readings`: (orient, distance_m, max_m).
    Returns sector -> distance for the sectors with a valid reading."""
    out: dict[int, float] = {}
    for orient, dist, max_m in readings:
        if 0 <= orient < PROXIMITY_MAX_DIRECTION and dist < max_m:
            out[orient] = min(dist, out.get(orient, math.inf))
    return out
