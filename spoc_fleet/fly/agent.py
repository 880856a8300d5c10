"""The companion agent: one per copter, the same code in simulation and on a FINken.

It connects to its flight controller with MAVSDK (native binding), waits for health, reports its
parameters, takes off when the coordinator says so, holds in offboard acceleration mode until the
synchronised start, then flies the swarm behaviour: every new set of ranges -> Algorithm 1 (the one
implementation, batch of one) -> acceleration / mass -> limits + altitude hold -> set_acceleration_ned.
The safety layer (`safety.py`) decides every tick what it may do. One asyncio task per concern, and
every await that talks to the vehicle has an explicit timeout.

Clocks: on hardware the agent's mission clock is wall time (x `speed`), so the safety timeouts (stale
ranges, coordinator heartbeat, hold before land) are in mission seconds. In lockstep (`fly --sim`,
`lockstep=True`) sim time is the only clock: the world's ticks (`lockstep.py`); the agent answers each
tick after its take-off with exactly one setpoint, reads its state from the world's pose of that tick
(MAVSDK telemetry carries no sim-time stamp), and measures every age from the messages' sim-time stamps.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from spoc_fleet.core.fleet import Zenoh
from spoc_fleet.core.genome import Genome, copter_genes
from spoc_fleet.core.messages import (BOOT_TICK_S, CommandMessage, EventMessage, HeartbeatMessage, ParamRequestMessage, PoseMessage,
                                 RangesMessage, StatusMessage, command_key, event_key, heartbeat_key, params_request_key,
                                 pose_key, ranges_key, status_key)
from spoc_fleet.core.episode import at_altitude
from spoc_fleet.core.errors import VehicleRefused
from spoc_fleet.core.mission import Mission

from ..core.bus import Inbox, Publisher, open_bus
from ..core.control import hold_acceleration, readings_vector, setpoint, swarm_acceleration
from .firmware import DistanceSensorMap, request_message_rates
from .lockstep import PROFILE_ENV, TickProfile
from .safety import Inputs, SafetyLayer
from .watchdog import ControlWatchdog

log = logging.getLogger("spoc_fleet.agent")

STATUS_PERIOD_S = 0.25  # wall
POSE_PERIOD_S = 0.1  # mission time (10 Hz, the record rate)
WATCHDOG_MIN_WALL_S = 1.0  # a busy host can pause an event loop for a fraction of a second without a fault
FC_SILENT_S = 3.0  # lockstep: sim s without the flight controller's HEARTBEAT (1 Hz) before its link counts as lost;
#                   MAVSDK's own rule on wall time (system_impl.h HEARTBEAT_TIMEOUT_S = 3.0), which a world standing
#                   still (it waits up to 5 s wall for a silent firmware, json_world.DEAD_AFTER_S) would trip for all
TEST_FREEZE_WALL_S = 6.0  # simulation fault `freeze-agent`: SIGUSR1 blocks the event loop this long
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
COPTER_GUIDED = 4  # ArduCopter/mode.h Mode::Number::GUIDED
MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 176, 1
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000  # SYS_STATUS bit: ArduPilot's pre-arm checks (AP_Arming::update, 1 Hz)
MAV_RESULTS = ("ACCEPTED", "TEMPORARILY_REJECTED", "DENIED", "UNSUPPORTED", "FAILED", "IN_PROGRESS", "CANCELLED")
MAV_CMD_NAV_TAKEOFF, MAV_CMD_COMPONENT_ARM_DISARM = 22, 400  # MAVLink common.xml
GRID_S = BOOT_TICK_S  # ticked boot: commands go out at ticks whose sim time is a multiple of this (the world
#                       stands only there until every copter is ready), and are tried again at the next one


def result_name(result: int) -> str:
    """A MAV_RESULT's name (ACCEPTED, DENIED, FAILED, ...; -1: NO_ACK)."""
    return MAV_RESULTS[result] if 0 <= result < len(MAV_RESULTS) else "NO_ACK"


def ack_result(ack) -> int:
    """The MAV_RESULT of a COMMAND_ACK from MavlinkDirect (-1: no final ack)."""
    try:
        return int(json.loads(ack.fields_json)["result"])
    except (ValueError, KeyError, TypeError):
        return -1


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-th percentile of sorted values, linearly interpolated (numpy's default method)."""
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


@dataclass
class AgentSettings:
    copter_id: int
    connection: str
    genome: Genome
    mission: Mission
    fleet: str = "sim"
    zenoh: Zenoh | None = None  # a fleet/agent file's section; None = loopback endpoints below
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_password: str | None = None
    zenoh_base: str | None = None  # folder the [zenoh] section's relative file names are in (the agent.toml's)
    ranges_source: str = "zenoh"  # or "mavlink" (DISTANCE_SENSOR from the flight controller)
    speed: float = 1.0
    publish_pose: bool = False  # real fleets: the agent publishes its pose (the sim world does it in simulation)
    home_ne_m: tuple[float, float] = (0.0, 0.0)  # take-off place in the fleet's frame: published poses are in it
    firmware: str = "spoc-fork"  # which rangefinder instance table the flight controller holds (the export's flavour)
    watchdog_s: float = 1.0  # mission time without a control-loop tick (while offboard) before the agent holds
    test_faults: bool = False  # simulation only: SIGUSR1 freezes the control loop (fault `freeze-agent`)
    lockstep: bool = False  # simulation: sim time from the world's ticks, one answer per tick (fly --sim)
    # lockstep with real firmware (fly --sim --arducopter): arm, climb and start offboard while the world runs free
    # (the firmware handles MAVLink only while its clock runs), and join the ticks once ready
    lockstep_join_ready: bool = False
    # real firmware behind the world's relay (fly --sim --arducopter): join the ticks once the parameters are read and
    # send every command at a tick on the GRID_S grid (the relay delivers it while the clock stands), deciding only on
    # the ticks, the commands' acks and the world's pose: the same seed flies the same flight
    ticked_boot: bool = False
    sysid: int = 1  # the copter's MAVLink system id: the agent speaks as agent_system_id(sysid), component 191, the
    #                 id the exported SYSID_MYGCS / MAV_GCS_SYSID names, so the GCS failsafe watches this agent


def companion_configuration(configuration_cls, copter_sysid: int):
    """MAVSDK as this copter's companion computer: system id `agent_system_id(copter_sysid)` (the exported
    SYSID_MYGCS / MAV_GCS_SYSID), component MAV_COMP_ID_ONBOARD_COMPUTER, heartbeats always on (1 Hz, what the
    flight controller's GCS failsafe watches). MAVSDK's own companion preset is system 1 for every copter."""
    from spoc_fleet.core.fc_params import COMPANION_COMPONENT_ID, agent_system_id

    return configuration_cls.create_manual(agent_system_id(copter_sysid), COMPANION_COMPONENT_ID, True)


def gcs_failsafe_mismatch(params: dict[str, float], copter_sysid: int) -> str:
    """Why the flight controller's GCS failsafe would not watch this agent ("" when it does or is off): it
    counts only heartbeats from its GCS id (SYSID_MYGCS, MAV_GCS_SYSID in 4.7), and this agent speaks as
    agent_system_id(copter_sysid)."""
    from spoc_fleet.core.fc_params import agent_system_id, is_gcs_sysid

    name = next((n for n in ("MAV_GCS_SYSID", "SYSID_MYGCS") if n in params), None)
    if name is None or not params.get("FS_GCS_ENABLE"):
        return ""
    me, gcs = agent_system_id(copter_sysid), params[name]
    if is_gcs_sysid(params, name, me):
        return ""
    return (f"the flight controller's GCS failsafe watches system {int(gcs)}, this agent speaks as system {me}: "
            f"it would not land this copter if the agent died (start the agent with --sysid {int(gcs)}, or fix the "
            "flight controller's file)")


def firmware_text(major: int, minor: int, patch: int, kind: str, git_hash: str = "") -> str:
    """'4.7.0 dev (90700977)': AUTOPILOT_VERSION's flight_sw_version (its last byte the FIRMWARE_VERSION_TYPE:
    dev, alpha, beta, rc, release) and flight_custom_version (ArduPilot puts the first 8 characters of its git hash
    there, GCS_Common.cpp send_autopilot_version; MAVSDK should give the 8 bytes as 16 hex digits, last byte first,
    InfoImpl::translate_binary_to_str). Shown only when it decodes to that: MAVSDK 4's Info plugin was seen to
    hand over 9 of the 16 digits ('373739303' for ArduPilot 90700977), which names nothing."""
    text = f"{major}.{minor}.{patch}" + (f" {kind.lower()}" if kind and kind.upper() != "UNKNOWN" else "")
    h = (git_hash or "").replace("\0", "").strip()
    try:
        raw = bytes.fromhex(h)[::-1].rstrip(b"\0").decode("ascii") if len(h) == 16 else ""
    except (ValueError, UnicodeDecodeError):
        raw = ""
    if raw and all(ch in "0123456789abcdef" for ch in raw):
        text += f" ({raw})"
    return text


@dataclass
class _Latest:
    """What the agent knows now; written by the telemetry and bus tasks, read by the control loop."""

    position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    telemetry_wall_s: float = -math.inf
    armed: bool = False
    in_air: bool = False
    link_ok: bool = True
    readings: list[float] | None = None  # (S,) every genome sensor's latest reading
    detected: list[bool] | None = None
    ranges_wall_s: float = -math.inf
    heartbeat_wall_s: float = -math.inf
    commands: list = field(default_factory=list)  # (sim time stamp, command); local ones stamped -inf
    leader_id: int | None = None
    ranges_time_s: float = -math.inf  # sim-time stamps (lockstep)
    heartbeat_time_s: float = -math.inf
    pose_time_s: float = -math.inf
    command_seq: int = 0  # the highest command seq seen (lockstep: every command of the last tick is here)
    autopilot: int | None = None  # the flight controller's HEARTBEAT: MAV_AUTOPILOT, custom_mode
    custom_mode: int | None = None
    fc_sysid: int | None = None
    mode_wall_s: float = -math.inf
    fc_heartbeat_time_s: float = -math.inf  # lockstep: the sim time of its last HEARTBEAT
    prearm_present: bool = False  # SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK: reported, and passing
    prearm_ok: bool = False
    prearm_wall_s: float = -math.inf


class Agent:
    def __init__(self, settings: AgentSettings):
        self.s = settings
        self.genes = copter_genes(settings.genome, settings.mission)
        self.latest = _Latest()
        self.phase = "connecting"
        self.safety: SafetyLayer | None = None
        self.latencies_ms: list[float] = []
        self.setpoints = 0
        self.error = ""
        self._ranges_event = asyncio.Event()
        self._stop = asyncio.Event()
        self._params: dict[str, float] | None = None  # every parameter of the flight controller (any count)
        self._param_request: ParamRequestMessage | None = None  # the coordinator's latest preflight request
        self._tasks: list[asyncio.Task] = []
        self._last_ranges_rx = 0.0
        self._watchdog: ControlWatchdog | None = None
        self._status_texts: list[str] = []  # the flight controller's recent STATUSTEXTs (why it refused something)
        self._direct = None  # MAVSDK MavlinkDirect: raw HEARTBEAT / SYS_STATUS, DO_SET_MODE
        self._offboard = False  # offboard started (MAVSDK resends the last setpoint until stopped)
        self._offboard_start = None  # ticked boot: MAVSDK's offboard start, answered while the control loop ticks
        self.setpoints_filtered = 0
        self.clock = None  # LockstepClock in lockstep
        self.firmware = ""  # the flight controller's AUTOPILOT_VERSION, as read once connected
        self._tick_perf_s = 0.0  # lockstep: when the control loop got its tick (perf_counter)
        self._first_tick_s: float | None = None  # lockstep: the sim time of the first tick
        self.profile = None  # TickProfile of the swarm ticks (lockstep, SPOC_AGENT_PROFILE)
        self._profile_dir = os.environ.get(PROFILE_ENV)

    # ---- clocks ------------------------------------------------------------------------------
    def mission_age_s(self, wall_s: float) -> float:
        return (time.monotonic() - wall_s) * self.s.speed

    def mission_now_s(self) -> float:
        if self.clock is not None:
            return self.clock.now_s
        return time.monotonic() * self.s.speed

    # ---- bus ---------------------------------------------------------------------------------
    def _event(self, text: str, level: str = "info") -> None:
        getattr(log, "warning" if level != "info" else "info")("copter %d: %s", self.s.copter_id, text)
        try:
            self.pub.put(event_key(self.s.fleet, self.s.copter_id),
                         EventMessage(copter_id=self.s.copter_id, time_s=max(self.mission_now_s(), 0.0),
                                      text=text[:500], level=level))
        except Exception as exc:  # the bus is best effort; flying goes on
            log.warning("event not published: %s", exc)

    def _status(self) -> StatusMessage:
        lat = None
        if self.latencies_ms:
            a = sorted(self.latencies_ms)
            lat = (percentile(a, 50), percentile(a, 99))
        la = self.latest
        asked, request_id = self._requested_params()
        return StatusMessage(
            copter_id=self.s.copter_id, time_s=max(self.mission_now_s(), 0.0), phase=self.phase,
            mode=self.safety.mode if self.safety else "", healthy=self.phase not in ("connecting", "error"),
            armed=la.armed, in_air=la.in_air,
            position_ned_m=tuple(float(x) for x in self._fleet_frame(la.position_ned))
            if la.telemetry_wall_s > -math.inf else None,
            genome_sha256=self.s.genome.sha256(), params=asked, params_request=request_id,
            param_count=None if self._params is None else len(self._params),
            setpoints=self.setpoints, dropped_messages=sum(self.inbox.dropped.values()), latency_ms=lat,
            error=self.error[:500], firmware=self.firmware)

    def _requested_params(self) -> tuple[dict[str, float] | None, str]:
        """In preflight: the values of the names the coordinator asked for (those the flight controller has) and the
        request they answer; the status is as large as the request, never as the firmware's parameter table."""
        req, params = self._param_request, self._params
        if self.phase != "preflight" or req is None or params is None:
            return None, ""
        return {n: params[n] for n in req.names if n in params}, req.request_id

    def _on_param_request(self, msg: ParamRequestMessage) -> None:
        self._param_request = msg

    async def _status_task(self) -> None:
        while not self._stop.is_set():
            try:
                self.pub.put(status_key(self.s.fleet, self.s.copter_id), self._status())
            except Exception as exc:
                log.warning("status not published: %s", exc)
            await asyncio.sleep(STATUS_PERIOD_S)

    def _on_ranges(self, msg: RangesMessage) -> None:
        if msg.copter_id != self.s.copter_id:
            return
        self.latest.readings, self.latest.detected = readings_vector(self.genes, msg.sensor_index, msg.ranges_m)
        self.latest.ranges_wall_s = time.monotonic()
        self.latest.ranges_time_s = msg.time_s
        self._ranges_event.set()

    def _on_heartbeat(self, msg: HeartbeatMessage) -> None:
        self.latest.heartbeat_wall_s = time.monotonic()
        self.latest.heartbeat_time_s = max(self.latest.heartbeat_time_s, msg.time_s)

    def _on_command(self, msg: CommandMessage) -> None:
        self.latest.command_seq = max(self.latest.command_seq, msg.seq)
        if msg.addresses(self.s.copter_id):
            if msg.command == "start":
                self.latest.leader_id = msg.leader_id
            self.latest.commands.append((msg.time_s, msg.command))
            self.latest.heartbeat_wall_s = time.monotonic()  # a command is a sign of life too
            self.latest.heartbeat_time_s = max(self.latest.heartbeat_time_s, msg.time_s)
            self._ranges_event.set()  # wake the control loop

    def _on_world_pose(self, msg: PoseMessage) -> None:
        """Lockstep: the world's pose of this copter at a tick stands in for the flight controller's telemetry."""
        if msg.copter_id != self.s.copter_id or msg.time_s < self.latest.pose_time_s:
            return
        la = self.latest
        la.position_ned, la.velocity_ned = msg.position_ned_m, msg.velocity_ned_mps
        la.yaw_rad, la.pose_time_s = msg.attitude_rpy_rad[2], msg.time_s
        la.telemetry_wall_s = time.monotonic()

    def request_land(self) -> bool:
        """SIGTERM (systemctl stop): if the copter may be flying, land it as if the coordinator said so (True);
        on the ground there is nothing to do first (False: stop now)."""
        if self.phase in ("connecting", "preflight", "landed", "error"):
            return False
        self._event("asked to stop: landing first", "warning")
        self.latest.commands.append((-math.inf, "land"))
        self._ranges_event.set()
        return True

    def _take_command(self) -> str | None:
        """The next command to act on; in lockstep only those stamped before this tick (a command sent during
        tick k acts at tick k+1 whenever it arrives, so the flight does not depend on delivery times)."""
        cmds = self.latest.commands
        now = self.clock.now_s - 1e-9 if self.clock is not None and self.clock.current is not None else math.inf
        due = [c for ts, c in cmds if ts < now]
        if not due:
            return None
        for urgent in ("kill", "abort", "land"):
            if urgent in due:
                cmds.clear()
                return urgent
        k = next(k for k, (ts, _) in enumerate(cmds) if ts < now)
        return cmds.pop(k)[1]

    # ---- vehicle tasks -----------------------------------------------------------------------
    async def _position_task(self, tel) -> None:
        async for pv in tel.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.latest.position_ned = (p.north_m, p.east_m, p.down_m)
            self.latest.velocity_ned = (v.north_m_s, v.east_m_s, v.down_m_s)
            self.latest.telemetry_wall_s = time.monotonic()

    async def _attitude_task(self, tel) -> None:
        async for att in tel.subscribe_attitude_euler():
            self.latest.yaw_rad = math.radians(att.yaw_deg)

    async def _armed_task(self, tel) -> None:
        async for armed in tel.subscribe_armed():
            self.latest.armed = bool(armed)

    async def _in_air_task(self, tel) -> None:
        async for in_air in tel.subscribe_in_air():
            self.latest.in_air = bool(in_air)

    async def _link_task(self, system) -> None:
        async for connected in system.is_connected_state():
            if self.latest.link_ok and not connected:
                if self.clock is None:
                    self._event("MAVLink link lost", "error")
                else:  # judged on sim time (`link_ok`): a world standing still is no link loss
                    log.info("copter %d: MAVSDK: no heartbeat for 3 s of wall time", self.s.copter_id)
            self.latest.link_ok = bool(connected)
            self._ranges_event.set()

    def link_ok(self) -> bool:
        """The flight controller's link. MAVSDK's verdict (a HEARTBEAT within 3 s of wall time), and in lockstep,
        once ticking, the same rule on sim time: the firmware's heartbeats come with the sim time it runs in."""
        la = self.latest
        if self.clock is None or self._first_tick_s is None:
            return la.link_ok
        return self.clock.now_s - max(la.fc_heartbeat_time_s, self._first_tick_s) <= FC_SILENT_S

    def _fleet_frame(self, position_ned) -> tuple[float, float, float]:
        """The flight controller's local position (from its home) in the fleet's frame (home = `home_ne_m`)."""
        n, e, d = position_ned
        return (n + self.s.home_ne_m[0], e + self.s.home_ne_m[1], d)

    async def _pose_task(self) -> None:
        while not self._stop.is_set():
            la = self.latest
            if la.telemetry_wall_s > -math.inf:
                self.pub.put(pose_key(self.s.fleet, self.s.copter_id), PoseMessage(
                    copter_id=self.s.copter_id, time_s=max(self.mission_now_s(), 0.0),
                    position_ned_m=self._fleet_frame(la.position_ned), velocity_ned_mps=la.velocity_ned,
                    attitude_rpy_rad=(0.0, 0.0, la.yaw_rad)))
            await asyncio.sleep(POSE_PERIOD_S / self.s.speed)

    async def _distance_sensor_task(self, system) -> None:
        """`--ranges mavlink`: the flight controller's DISTANCE_SENSOR messages, mapped to genome sensors through
        the rangefinder instance table (ArduPilot: id = instance - 1; never the altitude sonar)."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        direct = MavlinkDirectAsync(system)
        sensor_map = DistanceSensorMap(self.s.genome, self.s.firmware)
        readings = list(self.genes.range_m)
        async for m in direct.subscribe_message("DISTANCE_SENSOR"):
            try:
                f = json.loads(m.fields_json)
                i, orient, kind = int(f["id"]), int(f["orientation"]), int(f["type"])
                cur, mx = float(f["current_distance"]) / 100.0, float(f["max_distance"]) / 100.0
            except (ValueError, KeyError, TypeError):
                continue
            genes = [g for g in sensor_map.genes(i, orient, kind) if self.genes.enabled[g]]
            if not genes:
                continue
            for g in genes:
                readings[g] = min(cur, mx, self.genes.range_m[g])
            self.latest.readings = list(readings)
            self.latest.detected = [r < rmax and on for r, rmax, on in zip(readings, self.genes.range_m,
                                                                           self.genes.enabled)]
            self.latest.ranges_wall_s = time.monotonic()
            self.latest.ranges_time_s = float(f.get("time_boot_ms", 0)) / 1000.0  # the vehicle's sim time
            self._ranges_event.set()

    async def _fc_heartbeat_task(self, direct) -> None:
        """The flight controller's HEARTBEAT (autopilot, mode) and SYS_STATUS pre-arm bit, read raw: MAVSDK's
        flight mode names no ArduCopter mode (BRAKE, LAND, ALT_HOLD all differ in what may follow)."""
        async for m in direct.subscribe_message("HEARTBEAT"):
            if m.component_id != 1:  # MAV_COMP_ID_AUTOPILOT1
                continue
            try:
                f = json.loads(m.fields_json)
                autopilot, mode = int(f["autopilot"]), int(f["custom_mode"])
            except (ValueError, KeyError, TypeError):
                continue
            la = self.latest
            la.autopilot, la.custom_mode, la.fc_sysid, la.mode_wall_s = autopilot, mode, m.system_id, time.monotonic()
            if self.clock is not None:
                la.fc_heartbeat_time_s = self.clock.now_s

    async def _fc_prearm_task(self, direct) -> None:
        async for m in direct.subscribe_message("SYS_STATUS"):
            try:
                f = json.loads(m.fields_json)
                present = int(f["onboard_control_sensors_present"]) & MAV_SYS_STATUS_PREARM_CHECK
                healthy = int(f["onboard_control_sensors_health"]) & MAV_SYS_STATUS_PREARM_CHECK
            except (ValueError, KeyError, TypeError):
                continue
            la = self.latest
            la.prearm_present, la.prearm_ok, la.prearm_wall_s = bool(present), bool(healthy), time.monotonic()

    async def _status_text_task(self, tel) -> None:
        async for st in tel.subscribe_status_text():
            self._status_texts = (self._status_texts + [str(st.text)])[-5:]

    # ---- the flight --------------------------------------------------------------------------
    async def run(self) -> int:
        """Fly one mission; returns the process exit status (0 = landed or aborted on the ground)."""
        from mavsdk.asyncio import Configuration, Mavsdk

        loop = asyncio.get_running_loop()
        self.session = open_bus(self.s.zenoh, self.s.zenoh_listen, self.s.zenoh_connect, self.s.zenoh_password,
                                self.s.zenoh_base)
        self.pub = Publisher(self.session)
        self.inbox = Inbox(self.session, self.s.fleet, loop)
        if self.s.ranges_source == "zenoh":
            self.inbox.subscribe(ranges_key(self.s.fleet, self.s.copter_id), self._on_ranges)
        self.inbox.subscribe(heartbeat_key(self.s.fleet), self._on_heartbeat)
        self.inbox.subscribe(command_key(self.s.fleet), self._on_command)
        self.inbox.subscribe(params_request_key(self.s.fleet), self._on_param_request)
        if self.s.lockstep:
            from spoc_fleet.core.messages import copter_participant

            from .lockstep import LockstepClock

            self.inbox.subscribe(pose_key(self.s.fleet, self.s.copter_id), self._on_world_pose)
            self.clock = LockstepClock(self.session, self.s.fleet, copter_participant(self.s.copter_id), loop,
                                       phase=lambda: self.phase, copter_id=self.s.copter_id)
        self._tasks.append(asyncio.create_task(self._status_task()))
        if self.s.test_faults:
            signal.signal(signal.SIGUSR1, lambda *_: time.sleep(TEST_FREEZE_WALL_S))  # blocks the event loop
        mavsdk = Mavsdk(companion_configuration(Configuration, self.s.sysid))
        try:
            return await self._fly(mavsdk)
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            # a refusal is the flight controller's own words; anything else says what kind of failure it was
            self.phase, self.error = "error", str(exc) if isinstance(exc, VehicleRefused) else f"{type(exc).__name__}: {exc}"
            self._event(f"agent stopped: {self.error}", "error")
            return 1
        finally:
            self._stop.set()
            if self._watchdog is not None:
                self._watchdog.close()
            for t in self._tasks:
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            try:
                self.pub.put(status_key(self.s.fleet, self.s.copter_id), self._status())
            except Exception:
                pass
            if self.clock is not None:
                self.clock.close()
            if self.profile is not None:
                Path(self._profile_dir, f"agent-{self.s.copter_id}.json").write_text(json.dumps(self.profile.summary()))
            mavsdk.destroy()
            self.inbox.close()
            self.pub.close()
            self.session.close()

    async def _call(self, coro, what: str, timeout_s: float | None = None):
        """Await one MAVSDK call within `timeout_s` (default: the mission's safety.agent_call_timeout_s)."""
        if timeout_s is None:
            timeout_s = self.s.mission.safety.agent_call_timeout_s
        try:
            return await asyncio.wait_for(coro, timeout_s)
        except asyncio.TimeoutError:
            raise TimeoutError(f"{what}: no answer from the flight controller within {timeout_s:.0f} s") from None

    async def _fly(self, mavsdk) -> int:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        s = self.s
        await self._call(mavsdk.add_any_connection(s.connection), f"connect {s.connection}")
        sf = s.mission.safety  # the time budgets, each with its reason
        system = await self._call(mavsdk.first_autopilot(timeout_s=sf.agent_connect_timeout_s),
                                  f"discover an autopilot on {s.connection}", sf.agent_connect_timeout_s + 2)
        if system is None:
            raise TimeoutError(f"no autopilot on {s.connection} within {sf.agent_connect_timeout_s:.0f} s")
        self._event(f"connected to the flight controller on {s.connection}")
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        direct = MavlinkDirectAsync(system)
        self._direct = direct
        # in lockstep the world's stamped pose is the state (_on_world_pose): the firmware's position and attitude
        # streams are neither read nor asked for (each message woke the agent: 40 a second of sim time)
        state = () if s.lockstep else (self._position_task(tel), self._attitude_task(tel))
        for task in (*state, self._armed_task(tel), self._in_air_task(tel), self._link_task(system),
                     self._status_text_task(tel), self._fc_heartbeat_task(direct), self._fc_prearm_task(direct)):
            self._tasks.append(asyncio.create_task(task))
        if s.ranges_source == "mavlink":
            self._tasks.append(asyncio.create_task(self._distance_sensor_task(system)))
        if s.publish_pose:
            self._tasks.append(asyncio.create_task(self._pose_task()))
        asked = await request_message_rates(tel, s.ranges_source == "mavlink", state=not s.lockstep)
        self._event("asked the flight controller for " + ", ".join(asked))
        await self._read_firmware(system)

        end = time.monotonic() + sf.agent_health_timeout_s
        # ticked boot: MAVSDK's health is wall-timed telemetry; the firmware's own checks on the grid decide instead
        while not s.ticked_boot and not await self._call(tel.health_all_ok(), "read health"):
            if time.monotonic() > end:
                raise TimeoutError(f"the flight controller is not healthy after {sf.agent_health_timeout_s:.0f} s")
            await asyncio.sleep(0.2)
        if self.latest.in_air or await self._call(tel.in_air(), "read in-air state"):
            # restarted (systemd) while flying: do not wait for a take-off that already happened
            self.phase = "landing"
            self._event("started while the copter is in the air: landing it", "warning")
            await self._call(act.land(), "land")
            return await self._wait_landed(act)
        self._params = await self._read_params(system, ParamAsync(system), sf.agent_connect_timeout_s)
        self.phase = "preflight"
        self._event(f"healthy; {len(self._params)} parameters read; waiting for the coordinator")
        unwatched = gcs_failsafe_mismatch(self._params, self.s.sysid)
        if unwatched:
            self._event(unwatched, "warning")

        cmd = await self._wait_command(("takeoff", "abort", "kill", "land"), sf.agent_command_timeout_s)
        if cmd != "takeoff":
            self.phase = "landed"
            self._event(f"{cmd or 'no command'} before take-off: staying on the ground")
            return 0 if cmd else 1
        alt = s.mission.scenario.takeoff_altitude_m
        self.phase = "takeoff"
        if s.ticked_boot:
            await self._ticked_takeoff(direct, alt)
        else:
            await self._call(act.set_takeoff_altitude(alt), "set take-off altitude")
            await self._ready_to_arm(direct)
            await self._vehicle_action(act.arm(), "arm")
            await self._vehicle_action(act.takeoff(), "take off")
        self._event(f"armed, taking off to {alt} m")
        end = time.monotonic() + sf.takeoff_timeout_s / s.speed
        t_end = self.mission_now_s() + sf.takeoff_timeout_s
        ticking = self.clock is not None and (not s.lockstep_join_ready or s.ticked_boot)
        while True:
            if ticking:
                await self._next_tick()  # the first tick answered is the join
            cmd = self._take_command()
            if cmd in ("land", "abort", "kill"):  # the fleet aborts (another copter failed): come down now
                self._event(f"{cmd} during the take-off: landing", "warning")
                return await self._land(act, off)
            n, e, d = self.latest.position_ned
            if at_altitude(d, self.latest.velocity_ned[2], s.mission):
                break
            if ticking and not self.link_ok():  # its firmware fell silent (hung or dead): the fleet comes down
                raise ConnectionError(f"MAVLink link lost during the take-off: no HEARTBEAT from the flight "
                                      f"controller for {FC_SILENT_S:g} s of sim time (at {-d:.2f} m)")
            if self.mission_now_s() > t_end if ticking else time.monotonic() > end:
                raise TimeoutError(f"not at {alt} m after {sf.takeoff_timeout_s:.0f} s: at {-d:.2f} m, "
                                   f"{-self.latest.velocity_ned[2]:+.2f} m/s up (ready within "
                                   f"{s.mission.safety.ready_altitude_m} m, {s.mission.safety.ready_climb_mps} m/s)"
                                   f"{self._fc_said()}")
            if not ticking:
                await asyncio.sleep(0.05)
        # hold in offboard acceleration mode from now on, so the start needs no mode change
        self.safety = SafetyLayer(s.mission, home_ne=(0.0, 0.0))
        await self._send(off, self._hold_setpoint(self.latest.position_ned[:2]))
        if self.clock is None:  # lockstep: a stalled agent stalls the world, which leaves it out (and it holds)
            self._watchdog = ControlWatchdog(max(s.watchdog_s / s.speed, WATCHDOG_MIN_WALL_S),
                                             lambda age: self._on_stall(act, off, age))
        if s.ticked_boot:  # already GUIDED: MAVSDK's mode command is a no-op there, so the ready tick waits not for it
            self._offboard_start = asyncio.ensure_future(self._vehicle_action(off.start(), "start offboard"))
        else:
            await self._vehicle_action(off.start(), "start offboard")
        self._offboard = True
        if self._watchdog is not None:
            self._watchdog.arm()
        self.phase = "ready"
        self._event("ready: hovering in offboard mode, waiting for the start")
        return await self._control_loop(act, off)

    async def _ticked_takeoff(self, direct, alt_m: float) -> None:
        """Ticked boot: GUIDED, arm, take off, each a COMMAND_LONG sent at a grid tick and tried again at the next
        grid tick until the firmware accepts it. The arming is refused until the firmware's own (deterministic)
        boot passes its pre-arm checks, so it is accepted at the first grid tick after that, whenever the agents were
        up; what came before changes nothing that flies (measured: GUIDED taken at 3 s or at 5 s of sim time, with
        as many fewer refused arming tries, flew the same swarm phase to the last bit)."""
        budget_s = self.s.mission.safety.agent_health_timeout_s
        t0 = guided_s = None
        guided = (MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED), "switch to GUIDED")
        for command, params, what in (guided, (MAV_CMD_COMPONENT_ARM_DISARM, (1,), "arm"),
                                      (MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m), "take off")):
            tries = 0
            while True:
                t = await self._grid_tick()
                t0 = t.time_s if t0 is None else t0
                again = command != MAV_CMD_DO_SET_MODE and self._left_guided(guided_s)  # GUIDED first, once more
                if again:
                    self._event(f"the flight controller left GUIDED after taking it (its mode {self.latest.custom_mode} "
                                f"at sim time {t.time_s:.1f} s): GUIDED again")
                sent, sent_params, sent_what = guided if again else (command, params, what)
                tries += not again
                result = await self._command_at_tick(direct, sent, sent_params, sent_what)
                if result == 0 and sent == MAV_CMD_DO_SET_MODE:
                    guided_s = self.clock.now_s
                if result == 0 and not again:
                    break
                if result != 0 and t.time_s - t0 > budget_s:
                    await self._refused(sent_what, result_name(result))
            if command == MAV_CMD_COMPONENT_ARM_DISARM and tries == 1:  # it was armable before the agent asked
                self._event(f"the firmware armed at the first try (sim time {t.time_s:.1f} s): the agents' start-up, "
                            "not the firmware's boot, decided when; this flight may not repeat exactly (docs/fly.md)",
                            "warning")

    def _left_guided(self, guided_s: float | None) -> bool:
        """Ticked boot: has the flight controller left GUIDED since it took it at sim time `guided_s`? Judged on a
        HEARTBEAT a full heartbeat period (1 s) after that, so never on one sent before the change. ArduCopter SITL
        sets the mode of its RC mode switch (FLTMODE_CH: STABILIZE) when RC input first comes in, 3.9 s of sim time
        after boot (its dataflash log: MODE 0, reason RC_COMMAND): a GUIDED taken before that is lost, the copter
        then arms in STABILIZE and refuses the take-off (MAV_RESULT_FAILED), seen when the agents were up early."""
        la = self.latest
        return (guided_s is not None and la.fc_heartbeat_time_s > guided_s + 1.0 + 1e-6
                and la.custom_mode is not None and la.custom_mode != COPTER_GUIDED)

    async def _grid_tick(self):
        """Answer ticks until one on the GRID_S grid; returns it (not answered yet: ours to act on)."""
        while True:
            t = self.clock.current or await self._next_tick()
            k = t.time_s / GRID_S
            if abs(k - round(k)) < 1e-6:
                return t
            await self._next_tick()

    async def _command_at_tick(self, direct, command: int, params, what: str) -> int:
        """One COMMAND_LONG at this tick: named in the tick's answer (the world's relay holds the clock until it is
        in and delivers it before the firmware's next frame); its ack, which the firmware sends within the next
        tick, is awaited there while the world stands. Returns the MAV_RESULT."""
        self._status_texts = []
        sent = asyncio.ensure_future(direct.send_command(self._command_long(command, params)))
        self.clock.commands.append(command)
        await self._next_tick()
        return ack_result(await self._call(sent, what))

    def _command_long(self, command: int, params):
        """A COMMAND_LONG to the flight controller (MavlinkDirect's message; params beyond those given are 0)."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        target = self.latest.fc_sysid or self.s.sysid
        p = list(params) + [0] * (7 - len(params))
        fields = {"target_system": target, "target_component": 1, "command": command, "confirmation": 0,
                  **{f"param{i + 1}": x for i, x in enumerate(p)}}
        return MavlinkMessage(message_name="COMMAND_LONG", target_system_id=target, target_component_id=1,
                              fields_json=json.dumps(fields))

    async def _ready_to_arm(self, direct) -> None:
        """Make an ArduPilot copter armable from whatever mode a previous flight or a pilot left it in.

        ArduCopter refuses to arm in BRAKE (where MAVSDK's offboard.stop() leaves it), LAND (where a landing or a GCS
        failsafe leaves it), RTL, ... (AP_Arming_Copter::arm_checks: "Arm: BRAKE mode not armable"), so the agent
        switches to GUIDED, the mode it takes off in, and then waits until the firmware's own pre-arm checks pass
        (SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK, run once a second by AP_Arming::update). Among them is
        gcs_failsafe_check ("GCS failsafe on": a copter whose previous agent died), which this agent's heartbeats
        clear. If they do not pass within `agent_call_timeout_s` it arms anyway, so the refusal is the firmware's
        own words. PX4 (the simulation) arms in any mode and takes off by command: nothing to do."""
        la, sf = self.latest, self.s.mission.safety
        end = time.monotonic() + sf.agent_call_timeout_s
        while la.autopilot is None and time.monotonic() < end:
            await asyncio.sleep(0.05)
        if la.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
            return
        if la.custom_mode != COPTER_GUIDED:
            await self._set_mode(direct, COPTER_GUIDED, "GUIDED")
        changed = la.mode_wall_s
        end = time.monotonic() + sf.agent_call_timeout_s
        while la.prearm_present and not (la.prearm_ok and la.prearm_wall_s > changed) and time.monotonic() < end:
            await asyncio.sleep(0.05)
        if la.prearm_present and not la.prearm_ok:
            self._event(f"the flight controller's pre-arm checks do not pass after {sf.agent_call_timeout_s:g} s "
                        "in GUIDED: arming anyway for its reason", "warning")

    async def _set_mode(self, direct, custom_mode: int, name: str) -> None:
        """MAV_CMD_DO_SET_MODE (custom mode) and wait until the HEARTBEAT shows it; a refusal is VehicleRefused with
        the firmware's reason ("Mode change to GUIDED failed: requires position")."""
        la, sf = self.latest, self.s.mission.safety
        what = f"switch to {name}"
        self._status_texts = []
        ack = await self._call(direct.send_command(self._command_long(
            MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode))), what)
        result = ack_result(ack)
        if result != 0:
            await self._refused(what, result_name(result))
        end = time.monotonic() + sf.agent_call_timeout_s
        while la.custom_mode != custom_mode:
            if time.monotonic() > end:
                await self._refused(what, f"still in mode {la.custom_mode} after {sf.agent_call_timeout_s:g} s")
            await asyncio.sleep(0.05)
        self._event(f"flight controller in {name}")

    async def _read_params(self, system, param, stall_s: float) -> dict[str, float]:
        """Every parameter of the flight controller, however many: the read may take as long as PARAM_VALUEs keep
        arriving (a firmware's table is ~1500 names, a link may carry a few hundred a second); `stall_s` without a
        new one is a timeout naming how far it got."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        seen = {"n": 0, "of": None, "wall": time.monotonic()}

        async def count():
            async for m in MavlinkDirectAsync(system).subscribe_message("PARAM_VALUE"):
                seen["n"] += 1
                seen["wall"] = time.monotonic()
                try:
                    seen["of"] = int(json.loads(m.fields_json)["param_count"])
                except (ValueError, KeyError, TypeError):
                    pass

        counter = asyncio.create_task(count())
        reading = asyncio.ensure_future(param.get_all_params())
        try:
            while not reading.done():
                await asyncio.wait({reading}, timeout=1.0)
                if not reading.done() and time.monotonic() - seen["wall"] > stall_s:
                    raise TimeoutError(f"read parameters: none arrived for {stall_s:.0f} s ({seen['n']} PARAM_VALUE "
                                       f"of {seen['of'] if seen['of'] is not None else 'an unknown number'})")
            got = reading.result()
        finally:
            counter.cancel()
            await asyncio.gather(counter, return_exceptions=True)
            if not reading.done():
                reading.cancel()
        return {p.name: float(p.value) for p in list(got.int_params) + list(got.float_params)}

    async def _read_firmware(self, system) -> None:
        """The firmware's own AUTOPILOT_VERSION (MAVSDK Info), reported in the status and so in the run folder.
        MAVSDK asks for it on connecting; a vehicle that has not answered yet is asked again for a few seconds."""
        from mavsdk.asyncio.plugins.info import InfoAsync
        from mavsdk.plugins.info import InfoError

        info = InfoAsync(system)
        end = time.monotonic() + self.s.mission.safety.agent_call_timeout_s
        while True:
            try:
                v = await self._call(info.get_version(), "read the firmware version")
                break
            except (InfoError, TimeoutError) as exc:
                if time.monotonic() > end:
                    self._event(f"the flight controller sent no AUTOPILOT_VERSION ({exc})", "warning")
                    return
                await asyncio.sleep(0.5)
        self.firmware = firmware_text(v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch,
                                      getattr(v.flight_sw_version_type, "name", ""), v.flight_sw_git_hash)
        self._event(f"flight controller firmware: {self.firmware}")

    async def _wait_command(self, wanted, timeout_s: float) -> str | None:
        if self.s.ticked_boot:  # on the ticks: the command acts at the tick after it was sent
            t_end = None
            while t_end is None or self.clock.now_s < t_end:
                await self._next_tick()
                t_end = self.clock.now_s + timeout_s if t_end is None else t_end
                cmd = self._take_command()
                if cmd in wanted:
                    return cmd
            return None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            cmd = self._take_command()
            if cmd in wanted:
                return cmd
            if not self._ranges_event.is_set():
                try:
                    await asyncio.wait_for(self._ranges_event.wait(), 0.2)
                except asyncio.TimeoutError:
                    pass
            self._ranges_event.clear()
        return None

    def _hold_setpoint(self, anchor_ne) -> tuple[float, float, float]:
        la = self.latest
        a_ne = hold_acceleration(la.position_ned[:2], la.velocity_ned[:2], anchor_ne,
                                 self.s.mission)
        return setpoint(a_ne, la.position_ned[2], la.velocity_ned, self.s.mission)

    async def _vehicle_action(self, coro, what: str):
        """A vehicle command that the flight controller may refuse: a refusal is one clear error event (with the
        flight controller's own STATUSTEXT, e.g. 'PreArm: ...') and stops the agent."""
        from mavsdk.exceptions import MavsdkError

        self._status_texts = []
        try:
            return await self._call(coro, what)
        except MavsdkError as exc:
            result = getattr(getattr(exc, "result", None), "name", None) or str(exc)
            await self._refused(what, result)

    def _fc_said(self) -> str:
        """The flight controller's mode and its last STATUSTEXTs, for an error that its own state may explain."""
        la = self.latest
        mode = "" if la.custom_mode is None else f"; the flight controller in mode {la.custom_mode}"
        said = f", it said: {'; '.join(self._status_texts)}" if self._status_texts else ""
        return mode + said

    async def _refused(self, what: str, result: str):
        """One error event and a VehicleRefused with the flight controller's own STATUSTEXTs."""
        await asyncio.sleep(0.2)  # the STATUSTEXT with the reason comes with or just after the refusal
        exc = VehicleRefused(what, result, tuple(self._status_texts))
        self._event(str(exc), "error")
        raise exc

    async def _send(self, off, accel_ned) -> None:
        from mavsdk.asyncio.plugins.offboard import AccelerationNed

        if self.profile is not None:
            self.profile.lap("decide")
        a = tuple(float(x) for x in accel_ned)
        if not all(map(math.isfinite, a)):
            # ArduPilot would fly a NaN acceleration (it does not filter it): never send one, hold instead
            self.setpoints_filtered += 1
            if self.setpoints_filtered == 1:
                self._event(f"non-finite setpoint {list(a)} filtered: holding", "error")
            la = self.latest
            a = self._hold_setpoint(la.position_ned[:2])
            if not all(map(math.isfinite, a)):
                a = (0.0, 0.0, 0.0)
        # MAVSDK's set_acceleration_ned stores the setpoint and sends it, waiting for no answer (offboard_impl.cpp):
        # called directly, not through the async plugin's run_in_executor (two thread hand-offs per tick, 1.6 ms of
        # wall per tick on the loaded 2-core machine, bench/realfw_fly.py --profile)
        off._plugin.set_acceleration_ned(AccelerationNed(*a))
        self.setpoints += 1
        if self.clock is not None:  # the tick's answer names it; one per tick
            self.clock.setpoint_ned = tuple(float(x) for x in accel_ned)
        if self.profile is not None:
            self.profile.lap("send")

    async def _next_tick(self):
        """Lockstep: answer the tick, wait for the next; its pose and (unless muted) ranges came before it."""
        t = await self.clock.tick()
        self._tick_perf_s = time.perf_counter()
        if self._first_tick_s is None:
            self._first_tick_s = t.time_s
        la = self.latest
        need_ranges = self.s.ranges_source == "zenoh" and self.s.copter_id not in t.muted
        seq = t.command_seq
        end = time.monotonic() + 2.0  # Zenoh delivers them before the tick; allow the callbacks to catch up
        # at tick 0 also the coordinator's heartbeat of that instant (it sends it before answering): an agent that
        # joins once ready (real firmware) works on tick 0 in its control loop, where the heartbeat's age counts
        need_hb = t.tick == 0 and "coordinator" not in t.dropped
        while (la.pose_time_s < t.time_s - 1e-9 or (need_ranges and la.ranges_time_s < t.time_s - 1e-9)
               or la.command_seq < seq or (need_hb and la.heartbeat_time_s < t.time_s - 1e-9)) \
                and time.monotonic() < end:
            await asyncio.sleep(0.001)
        return t

    async def _wake(self, period_wall: float) -> Inputs:
        """Wait for the next control tick; what the safety layer sees then (ages in mission seconds)."""
        la = self.latest
        if self.clock is not None:
            t = (await self._next_tick()).time_s
            return Inputs(now_s=t, position_ned=la.position_ned, ranges_age_s=t - la.ranges_time_s,
                          coordinator_age_s=t - la.heartbeat_time_s, link_ok=self.link_ok(),
                          command=self._take_command())
        # a tick on new ranges (lowest latency) or at the control period, whichever comes first; the event
        # is cleared on waking, not before waiting, so ranges that arrive while a tick runs are not missed
        if not self._ranges_event.is_set():
            try:
                await asyncio.wait_for(self._ranges_event.wait(), period_wall)
            except asyncio.TimeoutError:
                pass
        self._ranges_event.clear()
        return Inputs(now_s=self.mission_now_s(), position_ned=la.position_ned,
                      ranges_age_s=self.mission_age_s(la.ranges_wall_s),
                      coordinator_age_s=self.mission_age_s(la.heartbeat_wall_s), link_ok=self.link_ok(),
                      command=self._take_command())

    def _on_stall(self, act, off, age_s: float) -> None:
        """Watchdog thread: the control loop has not run for `age_s` (wall) while MAVSDK still resends the last
        setpoint. Stop offboard (MAVSDK: hold = LOITER on ArduPilot, AUTO.LOITER on PX4; MAVSDK stops resending);
        if the flight controller refuses, land. Runs without the event loop (the sync MAVSDK plugins)."""
        self._event(f"watchdog: control loop stalled for {age_s:.1f} s while MAVSDK kept streaming its last "
                    f"setpoint: stopping offboard (hold)", "error")
        try:
            off._plugin.stop()
            self._event("watchdog: offboard stopped, the flight controller holds position", "warning")
        except Exception as exc:
            self._event(f"watchdog: hold refused ({exc}): landing", "error")
            act._plugin.land()

    async def _control_loop(self, act, off) -> int:
        s, la = self.s, self.latest
        period_wall = 1.0 / (s.mission.simulator.control_rate_hz * (s.speed or 1.0))
        while True:
            if self._watchdog is not None:
                self._watchdog.tick()
                if self._watchdog.fired.is_set():  # the loop stalled and the watchdog took over: land now
                    self._event("control loop resumed after the watchdog held the copter: landing", "warning")
                    return await self._land(act, off)
            prof = self.profile
            if prof is not None:
                self.clock.answer()
                prof.lap("answer")
            inputs = await self._wake(period_wall)
            if prof is not None:
                prof.lap("world", self.clock.rx_perf_s)
                prof.lap("wake", self._tick_perf_s)
                prof.lap("inputs")
            if self._offboard_start is not None and self._offboard_start.done():
                self._offboard_start, started = None, self._offboard_start
                started.result()  # a refusal (VehicleRefused) stops the agent as it does when awaited
            rx_wall = la.ranges_wall_s
            fresh = rx_wall > self._last_ranges_rx  # ranges that arrived since the last tick
            self._last_ranges_rx = rx_wall
            d = self.safety.step(inputs)
            for t in d.events:
                self._event(str(t), t.level)
            if d.mode == "swarm" and self.phase == "ready":
                self.phase = "flying"
            if d.action == "swarm":
                if la.readings is None:
                    a_ne = hold_acceleration(la.position_ned[:2], la.velocity_ned[:2],
                                             d.anchor_ne, s.mission)
                else:
                    a_ne = swarm_acceleration(self.genes, la.readings, la.detected, la.yaw_rad,
                                              la.leader_id == s.copter_id, s.mission, la.velocity_ned[:2])
                await self._send(off, setpoint(a_ne, la.position_ned[2], la.velocity_ned, s.mission))
                if fresh:
                    self.latencies_ms.append((time.monotonic() - rx_wall) * 1000.0)
                if self.clock is not None and self._profile_dir:
                    self.profile = self.profile or TickProfile()
                    self.profile.tick_done()
            elif d.action == "hold":
                await self._send(off, self._hold_setpoint(d.anchor_ne))
            elif d.action == "land":
                return await self._land(act, off)
            elif d.action == "kill":
                self.phase = "landed"
                self._leave_before_command()
                await self._call(act.kill(), "kill the motors")
                self._event("motors killed on the coordinator's command", "error")
                return 0
            elif d.action == "stop":
                self.phase, self.error = "error", "MAVLink link lost"
                try:
                    await asyncio.wait_for(off.stop(), 1.0)
                except Exception:
                    pass
                return 1

    def _leave_before_command(self) -> None:
        """Real firmware in lockstep: a command that waits for the flight controller's answer (land, offboard stop,
        kill) would wait for ever while the world stands at this tick; leave the ticks first, so the world's clock
        (and with it the firmware's) runs on while the command is answered."""
        if self.clock is not None and (self.s.lockstep_join_ready or self.s.ticked_boot):
            self.clock.leave()

    async def _land(self, act, off) -> int:
        self.phase = "landing"
        self._leave_before_command()
        if self._watchdog is not None:
            self._watchdog.disarm()
        if self._offboard:  # MAVSDK stops resending the setpoint (ArduCopter: BRAKE), then LAND
            try:
                await asyncio.wait_for(off.stop(), self.s.mission.safety.agent_call_timeout_s)
            except Exception as exc:  # landing matters more than a clean offboard exit
                log.warning("offboard stop: %s", exc)
        await self._call(act.land(), "land")
        self._event("landing")
        return await self._wait_landed(act)

    async def _wait_landed(self, act) -> int:
        sf = self.s.mission.safety
        end = time.monotonic() + sf.landing_timeout_s / self.s.speed
        t_end = self.mission_now_s() + sf.landing_timeout_s
        while self.latest.in_air or self.latest.position_ned[2] < -sf.landed_height_m:
            if time.monotonic() > end if self.clock is None else self.mission_now_s() > t_end:
                raise TimeoutError(f"still in the air {sf.landing_timeout_s:g} s after the land command")
            if not self.link_ok():
                raise ConnectionError("MAVLink link lost while landing")
            await self._pause()
        self.phase = "landed"
        self._event("landed")
        if self.latest.armed:
            try:
                await asyncio.wait_for(act.disarm(), self.s.mission.safety.agent_call_timeout_s)
            except Exception as exc:  # ArduPilot disarms by itself after landing
                log.info("disarm: %s", exc)
        await self._leave_armable()
        return 0

    async def _pause(self) -> None:
        """Let time pass while waiting for the vehicle: the next tick in lockstep (answering this one), else 0.1 s."""
        if self.clock is not None:
            await self._next_tick()
        else:
            await asyncio.sleep(0.1)

    async def _leave_armable(self) -> None:
        """End the mission in a mode the next one arms from: ArduPilot stays in LAND after landing (not armable);
        once disarmed, switch to GUIDED, which arms only from a ground station or companion (ModeGuided::
        allows_arming), so a pilot's sticks cannot arm it there. Best effort: the next agent switches anyway."""
        la, budget_s = self.latest, self.s.mission.safety.agent_call_timeout_s
        end, t_end = time.monotonic() + budget_s, self.mission_now_s() + budget_s
        while la.armed and (time.monotonic() < end if self.clock is None else self.mission_now_s() < t_end):
            await self._pause()  # in lockstep the world stands until this tick is answered: it disarms in sim time
        if la.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA or la.custom_mode == COPTER_GUIDED or la.armed:
            return
        try:
            await self._set_mode(self._direct, COPTER_GUIDED, "GUIDED")
        except Exception as exc:  # the copter is down and disarmed; say so and go on
            self._event(f"left in mode {la.custom_mode}: {exc}", "warning")
