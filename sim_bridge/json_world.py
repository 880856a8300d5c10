"""ONE JSBSim world for N real ArduPilot firmwares (`arducopter --model JSON`), stepped in lockstep.

Each firmware sends one servo packet per physics frame to its own UDP socket here and blocks for the reply
(libraries/SITL/SIM_JSON.cpp at ArduPilot 90700977: `output_servos` sends `<HHI16H` from the firmware's
socket to `--sim-port-out`, `recv_fdm` waits on that same socket for the reply, re-sending the servos after
1 s without one; `--sim-port-in` is not used by the JSON backend). This world waits until every live
firmware has sent its next frame, steps all N FINkens to one instant (so ranges between copters and the
collision rule see one instant), and replies to each. Two things make a frame cheaper without changing a byte a
firmware reads (docs/simulation-jsbsim.md, "Where the wall time goes"): each copter is stepped and its replies
formatted as its frame comes (`prepare`; nothing couples the copters between ticks), and the second frame of a
JSBSim step, whose reply needs nothing its servo packet carries, is answered with the first (`reply_with_next`:
SIM_JSON reads one datagram per `recv_fdm`, so the firmware finds it waiting): one meeting per JSBSim step.

The physics rate is the world's: the reply's `timestamp` advances by `1 / physics_rate_hz`, and the firmware
takes its frame time from it (`recv_fdm`: `adjust_frame_time(1 / deltat)`; `update` then moves `rate_hz`
towards `SCHED_LOOP_RATE` by at most 1 Hz). Measured with this binary: it asks `frame_rate` 1200 until the
first reply, then 401 with 400 Hz timestamps, i.e. one physics frame per 400 Hz main loop; stepping JSBSim at
1200 Hz costs three times the frames for the same sim time (docs/simulation-jsbsim.md, "Real firmware").

Lockstep with the agents (`lockstep=True`): the firmware only handles MAVLink while its clock runs, so the
arming and take-off cannot happen at a standing tick. Until every agent reports `ready` (status on the bus)
the world runs free (paced by `speed`), publishing ranges and poses at the sonar rate; then it publishes
tick 0 and from there stands at every control tick until every live participant answered
(`sim_bridge.lockstep.LockstepGate`): the firmwares block in `recv_fdm` meanwhile, and an agent's setpoint,
already in the firmware's TCP buffer, is read at the tick's instant when the clock goes on.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import struct
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from spoc_fleet.core.constants import GRAVITY_MPS2 as GRAVITY
from spoc_fleet.core.episode import collided_now, formation
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.messages import (PoseMessage, SimControlMessage, StatusMessage, check_fleet_name, copter_key,
                                      decode_lockstep, sim_control_key)

from .ardupilot_json import (BASE_PORT, MalformedPacket, launch_line, motor_commands, parse_servo_packet,
                             quaternion_from_rpy)
from .ranges import RangeService

log = logging.getLogger("sim_bridge.json_world")

# ArduCopter refuses to arm unless its gyro rate is at least 1.8 x SCHED_LOOP_RATE (400 Hz by default): "Arm: Gyro 0
# rate 400Hz < loop ratex1.8 720Hz" with 400 Hz physics (SITL's IMU samples once per physics frame). 800 Hz is
# the lowest multiple of the loop rate it accepts; SITL's own default is 1200.
PHYSICS_RATE_HZ = 800.0
FDM_RATE_HZ = 400.0  # JSBSim's own step (twice the simulated-vehicle world's 200 Hz): one per firmware main loop


def _wrap_pi(x: float) -> float:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def _interpolate(p, q, a: float) -> list[float]:
    """A state a of the way from p to q (FinkenFDM.read rows; roll, pitch, yaw at 6..8 the short way round)."""
    out = [x + a * (y - x) for x, y in zip(p, q)]
    for i in (6, 7, 8):
        out[i] = _wrap_pi(p[i] + a * _wrap_pi(q[i] - p[i]))
    return out
FIRST_FRAME_TIMEOUT_S = 120.0  # wall: every firmware's first servo packet (process start, eeprom wipe)
DEAD_AFTER_S = 5.0  # wall without a packet from a firmware that was sending: gone (it re-sends every 1 s); the
#                    others stand meanwhile, so not longer: their agents' MAVLink links would time out. A firmware
#                    that sends again (a reboot, slow under load) is served again (`revive`).
RECV_POLL_S = 0.2  # wall: a blocking receive wakes this often to check for stop and silence
RELAY_POLL_S = 0.005  # sim: the relay is served this often between stands (not every frame: each poll that finds
#                      telemetry wakes an agent's mavsdk_server, and the poll is 10 % of the world's frame loop)
RESEND_AFTER_S = 0.5  # wall: two re-sends of an answered frame read this far apart: our answer was lost, answer again
N_RNG = 6  # rng_1..rng_6 in the JSON reply (SIM_JSON.cpp keytable)
BOOT_DONE_PHASES = ("ready", "error", "landed")
# with the relay (sim_bridge.serial_relay) the ticks start once every agent has read its firmware's parameters: the
# agents then arm, take off and climb on ticks, each command delivered while the clock stands
RELAY_BOOT_DONE_PHASES = ("preflight", "takeoff", *BOOT_DONE_PHASES)
# `--json-trace FILE`: one row per copter per sonar sample (10 Hz) from the first frame on; tick -1 = before lockstep,
# restarts = how often its firmware re-executed so far, pwm_max_us = its highest motor output; states exact (repr)
TRACE_COLUMNS = ("time_s", "tick", "copter", "restarts", "pwm_max_us", "north_m", "east_m", "down_m", "vn_mps",
                 "ve_mps", "vd_mps", "roll_rad", "pitch_rad", "yaw_rad")
PROFILE_ENV = "SPOC_JSON_PROFILE"  # a file path: the world writes where its wall time went (FrameProfile) at close
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # linux/socket.h: kernel receive time of each datagram


class FrameProfile:
    """Where the world's wall time goes (`SPOC_JSON_PROFILE=FILE`, bench/realfw_fly.py --profile): seconds per part of
    the frame loop, split by phase (PHASES), and each firmware's round trip
    (the kernel's receive time of its servo packet minus when its reply was sent: its wake-up, its frame, its send)."""

    # before tick 0; stands once a second while a copter takes off; at 10 Hz; no agent in the ticks (landing, the end)
    PHASES = ("free", "boot_ticks", "ticks", "landing")
    PARTS = ("wait_frames", "step", "relay_poll", "publish", "stand", "release", "reply", "other")

    def __init__(self, n: int):
        self.n = n
        self.wall = {ph: dict.fromkeys(self.PARTS, 0.0) for ph in self.PHASES}
        self.frames = dict.fromkeys(self.PHASES, 0)
        self.stands = 0
        self.rtt_s = {ph: [0.0] * n for ph in self.PHASES}  # summed round trips of copter i
        self.rtt_n = {ph: [0] * n for ph in self.PHASES}
        self.last = {ph: [0] * n for ph in self.PHASES}  # how often copter i's frame was the last one in
        self.world_wake_s = dict.fromkeys(self.PHASES, 0.0)  # the last frame in (kernel) until the world's recv had it
        self.cycles = dict.fromkeys(self.PHASES, 0)
        self.wakes = {ph: [] for ph in self.PHASES}  # each cycle's world wake-up, for its percentiles
        self.stalls: list[tuple[float, float, int]] = []  # (sim time, wake-up s, copter) of wake-ups over 50 ms

        self.phase = "free"
        self._t = time.perf_counter()

    def lap(self, part: str) -> None:
        """The wall time since the last lap goes to `part` of the current phase."""
        now = time.perf_counter()
        self.wall[self.phase][part] += now - self._t
        self._t = now

    def frame_in(self, links, time_s: float = 0.0) -> None:
        """After wait_frames: which firmware was last, the round trips, the world's own wake-up."""
        arr = [(lk.rx_kernel_s, lk.copter_id, lk.rx_user_s) for lk in links if lk.rx_kernel_s > lk.sent_s > 0]
        if not arr:
            return
        ph = self.phase
        for t, i, _u in arr:
            self.rtt_s[ph][i] += t - links[i].sent_s
            self.rtt_n[ph][i] += 1
        t, i, u = max(arr)
        self.last[ph][i] += 1
        self.world_wake_s[ph] += max(0.0, u - t)
        self.wakes[ph].append(u - t)
        if u - t > 0.05:  # a stall: when, who
            self.stalls.append((round(time_s, 3), round(u - t, 3), i))
        self.cycles[ph] += 1

    def summary(self) -> dict:
        out = {"frames": self.frames, "stands": self.stands,
               "wall_s": {ph: {k: round(v, 3) for k, v in parts.items()} for ph, parts in self.wall.items()},
               "us_per_frame": {ph: {k: round(1e6 * v / max(1, self.frames[ph]), 1) for k, v in parts.items()}
                                for ph, parts in self.wall.items()},
               "rtt_us": {ph: [round(1e6 * s / max(1, n), 1) for s, n in zip(self.rtt_s[ph], self.rtt_n[ph])]
                          for ph in self.PHASES},
               "last_share": {ph: [round(k / max(1, self.cycles[ph]), 3) for k in self.last[ph]] for ph in self.PHASES},
               "world_wake_us": {ph: round(1e6 * self.world_wake_s[ph] / max(1, self.cycles[ph]), 1)
                                 for ph in self.PHASES},
               "world_wake_pct_us": {ph: [round(1e6 * float(x), 1) for x in np.percentile(w, (50, 90, 99, 99.9, 100))]
                                     for ph, w in self.wakes.items() if w},
               "stalls": self.stalls[:50],
               "world_wake_over_2ms_s": {ph: round(sum(x for x in w if x > 0.002), 3) for ph, w in self.wakes.items()}}
        return out



@dataclass
class JsonLink:
    """One firmware's physics socket: the packet waiting for its reply, the last reply (for re-sends)."""

    copter_id: int
    sock: socket.socket
    pending: object = None  # ServoPacket waiting for the next step
    addr: tuple | None = None
    last_count: int | None = None
    last_reply: bytes = b""
    last_rx_wall: float = 0.0
    resent_wall: float | None = None  # when the last re-send of the frame last answered was read (None: since then
    #                                   a new frame came, or our answer went out)
    dead_at_s: float | None = None  # sim time it stopped sending
    gone: bool = False  # its process has exited (the launcher says so): do not wait for its frames
    restarts: int = 0  # frame_count went back: the firmware re-executed (a reboot)
    ahead: int = 0  # its next frames answered before they came (JsonWorld.reply_with_next): consumed, not pending
    ahead_reply: bytes = b""
    stamp: bool = False  # FrameProfile: receive with the kernel's timestamp, note when each reply left
    rx_kernel_s: float = 0.0  # CLOCK_REALTIME, the kernel's receive time of the last datagram (stamp only)
    rx_user_s: float = 0.0  # time.time() when recv returned it
    sent_s: float = 0.0  # time.time() when the last reply was sent
    counts: dict = field(default_factory=lambda: {"frames": 0, "resend": 0, "malformed": 0, "reset": 0})

    @classmethod
    def bind(cls, copter_id: int, host: str = "127.0.0.1", port: int = 0) -> "JsonLink":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((host, port))  # 0 = free: the firmware is then started with --sim-port-out = this port
        s.settimeout(RECV_POLL_S)
        return cls(copter_id, s)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def alive(self) -> bool:
        return self.dead_at_s is None

    def handle(self, data: bytes, addr) -> None:
        """One datagram: a new frame becomes `pending`; a re-sent one (same frame_count as the frame last answered)
        is answered again only when the firmware is seen still waiting for it (`_lost_reply`), never otherwise: a
        second copy of a reply in the firmware's buffer would be read as its next frame, and the firmware would then
        run one frame behind the world for good (time standing still for a frame, each time it happens)."""
        self.last_rx_wall = now = time.monotonic()
        try:
            pkt = parse_servo_packet(data)
        except MalformedPacket as exc:
            self.counts["malformed"] += 1
            if self.counts["malformed"] in (1, 100):
                log.warning("copter %d: dropped servo packet: %s", self.copter_id, exc)
            return
        self.addr = addr
        if self.last_count is not None and pkt.frame_count == self.last_count:
            self.counts["resend"] += 1
            if self.pending is None and self._lost_reply(now):
                self.counts["reanswered"] = self.counts.get("reanswered", 0) + 1
                self.sock.sendto(self.last_reply, addr)
            return
        self.resent_wall = None
        if self.last_count is not None and pkt.frame_count < self.last_count:
            self.counts["reset"] += 1  # the firmware restarted (a reboot re-executes SITL)
            self.restarts += 1
            self.ahead = 0
            log.warning("copter %d: frame_count went back from %d to %d: the firmware restarted",
                        self.copter_id, self.last_count, pkt.frame_count)
        elif self.ahead:  # its answer is already in the firmware's socket
            self.ahead -= 1
            self.last_count, self.last_reply = pkt.frame_count, self.ahead_reply
            return
        self.pending = pkt

    def _lost_reply(self, now: float) -> bool:
        """A re-sent frame: is the firmware still waiting for our answer? SIM_JSON re-sends once a second while it
        waits (SIM_JSON.cpp recv_fdm), so re-sends come RESEND_AFTER_S or more apart when our answer was lost; those
        it sent before our answer came (a stand of > 1 s wall) are read back to back after it, however late the world
        reads them (a slow machine): those are no sign of a lost answer."""
        waiting = self.resent_wall is not None and now - self.resent_wall > RESEND_AFTER_S
        self.resent_wall = now
        return waiting

    def wait_pending(self, stop: threading.Event, limit_s: float) -> bool:
        """Block until this firmware's next frame is pending (True); False when stopped or silent for `limit_s`."""
        while self.pending is None:
            if stop.is_set() or self.gone:
                return False
            try:
                if self.stamp:
                    data, anc, _flags, addr = self.sock.recvmsg(2048, 64)
                    self.rx_user_s = time.time()
                    for level, kind, raw in anc:
                        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
                            sec, ns = struct.unpack_from("qq", raw)
                            self.rx_kernel_s = sec + 1e-9 * ns
                else:
                    data, addr = self.sock.recvfrom(2048)
            except socket.timeout:
                if time.monotonic() - self.last_rx_wall > limit_s:
                    return False
                continue
            except OSError:
                return False
            self.handle(data, addr)
        return True

    def reply(self, payload: bytes) -> None:
        pkt, self.pending = self.pending, None
        self.last_count = pkt.frame_count
        self.last_reply = payload
        self._send(payload)

    def reply_ahead(self, payload: bytes) -> None:
        """Answer the firmware's next frame now, before it is sent (`handle` consumes that frame when it comes)."""
        self.ahead += 1
        self.ahead_reply = payload
        self.counts["ahead"] = self.counts.get("ahead", 0) + 1
        self._send(payload)

    def _send(self, payload: bytes) -> None:
        self.resent_wall = None
        self.counts["frames"] += 1
        if self.stamp:
            self.sent_s = time.time()
        try:
            self.sock.sendto(payload, self.addr)
        except OSError:
            pass

    def close(self) -> None:
        self.sock.close()


def fdm_reply(time_s: float, state, accel_ned, rng: str) -> bytes:
    """The JSON physics reply (SIM_JSON.cpp keys), one object framed by newlines. Plain floats and one format
    string: json.dumps of a dict and numpy rotations cost 46 + 40 us a frame, this about 12."""
    n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = state
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                              math.sin(yaw))
    an, ae, ad = accel_ned
    ad -= GRAVITY  # specific force = kinematic acceleration - gravity, in the world frame, then R_nb^T
    fx = cp * cy * an + cp * sy * ae - sp * ad
    fy = (sr * sp * cy - cr * sy) * an + (sr * sp * sy + cr * cy) * ae + sr * cp * ad
    fz = (cr * sp * cy + sr * sy) * an + (cr * sp * sy - sr * cy) * ae + cr * cp * ad
    qw, qx, qy, qz = quaternion_from_rpy(roll, pitch, yaw)
    return (f'\n{{"timestamp":{time_s:.6f},"imu":{{"gyro":[{p:.9g},{q:.9g},{r:.9g}],'
            f'"accel_body":[{fx:.9g},{fy:.9g},{fz:.9g}]}},"position":[{n:.9g},{e:.9g},{d:.9g}],'
            f'"velocity":[{vn:.9g},{ve:.9g},{vd:.9g}],"quaternion":[{qw:.12g},{qx:.12g},{qy:.12g},{qz:.12g}]'
            f'{rng}}}\n').encode()


class JsonWorld:
    """N FINkens for N JSON firmwares, lockstep between them (and with the agents when `gate` is given)."""

    def __init__(self, genome: Genome, mission, n_copters: int, seed: int = 0,
                 physics_rate_hz: float = PHYSICS_RATE_HZ, fdm_rate_hz: float = FDM_RATE_HZ, speed: float = 0.0, initial_positions_ned=None,
                 rangefinder_genes: list[int | None] | None = None, host: str = "127.0.0.1",
                 ports: list[int] | None = None, answer_ahead: bool = True):
        from .jsbsim.fdm import FinkenFDM

        self.genome, self.mission, self.n = genome, mission, int(n_copters)
        self.dt_s = 1.0 / float(physics_rate_hz)  # one firmware frame
        self.frames_per_fdm_step = max(1, int(round(physics_rate_hz / fdm_rate_hz)))
        self.fdm_dt_s = self.dt_s * self.frames_per_fdm_step
        self.speed = float(speed)
        self.answer_ahead = bool(answer_ahead)  # reply_with_next where it may (False: frame by frame, as before)
        if initial_positions_ned is None:
            init = formation(self.n, mission)
            init[:, 2] = 0.0  # on the ground: the firmware arms and takes off
        else:
            init = np.array(initial_positions_ned, float).reshape(self.n, 3)
        yaw0 = math.radians(mission.scenario.initial_yaw_deg)
        self.fdms = [FinkenFDM(mission, genome, self.fdm_dt_s, init[k], yaw0) for k in range(self.n)]
        self.rotors = self.fdms[0].rotor_count
        rows0 = [f.read() for f in self.fdms]
        self._rows, self._fdm_rows, self._prev = list(rows0), list(rows0), list(rows0)  # per copter, replaced by row
        self._prepared: dict[int, tuple[bytes, bytes | None]] = {}  # `prepare`: copter -> (this reply, the next)
        self._prepare_next = False
        self._acc_rows = [[0.0, 0.0, 0.0] for _ in range(self.n)]
        # the collision rule every 1/200 s, as the simulated-vehicle world checks it at each of its 200 Hz steps
        self.collision_every = max(1, int(round(physics_rate_hz / 200.0)))
        self.steps = 0
        self.source = uuid.uuid4().hex[:12]
        rng = np.random.default_rng(int(seed))  # as the runtime draws it: the (unused) gust seed, then the sonars
        rng.integers(2**63)
        self.ranges = RangeService(genome, mission, self.n, rng, self.source)
        self._rng_text = [""] * self.n
        self.per_tick = max(1, int(round(self.ranges.interval_s / self.dt_s)))
        # rng_k: RNGFNDk of the exported file (k = 1: the altitude sonar, the others a genome sensor each)
        self.rangefinder_genes = list(rangefinder_genes or [None])[:N_RNG]
        self.links = []
        try:
            for i in range(self.n):
                self.links.append(JsonLink.bind(i, host, ports[i] if ports else 0))
        except OSError:
            self.close()
            raise
        self.collision_s: float | None = None
        self.overruns = 0
        self.silences = 0  # links declared gone for silence (wait_frames)
        self.waited_frames_wall_s = 0.0
        self._started_wall: float | None = None
        self.sampled()

    @property
    def time_s(self) -> float:
        return self.steps * self.dt_s

    @property
    def ports(self) -> list[int]:
        return [link.port for link in self.links]

    def positions_ned(self) -> np.ndarray:
        return np.array([r[0:3] for r in self._rows])

    def yaws_rad(self) -> np.ndarray:
        return np.array([r[8] for r in self._rows])

    # ---- frames --------------------------------------------------------------------------------
    def wait_frames(self, stop: threading.Event, until_s: float | None = None) -> bool:
        """Until every live firmware's next frame is here (True), or stop / all gone (False). One blocking receive
        per firmware in turn: they all run meanwhile, so the wait is the slowest one's (no select loop per frame).
        Where it may (`preparing`), each copter is stepped and its replies formatted as its frame comes."""
        prepare = self.preparing(until_s)
        t0 = time.monotonic()
        if self._started_wall is None:
            self._started_wall = t0
            for lk in self.links:
                lk.last_rx_wall = t0
        for lk in self.links:
            if lk.alive and not lk.wait_pending(stop, FIRST_FRAME_TIMEOUT_S if lk.last_count is None else DEAD_AFTER_S):
                if stop.is_set():
                    return False
                lk.dead_at_s = self.time_s
                self.silences += 1
                log.error("copter %d: no frame from its firmware: gone at sim time %.2f s; its FINken's motors stop",
                          lk.copter_id, self.time_s)
            elif prepare and lk.alive:
                self.prepare(lk)
        for lk in self.links:
            if not lk.alive:
                self._revive(lk)
        self.waited_frames_wall_s += time.monotonic() - t0
        return any(lk.alive for lk in self.links)

    def _revive(self, lk: JsonLink) -> None:
        """A link declared gone that sends again (its firmware rebooted slowly) is served from the next frame."""
        lk.sock.setblocking(False)
        try:
            while True:
                data, addr = lk.sock.recvfrom(2048)
                lk.handle(data, addr)
        except (BlockingIOError, InterruptedError, OSError):
            pass
        finally:
            lk.sock.settimeout(RECV_POLL_S)
        if lk.pending is not None:
            log.warning("copter %d: its firmware sends again at sim time %.2f s: served again", lk.copter_id,
                        self.time_s)
            lk.dead_at_s = None

    def step(self) -> None:
        """One firmware frame for every copter. JSBSim steps once per `frames_per_fdm_step` frames (at 1/dt of
        `fdm_rate_hz`) with the pending motor outputs of the frame that starts the step (a copter `prepare` stepped
        already is not stepped again); the frames inside a step see the state interpolated linearly in time (angles
        the short way round), so the firmware's IMU samples a smooth state at the frame rate. ArduCopter sets its
        motors once per 400 Hz main loop, so both frames of a 400 Hz step carry the same outputs but for the odd loop
        that straddles two steps. Plain lists: numpy on 7 x 12 numbers per frame costs more than it saves."""
        k = self.steps % self.frames_per_fdm_step
        if k == 0:
            for i, lk in enumerate(self.links):
                if i not in self._prepared:
                    self._step_fdm(i, lk.pending.pwm_us if lk.pending is not None else None)
        self.steps += 1
        self._rows = [self._row(i, k + 1) for i in range(self.n)]
        if self.steps % self.collision_every == 0 and self.collision_s is None and collided_now(
                [r[:3] for r in self._fdm_rows], self.mission):
            self.collision_s = self.time_s  # the next tick reports it (the coordinator counts it in the swarm phase)

    def _step_fdm(self, i: int, pwm_us) -> None:
        """Copter i's JSBSim step with these motor outputs (None: motors stopped)."""
        old = self._fdm_rows[i]
        row = self.fdms[i].step(motor_commands(pwm_us, self.rotors) if pwm_us is not None else [0.0] * self.rotors)
        inv_dt = 1.0 / self.fdm_dt_s
        self._prev[i], self._fdm_rows[i] = old, row
        self._acc_rows[i] = [(row[3] - old[3]) * inv_dt, (row[4] - old[4]) * inv_dt, (row[5] - old[5]) * inv_dt]

    def _row(self, i: int, k: int) -> list[float]:
        """Copter i's state k frames into the current JSBSim step (k = frames_per_fdm_step: the step's end)."""
        if k == self.frames_per_fdm_step:
            return self._fdm_rows[i]
        return _interpolate(self._prev[i], self._fdm_rows[i], k / self.frames_per_fdm_step)

    @property
    def state(self) -> np.ndarray:
        """(C, 12) raw states (see `FinkenFDM.read`)."""
        return np.array(self._rows)

    def sampled(self) -> None:
        """The sonars were sampled (10 Hz, every sonar of the FINken, the downward one included): the firmwares'
        rangefinders read these until the next sample, as the JSON reply's rng_1.. (formatted once here)."""
        latest = self.ranges.latest_m.tolist()
        self._rng_text = ["".join(f',"rng_{k + 1}":{x:.4f}' for k, x in enumerate(self.rng_m(i, latest)))
                          for i in range(self.n)]

    def rng_m(self, i: int, latest) -> list[float]:
        """rng_1..: the altitude sonar (height above the ground), then the instances' genome sensors."""
        return [max(-self._rows[i][2], 0.0) + 0.05 if gene is None else latest[i][gene]  # sonar ~5 cm above feet
                for gene in self.rangefinder_genes]

    def _reply_text(self, i: int) -> bytes:
        return fdm_reply(self.time_s, self._rows[i], self._acc_rows[i], self._rng_text[i])

    def reply_all(self) -> None:
        for i, lk in enumerate(self.links):
            if lk.pending is not None:
                lk.reply(self._prepared[i][0] if i in self._prepared else self._reply_text(i))
        self._prepared.clear()

    def answers_next(self, steps: int, until_s: float | None = None) -> bool:
        """Once `steps` frames are done, does the next frame's reply depend on nothing the firmwares send in it? So
        when it starts no JSBSim step (the frames inside a step see the state interpolated, whatever motor outputs
        they carry), publishes no tick (a tick's stand must come while every firmware waits for that frame's reply)
        and is not past `until_s`. Then that reply goes out with this one (`reply_with_next`)."""
        return (self.answer_ahead and steps % self.frames_per_fdm_step != 0 and (steps + 1) % self.per_tick != 0
                and (until_s is None or (steps + 1) * self.dt_s + 1e-9 < until_s))

    def reply_with_next(self) -> None:
        """Reply to this frame and, stepped once more, to each firmware's next frame too, in one go (`answers_next`
        must hold): the firmware then reads its next reply without waiting, so the world and the N firmwares meet once
        per JSBSim step instead of once per frame. Each firmware reads the same replies in the same order as frame
        by frame: the same flight (bench/realfw_determinism.py)."""
        now = [(i, lk) for i, lk in enumerate(self.links) if lk.pending is not None]
        first = {i: self._prepared[i][0] if i in self._prepared else self._reply_text(i) for i, _lk in now}
        prepared = dict(self._prepared)
        self._prepared.clear()
        self.step()
        for i, lk in now:
            lk.reply(first[i])
            nxt = prepared.get(i, (b"", None))[1]
            lk.reply_ahead(nxt if nxt is not None else self._reply_text(i))

    def preparing(self, until_s: float | None = None) -> bool:
        """Does this frame start a JSBSim step whose first reply is no tick's? Then `wait_frames` steps each copter
        and formats its replies (`prepare`) as its frame comes, while the others' firmwares still compute theirs,
        and the replies go out together once all are in. Notes whether the next frame's reply is formatted too."""
        s = self.steps
        ok = self.answer_ahead and s % self.frames_per_fdm_step == 0 and (s + 1) % self.per_tick != 0
        self._prepare_next = ok and self.answers_next(s + 1, until_s)
        return ok

    def prepare(self, lk: JsonLink) -> None:
        """Step copter `lk`'s FINken on its frame now and format its reply (and its next frame's): between two ticks
        nothing couples the copters (ranges are sampled at ticks, the collision rule reads the states after `step`),
        so these are the bytes `step` and `reply_all` / `reply_with_next` would format later."""
        i = lk.copter_id
        self._step_fdm(i, lk.pending.pwm_us)
        mid = fdm_reply((self.steps + 1) * self.dt_s, self._row(i, 1), self._acc_rows[i], self._rng_text[i])
        nxt = (fdm_reply((self.steps + 2) * self.dt_s, self._row(i, 2), self._acc_rows[i], self._rng_text[i])
               if self._prepare_next else None)
        self._prepared[i] = (mid, nxt)
        lk.counts["prepared"] = lk.counts.get("prepared", 0) + 1

    def close(self) -> None:
        for lk in self.links:
            lk.close()

    def stats(self) -> dict:
        return {"sim_time_s": round(self.time_s, 6), "steps": self.steps, "physics_rate_hz": 1.0 / self.dt_s,
                "overruns": self.overruns,
                "links": {lk.copter_id: {**lk.counts, "dead_at_s": lk.dead_at_s} for lk in self.links}}


def _no_lap(_part: str) -> None:
    pass


class JsonWorldRuntime:
    """The world's loop with the bus: ranges and poses at the sonar rate, the boot, then lockstep ticks."""

    def __init__(self, world: JsonWorld, session=None, fleet: str = "sim", lockstep: bool = False,
                 grace_s: float = 10.0, coordinator: bool = True, trace_path=None, relay=None):
        check_fleet_name(fleet)
        self.relay = relay  # sim_bridge.serial_relay.SerialRelay: each agent's MAVLink to its firmware, or None
        self._profile_path = os.environ.get(PROFILE_ENV) or None
        self.prof = FrameProfile(world.n) if self._profile_path else None
        if self.prof is not None:
            for lk in world.links:
                lk.stamp = True
                lk.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self._trace = None
        if trace_path is not None:  # every copter's state at every sonar sample, boot included (TRACE_COLUMNS)
            self._trace = open(trace_path, "w", buffering=1 << 16)
            self._trace.write(",".join(TRACE_COLUMNS) + "\n")
        self.world, self.session, self.fleet = world, session, fleet
        self.bus = self.gate = None
        self._stop = threading.Event()
        self.ticks = 0
        self._report_wall = time.monotonic()
        self._silences_told = 0
        self.booting = lockstep
        self._phases: dict[int, str] = {}
        self._status_sub = self._control_sub = None
        if session is not None:
            from spoc_fleet.core.bus import FleetPublisher

            self.bus = FleetPublisher(session, fleet, world.n, world.source)
        if lockstep:
            if session is None:
                raise ValueError("lockstep needs the bus")
            from .lockstep import LockstepGate

            self.gate = LockstepGate(session, fleet, world.n, world.source, grace_s, coordinator=coordinator)
            self._status_sub = session.declare_subscriber(copter_key(fleet, "*", "status"), self._on_status)
        if session is not None:
            self._control_sub = session.declare_subscriber(sim_control_key(fleet), self._on_control)

    def _on_status(self, sample) -> None:  # Zenoh's thread
        msg = decode_lockstep(StatusMessage, sample.payload.to_bytes())
        if msg is not None:
            self._phases[msg.copter_id] = msg.phase

    def _on_control(self, sample) -> None:  # Zenoh's thread
        msg = decode_lockstep(SimControlMessage, sample.payload.to_bytes())
        for i in (msg.firmware_gone if msg is not None else ()):
            if 0 <= i < self.world.n:
                self.world.links[i].gone = True
                log.warning("copter %d: its firmware process exited (the launcher says): not waiting for it", i)

    def _tell_silent(self) -> None:
        """Name the firmwares found silent (not those the launcher said exited) to the fleet: in each tick from now
        on and in an error event, so that its agent and the launcher count it as a firmware that stopped."""
        self._silences_told = self.world.silences
        for lk in self.world.links:
            if lk.dead_at_s is not None and not lk.gone:
                self.gate.firmware_silent(lk.copter_id, lk.dead_at_s, f"its firmware sent no physics frame for "
                                          f"{DEAD_AFTER_S:g} s of wall time: it hangs (its process is still there); "
                                          "its FINken's motors stop")

    def boot_done(self) -> bool:
        done = RELAY_BOOT_DONE_PHASES if self.relay is not None else BOOT_DONE_PHASES
        return len(self._phases) >= self.world.n and all(self._phases.get(i) in done for i in range(self.world.n))

    def _stands_at(self, t: float) -> bool:
        """Every tick, but with the relay while a copter is still taking off only the ticks on BOOT_TICK_S's grid
        (its agent sends its commands there: 40 stands for the ~40 s the firmware takes to be armable, not 400)."""
        from spoc_fleet.core.messages import BOOT_PHASES, BOOT_TICK_S

        boot = self.relay is not None and any(self.gate.phases.get(p, "") in BOOT_PHASES for p in self.gate.live
                                              if p != "coordinator")
        if self.prof is not None:
            self.prof.phase = ("boot_ticks" if boot else "ticks" if any(p != "coordinator" for p in self.gate.live)
                               else "landing")
        if not boot:
            return True
        k = t / BOOT_TICK_S
        return abs(k - round(k)) < 1e-6

    def _stand(self, t: float) -> None:
        """Stand at this tick until every live participant answered it; with the relay, until what each agent's
        answer names has come, then write every agent's bytes of this tick to its firmware (before any reply)."""
        from spoc_fleet.core.messages import copter_participant

        lap = self.prof.lap if self.prof is not None else _no_lap

        eps = self.relay.endpoints if self.relay is not None else []
        for e in eps:  # ticked while its agent is in lockstep: what it sends waits for a standing clock
            e.ticked = copter_participant(e.copter_id) in self.gate.live and not e.lockstep_out
        answers = self.gate.wait(self.ticks, t, eps, (), self._stop, self.world.collision_s)
        lap("stand")
        for e in eps:
            a = answers.get(copter_participant(e.copter_id))
            e.release(a.setpoint_ned if a is not None else None, t if a is not None else None)
            e.ticked = copter_participant(e.copter_id) in self.gate.live and not e.lockstep_out
        lap("release")

    def stop(self) -> None:
        self._stop.set()

    def _publish(self, t: float) -> None:
        w = self.world
        w.ranges.sample(t, w.positions_ned(), w.yaws_rad())
        w.sampled()
        if self._trace is not None:
            tick = -1 if self.booting or self.gate is None else self.ticks
            for i, (row, lk) in enumerate(zip(w._rows, w.links)):
                pwm = max(lk.pending.pwm_us[:w.rotors]) if lk.pending is not None else 0
                self._trace.write(f"{t:.6f},{tick},{i},{lk.restarts},{pwm}," + ",".join(repr(x) for x in row[:9]) + "\n")
        if self.bus is None:
            return
        for i in range(w.n):
            self.bus.publish_ranges(w.ranges.message(i))
        for i in range(w.n):
            n, e, d, vn, ve, vd, roll, pitch, yaw = w._rows[i][:9]
            self.bus.publish_pose(PoseMessage(copter_id=i, time_s=t, source=w.source, position_ned_m=(n, e, d),
                                              velocity_ned_mps=(vn, ve, vd), attitude_rpy_rad=(roll, pitch, yaw)))

    def run(self, duration_s: float | None = None) -> None:
        """Serve the firmwares until stop(), `duration_s` of sim time, or every firmware is gone."""
        w, stop, prof = self.world, self._stop, self.prof
        lap = prof.lap if prof is not None else _no_lap
        wall0 = sim0 = None
        relay_due, relay_every = 0, max(1, int(round(RELAY_POLL_S / w.dt_s)))
        if self.relay is not None:  # the first frame waits for every agent: their start-up takes no sim time
            log.warning("waiting for every agent to connect to its relay before the first frame")
            if not self.relay.wait_connected(stop):
                return
        if prof is not None:
            lap("other")
        while not stop.is_set():
            if not w.wait_frames(stop, duration_s):
                break
            if w.silences != self._silences_told and self.gate is not None:
                self._tell_silent()
            if prof is not None:
                prof.frame_in(w.links, w.time_s)
                prof.frames[prof.phase] += 1
                lap("wait_frames")
            if w.speed > 0:
                if wall0 is None:
                    wall0, sim0 = time.monotonic(), w.time_s
                wait = wall0 + (w.time_s + w.dt_s - sim0) / w.speed - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                elif wait < -0.25:
                    w.overruns += 1
                    wall0 -= wait
                lap("other")
            w.step()
            lap("step")
            if self.relay is not None and w.steps >= relay_due:  # the firmwares' MAVLink to their agents, the
                self.relay.poll()  # agents' (held or forwarded); and at every stand (the gate's wait, the release)
                self.relay.feed_heartbeats(w.time_s)
                relay_due = w.steps + relay_every
                lap("relay_poll")
            t = w.time_s
            if w.steps % w.per_tick == 0:
                if w.steps % (w.per_tick * 100) == 0:
                    now = time.monotonic()
                    log.warning("sim time %.1f s, wall %.1f s since the last report (%s)", t,
                                now - self._report_wall, "booting" if self.booting else f"tick {self.ticks}")
                    self._report_wall = now
                self._publish(t)
                lap("publish")
                if self.gate is not None and not (self.booting and not self.boot_done()) and self._stands_at(t):
                    if self.booting:
                        self.booting = False
                        log.warning("every agent is %s at sim time %.2f s: lockstep ticks from here",
                                    "/".join(sorted(set(self._phases.values()))), t)
                    self._stand(t)
                    if prof is not None:
                        prof.stands += 1
                    w.collision_s = None
                    self.ticks += 1
                    if not self.gate.active:
                        log.info("every participant has left at sim time %.2f s", t)
                    wall0 = None  # pace again from here: the stand took wall time, not sim time
                    for lk in w.links:  # a stand is not silence
                        lk.last_rx_wall = max(lk.last_rx_wall, time.monotonic())
                    lap("other")
            if w.answers_next(w.steps, duration_s):
                w.reply_with_next()
                if prof is not None:
                    prof.frames[prof.phase] += 1
            else:
                w.reply_all()
            lap("reply")
            if duration_s is not None and w.time_s + 1e-9 >= duration_s:
                break

    def close(self) -> None:
        self._stop.set()
        if self.prof is not None and self._profile_path:
            import json

            with open(self._profile_path, "w") as f:
                json.dump({"sim_time_s": round(self.world.time_s, 3), **self.prof.summary()}, f, indent=1)
            self._profile_path = None
        if self._trace is not None:
            self._trace.close()
            self._trace = None
        for x in (self._status_sub, self._control_sub):
            if x is not None:
                try:
                    x.undeclare()
                except Exception:
                    pass
        if self.gate is not None:
            self.gate.close()
        if self.relay is not None:
            self.relay.close()
        self.world.close()

    def stats(self) -> dict:
        out = self.world.stats()
        out["ticks"] = self.ticks
        if self.gate is not None:
            out["lockstep"] = {"dropped": list(self.gate.dropped), "waited_wall_s": round(self.gate.waited_wall_s, 3)}
        if self.relay is not None:
            out["relay"] = self.relay.stats()
        return out



def rangefinder_genes(genome: Genome, firmware: str) -> list[int | None]:
    """rng_k -> the genome sensor RNGFNDk of the exported file holds (None: the downward altitude sonar)."""
    from spoc_fleet.core.rangefinders import rangefinder_instances

    by_instance = {ri.instance: ri.gene for ri in rangefinder_instances(genome, firmware)}
    return [by_instance.get(k) for k in range(1, N_RNG + 1)]


def json_world_command(genome_path, mission_path, copters: int = 1, instance: int = 0, free_ports: bool = False,
                       seed: int = 0, speed: float = 0.0, fleet: str = "sim", zenoh_connect=(), zenoh_listen=(),
                       zenoh: bool = True, lockstep: bool = False, grace_s: float = 10.0, coordinator: bool = True,
                       duration_s: float = 0.0, firmware: str = "copter-4.7", trace_path=None,
                       relay_ports: list[int] | None = None) -> dict:
    """`spoc-fleet sim --backend ardupilot-json`: one world for `copters` JSON firmwares until SIGINT/SIGTERM (or
    `duration_s` of sim time). Prints one line per copter naming its UDP port (`--sim-port-out` of its firmware)."""
    import json
    import signal
    import sys

    from spoc_fleet.core.errors import SpocInputError
    from spoc_fleet.core.genome import load_genome
    from spoc_fleet.core.mission import load_mission

    from .jsbsim_backend import validate

    if genome_path is None:
        raise SpocInputError("--genome", "missing; give the genome file the FINkens carry")
    top = (65535 - BASE_PORT) // 10 - copters + 1
    if not free_ports and not 0 <= instance <= top:
        raise SpocInputError("--instance", f"must lie in [0, {top}] (UDP 9002 + 10 x instance, one per copter)")
    if not duration_s >= 0:
        raise SpocInputError("--duration", f"must be >= 0 (got {duration_s})")
    if relay_ports and (len(relay_ports) != copters or not all(0 < p < 65536 for p in relay_ports)):
        raise SpocInputError("--json-relay", f"needs one TCP port (1..65535) per copter ({copters}), got "
                                             f"{','.join(map(str, relay_ports))}")
    m = load_mission(mission_path)
    g = load_genome(genome_path, m.sensors)
    validate([g], m, copters)
    ports = None if free_ports else [BASE_PORT + 10 * (instance + k) for k in range(copters)]
    try:
        world = JsonWorld(g, m.with_changes(scenario={"swarm_size": copters}), copters, seed=seed, speed=speed,
                          rangefinder_genes=rangefinder_genes(g, firmware), ports=ports)
    except OSError as exc:
        raise SpocInputError("--instance", f"UDP ports {ports} are not free ({exc.strerror}); is another world "
                                           f"running? pick another --instance") from None
    session = None
    if zenoh:
        from spoc_fleet.core.bus import open_session

        session = open_session(tuple(zenoh_listen), tuple(zenoh_connect))
    relay = None
    if relay_ports:
        from .serial_relay import SerialRelay

        relay = SerialRelay(relay_ports)
    rt = JsonWorldRuntime(world, session, fleet, lockstep, grace_s, coordinator, trace_path, relay)
    old = {s: signal.signal(s, lambda _s, _f: rt.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for i, p in enumerate(world.ports):
            print(f"copter {i}: json udp 127.0.0.1:{p}")
        for i, p in enumerate(relay.ports if relay is not None else ()):
            print(f"relay {i}: tcp 127.0.0.1:{p} (MAVLink to the firmware's TCP {relay_ports[i]})")
        how = ("arducopter --model JSON:127.0.0.1 ... --sim-port-out PORT (each copter's port above)" if free_ports
               else "; ".join(launch_line(instance + k) for k in range(copters)))
        print(f"ardupilot-json: {copters} FINkens, {1 / world.dt_s:g} Hz frames (genome {g.sha256()[:12]}, mission "
              f"{m.name}); start ArduPilot with: {how}")
        sys.stdout.flush()
        rt.run(duration_s if duration_s > 0 else None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        stats = rt.stats()
        rt.close()
        if session is not None:
            session.close()
    print(f"stopped at sim time {world.time_s:.3f} s: " + json.dumps(
        {k: v for k, v in stats.items() if k != "sim_time_s"}, sort_keys=True), file=sys.stderr)
    return stats
