"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED (position, velocity or acceleration by type_mask), applied in
GUIDED / OFFBOARD, the heading ArduPilot flies when a setpoint has no yaw, the setpoint-loss failsafe
(GUID_TIMEOUT: stop in GUIDED; PX4: hold), and lockstep, where a setpoint acts only as a tick's answer."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from . import ardupilot as ap
from .identity import GUIDED, HOLD, TAKEOFF

MASK_POS = 0b111
MASK_VEL = 0b111 << 3
MASK_ACC = 0b111 << 6
MASK_FORCE = 1 << 9
MASK_YAW = 1 << 10


class Offboard:
    """Setpoints in, targets to the world's flight controller, their timeout, and the lockstep answers."""

    def _init_offboard(self) -> None:
        self._following = False  # following setpoints (so their loss triggers the failsafe)
        self._last_setpoint_s = -math.inf
        self._pending_setpoint = None  # (kind, ned, yaw) last received, applied when the mode allows it
        self._accel_target = np.zeros(3)  # what GUIDED is applying now (POSITION_TARGET_LOCAL_NED)
        self.lockstep = False  # set by the runtime: setpoints act only as a tick's answer (see answered())
        self.lockstep_out = False  # this copter's agent missed a tick: its setpoints are ignored, so it holds
        self._tick_setpoints: list = []

    def _on_set_position_target_local_ned(self, m) -> None:
        checks = self.identity.guided_setpoint_checks
        if checks and self.mode not in (GUIDED, TAKEOFF):
            # GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned: "exit if vehicle is not in Guided mode"
            self.stats["setpoints_outside_guided"] += 1
            return
        if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            self.stats["setpoints_unsupported_frame"] += 1
            if checks:
                self._guided_stop()  # same handler: unsupported frame -> mode_guided.init(true): stop at once
            return
        mask = int(m.type_mask)
        if checks and mask & MASK_FORCE and not mask & MASK_ACC:
            self.stats["setpoints_unsupported_mask"] += 1
            self._guided_stop()  # force-set acceleration is not supported: input not valid -> stop
            return
        yaw = None if mask & MASK_YAW else float(m.yaw)
        if not mask & MASK_POS:
            kind, ned = "position", np.array([m.x, m.y, m.z], float) + self.home_ned
        elif not mask & MASK_VEL:
            kind, ned = "velocity", np.array([m.vx, m.vy, m.vz], float)
        elif not mask & MASK_ACC and not mask & MASK_FORCE:
            kind, ned = "acceleration", np.array([m.afx, m.afy, m.afz], float)
        else:
            self.stats["setpoints_unsupported_mask"] += 1
            return
        if not (np.all(np.isfinite(ned)) and (yaw is None or math.isfinite(yaw))):
            # ArduPilot does not filter NaN here (it would fly it); the sim counts and drops it (docs say so)
            self.stats["setpoints_not_finite"] += 1
            return
        self.stats["setpoints"] += 1
        if self.lockstep:
            self._lockstep_received(kind, ned, yaw)
            return
        self._last_setpoint_s = self.time_s
        self._pending_setpoint = (kind, ned, yaw)
        self._apply_setpoint()

    @property
    def setpoint_timeout_s(self) -> float:
        """How long a velocity/acceleration target is kept without a new one: GUID_TIMEOUT (ArduPilot) or 0.5 s."""
        return self.identity.setpoint_timeout_s(self.params)

    def _guided_stop(self) -> None:
        """ModeGuided::init(true): zero the targets; the copter stops and holds, still in GUIDED."""
        self._pending_setpoint = None
        self._accel_target = np.zeros(3)
        if self._following or self.mode == GUIDED:
            self.vehicle.hold()
        self._following = False

    def _auto_yaw(self, yaw):
        """ArduPilot's heading when the setpoint ignores yaw (ardupilot.auto_yaw_target); None holds it."""
        if yaw is not None or not self.identity.auto_yaw:
            return yaw
        st = self._st()
        return ap.auto_yaw_target(int(self.params.get("WP_YAW_BEHAVIOR") or 0), st.velocity_ned,
                                  float(self.params.get("WPNAV_SPEED") or 1000.0), float(st.attitude_rpy_rad[2]))

    def _apply_setpoint(self) -> None:
        """Follow the latest setpoint when the mode lets setpoints steer the copter."""
        if self._pending_setpoint is None or self.mode != GUIDED:
            return
        if self.time_s - self._last_setpoint_s > self.setpoint_timeout_s:
            return
        st = self.vehicle.state()
        if not st.armed or st.mode == "takeoff":
            return  # ArduPilot ignores guided targets until its take-off completes
        kind, ned, yaw = self._pending_setpoint
        yaw = self._auto_yaw(yaw)
        self._accel_target = ned.copy() if kind == "acceleration" else np.zeros(3)
        if kind == "position":
            self.vehicle.set_position_target(ned, yaw)
        elif kind == "velocity":
            self.vehicle.set_velocity_target(ned, yaw)
        else:
            self.vehicle.set_acceleration_target(ned, yaw)
        self._following = True

    def _setpoint_failsafe(self, time_s: float) -> None:
        """After a physics step: setpoints lost for the setpoint timeout stop the copter (ArduPilot, in GUIDED) or
        hold it (PX4); while they flow, an auto-yaw target is re-aimed along the velocity."""
        if self._following and time_s - self._last_setpoint_s > self.setpoint_timeout_s:
            self.stats["setpoint_timeouts"] += 1
            if self.identity.setpoint_timeout_mode == GUIDED:
                # ModeGuided::accel_control_run: after get_timeout_ms() the velocity and acceleration targets are
                # zeroed: the copter stops and stays in GUIDED, silently
                self._guided_stop()
            else:  # PX4 leaves offboard for hold
                self._following = False
                self.vehicle.hold()
                self.mode = HOLD
                self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_WARNING, b"Setpoint timeout: holding"))
        elif self._following and self.identity.auto_yaw and self._pending_setpoint is not None \
                and self._pending_setpoint[2] is None:
            self._apply_setpoint()  # the auto-yaw target follows the velocity (WP_YAW_BEHAVIOR)

    def _lockstep_received(self, kind, ned, yaw) -> None:
        """Lockstep: a setpoint is only recorded; the runtime applies the one the agent answered the tick with.

        So MAVSDK's own resends (every 50 ms of wall time, possibly of the previous value) never steer the copter.
        """
        if self.lockstep_out:
            self.stats["setpoints_out_of_lockstep"] += 1
            return
        self._last_setpoint_s = self.time_s
        self._pending_setpoint = (kind, ned, yaw)
        self._tick_setpoints.append((kind, ned, yaw))

    def begin_tick(self) -> None:
        """A new control tick: forget the setpoints received for the previous one."""
        self._tick_setpoints = []

    def has_setpoint(self, accel_ned) -> bool:
        """Has this tick brought, over MAVLink, the acceleration setpoint `accel_ned` (compared as float32)?"""
        want = np.asarray(accel_ned, np.float32)
        return any(k == "acceleration" and np.array_equal(np.asarray(n, np.float32), want)
                   for k, n, _ in self._tick_setpoints)

    def answered(self, accel_ned) -> bool:
        """Apply the agent's answer to this tick: the acceleration setpoint it sent (as received over MAVLink)."""
        want = np.asarray(accel_ned, np.float32)
        for kind, ned, yaw in reversed(self._tick_setpoints):
            if kind == "acceleration" and np.array_equal(np.asarray(ned, np.float32), want):
                self._last_setpoint_s = self.time_s
                self._pending_setpoint = (kind, ned, yaw)
                self._apply_setpoint()
                return True
        return False

    HANDLERS = {mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_set_position_target_local_ned}
