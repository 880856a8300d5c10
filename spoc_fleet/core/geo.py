"""North/east metres around an origin <-> latitude/longitude, exactly as ArduPilot converts them.

A fleet's frame is north/east metres around one origin; each copter's flight controller works in its own local
frame around its EKF origin (where it stood when GPS came up). Placing a copter at `home_ne_m` means giving it the
location `offset_lat_lon(origin, home_ne_m)`; its local position plus `home_ne_m` is then its place in the fleet's
frame. ArduPilot's formulas (libraries/AP_Common/Location.cpp at ArduPilot master 90700977,
`Location::offset_latlng` and `Location::get_distance_NE`): latitude/longitude in 1e-7 degrees,
LOCATION_SCALING_FACTOR metres per 1e-7 degree of latitude (AP_Common/Location.h), longitude scaled by
cos(latitude) at the midpoint latitude. Using the firmware's own arithmetic (its 1e-7 degree integers included)
keeps the fleet's frame and the flight controllers' frames consistent: a place is resolved to 1e-7 degree (1.1 cm),
and `distance_ne_m` of the resolved location is the exact offset the firmware sees.
"""

from __future__ import annotations

import numpy as np

LOCATION_SCALING_FACTOR = 0.011131884502145034  # m per 1e-7 deg latitude (AP_Common/Location.h)
LOCATION_SCALING_FACTOR_INV = 89.83204953368922  # 1e-7 deg latitude per m


def longitude_scale(lat_e7) -> np.ndarray:
    """cos(latitude), clamped to [0.01, 1] (AP_Common/Location.cpp `Location::longitude_scale`)."""
    return np.clip(np.cos(np.radians(np.asarray(lat_e7, float) * 1e-7)), 0.01, 1.0)


def offset_lat_lon_e7(lat_e7, lon_e7, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
    """The location `north_m`/`east_m` from (lat_e7, lon_e7), all broadcast (`Location::offset_latlng`)."""
    lat = np.asarray(lat_e7, np.int64)
    dlat = np.trunc(np.asarray(north_m, float) * LOCATION_SCALING_FACTOR_INV).astype(np.int64)
    dlng = np.trunc(np.asarray(east_m, float) * LOCATION_SCALING_FACTOR_INV
                    / longitude_scale(lat + dlat // 2)).astype(np.int64)
    return lat + dlat, np.asarray(lon_e7, np.int64) + dlng


def distance_ne_m(lat_e7, lon_e7, lat2_e7, lon2_e7) -> np.ndarray:
    """(..., 2) north/east metres from the first location to the second (`Location::get_distance_NE`)."""
    lat, lat2 = np.asarray(lat_e7, np.int64), np.asarray(lat2_e7, np.int64)
    dn = (lat2 - lat) * LOCATION_SCALING_FACTOR
    de = (np.asarray(lon2_e7, np.int64) - np.asarray(lon_e7, np.int64)) * LOCATION_SCALING_FACTOR \
        * longitude_scale((lat + lat2) / 2)
    return np.stack([dn, de], axis=-1)


def place(origin_lat_deg: float, origin_lon_deg: float, ne_m) -> np.ndarray:
    """(N, 2) latitude/longitude in degrees of the places `ne_m` (N, 2) metres around the origin."""
    ne = np.asarray(ne_m, float).reshape(-1, 2)
    lat, lon = offset_lat_lon_e7(round(origin_lat_deg * 1e7), round(origin_lon_deg * 1e7), ne[:, 0], ne[:, 1])
    return np.stack([lat * 1e-7, lon * 1e-7], axis=-1)
