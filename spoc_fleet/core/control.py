"""The agent's control law, pure: ranges -> behaviour (one copter) -> acceleration setpoint (NED).

Acceleration-only setpoints carry no altitude reference, so a PD altitude-hold term fills the down
axis; a PD position hold replaces the swarm force when the safety layer asks to hold.

Plain Python on floats (one copter, at most 16 sensors, 10 Hz): a companion's agent process holds no numpy.
Algorithm 1 is `behaviour`'s scalar kernels (`ar_magnitude`, `acceleration_scalar`), the code numba compiles
for the batch episode and the numpy API runs on arrays. Vectors in and out are (north, east[, down]) sequences;
numpy rows work too (the JSBSim backend passes them).
"""

from __future__ import annotations

import math

from spoc_fleet.core.behaviour import acceleration_scalar, ar_magnitude, damped_force_scalar
from spoc_fleet.core.genome import CopterGenes
from spoc_fleet.core.mission import Mission


def readings_vector(genes: CopterGenes, sensor_index, ranges_m) -> tuple[list[float], list[bool]]:
    """Full (S,) readings and detections from a ranges message (readings of the listed sensors only)."""
    s = len(genes.yaw_rad)
    readings = list(genes.range_m)
    detected = [False] * s
    for i, r in zip(sensor_index, ranges_m):
        if 0 <= i < s and genes.enabled[i]:
            readings[i] = float(r)
            detected[i] = readings[i] < genes.range_m[i]
    return readings, detected


def swarm_acceleration(genes: CopterGenes, readings_m, detected, copter_yaw_rad: float, is_leader: bool,
                       mission: Mission, velocity_ne) -> tuple[float, float]:
    """Algorithm 1 for one copter: the sum of F(reading) along each detecting sensor's world bearing (copter yaw
    + sensor yaw), plus the leader's force, minus the genome's damping x the copter's own velocity `velocity_ne`
    (m/s, north/east), over the genome's mass, limited: (north, east) m/s^2."""
    fx = fy = 0.0
    for s, hit in enumerate(detected):
        if hit:
            f = ar_magnitude(genes.ar_id, float(readings_m[s]), genes.pa, genes.pb, genes.pc)
            bearing = copter_yaw_rad + genes.yaw_rad[s]
            fx += f * math.cos(bearing)
            fy += f * math.sin(bearing)
    if is_leader:
        fx, fy = fx + mission.leader_force_ne[0], fy + mission.leader_force_ne[1]
    fx, fy = damped_force_scalar(fx, fy, float(velocity_ne[0]), float(velocity_ne[1]), genes.damping_n_s_per_m)
    return acceleration_scalar(fx, fy, genes.mass_kg, mission.simulator.max_accel_mps2)


def hold_acceleration(position_ne, velocity_ne, anchor_ne, mission: Mission) -> tuple[float, float]:
    """PD position hold in acceleration mode: brake, then stay at the anchor (limited to the top acceleration)."""
    sf = mission.safety
    ax, ay = (sf.hold_kp_per_s2 * (float(anchor_ne[k]) - float(position_ne[k])) - sf.hold_kd_per_s * float(velocity_ne[k])
              for k in (0, 1))
    return acceleration_scalar(ax, ay, 1.0, mission.simulator.max_accel_mps2)


def altitude_acceleration(down_m: float, velocity_down_mps: float, mission: Mission) -> float:
    """PD altitude hold at the take-off altitude: a_down = kp (d_ref - d) - kd v_down, limited."""
    sf = mission.safety
    a = sf.altitude_kp_per_s2 * (-mission.scenario.takeoff_altitude_m - down_m) - sf.altitude_kd_per_s * velocity_down_mps
    lim = mission.simulator.max_accel_mps2
    return float(min(max(a, -lim), lim))


def speed_limited(accel_ne, velocity_ne, mission: Mission) -> tuple[float, float]:
    """At the speed limit, drop the part of the command that would speed the copter up further."""
    vx, vy = float(velocity_ne[0]), float(velocity_ne[1])
    ax, ay = float(accel_ne[0]), float(accel_ne[1])
    speed = math.sqrt(vx * vx + vy * vy)
    if speed >= mission.simulator.max_speed_mps and speed > 0:
        along = (ax * vx + ay * vy) / speed
        if along > 0:
            ax, ay = ax - along * vx / speed, ay - along * vy / speed
    return ax, ay


def setpoint(horizontal_ne, down_m, velocity_ned, mission: Mission) -> tuple[float, float, float]:
    """The NED acceleration setpoint the agent streams (speed limit + altitude hold)."""
    a_ne = speed_limited(horizontal_ne, velocity_ned[:2], mission)
    return float(a_ne[0]), float(a_ne[1]), altitude_acceleration(float(down_m), float(velocity_ned[2]), mission)
