"""What the companion agent must know about the flight controller it flies (ArduPilot Copter, or PX4 in simulation).

- Message rates: ArduPilot streams nothing over a companion port until asked (SRn_* default 0,
  ArduCopter/GCS_Mavlink.cpp), and MAVSDK asks by itself only for HOME_POSITION (telemetry_impl.cpp,
  request_home_position_again), so the agent asks for every message it reads.
- DISTANCE_SENSOR: ArduPilot's `id` is the rangefinder instance - 1 (GCS_Common.cpp send_distance_sensor) and
  instance 1 is the altitude sonar; with PRX1_TYPE = 4 horizontal sonars arrive as proximity sectors
  (id 10 + sector, orientation = sector, send_proximity). The instance table is the export's
  (`spoc_fleet.core.rangefinders.rangefinder_instances`).
- Heading: MAVSDK's set_acceleration_ned ignores yaw (type_mask 3135), so ArduPilot yaws by WP_YAW_BEHAVIOR
  (autoyaw.cpp default_mode); only 0 holds the heading the genome was evolved at.
"""

from __future__ import annotations

import logging
import math

from spoc_fleet.core.rangefinders import rangefinder_instances

log = logging.getLogger("spoc_fleet.agent")

# (MAVSDK telemetry set_rate_* name, Hz): LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE (in air),
# SYS_STATUS (health), GLOBAL_POSITION_INT (position, heading); DISTANCE_SENSOR is added with --ranges mavlink.
STATE_RATES_HZ = (("position_velocity_ned", 20.0), ("attitude_euler", 20.0))  # the state the agent flies on
MESSAGE_RATES_HZ = STATE_RATES_HZ + (("in_air", 5.0), ("health", 2.0), ("position", 5.0))
DISTANCE_SENSOR_RATE_HZ = 10.0
PROXIMITY_SENSOR_ID_START, PROXIMITY_MAX_DIRECTION = 10, 8  # libraries/AP_Proximity/AP_Proximity.h
ORIENT_CUSTOM = 100  # MAV_SENSOR_ROTATION_CUSTOM: the simulated PX4's per-gene DISTANCE_SENSOR (id = gene)
TYPE_LASER = 0  # MAV_DISTANCE_SENSOR_LASER: what send_proximity() always says; the FINken's sonars are ULTRASOUND
HEADING_PARAM = "WP_YAW_BEHAVIOR"
HEADING_HOLD = 0


async def request_message_rates(tel, distance_sensor: bool, state: bool = True, timeout_s: float = 5.0) -> list[str]:
    """Ask the flight controller (MAV_CMD_SET_MESSAGE_INTERVAL via MAVSDK) for every stream the agent reads; with
    `state=False` (lockstep: the world's stamped pose is the state) not the 20 Hz position and attitude streams.

    Returns what was asked, as "name Hz"; raises RuntimeError naming the message the flight controller refused."""
    import asyncio

    rates = [r for r in MESSAGE_RATES_HZ if state or r not in STATE_RATES_HZ]
    rates += [("distance_sensor", DISTANCE_SENSOR_RATE_HZ)] if distance_sensor else []
    asked = []
    for name, hz in rates:
        try:
            await asyncio.wait_for(getattr(tel, f"set_rate_{name}")(hz), timeout_s)
        except asyncio.TimeoutError:
            raise RuntimeError(f"the flight controller did not answer the request for {name} at {hz:g} Hz "
                               f"within {timeout_s:g} s") from None
        except Exception as exc:  # TelemetryError: denied / unsupported
            raise RuntimeError(f"the flight controller refused {name} at {hz:g} Hz: {exc}") from None
        asked.append(f"{name} {hz:g} Hz")
    return asked


class DistanceSensorMap:
    """DISTANCE_SENSOR (id, orientation) -> the genome sensors it measures, from the rangefinder instance table."""

    def __init__(self, genome, firmware: str = "spoc-fork"):
        self.table = rangefinder_instances(genome, firmware)
        self.by_id = {r.mavlink_id: r.gene for r in self.table}
        self.by_sector: dict[int, list[int]] = {}
        for r in self.table:
            if r.gene is not None and 0 <= r.orient < PROXIMITY_MAX_DIRECTION:
                self.by_sector.setdefault(r.orient, []).append(r.gene)
        self.n_genes = len(genome.sensors)

    def genes(self, msg_id: int, orientation: int, sensor_type: int | None = None) -> list[int]:
        """The genome sensors a DISTANCE_SENSOR reads; [] for the altitude sonar and for unknown ids.

        Ids 10-17 are proximity sectors when the message says LASER (send_proximity) or the table has no such
        instance; the spoc-fork firmware's 11th and later rangefinders (ULTRASOUND) use those ids too."""
        if orientation == ORIENT_CUSTOM:  # simulated PX4: id is the gene index
            return [msg_id] if 0 <= msg_id < self.n_genes else []
        sector = msg_id - PROXIMITY_SENSOR_ID_START
        if 0 <= sector < PROXIMITY_MAX_DIRECTION and (sensor_type == TYPE_LASER or msg_id not in self.by_id):
            return list(self.by_sector.get(sector, ())) if sector == orientation else []
        gene = self.by_id.get(msg_id)
        return [] if gene is None else [gene]


def heading_problem(params: dict[str, float] | None) -> str | None:
    """Why the flight controller would not hold the copter's heading, or None (also when it is not ArduPilot)."""
    if not params or HEADING_PARAM not in params:
        return None
    v = params[HEADING_PARAM]
    if v is not None and math.isfinite(v) and int(round(v)) == HEADING_HOLD:
        return None
    return (f"{HEADING_PARAM}: copter has {v:g}, must be {HEADING_HOLD}: the agent's acceleration setpoints carry no "
            f"yaw (type_mask 3135), so ArduPilot would turn the copter along its velocity and swing the "
            f"body-fixed sonars round with it")
