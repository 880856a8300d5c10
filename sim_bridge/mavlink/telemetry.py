"""The telemetry messages, built from the world's state of the copter: HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT (flat earth around the origin), ATTITUDE, HOME_POSITION,
AUTOPILOT_VERSION and ArduPilot's POSITION_TARGET_LOCAL_NED and EKF_STATUS_REPORT. Each builder returns a list
(empty when the identity does not send it); `streams.Streams` decides when."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from .identity import GUIDED, LAND, TAKEOFF
from .offboard import MASK_POS, MASK_VEL, MASK_YAW

EARTH_RADIUS_M = 6_378_137.0
SENSORS_OK = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
              | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
              | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
              | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
              | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS
              | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)
EKF_HEALTHY = (mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_REL
               | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS | mav.EKF_PRED_POS_HORIZ_REL | mav.EKF_PRED_POS_HORIZ_ABS)


class Telemetry:
    """Builders of the state messages (the vehicle's `_builders` table)."""

    def _position_target_local_ned(self):
        """GCS_MAVLINK_Copter::send_position_target_local_ned in GUIDED acceleration control: the target applied."""
        if mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED not in self.identity.extra_messages or self.mode != GUIDED:
            return []
        ax, ay, az = (float(a) for a in self._accel_target)
        mask = MASK_POS | MASK_VEL | MASK_YAW | (1 << 11)
        return [self.mav.position_target_local_ned_encode(self._boot_ms(), mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0,
                                                          0, 0, 0, ax, ay, az, 0, 0)]

    def _ekf_status_report(self):
        """AP_NavEKF3 send_status_report: the EKF's solution flags; the sim's estimate is its truth, always good."""
        if mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT not in self.identity.extra_messages:
            return []
        return [self.mav.ekf_status_report_encode(EKF_HEALTHY, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)]

    def _boot_ms(self) -> int:
        return int((self.time_s - self._boot_s) * 1000.0) & 0xFFFFFFFF

    def _st(self):
        st = getattr(self, "_state", None)
        return st if st is not None else self.vehicle.state()

    def _heartbeat(self):
        st = self._st()
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode == GUIDED:
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if st.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if st.armed else mav.MAV_STATE_STANDBY
        return [self.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, self.identity.autopilot, base,
                                          self.identity.custom_mode(self.mode), status)]

    def _sys_status(self):
        errors = self.stats["bad_frames"] + self.stats["truncated_frames"] + self.stats["parse_errors"]
        return [self.mav.sys_status_encode(SENSORS_OK, SENSORS_OK, SENSORS_OK, 0, 11100, -1, 100, 0,
                                           min(errors, 65535), 0, 0, 0, 0)]

    def _extended_sys_state(self):
        st = self._st()
        if st.on_ground:
            landed = mav.MAV_LANDED_STATE_ON_GROUND
        elif self.mode == TAKEOFF:
            landed = mav.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == LAND:
            landed = mav.MAV_LANDED_STATE_LANDING
        else:
            landed = mav.MAV_LANDED_STATE_IN_AIR
        return [self.mav.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, landed)]

    def _local_position_ned(self):
        st = self._st()
        x, y, z = (np.asarray(st.position_ned, float) - self.home_ned).tolist()
        vx, vy, vz = np.asarray(st.velocity_ned, float).tolist()
        return [self.mav.local_position_ned_encode(self._boot_ms(), x, y, z, vx, vy, vz)]

    def _lat_lon_alt(self, ned):
        lat0, lon0, alt0 = self.origin_lla
        lat = lat0 + math.degrees(ned[0] / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 - ned[2]) * 1000.0))

    def _global_position_int(self):
        st = self._st()
        pos = np.asarray(st.position_ned, float)
        lat, lon, alt = self._lat_lon_alt(pos)
        rel = int(round((self.home_ned[2] - pos[2]) * 1000.0))
        v = np.clip(np.round(np.asarray(st.velocity_ned, float) * 100.0), -32767, 32767).astype(int).tolist()
        hdg = int(round(math.degrees(float(st.attitude_rpy_rad[2])) * 100.0)) % 36000
        return [self.mav.global_position_int_encode(self._boot_ms(), lat, lon, alt, rel, v[0], v[1], v[2], hdg)]

    def _attitude(self):
        st = self._st()
        r, p, y = (float(a) for a in st.attitude_rpy_rad)
        y = math.atan2(math.sin(y), math.cos(y))
        wx, wy, wz = (float(w) for w in st.body_rates_rad_s)
        return [self.mav.attitude_encode(self._boot_ms(), r, p, y, wx, wy, wz)]

    def _home_position(self):
        lat, lon, alt = self._lat_lon_alt(self.home_ned)
        return [self.mav.home_position_encode(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                              int(self.time_s * 1e6))]

    def _autopilot_version(self):
        sw = self.flight_sw_version
        uid = (0x5350_4F43 << 16) | self.sysid  # "SPOC" + system id
        return [self.mav.autopilot_version_encode(self.identity.capabilities, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                  0, 0, uid, [0] * 18)]

    BUILDERS = {
        mav.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mav.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mav.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mav.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
        mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
        mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status_report,
    }
