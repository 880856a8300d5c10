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
    pos = np.asarray(positions_ned, dtype=float)
    c = pos.shape[-2]
    rel = pos[..., None, :, :] - pos[..., :, None, :]  # (B, C, C', 3): copter -> other copter
    rel2 = np.einsum("...k,...k->...", rel, rel)[..., None, :]  # (B, C, 1, C')
    cos_b, sin_b = np.cos(bearing_rad)[..., None], np.sin(bearing_rad)[..., None]  # (B, C, S, 1)
    proj = rel[..., None, :, 0] * cos_b + rel[..., None, :, 1] * sin_b  # along the axis from the centre
    along = proj - frame_radius_m  # along the axis from the mounting point
    # |other - mount|^2 = |rel|^2 - 2 R proj + R^2 (the axis is a horizontal unit vector)
    dist2 = rel2 - 2.0 * frame_radius_m * proj + frame_radius_m * frame_radius_m
    shape = np.shape(bearing_rad)
    cos2 = (np.cos(np.broadcast_to(half_fov_rad, shape)) ** 2)[..., None]
    range2 = (np.broadcast_to(range_m, shape) ** 2)[..., None]
    inside = (along > 0) & (along * along > cos2 * dist2) & (dist2 < range2)
    inside &= ~np.eye(c, dtype=bool)[:, None, :]  # a copter does not sense itself
    dist2[~inside] = np.inf
    nearest2 = dist2.min(axis=-1)
    detected = np.isfinite(nearest2) & np.broadcast_to(enabled, shape)
    range_b = np.broadcast_to(range_m, shape)
    readings = np.where(detected, np.maximum(np.sqrt(nearest2, where=detected, out=np.zeros(shape)), min_reading_m),
                        range_b)
    return readings, detected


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
