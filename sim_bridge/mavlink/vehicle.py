"""One simulated copter as a MAVLink autopilot on its own UDP socket (what PX4 / ArduPilot SITL look like).

As PX4 SITL, vehicle i sends to 127.0.0.1:(base_port + i) — a client listens with
`udpin://0.0.0.0:<port>` — and answers whoever talks to it. It wears one of two identities
(`identity.py`: every PX4/ArduPilot difference is a field there, read here). The vehicle is driven by the runtime's single loop: `receive()` when its socket
is readable, `update(time_s)` after every physics step; it never blocks and never raises on what
a peer sends (bad frames, unknown messages, wrong values are counted in `stats`).
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from spoc_fleet.core.fc_params import is_gcs_sysid, sim_copter_sysid

from . import ardupilot as ap
from .identity import APM_EXTRA_MESSAGES, BRAKE, GUIDED, HOLD, IDLE, LAND, TAKEOFF, Identity
from .params import ParamTable

log = logging.getLogger("sim_bridge.mavlink")

ALTITUDE_SONAR_MAX_M = 7.0  # chosen: the downward MaxBotix I2CXL (MB1242) reads to about 7 m
PEER_TIMEOUT_S = 10.0
PARAMS_PER_SERVICE = 5  # PARAM_VALUEs of a PARAM_REQUEST_LIST per service() call: GCS_Param.cpp queued_param_send's
#                        cap per call on a link without flow control
FORCE_DISARM_MAGIC = 21196
EARTH_RADIUS_M = 6_378_137.0
# chosen: the FINken's home lab, Otto-von-Guericke-Universitaet Magdeburg (the thesis's swarm lab), ~55 m AMSL
DEFAULT_ORIGIN_LLA = (52.1395, 11.6455, 55.0)

SENSORS_OK = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
              | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
              | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
              | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
              | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS
              | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)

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
EKF_HEALTHY = (mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_REL
               | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS | mav.EKF_PRED_POS_HORIZ_REL | mav.EKF_PRED_POS_HORIZ_ABS)
MIN_INTERVAL_S = 0.002  # streams faster than 500 Hz are clamped
MASK_POS = 0b111
MASK_VEL = 0b111 << 3
MASK_ACC = 0b111 << 6
MASK_FORCE = 1 << 9
MASK_YAW = 1 << 10


class _Peers:
    """Where the vehicle's frames go: the configured target and whoever sent a valid frame recently."""

    def __init__(self, sock: socket.socket, default: tuple[str, int]):
        self.sock = sock
        self.default = default
        self.seen: dict[tuple[str, int], float] = {}
        self.send_errors = 0

    def write(self, buf: bytes) -> None:
        now = time.monotonic()
        targets = {self.default}
        for addr, t in list(self.seen.items()):
            if now - t > PEER_TIMEOUT_S:
                del self.seen[addr]
            else:
                targets.add(addr)
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError:  # nobody listening (ICMP refused), buffer full: UDP drops it, as a radio would
                self.send_errors += 1


class MavlinkVehicle:
    """A MAVLink autopilot face for one `SimVehicle` of the world."""

    def __init__(self, copter_id: int, sim_vehicle, identity: Identity, params: ParamTable, *,
                 base_port: int = 14540, target_host: str = "127.0.0.1", bind_host: str = "0.0.0.0",
                 sysid: int | None = None, home_ned=(0.0, 0.0, 0.0), origin_lla=DEFAULT_ORIGIN_LLA,
                 sensors=(), sonar_interval_s: float = 0.1, min_distance_m: float = 0.0,
                 takeoff_alt_m: float = 5.0, instances=(), firmware: str = "spoc-fork"):
        self.copter_id = copter_id
        self.vehicle = sim_vehicle
        self.identity = identity
        self.params = params
        self.sysid = sysid if sysid is not None else sim_copter_sysid(copter_id)
        self.home_ned = np.asarray(home_ned, float)
        self.origin_lla = origin_lla
        self.sensors = tuple(sensors)  # (genome index, yaw_rad, fov_rad, range_m) of each enabled sensor
        # ArduPilot: the flight controller's rangefinder instances (spoc_fleet.core.rangefinders), altitude sonar first
        self.instances = tuple(instances)
        # the firmware's spelling of the companion link's stream rates and of the GCS id (SR2_/SYSID_MYGCS up
        # to 4.6 and in the fork, MAV3_/MAV_GCS_SYSID in 4.7)
        self.stream_prefix, self.gcs_sysid_param = ap.companion_names(firmware)
        self.sysid_param = ap.sysid_param(firmware) if identity.sysid_at_once else None
        self.takeoff_param, self.takeoff_param_to_m = ap.takeoff_param(firmware, identity)
        self.flight_sw_version = ap.flight_sw_version(firmware, identity)
        self.min_distance_m = min_distance_m
        self.ranges_m: np.ndarray | None = None  # latest readings per genome sensor, set by the runtime
        self.default_takeoff_alt_m = takeoff_alt_m
        self.target = (target_host, base_port + copter_id)

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # room for a ground station's bursts
        self.sock.bind((bind_host, 0))
        self._peers = _Peers(self.sock, self.target)
        self.mav = mav.MAVLink(self._peers, srcSystem=self.sysid, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True

        self.stats: Counter[str] = Counter()
        self.mode = IDLE
        self.time_s = 0.0
        self._following = False  # following setpoints (so their loss triggers the failsafe)
        self._last_setpoint_s = -math.inf
        self._pending_setpoint = None  # (kind, ned, yaw) last received, applied when the mode allows it
        self._sonar_interval_s = sonar_interval_s
        self._interval_override: dict[int, float | None] = {}  # SET_MESSAGE_INTERVAL, per message id
        self._next_due = {m: 0.0 for m in (*DEFAULT_INTERVALS_S, *ON_REQUEST_ONLY)}
        self._refresh_intervals()
        self._closed = False
        self._was_armed = False
        self._gcs_heartbeat_s: float | None = None  # last HEARTBEAT from SYSID_MYGCS (GCS failsafe)
        self._param_queue: int | None = None  # next index of a PARAM_REQUEST_LIST being answered
        self._gcs_heartbeat_wall_s = 0.0
        self._gcs_failsafe = False
        self.events: list[tuple[str, str]] = []  # (text, level) for the run's event log; the runtime publishes them
        self._proximity_ever_valid: set[int] = set()
        self._accel_target = np.zeros(3)  # what GUIDED is applying now (POSITION_TARGET_LOCAL_NED)
        self.lockstep = False  # set by the runtime: setpoints act only as a tick's answer (see answered())
        self.lockstep_out = False  # this copter's agent missed a tick: its setpoints are ignored, so it holds
        self._tick_setpoints: list = []
        # reboot (ArduPilot): wall time the rebooted firmware is up again; sim time of the last boot (time_boot_ms
        # counts from it); the values read at boot only (ap.PROXIMITY_TYPE, RNGFNDn_TYPE)
        self._rebooting_until: float | None = None
        self._reboot_after_ack = False
        self._boot_s = 0.0
        self._boot_values = self._boot_snapshot()

    # ---- plumbing --------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def url(self) -> str:
        """The MAVSDK connection string of a client for this vehicle."""
        return f"udpin://0.0.0.0:{self.target[1]}"

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.sock.close()

    def _reset_parser(self) -> None:
        """UDP carries whole frames: what is left of a datagram is a truncated frame, not the next one's start."""
        if self.mav.buf_len() > 0:
            self.stats["truncated_frames"] += 1
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mav.HEADER_LEN_V1 + 2

    def receive(self, max_datagrams: int = 256) -> int:
        """Read and handle what is waiting on the socket; returns the datagrams read."""
        if self.rebooting:
            return self._drain()
        n = 0
        while n < max_datagrams:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from an earlier send: not a datagram
                self.stats["socket_errors"] += 1
                continue
            n += 1
            self.stats["datagrams"] += 1
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception as exc:  # pymavlink may still raise on odd input; never let it out
                self.stats["parse_errors"] += 1
                log.debug("copter %d: parse error %s", self.copter_id, exc)
                msgs = []
            self._reset_parser()
            valid = False
            for m in msgs:
                try:
                    valid |= self._dispatch(m)
                except Exception as exc:  # a value our handlers did not expect
                    self.stats["handler_errors"] += 1
                    log.warning("copter %d: error handling %s: %s", self.copter_id, m.get_type(), exc)
            if valid:
                self._peers.seen[addr] = time.monotonic()
        return n

    def _drain(self) -> int:
        """While rebooting: what arrives is lost, as on a real firmware that is not running (nor listening)."""
        n = 0
        while True:
            try:
                self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                continue
            n += 1
            self.stats["received_while_rebooting"] += 1

    @property
    def sending_params(self) -> bool:
        """A PARAM_REQUEST_LIST is being answered: the world serves this vehicle often (`service`) until done."""
        return self._param_queue is not None

    def service(self) -> None:
        """The next PARAMS_PER_SERVICE parameters of a PARAM_REQUEST_LIST in progress; called after every physics
        step and, while a lockstep tick stands, every lockstep.SERVICE_PERIOD_S (at 200 Hz 1000 a second; the real
        ArduCopter SITL sent its 1349 in 0.7 s over TCP)."""
        i = self._param_queue
        if i is None or self.rebooting:
            return
        end = min(i + PARAMS_PER_SERVICE, len(self.params))
        for k in range(i, end):
            self._send_param(k)
        self._param_queue = end if end < len(self.params) else None

    def _send(self, msg) -> None:
        if self._rebooting_until is not None:  # not running: nothing goes out until it is up again
            self.stats["unsent_while_rebooting"] += 1
            return
        try:
            self.mav.send(msg)
            self.stats["sent"] += 1
        except Exception as exc:  # a value that does not fit its field: count, never crash the loop
            self.stats["send_errors"] += 1
            log.warning("copter %d: cannot send %s: %s", self.copter_id, msg.get_type(), exc)

    # ---- incoming --------------------------------------------------------------------------
    def _dispatch(self, m) -> bool:
        """Handle one parsed message; True when it was a valid MAVLink frame from a peer."""
        mid = m.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_BAD_DATA:
            self.stats["bad_frames"] += 1
            return False
        if mid == mav.MAVLINK_MSG_ID_UNKNOWN:
            self.stats["unknown_messages"] += 1
            return True
        if m.get_srcSystem() == self.sysid and m.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1:
            self.stats["own_echo"] += 1
            return False
        self.stats["messages"] += 1
        tgt_sys = getattr(m, "target_system", None)
        if tgt_sys is not None and tgt_sys not in (0, self.sysid):
            self.stats["for_other_systems"] += 1
            return True
        handler = self._handlers.get(mid)
        if handler is None:
            self.stats["unhandled_messages"] += 1
            return True
        handler(self, m)
        return True

    def _on_heartbeat(self, m) -> None:
        if self.identity.gcs_failsafe and is_gcs_sysid(self.params, self.gcs_sysid_param, m.get_srcSystem()):
            self._gcs_heartbeat_s = self.time_s  # GCS::sysid_mygcs_seen (only SYSID_MYGCS / MAV_GCS_SYSID counts)
            self._gcs_heartbeat_wall_s = time.monotonic()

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

    def _on_param_request_list(self, m) -> None:
        """GCS_Param.cpp handle_param_request_list: the table is queued and sent a few at a time (queued_param_send
        paces it by the link's bandwidth), not in one burst: a burst of thousands of datagrams overflows the
        receiver's socket buffer and the ground station must re-request each lost one. A new request restarts it."""
        self._param_queue = 0

    def _on_param_request_read(self, m) -> None:
        i = m.param_index
        if i < 0:
            i = self.params.index.get(_param_name(m.param_id), -1)
        if 0 <= i < len(self.params):
            self._send_param(i)
        else:
            self.stats["params_unknown"] += 1

    def _on_param_set(self, m) -> None:
        name = _param_name(m.param_id)
        e = self.params.set(name, m.param_value, m.param_type)
        if e is None:
            self.stats["params_unknown"] += 1
            return
        self.stats["params_set"] += 1
        if name.startswith(self.stream_prefix):
            self._refresh_intervals()
        if name == self.sysid_param and 1 <= e.value <= 255:  # ArduPilot answers as the new id at once
            self.sysid = int(e.value)
            self.mav.srcSystem = self.sysid
        self._send_param(self.params.index[name])

    def _on_mission_request_list(self, m) -> None:
        """No missions here: an empty list, so a ground station's mission download ends at once."""
        self._send(self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                 getattr(m, "mission_type", 0)))

    def _on_ping(self, m) -> None:
        if m.target_system == 0:  # a request, not an answer to ours
            self._send(self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self._send(self.mav.timesync_encode(int(self.time_s * 1e9), m.ts1))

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

    _handlers = {
        mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _on_request_data_stream,
        mav.MAVLINK_MSG_ID_HEARTBEAT: _on_heartbeat,
        mav.MAVLINK_MSG_ID_COMMAND_LONG: _on_command_long,
        mav.MAVLINK_MSG_ID_COMMAND_INT: _on_command_int,
        mav.MAVLINK_MSG_ID_SET_MODE: _on_set_mode,
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_set_position_target_local_ned,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        mav.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
        mav.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _on_mission_request_list,
        mav.MAVLINK_MSG_ID_PING: _on_ping,
        mav.MAVLINK_MSG_ID_TIMESYNC: _on_timesync,
    }

    # ---- commands --------------------------------------------------------------------------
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

    def _cmd_reboot(self, p) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN as GCS_Common.cpp handle_preflight_reboot (ardupilot.FORCE_REBOOT_MAGIC):
        FAILED while armed (param6 = the magic forces it: the motors stop), UNSUPPORTED unless param1 is 1 or 3,
        else ACCEPTED and, once the ACK is out, the reboot (`_begin_reboot`)."""
        if not self.identity.reboots:
            return mav.MAV_RESULT_UNSUPPORTED
        armed = self.vehicle.state().armed
        if armed and _int(p[5]) != ap.FORCE_REBOOT_MAGIC:
            return mav.MAV_RESULT_FAILED
        if p[0] not in ap.REBOOT_ACTIONS:
            return mav.MAV_RESULT_UNSUPPORTED
        if armed:
            self.vehicle.disarm(force=True)
        self._reboot_after_ack = True
        return mav.MAV_RESULT_ACCEPTED

    def _begin_reboot(self) -> None:
        """The firmware stops: silent, deaf, for ardupilot.REBOOT_S of wall time (what a ground station waits in)."""
        self.stats["reboots"] += 1
        self._rebooting_until = time.monotonic() + ap.REBOOT_S
        self._param_queue = None

    @property
    def rebooting(self) -> bool:
        """True while the firmware reboots; the first call after REBOOT_S boots it (`_boot`)."""
        if self._rebooting_until is None:
            return False
        if time.monotonic() < self._rebooting_until:
            return True
        self._boot()
        return False

    def _boot(self) -> None:
        """Up again as the real SITL comes back: parameters kept (eeprom), boot-only values read now, disarmed in
        STABILIZE, requested message rates and the GCS-failsafe state gone, time_boot_ms from 0, no peers."""
        self._rebooting_until = None
        self._boot_s = self.time_s
        self._boot_values = self._boot_snapshot()
        self.mode = IDLE  # INITIAL_MODE 0 = STABILIZE
        self._following, self._pending_setpoint, self._last_setpoint_s = False, None, -math.inf
        self._accel_target = np.zeros(3)
        self._interval_override.clear()
        self._refresh_intervals()
        self._next_due = dict.fromkeys(self._next_due, self.time_s)
        self._gcs_heartbeat_s, self._gcs_failsafe = None, False
        self._proximity_ever_valid.clear()
        self._peers.seen.clear()

    def _boot_snapshot(self) -> dict[str, float | None]:
        """The values ArduPilot reads at boot only (ardupilot.PROXIMITY_TYPE, each instance's RNGFNDn_TYPE)."""
        names = [ap.PROXIMITY_TYPE] + [row.prefix + "TYPE" for row in self.instances]
        return {n: self.params.get(n) for n in names}

    def _instance_enabled(self, row) -> bool:
        """A rangefinder instance sends only if its driver was found at boot and its TYPE is not 0 now."""
        name = row.prefix + "TYPE"
        at_boot, now = self._boot_values.get(name), self.params.get(name)
        return (at_boot is None or at_boot != 0) and (now is None or now != 0)

    _commands = {
        mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
        mav.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm_disarm,
        mav.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mav.MAV_CMD_NAV_LAND: _cmd_land,
        mav.MAV_CMD_DO_SET_MODE: _cmd_do_set_mode,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        mav.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_autopilot_capabilities,
        mav.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    }

    def _deny(self, reason: str, result: int = mav.MAV_RESULT_DENIED) -> int:
        self.stats["denied"] += 1
        self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_WARNING, reason[:50].encode()))
        return result

    # ---- modes -----------------------------------------------------------------------------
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

    # ---- lockstep ------------------------------------------------------------------------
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

    def keepalive(self) -> None:
        """While the lockstep clock stands still: send every enabled stream now (the link stays alive in wall time)."""
        if self.rebooting:
            return
        for mid, interval in self._intervals.items():
            if interval is not None and mid != mav.MAVLINK_MSG_ID_DISTANCE_SENSOR:
                for msg in self._builders[mid](self):
                    self._send(msg)

    # ---- outgoing --------------------------------------------------------------------------
    def update(self, time_s: float) -> None:
        """After a physics step: mode bookkeeping, the setpoint failsafe, and the streams that are due."""
        self.time_s = time_s
        st = self.vehicle.state()
        self._state = st
        if self.rebooting:
            self._was_armed = st.armed
            return
        if self._was_armed and not st.armed:  # disarmed by the vehicle itself (touchdown, idle timeout)
            self._disarmed()
        self._was_armed = st.armed
        if self.mode == TAKEOFF and st.mode != "takeoff":
            self.mode = self.identity.mode_after_takeoff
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
        if self.identity.gcs_failsafe:
            self._gcs_failsafe_check(st)
        self.service()
        for mid, interval in self._intervals.items():
            if interval is None or time_s + 1e-9 < self._next_due[mid]:
                continue
            for msg in self._builders[mid](self):
                self._send(msg)
            nxt = self._next_due[mid] + interval
            self._next_due[mid] = nxt if nxt > time_s else time_s + interval

    def _gcs_failsafe_check(self, st) -> None:
        """ArduCopter/events.cpp failsafe_gcs_check: with FS_GCS_ENABLE set, once a HEARTBEAT from SYSID_MYGCS has
        been seen, none for FS_GCS_TIMEOUT s while armed and flying -> the failsafe action. 5 = LAND; the others
        (RTL, SmartRTL, brake) are not modelled here and land too."""
        enable = int(self.params.get("FS_GCS_ENABLE") or 0)
        if not enable or self._gcs_heartbeat_s is None:
            return
        timeout_s = float(self.params.get("FS_GCS_TIMEOUT") or 5.0)
        lost = ap.gcs_heartbeat_lost(self.time_s - self._gcs_heartbeat_s,
                                     time.monotonic() - self._gcs_heartbeat_wall_s, timeout_s)
        if lost and not self._gcs_failsafe and st.armed and not st.on_ground and self.mode != LAND:
            self._gcs_failsafe = True
            self.stats["gcs_failsafes"] += 1
            self._send(self.mav.statustext_encode(mav.MAV_SEVERITY_CRITICAL, b"GCS Failsafe"))
            self._set_mode(LAND)
            gcs = int(self.params.get(self.gcs_sysid_param) or 255)
            self.events.append((f"flight controller: GCS failsafe, landing (no heartbeat from system {gcs} "
                                f"for {timeout_s:g} s)", "error"))
        elif not lost:
            self._gcs_failsafe = False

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

    def _distance_sensors(self):
        if self.ranges_m is None:
            return []
        if self.identity.rangefinder_instances and self.instances:
            return self._ardupilot_distance_sensors()
        out = []
        boot = self._boot_ms()
        min_cm = int(round(self.min_distance_m * 100.0))
        for idx, yaw, fov, range_m in self.sensors:
            max_cm = min(int(round(range_m * 100.0)), 65534)
            cur_cm = min(int(round(float(self.ranges_m[idx]) * 100.0)), max_cm)
            q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
            out.append(self.mav.distance_sensor_encode(boot, min_cm, max_cm, cur_cm,
                                                       mav.MAV_DISTANCE_SENSOR_ULTRASOUND, idx,
                                                       mav.MAV_SENSOR_ROTATION_CUSTOM, 255, fov, fov, q, 0))
        return out

    def _ardupilot_distance_sensors(self):
        """GCS_MAVLINK::send_distance_sensor (GCS_Common.cpp): one DISTANCE_SENSOR per rangefinder instance with
        id = instance - 1, orientation = RNGFNDn_ORIENT, FOV 0, no quaternion. With PRX1_TYPE = 4 (proximity from
        rangefinders) the horizontal ones (ORIENT 0-7) and the upward one are left out and send_proximity() sends
        one message per 45 deg sector instead: id 10 + sector, orientation = sector, type LASER, only for sectors
        that have had a valid reading."""
        boot = self._boot_ms()
        min_cm = int(round(self.min_distance_m * 100.0))
        by_gene = {idx: range_m for idx, _yaw, _fov, range_m in self.sensors}
        proximity = int(self._boot_values.get(ap.PROXIMITY_TYPE) or 0) == ap.PRX_TYPE_RANGEFINDER
        out, horizontal = [], []
        for row in self.instances:
            if not self._instance_enabled(row):
                continue
            if row.gene is None:
                max_m = ALTITUDE_SONAR_MAX_M
                dist_m = min(max(float(self.home_ned[2] - self._st().position_ned[2]), 0.0), max_m)
            else:
                max_m = by_gene[row.gene]
                dist_m = min(float(self.ranges_m[row.gene]), max_m)
                horizontal.append((row.orient, dist_m, max_m))
            if proximity and (row.orient <= 7 or row.orient == 24):
                continue
            max_cm = min(int(round(max_m * 100.0)), 65534)
            out.append(self.mav.distance_sensor_encode(boot, min_cm, max_cm, int(round(dist_m * 100.0)),
                                                       mav.MAV_DISTANCE_SENSOR_ULTRASOUND, row.mavlink_id,
                                                       row.orient, 0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 0))
        if proximity and horizontal:
            sectors = ap.proximity_sectors(horizontal)
            self._proximity_ever_valid.update(sectors)
            dmin = min_cm
            dmax = min(int(round(max(m for _o, _d, m in horizontal) * 100.0)), 65534)
            for sector in sorted(self._proximity_ever_valid):
                dist_cm = int(round(sectors[sector] * 100.0)) if sector in sectors else dmax
                out.append(self.mav.distance_sensor_encode(boot, dmin, dmax, dist_cm, mav.MAV_DISTANCE_SENSOR_LASER,
                                                           ap.PROXIMITY_SENSOR_ID_START + sector, sector, 0, 0.0,
                                                           0.0, [0.0, 0.0, 0.0, 0.0], 0))
        return out

    def _send_param(self, i: int) -> None:
        e = self.params.entries[i]
        self._send(self.mav.param_value_encode(e.name.encode(), self.params.wire_value(e), e.mav_type,
                                               len(self.params), i))

    _builders = {
        mav.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mav.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        mav.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mav.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
        mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: _distance_sensors,
        mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
        mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status_report,
    }


def _int(x, default: int = 0) -> int:
    """A float command parameter as an integer; NaN / inf (\"unused\") give `default`."""
    return int(x) if isinstance(x, (int, float)) and math.isfinite(x) else default


def _param_name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]
