"""The agent's control law, pure: ranges -> behaviour (batch of one) -> acceleration setpoint (NED).

Acceleration-only setpoints carry no altitude reference, so a PD altitude-hold term fills the down
axis; a PD position hold replaces the swarm force when the safety layer asks to hold.
"""

from __future__ import annotations

import numpy as np

from spoc_fleet.core.behaviour import acceleration_command, limit_norm, swarm_force, world_bearing
from spoc_fleet.core.genome import GenomeArrays
from spoc_fleet.core.mission import Mission


def readings_vector(genes: GenomeArrays, sensor_index, ranges_m) -> tuple[np.ndarray, np.ndarray]:
    """Full (S,) readings and detections from a ranges message (readings of the listed sensors only)."""
    s = genes.yaw_rad.shape[1]
    readings = genes.range_m[0].copy()
    detected = np.zeros(s, dtype=bool)
    for i, r in zip(sensor_index, ranges_m):
        if 0 <= i < s and genes.enabled[0, i]:
            readings[i] = r
            detected[i] = r < genes.range_m[0, i]
    return readings, detected


def swarm_acceleration(genes: GenomeArrays, readings_m, detected, copter_yaw_rad: float, is_leader: bool,
                       mission: Mission) -> np.ndarray:
    """Algorithm 1 for one copter (the one implementation, batch of one): (north, east) m/s^2, limited."""
    bearing = world_bearing(np.array([[copter_yaw_rad]]), genes.yaw_rad)  # (1, 1, S)
    leader = np.zeros((1, 1, 2))
    if is_leader:
        leader[0, 0] = mission.leader_force_ne
    force = swarm_force(genes.ar_id, genes.pa, genes.pb, genes.pc, np.asarray(readings_m, float)[None, None],
                        np.asarray(detected, bool)[None, None], bearing, leader)
    return acceleration_command(force, genes.mass_kg, mission.simulator.max_accel_mps2)[0, 0]


def hold_acceleration(position_ne, velocity_ne, anchor_ne, mission: Mission) -> np.ndarray:
    """PD position hold in acceleration mode: brake, then stay at the anchor."""
    sf = mission.safety
    a = sf.hold_kp_per_s2 * (np.asarray(anchor_ne) - position_ne) - sf.hold_kd_per_s * np.asarray(velocity_ne)
    return limit_norm(a, mission.simulator.max_accel_mps2)


def altitude_acceleration(down_m: float, velocity_down_mps: float, mission: Mission) -> float:
    """PD altitude hold at the take-off altitude: a_down = kp (d_ref - d) - kd v_down, limited."""
    sf = mission.safety
    a = sf.altitude_kp_per_s2 * (-mission.scenario.takeoff_altitude_m - down_m) - sf.altitude_kd_per_s * velocity_down_mps
    lim = mission.simulator.max_accel_mps2
    return float(np.clip(a, -lim, lim))


def speed_limited(accel_ne, velocity_ne, mission: Mission) -> np.ndarray:
    """At the speed limit, drop the part of the command that would speed the copter up further."""
    v = np.asarray(velocity_ne, float)
    speed = float(np.linalg.norm(v))
    a = np.asarray(accel_ne, float)
    if speed >= mission.simulator.max_speed_mps and speed > 0:
        along = float(a @ v) / speed
        if along > 0:
            a = a - along * v / speed
    return a


def setpoint(horizontal_ne, down_m, velocity_ned, mission: Mission) -> tuple[float, float, float]:
    """The NED acceleration setpoint the agent streams (speed limit + altitude hold)."""
    a_ne = speed_limited(horizontal_ne, velocity_ned[:2], mission)
    return float(a_ne[0]), float(a_ne[1]), altitude_acceleration(down_m, float(velocity_ned[2]), mission)
