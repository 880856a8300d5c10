"""Commands and modes: COMMAND_LONG / COMMAND_INT (each ACKed to its sender), SET_MODE, arm / disarm, take-off,
land, DO_SET_MODE, REQUEST_MESSAGE, and the mode switch every one of them goes through.

A refusal is the identity's: ArduPilot answers MAV_RESULT_FAILED with "Arm: <reason>", PX4 DENIED with
"PreArm: ..." (`identity.Identity`). The reboot command is `reboot.Reboot`'s, the message-interval one
`streams.Streams`'."""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from .identity import BRAKE, GUIDED, HOLD, IDLE, LAND, TAKEOFF

log = logging.getLogger("sim_bridge.mavlink")

FORCE_DISARM_MAGIC = 21196


class Commands:
    """Command dispatch (the vehicle's `_commands` table), arming, take-off and flight modes."""

    def _on_command_long(self, m) -> None:
        if getattr(m, "target_component", 0) not in (0, mav.MAV_COMP_ID_AUTOPILOT1):
            self.stats["for_other_components"] += 1
            return
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m, m.command, p)

    def _on_command_int(self, m) -> None:
        if getattr(m, "target_component", 0) not in (0, mav.MAV_COMP_ID_AUTOPILOT1):
            self.stats["for_other_components"] += 1
            return
        p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(m, m.command, p)

    def _command(self, m, command: int, p) -> None:
        self.stats["commands"] += 1
        handler = self._commands.get(command)
        if handler is None:
            result = mav.MAV_RESULT_UNSUPPORTED
            self.stats["unsupported_commands"] += 1
        else:
            try:
                result = handler(self, p)
            except Exception as exc:  # a value the handler did not expect: refuse, never crash
                self.stats["handler_errors"] += 1
                log.warning("copter %d: command %d failed: %s", self.copter_id, command, exc)
                result = mav.MAV_RESULT_FAILED
        self._send(self.mav.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if self._reboot_after_ack:  # handle_preflight_reboot sends its ACK first, then reboots
            self._reboot_after_ack = False
            self._begin_reboot()

    def _on_set_mode(self, m) -> None:
        ok = (m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self._set_mode(
            self.identity.mode_for_custom(m.custom_mode))
        result = mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED
        self._send(self.mav.command_ack_encode(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, m.get_srcSystem(),
                                               m.get_srcComponent()))

    def _on_mission_request_list(self, m) -> None:
        """No missions here: an empty list, so a ground station's mission download ends at once."""
        self._send(self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                 getattr(m, "mission_type", 0)))

    def _cmd_arm_disarm(self, p) -> int:
        if p[0] == 1:
            ident = self.identity
            if self.mode in ident.unarmable_modes:
                reason = ident.arm_mode_text.format(self.mode.name)
            else:
                ok, reason = self.vehicle.arm()
                if ok:
                    return mav.MAV_RESULT_ACCEPTED
            return self._deny(ident.arm_text.format(reason), ident.arm_refused_result)
        if p[0] == 0:
            ok, reason = self.vehicle.disarm(force=_int(p[1]) == FORCE_DISARM_MAGIC)
            if not ok:
                return self._deny(f"Disarm denied: {reason}")
            self._disarmed()
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_DENIED

    def _disarmed(self) -> None:
        """After a disarm: ArduPilot keeps its mode (LAND after a landing, GUIDED, ...; TAKEOFF is GUIDED), PX4 idles."""
        if not self.identity.disarm_keeps_mode:
            self.mode = IDLE
        elif self.mode == TAKEOFF:
            self.mode = GUIDED
        self._following = False

    def _cmd_takeoff(self, p) -> int:
        if self.identity.takeoff_needs_guided and self.mode != GUIDED:
            return self._deny("Takeoff: switch to GUIDED first")
        alt = p[6]
        if self.identity.takeoff_alt_amsl:  # PX4: param 7 is AMSL; NaN means "use MIS_TAKEOFF_ALT"
            alt = alt - self.origin_lla[2] + self.home_ned[2] if math.isfinite(alt) else math.nan
        if not (math.isfinite(alt) and alt > 0):
            alt = self.takeoff_alt_m
        return self._takeoff(alt)

    def _takeoff(self, alt_m: float) -> int:
        st = self.vehicle.state()
        if not st.armed:
            return self._deny("Takeoff: not armed")
        if not st.on_ground:
            return self._deny("Takeoff: already flying")
        ok, reason = self.vehicle.takeoff(float(alt_m))
        if not ok:
            return self._deny(f"Takeoff: {reason}")
        self.mode = TAKEOFF
        self._following = False
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_land(self, p) -> int:
        return mav.MAV_RESULT_ACCEPTED if self._set_mode(LAND) else mav.MAV_RESULT_DENIED

    def _cmd_do_set_mode(self, p) -> int:
        if not _int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_UNSUPPORTED
        wanted = self.identity.mode_for(_int(p[1]), _int(p[2]))
        if wanted is None:
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED if self._set_mode(wanted) else mav.MAV_RESULT_DENIED

    def _cmd_request_message(self, p) -> int:
        builder = self._builders.get(_int(p[0], -1))
        if builder is None:
            return mav.MAV_RESULT_UNSUPPORTED
        for msg in builder(self):
            self._send(msg)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_autopilot_capabilities(self, p) -> int:
        self._send(self._autopilot_version()[0])
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, p) -> int:
        self._send(self._home_position()[0])
        return mav.MAV_RESULT_ACCEPTED

    def _deny(self, reason: str, result: int = mav.MAV_RESULT_DENIED) -> int:
        self.stats["denied"] += 1
        self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_WARNING, reason[:50].encode()))
        return result

    @property
    def takeoff_alt_m(self) -> float:
        v = self.params.get(self.takeoff_param)
        if v is None:
            return self.default_takeoff_alt_m
        return v * self.takeoff_param_to_m

    def _set_mode(self, wanted: str | None) -> bool:
        """Switch the flight mode; False when the vehicle refuses it in its state."""
        if wanted is None:
            return False
        st = self.vehicle.state()
        flying = st.armed and not st.on_ground
        if wanted == IDLE:
            if flying:
                return False
        elif wanted == TAKEOFF:  # PX4 AUTO.TAKEOFF asked as a mode
            return self._takeoff(self.takeoff_alt_m) == mav.MAV_RESULT_ACCEPTED
        elif wanted == GUIDED:
            if self.identity.guided_entry_clears_targets:
                self._pending_setpoint = None  # ModeGuided::init: zero velocity and acceleration targets
            if self.identity.offboard_needs_setpoints and \
                    self.time_s - self._last_setpoint_s > self.setpoint_timeout_s:
                self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_WARNING, b"Offboard: no setpoints"))
                return False
            self.mode = GUIDED
            if flying:
                self.vehicle.hold()  # GUIDED without a target holds position
            self._following = False
            self._apply_setpoint()
            return True
        elif wanted in (HOLD, BRAKE):
            if flying:
                self.vehicle.hold()
        elif wanted == LAND:  # ModeLand::init accepts it on the ground, disarmed too (nothing to land then)
            if st.armed:
                self.vehicle.land()
        self.mode = wanted
        self._following = False
        return True

    HANDLERS = {
        mav.MAVLINK_MSG_ID_COMMAND_LONG: _on_command_long,
        mav.MAVLINK_MSG_ID_COMMAND_INT: _on_command_int,
        mav.MAVLINK_MSG_ID_SET_MODE: _on_set_mode,
        mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _on_mission_request_list,
    }
    COMMANDS = {
        mav.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm_disarm,
        mav.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mav.MAV_CMD_NAV_LAND: _cmd_land,
        mav.MAV_CMD_DO_SET_MODE: _cmd_do_set_mode,
        mav.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_autopilot_capabilities,
        mav.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    }


def _int(x, default: int = 0) -> int:
    """A float command parameter as an integer; NaN / inf (\"unused\") give `default`."""
    return int(x) if isinstance(x, (int, float)) and math.isfinite(x) else default
