"""Which messages the vehicle streams and how often: the default set (PX4) or ArduPilot's stream groups (SRn_ /
MAVn_ rates, REQUEST_DATA_STREAM), SET_MESSAGE_INTERVAL per message, and sending what is due in sim time.

The messages themselves are built by `telemetry.Telemetry` and `distance_sensors.DistanceSensors` (the vehicle's
`_builders` table)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from . import ardupilot as ap
from .commands import _int
from .identity import APM_EXTRA_MESSAGES

# Streams and their default intervals (s). SET_MESSAGE_INTERVAL changes them per message id.
DEFAULT_INTERVALS_S = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: None,  # the sonar update rate, set by the vehicle
}
# messages not in the default set: only an identity's extra_messages sends them, when asked
ON_REQUEST_ONLY = APM_EXTRA_MESSAGES
MIN_INTERVAL_S = 0.002  # streams faster than 500 Hz are clamped


class Streams:
    """Per-message intervals (default, stream group, or asked for) and the sending of what is due."""

    def _init_streams(self, sonar_interval_s: float) -> None:
        self._sonar_interval_s = sonar_interval_s
        self._interval_override: dict[int, float | None] = {}  # SET_MESSAGE_INTERVAL, per message id
        self._next_due = {m: 0.0 for m in (*DEFAULT_INTERVALS_S, *ON_REQUEST_ONLY)}
        self._refresh_intervals()

    def _cmd_set_message_interval(self, p) -> int:
        """GCS_MAVLINK::handle_command_set_message_interval: interval in us, 0 = the default, -1 = off."""
        mid, interval_us = _int(p[0], -1), p[1]
        if not math.isfinite(interval_us):
            return mav.MAV_RESULT_DENIED
        if mid not in self._next_due or (mid == mav.MAVLINK_MSG_ID_DISTANCE_SENSOR and not self.sensors) or \
                (mid in ON_REQUEST_ONLY and mid not in self.identity.extra_messages):
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self._interval_override[mid] = None
        elif interval_us == 0:
            self._interval_override.pop(mid, None)
        else:
            self._interval_override[mid] = max(interval_us * 1e-6, MIN_INTERVAL_S)
        self._refresh_intervals()
        self._next_due[mid] = self.time_s
        return mav.MAV_RESULT_ACCEPTED

    def _default_interval(self, mid: int) -> float | None:
        if mid == mav.MAVLINK_MSG_ID_DISTANCE_SENSOR and not self.sensors:
            return None
        if not self.identity.stream_groups:  # PX4 streams its default set on every link
            if mid in ON_REQUEST_ONLY:
                return None
            d = DEFAULT_INTERVALS_S[mid]
            return d if d is not None else self._sonar_interval_s
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return 1.0  # GCS_MAVLINK::update_send: HEARTBEAT at 1 Hz on every link, whatever the stream rates
        # ArduPilot: the message's stream group rate SR2_<group> in Hz (0 = not streamed, the default)
        for group, ids in ap.STREAM_GROUPS.items():
            if mid in ids:
                rate = self.params.get(self.stream_prefix + group) or 0.0
                return 1.0 / rate if rate > 0 else None
        return None  # in no stream group: only when SET_MESSAGE_INTERVAL asks

    def _refresh_intervals(self) -> None:
        self._intervals = {mid: (self._interval_override[mid] if mid in self._interval_override
                                 else self._default_interval(mid)) for mid in self._next_due}

    def _on_request_data_stream(self, m) -> None:
        """GCS_MAVLINK::handle_request_data_stream: set a stream group's rate (all groups for id 0); stop = 0 Hz."""
        if not self.identity.stream_groups:
            self.stats["unhandled_messages"] += 1
            return
        rate = int(m.req_message_rate) if m.start_stop else 0
        groups = ap.STREAM_GROUPS if m.req_stream_id == mav.MAV_DATA_STREAM_ALL else \
            [g for g in (ap.DATA_STREAM_GROUPS.get(m.req_stream_id),) if g]
        for g in groups:
            self.params.set(self.stream_prefix + g, float(rate), mav.MAV_PARAM_TYPE_INT16)
        self._refresh_intervals()

    def keepalive(self) -> None:
        """While the lockstep clock stands still: send every enabled stream now (the link stays alive in wall time)."""
        if self.rebooting:
            return
        for mid, interval in self._intervals.items():
            if interval is not None and mid != mav.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                for msg in self._builders[mid](self):
                    self._send(msg)

    def _send_due(self, time_s: float) -> None:
        """Send every stream whose next time has come (in sim time); a late one is not sent twice."""
        for mid, interval in self._intervals.items():
            if interval is None or time_s + 1e-9 < self._next_due[mid]:
                continue
            for msg in self._builders[mid](self):
                self._send(msg)
            nxt = self._next_due[mid] + interval
            self._next_due[mid] = nxt if nxt > time_s else time_s + interval

    HANDLERS = {mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _on_request_data_stream}
    COMMANDS = {mav.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval}
