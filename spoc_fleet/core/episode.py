"""The episode model every simulator and the coordinator share: what a copter senses at an instant and when
the swarm has collided.

Batch first: positions (B, C, 3) NED, headings (B, C). The primitives are Algorithm 3 (`sensing`) and the
world bearing (`behaviour`); this module is the glue between them and the genome's arrays, written once so
that the batch simulator, the JSBSim backend, the MAVLink world, the recordings and the ablation all sense
and judge a collision the same way. numpy loads on first use: the agent imports this module for the ready
barrier (`at_altitude`) only.
"""

from __future__ import annotations

from .behaviour import world_bearing
from .genome import GenomeArrays
from .mission import Mission


def formation(swarm_size: int, mission: Mission) -> np.ndarray:
    """Thesis 6.1: leader (copter 0) at the origin, the others evenly on the formation circle, at take-off altitude."""
    import numpy as np

    sc = mission.scenario
    pos = np.zeros((swarm_size, 3))
    k = np.arange(swarm_size - 1)
    ang = 2.0 * np.pi * k / max(swarm_size - 1, 1)
    pos[1:, 0] = sc.formation_radius_m * np.cos(ang)
    pos[1:, 1] = sc.formation_radius_m * np.sin(ang)
    pos[:, 2] = -sc.takeoff_altitude_m
    return pos


def sensor_bearings(yaws_rad, genes: GenomeArrays):
    """World bearing of every sensor: headings (B, C), genes of one genome or of B -> (B, C, S)."""
    import numpy as np

    yaw = np.asarray(yaws_rad, float)
    return world_bearing(yaw, np.broadcast_to(genes.yaw_rad, (yaw.shape[0], genes.yaw_rad.shape[-1])))


def sense(positions_ned, yaws_rad, genes: GenomeArrays, mission: Mission, normal=None, uniform=None):
    """Sonar readings of every sensor of every copter: Algorithm 3 from the true poses, then the sonar noise
    model when draws `normal`, `uniform` (B, C, S) are given.

    positions (B, C, 3), headings (B, C); `genes` of one genome (shared by every run) or of B genomes.
    Returns (readings_m, detected, bearing_rad), each (B, C, S); a sensor that sees nothing reads its range.
    """
    import numpy as np

    from .sensing import cone_ranges, sonar_noise

    pos = np.asarray(positions_ned, float)
    bearing = sensor_bearings(yaws_rad, genes)
    half_fov, range_m, enabled = (x[:, None, :] for x in (genes.half_fov_rad, genes.range_m, genes.enabled))
    readings, det = cone_ranges(pos, bearing, half_fov, range_m, enabled, mission.vehicle.frame_radius_m,
                                mission.sensors.min_reading_m)
    if normal is not None:
        readings, det = sonar_noise(readings, det, range_m, mission.sensors, np.asarray(normal), np.asarray(uniform))
    return readings, det, bearing


def at_altitude(down_m: float, velocity_down_mps: float, mission: Mission) -> bool:
    """The ready barrier of one copter: near the take-off altitude and no longer climbing (mission [safety])."""
    sf = mission.safety
    return (abs(-down_m - mission.scenario.takeoff_altitude_m) < sf.ready_altitude_m
            and abs(velocity_down_mps) < sf.ready_climb_mps)


def centres_collide(dx_m, dy_m, collision_distance_m):
    """Thesis 6.1's contact of two copters: their centres closer horizontally than the collision distance.

    Plain arithmetic on scalars or arrays: the batch episode compiles this same function for its pair loop."""
    return dx_m * dx_m + dy_m * dy_m < collision_distance_m * collision_distance_m


def collisions(positions_ned, mission: Mission):
    """Thesis 6.1 at each instant of a batch: two centres in contact (`centres_collide`), or a copter below the
    minimum altitude. positions (..., C, 3) -> bool (...). The one collision rule of every simulator."""
    import numpy as np

    p = np.asarray(positions_ned, float)
    d = p[..., :, None, :2] - p[..., None, :, :2]
    c = p.shape[-2]
    close = centres_collide(d[..., 0], d[..., 1], mission.vehicle.collision_distance_m) & ~np.eye(c, dtype=bool)
    low = p[..., 2] > -mission.scenario.collision_min_altitude_m
    return close.any(axis=(-1, -2)) | low.any(axis=-1)


def collided_now(positions_ned, mission: Mission) -> bool:
    """The collision rule at one instant: positions (C, 3)."""
    return bool(collisions(positions_ned, mission))


def first_collision(times_s, positions_ned, mission: Mission) -> tuple[bool, float | None]:
    """On a record (T, C, 3) at times (T,): whether the swarm collided, and the first time it did."""
    import numpy as np

    hit = collisions(positions_ned, mission)
    if not hit.any():
        return False, None
    return True, float(np.asarray(times_s)[np.flatnonzero(hit)[0]])
