"""Thesis Algorithm 3: cone sensing from each sensor's mounting point, and the sonar noise model.

Pure functions on arrays, batch first: positions (B, C, 3) NED, bearings (B, C, S). The one
implementation used by the batch simulator, the JSBSim world and the tests.
"""

from __future__ import annotations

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


def cone_ranges_axes(positions_ned, axes, half_fov_rad, range_m, enabled, frame_radius_m, min_reading_m=0.0):
    """`cone_ranges` with the bearings given as `sensor_axes(bearing_rad)`: `cone_test` over all pairs, vectorised."""
    cos_b, sin_b = (np.asarray(a, dtype=float) for a in axes)
    pos = np.asarray(positions_ned, dtype=float)
    c = cos_b.shape[-2]
    rel = pos[..., None, :, :] - pos[..., :, None, :]  # (..., C, C', 3) from copter i to copter j
    rx, ry, rz = (rel[..., None, :, k] for k in range(3))  # (..., C, 1, C')
    cos2_half = np.asarray(np.cos(half_fov_rad) ** 2, dtype=float)
    d2, inside = cone_test(rx, ry, rx * rx + ry * ry + rz * rz, cos_b[..., None], sin_b[..., None],
                           cos2_half[..., None] if cos2_half.ndim else cos2_half, float(frame_radius_m))
    inside &= ~np.eye(c, dtype=bool)[:, None, :]  # a copter does not sense itself
    best = np.where(inside, d2, np.inf).min(axis=-1)  # (..., C, S)
    shape = np.broadcast_shapes(cos_b.shape, np.shape(range_m), np.shape(enabled))
    rmax = np.broadcast_to(np.asarray(range_m, dtype=float), shape)
    detected = np.broadcast_to(enabled, shape) & (best < rmax * rmax)
    readings = np.where(detected, np.maximum(np.sqrt(np.where(detected, best, 1.0)), min_reading_m), rmax)
    return readings, detected


def cone_test(rx, ry, rel2, cos_b, sin_b, cos2_half, r_frame):
    """Algorithm 3 for one sensor and one other copter: (squared distance from the sensor's mounting point to the
    other copter's centre, whether that centre lies inside the cone).

    rel = (rx, ry, rz) = p_j - p_i with rel2 = |rel|^2; the axis (cos_b, sin_b) is horizontal, its apex on the
    frame circle of radius r_frame. Along the axis from the apex a = rel . axis - R; squared distance from the
    apex d2 = |rel|^2 - 2 R (rel . axis) + R^2; inside when a > 0 and a^2 > cos^2(half FOV) d2. Branch-free
    arithmetic on scalars or arrays: numpy broadcasts it (`cone_ranges`), numba compiles it (the batch episode).
    """
    proj = rx * cos_b + ry * sin_b
    along = proj - r_frame
    d2 = rel2 - 2.0 * r_frame * proj + r_frame * r_frame
    return d2, (along > 0.0) & (along * along > cos2_half * d2)


def sonar_error(true_m, detected, range_m, normal, uniform, noise_sd_m, noise_sd_fraction, resolution_m,
                min_reading_m, dropout_probability):
    """The sonar noise model on one true reading (scalars or arrays): (noisy reading, still detected).

    Gaussian error (sd = noise_sd_m + noise_sd_fraction * reading), quantised to the resolution, clipped at the
    minimum reading; a dropout (uniform < dropout_probability) or a reading pushed to the range or past it
    detects nothing. normal, uniform: the draws (standard normal, U[0, 1)). Numba compiles it for the episode.
    """
    noisy = true_m + normal * (noise_sd_m + noise_sd_fraction * true_m)
    if resolution_m > 0:
        noisy = np.rint(noisy / resolution_m) * resolution_m
    noisy = np.maximum(noisy, min_reading_m)
    return noisy, detected & (uniform >= dropout_probability) & (noisy < range_m)


def sonar_noise(readings_m, detected, range_m, catalogue, normal, uniform):
    """Apply the catalogue's noise model (`sonar_error`) to true readings, with the random draws passed in.

    normal, uniform: arrays shaped like readings (standard normal, U[0,1)). A sensor that no longer detects
    reads its range. Returns (readings_m, detected).
    """
    noisy, still = sonar_error(np.asarray(readings_m, dtype=float), detected, range_m, normal, uniform,
                               catalogue.noise_sd_m, catalogue.noise_sd_fraction, catalogue.resolution_m,
                               catalogue.min_reading_m, catalogue.dropout_probability)
    return np.where(still, noisy, np.broadcast_to(range_m, np.shape(noisy))), still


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
