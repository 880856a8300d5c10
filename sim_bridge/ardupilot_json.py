"""ArduPilot JSON-SITL backend: a real `arducopter --model JSON:127.0.0.1` flies the JSBSim FINken.

ArduPilot sends one servo packet per physics step (UDP to 9002 + 10 * instance) and blocks for the
reply: `<HHI16H` (magic 18458) or `<HHI32H` (magic 29569) = magic, frame_rate, frame_count, PWM in µs.
We step the FINken once per new frame_count, answer a repeated frame_count with the same reply
(a resend), and reset on a smaller one (ArduPilot restarted). The reply is one JSON object framed by
newlines: timestamp, imu (gyro, accel_body), position, velocity, quaternion, and rng_1..rng_6.

Launch (ArduPilot is not installed here; documented for a machine that has it):
    spoc-fleet sim --backend ardupilot-json --genome g.json        # this physics, port 9002
    arducopter --model JSON:127.0.0.1 --defaults copter.parm -I0   # MAVLink then on tcp 5760
Instance I listens on 9002 + 10 I and pairs with `arducopter ... -I<I>` (MAVLink on tcp 5760 + 10 I).
"""

from __future__ import annotations

import json
import logging
import math
import signal
import socket
import struct
import sys
from collections import Counter
from dataclasses import dataclass

import numpy as np

from spoc_fleet.core.genome import Genome, genome_arrays
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.constants import GRAVITY_MPS2 as GRAVITY
from spoc_fleet.core.sensing import cone_ranges

log = logging.getLogger("sim_bridge.ardupilot_json")

SERVO_16 = struct.Struct("<HHI16H")
SERVO_32 = struct.Struct("<HHI32H")
MAGIC_16, MAGIC_32 = 18458, 29569
BASE_PORT = 9002
MAX_DT_S = 0.02  # never integrate more than this per frame, whatever frame_rate says
PWM_MIN_US, PWM_MAX_US = 1000.0, 2000.0
N_RANGEFINDERS = 6  # rng_1..rng_6


class MalformedPacket(ValueError):
    """A datagram on the servo port that is not an ArduPilot servo packet."""


@dataclass(frozen=True)
class ServoPacket:
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoPacket:
    """Decode a 16- or 32-channel servo packet; raise MalformedPacket naming what is wrong."""
    if len(data) == SERVO_16.size:
        magic, rate, count, *pwm = SERVO_16.unpack(data)
        if magic != MAGIC_16:
            raise MalformedPacket(f"magic {magic} is not {MAGIC_16} for a 16-channel packet")
    elif len(data) == SERVO_32.size:
        magic, rate, count, *pwm = SERVO_32.unpack(data)
        if magic != MAGIC_32:
            raise MalformedPacket(f"magic {magic} is not {MAGIC_32} for a 32-channel packet")
    else:
        raise MalformedPacket(f"{len(data)} bytes; a servo packet has {SERVO_16.size} or {SERVO_32.size}")
    if rate == 0:
        raise MalformedPacket("frame_rate is 0")
    return ServoPacket(rate, count, tuple(pwm))


def motor_commands(pwm_us, rotor_count: int) -> np.ndarray:
    """ArduPilot's motor outputs (channels 1..n, quad-X order) as 0..1 commands."""
    pwm = np.asarray(pwm_us[:rotor_count], float)
    return np.clip((pwm - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US), 0.0, 1.0)


def quaternion_from_rpy(roll, pitch, yaw) -> list[float]:
    """(w, x, y, z) of the NED->FRD attitude, ZYX Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]


def rotation_nb(roll, pitch, yaw) -> np.ndarray:
    """Body (FRD) to world (NED) rotation matrix, ZYX Euler angles."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


class FinkenPhysics:
    """The JSBSim FINken driven by raw motor commands, with an IMU and the genome's first six sonars."""

    def __init__(self, genome: Genome, mission: Mission, dt_s: float, initial_ned=(0.0, 0.0, 0.0),
                 others_ned: np.ndarray | None = None):
        self.genome, self.mission, self.dt_s = genome, mission, dt_s
        self.initial_ned = tuple(initial_ned)
        self.others_ned = np.zeros((0, 3)) if others_ned is None else np.asarray(others_ned, float)
        self.genes = genome_arrays([genome], mission)
        self.reset()

    def reset(self) -> None:
        from sim_bridge.jsbsim.fdm import FinkenFDM

        self.fdm = FinkenFDM(self.mission, self.genome, self.dt_s, self.initial_ned)
        self.time_s = 0.0
        self._state = self.fdm.read()
        self._accel_ned = np.zeros(3)

    def step(self, motor_cmd: np.ndarray) -> None:
        v0 = np.array(self._state[3:6])
        self._state = self.fdm.step(motor_cmd)
        self._accel_ned = (np.array(self._state[3:6]) - v0) / self.dt_s
        self.time_s += self.dt_s

    def ranges_m(self) -> list[float]:
        """rng_1..rng_6: the first six enabled sensors of the genome, against the other copters (if any)."""
        pos = np.vstack([np.array(self._state[:3])[None], self.others_ned])[None]
        yaw = self._state[8]
        idx = np.flatnonzero(self.genes.enabled[0])[:N_RANGEFINDERS]
        bearing = (yaw + self.genes.yaw_rad[0, idx])[None, None].repeat(pos.shape[1], 1)
        r, _ = cone_ranges(pos, bearing, self.genes.half_fov_rad[0, idx], self.genes.range_m[0, idx], True,
                           self.mission.vehicle.frame_radius_m, self.mission.sensors.min_reading_m)
        return [float(x) for x in r[0, 0]]

    def fdm_json(self) -> dict:
        n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = self._state
        f_body = rotation_nb(roll, pitch, yaw).T @ (self._accel_ned - np.array([0.0, 0.0, GRAVITY]))
        out = {
            "timestamp": round(self.time_s, 9),
            "imu": {"gyro": [p, q, r], "accel_body": [float(x) for x in f_body]},
            "position": [n, e, d],
            "velocity": [vn, ve, vd],
            "quaternion": quaternion_from_rpy(roll, pitch, yaw),
        }
        for i, rng in enumerate(self.ranges_m(), start=1):
            out[f"rng_{i}"] = rng
        return out


class JsonSitlBridge:
    """Frame logic without sockets: a servo packet in, the reply out (or None for a malformed packet)."""

    def __init__(self, physics: FinkenPhysics):
        self.physics = physics
        self.last_count: int | None = None
        self.last_reply = b""
        self.counts: Counter[str] = Counter()

    def handle(self, data: bytes) -> bytes | None:
        try:
            pkt = parse_servo_packet(data)
        except MalformedPacket as exc:
            self.counts["malformed"] += 1
            if self.counts["malformed"] in (1, 10, 100, 1000):
                log.warning("dropped servo packet: %s (%d so far)", exc, self.counts["malformed"])
            return None
        if self.last_count is not None and pkt.frame_count == self.last_count:
            self.counts["resend"] += 1
            return self.last_reply
        if self.last_count is not None and pkt.frame_count < self.last_count:
            self.counts["reset"] += 1
            log.info("frame_count went back from %d to %d: ArduPilot restarted, resetting the FINken",
                     self.last_count, pkt.frame_count)
            self.physics.reset()
        elif self.last_count is not None and pkt.frame_count > self.last_count + 1:
            self.counts["lost"] += pkt.frame_count - self.last_count - 1
        dt = min(1.0 / pkt.frame_rate_hz, MAX_DT_S)
        if abs(dt - self.physics.dt_s) > 1e-12:
            self.physics.dt_s = dt
            self.physics.fdm.fdm.set_dt(dt)
        self.physics.step(motor_commands(pkt.pwm_us, self.physics.fdm.rotor_count))
        self.counts["step"] += 1
        self.last_count = pkt.frame_count
        self.last_reply = ("\n" + json.dumps(self.physics.fdm_json(), separators=(",", ":")) + "\n").encode()
        return self.last_reply


def bind_servo_socket(instance: int = 0, host: str = "127.0.0.1", port: int | None = None) -> socket.socket:
    """The UDP socket ArduPilot instance `instance` sends its servo packets to (9002 + 10 * instance)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port if port is not None else BASE_PORT + 10 * instance))
    return sock


def serve(bridge: JsonSitlBridge, sock: socket.socket, stop=None, timeout_s: float = 0.5) -> None:
    """Answer servo packets on `sock` until `stop()` is true, replying to the sender; closes the socket."""
    sock.settimeout(timeout_s)
    try:
        while stop is None or not stop():
            try:
                data, addr = sock.recvfrom(2048)
            except socket.timeout:
                continue
            reply = bridge.handle(data)
            if reply is not None:
                sock.sendto(reply, addr)
    finally:
        sock.close()


MAX_INSTANCE = (65535 - BASE_PORT) // 10


def launch_line(instance: int) -> str:
    """The ArduPilot command line that flies this physics (documented; no ArduPilot binary ships here)."""
    return f"arducopter --model JSON:127.0.0.1 --defaults copter.parm -I{instance}"


def sim_command(backend: str, genome_path, mission_path, instance: int = 0, duration_s: float = 0.0,
                host: str = "127.0.0.1") -> dict:
    """`spoc-fleet sim --backend ardupilot-json`: serve the FINken's physics to one ArduPilot SITL instance until
    SIGINT/SIGTERM (or `duration_s` of sim time); prints the launch line, returns the frame counts."""
    from spoc_fleet.core.errors import SpocInputError
    from spoc_fleet.core.genome import load_genome
    from spoc_fleet.core.mission import load_mission

    from .jsbsim_backend import validate

    if backend != "ardupilot-json":
        raise SpocInputError("--backend", f"must be mavlink or ardupilot-json (got {backend!r})")
    if genome_path is None:
        raise SpocInputError("--genome", "missing; give the genome file the FINken carries")
    if not 0 <= instance <= MAX_INSTANCE:
        raise SpocInputError("--instance", f"must lie in [0, {MAX_INSTANCE}] (UDP 9002 + 10 x instance)")
    if not duration_s >= 0:
        raise SpocInputError("--duration", f"must be >= 0 (got {duration_s})")
    m = load_mission(mission_path)
    g = load_genome(genome_path, m.sensors)
    validate([g], m, 1)
    port = BASE_PORT + 10 * instance
    try:
        sock = bind_servo_socket(instance, host)
    except OSError as exc:
        raise SpocInputError("--instance", f"UDP {host}:{port} is not free ({exc.strerror}); is another "
                                           f"instance running? pick another --instance") from None
    bridge = JsonSitlBridge(FinkenPhysics(g, m, 1.0 / 400.0))  # dt follows the packets' frame_rate
    stopping: list[int] = []
    old = {s: signal.signal(s, lambda signum, _f: stopping.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"ardupilot-json: FINken physics for instance {instance} on udp {host}:{port} "
              f"(genome {g.sha256()[:12]}, mission {m.name}); start ArduPilot with:")
        print(f"  {launch_line(instance)}")
        sys.stdout.flush()
        serve(bridge, sock, stop=lambda: bool(stopping) or (duration_s > 0 and bridge.physics.time_s >= duration_s),
              timeout_s=0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    stats = {"sim_time_s": round(bridge.physics.time_s, 6), **dict(bridge.counts)}
    print(f"stopped at sim time {bridge.physics.time_s:.3f} s: " + json.dumps(
        {k: v for k, v in stats.items() if k != "sim_time_s"}, sort_keys=True), file=sys.stderr)
    return stats
