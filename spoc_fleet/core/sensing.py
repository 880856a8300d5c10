"""Thesis Algorithm 3: cone sensing from each sensor's mounting point, and the sonar noise model.

Pure functions on arrays, batch first: positions (B, C, 3) NED, bearings (B, C, S). The one
implementation used by the batch simulator, the JSBSim world and the tests.
"""

from __future__ import annotations

import numba
import numpy as np


def mount_points(positions_ned, bearing_rad, frame_radius_m):
    """Sensor mounting points on the frame circle: (B, C, 3), (B, C, S) -> (B, C, S, 3)."""
    offset = np.stack([np.cos(bearing_rad), np.sin(bearing_rad), np.zeros_like(bearing_rad)], axis=-1)
    return positions_ned[..., :, None, :] + frame_radius_m * offset


def cone_ranges(positions_ned, bearing_rad, half_fov_rad, range_m, enabled, frame_radius_m, min_reading_m=0.0):
    """True sonar readings: for each sensor, the distance from its mounting point to the nearest other copter
    whose centre lies inside its cone (angle to the axis < half FOV) and nearer than its range.

    positions_ned (B, C, 3); bearing_rad (B, C, S); half_fov_rad, range_m, enabled broadcast to (B, C, S).
    The sensor axis is horizontal along the bearing; its apex sits on the frame circle of radius
    frame_radius_m. Returns (readings_m, detected), both (B, C, S); a sensor that sees nothing reads its range.
    """
    return cone_ranges_axes(positions_ned, sensor_axes(bearing_rad), half_fov_rad, range_m, enabled,
                            frame_radius_m, min_reading_m)


def sensor_axes(bearing_rad):
    """(cos, sin) of the sensor bearings, (B, C, S) each: compute once while the headings hold."""
    return np.cos(bearing_rad), np.sin(bearing_rad)


def cone_ranges_axes(positions_ned, axes, half_fov_rad, range_m, enabled, frame_radius_m, min_reading_m=0.0,
                     return_index=False):
    """`cone_ranges` with the bearings given as `sensor_axes(bearing_rad)` (the simulators' hot path).

    With return_index, also the index of the copter each sensor detects (-1 for none), for reciprocal sensing.
    """
    cos_b, sin_b = axes
    shape = np.shape(cos_b)
    lead, (c, s) = shape[:-2], shape[-2:]
    pos = np.ascontiguousarray(np.broadcast_to(positions_ned, lead + (c, 3)), dtype=float).reshape(-1, c, 3)

    def flat(x, dtype=float):
        return np.ascontiguousarray(np.broadcast_to(x, shape), dtype=dtype).reshape(-1, c, s)

    readings = np.empty(pos.shape[:1] + (c, s))
    detected = np.empty(pos.shape[:1] + (c, s), dtype=np.bool_)
    index = np.empty(pos.shape[:1] + (c, s), dtype=np.int64)
    _cone_kernel(pos, flat(cos_b), flat(sin_b), flat(np.cos(half_fov_rad) ** 2), flat(range_m),
                 flat(enabled, np.bool_), float(frame_radius_m), float(min_reading_m), readings, detected, index)
    if return_index:
        return readings.reshape(shape), detected.reshape(shape), index.reshape(shape)
    return readings.reshape(shape), detected.reshape(shape)


@numba.njit(cache=True, fastmath=False)
def _cone_kernel(pos, cos_b, sin_b, cos2_half, range_m, enabled, r_frame, min_reading, out_r, out_d, out_j):
    """Algorithm 3 as loops, compiled (42x the numpy broadcast version, bench/batch_throughput.py).

    For sensor s of copter i and another copter j: rel = p_j - p_i; along the axis from the mounting point
    a = rel . axis - R; squared distance from the mounting point d2 = |rel|^2 - 2 R (rel . axis) + R^2.
    Inside the cone when a > 0 and a^2 > cos^2(half FOV) d2; the nearest inside and within range wins.
    """
    nb, nc, ns = cos_b.shape
    best = np.empty(ns)
    who = np.empty(ns, dtype=np.int64)
    for b in range(nb):
        for i in range(nc):
            for s in range(ns):
                best[s] = range_m[b, i, s] * range_m[b, i, s]
                who[s] = -1
            for j in range(nc):
                if j == i:
                    continue
                rx = pos[b, j, 0] - pos[b, i, 0]
                ry = pos[b, j, 1] - pos[b, i, 1]
                rz = pos[b, j, 2] - pos[b, i, 2]
                rel2 = rx * rx + ry * ry + rz * rz
                for s in range(ns):
                    proj = rx * cos_b[b, i, s] + ry * sin_b[b, i, s]
                    along = proj - r_frame
                    d2 = rel2 - 2.0 * r_frame * proj + r_frame * r_frame
                    if along > 0.0 and along * along > cos2_half[b, i, s] * d2 and d2 < best[s]:
                        best[s] = d2
                        who[s] = j
            for s in range(ns):
                rmax = range_m[b, i, s]
                hit = enabled[b, i, s] and best[s] < rmax * rmax
                out_d[b, i, s] = hit
                out_r[b, i, s] = max(np.sqrt(best[s]), min_reading) if hit else rmax
                out_j[b, i, s] = who[s] if hit else -1


def sonar_noise(readings_m, detected, range_m, catalogue, normal, uniform):
    """Apply the catalogue's noise model to true readings, with the random draws passed in.

    normal, uniform: arrays shaped like readings (standard normal, U[0,1)). Gaussian error
    (sd = noise_sd_m + noise_sd_fraction * reading), quantised to the resolution, clipped at the
    minimum reading; a dropout (probability dropout_probability) or a reading pushed past the range
    reads "nothing" (the range). Returns (readings_m, detected).
    """
    sd = catalogue.noise_sd_m + catalogue.noise_sd_fraction * readings_m
    noisy = readings_m + normal * sd
    if catalogue.resolution_m > 0:
        noisy = np.round(noisy / catalogue.resolution_m) * catalogue.resolution_m
    noisy = np.maximum(noisy, catalogue.min_reading_m)
    range_b = np.broadcast_to(range_m, np.shape(readings_m))
    still = detected & (uniform >= catalogue.dropout_probability) & (noisy < range_b)
    return np.where(still, noisy, range_b), still


def true_neighbours(positions_ned, copter_yaw_rad):
    """The 'ideal' sensor: every other copter at its true distance and bearing (no cones, no range limit).

    Returns (distance_m, detected, sensor_yaw_rad), each (B, C, C) with one virtual sensor per other
    copter, so the same swarm_force applies: bearing = copter yaw + sensor yaw.
    """
    pos = np.asarray(positions_ned, dtype=float)
    d = pos[..., None, :, :] - pos[..., :, None, :]  # (B, C, C', 3), from copter to other
    dist = np.linalg.norm(d, axis=-1)
    c = pos.shape[-2]
    detected = ~np.eye(c, dtype=bool) & (dist > 0)
    bearing = np.arctan2(d[..., 1], d[..., 0])
    sensor_yaw = bearing - np.asarray(copter_yaw_rad)[..., :, None]
    return np.where(detected, dist, 1.0), detected, sensor_yaw
