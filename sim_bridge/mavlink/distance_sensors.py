"""DISTANCE_SENSOR: PX4 one per genome sensor (its yaw as a quaternion); ArduPilot one per flight-controller
rangefinder instance (GCS_Common.cpp send_distance_sensor), or proximity sectors with PRX1_TYPE 4
(send_proximity). The readings are the runtime's (`ranges_m`); the altitude sonar reads the height above home."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from . import ardupilot as ap

ALTITUDE_SONAR_MAX_M = 7.0  # chosen: the downward MaxBotix I2CXL (MB1242) reads to about 7 m


class DistanceSensors:
    """The DISTANCE_SENSOR builder of both identities."""

    def _init_distance_sensors(self) -> None:
        self._proximity_ever_valid: set[int] = set()  # sectors that have had a valid reading (send_proximity)

    def _distance_sensors(self):
        if self.ranges_m is None:
            return []
        if self.identity.rangefinder_instances and self.instances:
            return self._ardupilot_distance_sensors()
        out = []
        boot = self._boot_ms()
        min_cm = int(round(self.min_distance_m * 100.0))
        for idx, yaw, fov, range_m in self.sensors:
            max_cm = min(int(round(range_m * 100.0)), 65534)
            cur_cm = min(int(round(float(self.ranges_m[idx]) * 100.0)), max_cm)
            q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
            out.append(self.mav.distance_sensor_encode(boot, min_cm, max_cm, cur_cm,
                                                       mav.MAV_DISTANCE_SENSOR_ULTRASOUND, idx,
                                                       mav.MAV_SENSOR_ROTATION_CUSTOM, 255, fov, fov, q, 0))
        return out

    def _ardupilot_distance_sensors(self):
        """GCS_MAVLINK::send_distance_sensor (GCS_Common.cpp): one DISTANCE_SENSOR per rangefinder instance with
        id = instance - 1, orientation = RNGFNDn_ORIENT, FOV 0, no quaternion. With PRX1_TYPE = 4 (proximity from
        rangefinders) the horizontal ones (ORIENT 0-7) and the upward one are left out and send_proximity() sends
        one message per 45 deg sector instead: id 10 + sector, orientation = sector, type LASER, only for sectors
        that have had a valid reading."""
        boot = self._boot_ms()
        min_cm = int(round(self.min_distance_m * 100.0))
        by_gene = {idx: range_m for idx, _yaw, _fov, range_m in self.sensors}
        proximity = int(self._boot_values.get(ap.PROXIMITY_TYPE) or 0) == ap.PRX_TYPE_RANGEFINDER
        out, horizontal = [], []
        for row in self.instances:
            if not self._instance_enabled(row):
                continue
            if row.gene is None:
                max_m = ALTITUDE_SONAR_MAX_M
                dist_m = min(max(float(self.home_ned[2] - self._st().position_ned[2]), 0.0), max_m)
            else:
                max_m = by_gene[row.gene]
                dist_m = min(float(self.ranges_m[row.gene]), max_m)
                horizontal.append((row.orient, dist_m, max_m))
            if proximity and (row.orient <= 7 or row.orient == 24):
                continue
            max_cm = min(int(round(max_m * 100.0)), 65534)
            out.append(self.mav.distance_sensor_encode(boot, min_cm, max_cm, int(round(dist_m * 100.0)),
                                                       mav.MAV_DISTANCE_SENSOR_ULTRASOUND, row.mavlink_id,
                                                       row.orient, 0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 0))
        if proximity and horizontal:
            sectors = ap.proximity_sectors(horizontal)
            self._proximity_ever_valid.update(sectors)
            dmin = min_cm
            dmax = min(int(round(max(m for _o, _d, m in horizontal) * 100.0)), 65534)
            for sector in sorted(self._proximity_ever_valid):
                dist_cm = int(round(sectors[sector] * 100.0)) if sector in sectors else dmax
                out.append(self.mav.distance_sensor_encode(boot, dmin, dmax, dist_cm, mav.MAV_DISTANCE_SENSOR_LASER,
                                                           ap.PROXIMITY_SENSOR_ID_START + sector, sector, 0, 0.0,
                                                           0.0, [0.0, 0.0, 0.0, 0.0], 0))
        return out

    BUILDERS = {mav.MAVLINK_MSG_ID_DISTANCE_SENSOR: _distance_sensors}
