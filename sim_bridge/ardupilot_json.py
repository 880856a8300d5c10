"""ArduPilot's JSON-SITL protocol: the servo packets a real `arducopter --model JSON:127.0.0.1` sends, decoded.

ArduPilot sends one servo packet per physics step (UDP to 9002 + 10 * instance, or --sim-port-out) and blocks
for the reply: `<HHI16H` (magic 18458) or `<HHI32H` (magic 29569) = magic, frame_rate, frame_count, PWM in µs.
The world that answers (every copter of a swarm in one JSBSim world) is `sim_bridge.json_world`:
    spoc-fleet sim --backend ardupilot-json --genome g.json --copters 3     # UDP 9002, 9012, 9022
    arducopter --model JSON:127.0.0.1 --defaults copter.parm,finken.param -I0   # and -I1, -I2
or all of it, agents and coordinator included: `spoc-fleet fly --sim --arducopter PATH`.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass

import numpy as np


log = logging.getLogger("sim_bridge.ardupilot_json")

SERVO_16 = struct.Struct("<HHI16H")
SERVO_32 = struct.Struct("<HHI32H")
MAGIC_16, MAGIC_32 = 18458, 29569
BASE_PORT = 9002
PWM_MIN_US, PWM_MAX_US = 1000.0, 2000.0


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


def motor_commands(pwm_us, rotor_count: int) -> list[float]:
    """ArduPilot's motor outputs (channels 1..n, quad-X order) as 0..1 commands (plain floats: once per copter and
    frame, numpy costs more than it saves)."""
    return [min(max((x - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US), 0.0), 1.0) for x in pwm_us[:rotor_count]]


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


MAX_INSTANCE = (65535 - BASE_PORT) // 10


def launch_line(instance: int) -> str:
    """The ArduPilot command line for instance `instance` of `spoc-fleet sim --backend ardupilot-json` (UDP
    9002 + 10 x instance). `finken.param` is the genome's FINken file as `fly --sim --arducopter` loads it (the
    stock export, quad-X by its own FRAME_CLASS 1 / FRAME_TYPE 1 over copter.parm's 0 = plus, with SITL rangefinders)."""
    return f"arducopter --model JSON:127.0.0.1 --defaults copter.parm,finken.param -I{instance}"
