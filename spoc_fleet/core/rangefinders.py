"""The flight controller's rangefinder instance table for a genome: which RNGFNDn is which sonar, and where it looks.

One table, used by the parameter export (which RNGFNDn_* a sensor gene becomes), by the simulated ArduPilot
(which DISTANCE_SENSOR `id` / `orientation` it sends) and by the companion agent (which genome sensor a
DISTANCE_SENSOR belongs to). Facts from ArduPilot (master @ 0013253, logic unchanged since 4.1):

- `AP_RangeFinder`: instances RNGFND1..RNGFNDA (10 in stock firmware); `RNGFNDn_ORIENT` is a `Rotation`:
  0..7 = yaw 0, 45, ..., 315 deg (forward, forward-right, ...), 24 = up (PITCH_90), 25 = down (PITCH_270).
- `GCS_Common.cpp`, `GCS_MAVLINK::send_distance_sensor(sensor, instance)`: DISTANCE_SENSOR `id` =
  instance index (RNGFNDn -> n - 1), `orientation` = RNGFNDn_ORIENT, FOV 0, no quaternion.
- Instance 1 is the downward altitude sonar (the FINken's, thesis 2.1); the k-th enabled genome sensor
  (genome order) is instance k + 2. Stock firmware holds at most 9 proximity sonars (`stock_selection`).

(Written by #16 as the agreed minimal version; #10 owns its shape for the export.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ALTITUDE_INSTANCE = 1  # RNGFND1 measures altitude; proximity sensors start at instance 2
STOCK_INSTANCES = 10  # RNGFND1..RNGFNDA in stock ArduPilot
ORIENT_DOWN = 25  # ROTATION_PITCH_270
ORIENT_UP = 24  # ROTATION_PITCH_90
ORIENT_NAMES = ("forward", "forward-right", "right", "back-right", "back", "back-left", "left", "forward-left")
FIRMWARES = ("spoc-fork", "ardupilot")


@dataclass(frozen=True)
class RangefinderInstance:
    instance: int  # 1-based ArduPilot instance number (RNGFND<suffix>)
    gene: int | None  # genome sensor index; None for the downward altitude sonar
    orient: int  # RNGFNDn_ORIENT (Rotation enum)

    @property
    def suffix(self) -> str:
        return instance_suffix(self.instance)

    @property
    def mavlink_id(self) -> int:
        """DISTANCE_SENSOR.id ArduPilot sends for this instance (GCS_MAVLINK::send_distance_sensor)."""
        return self.instance - 1


def instance_suffix(instance: int) -> str:
    """ArduPilot's instance name: 1-9, then A (10), B (11), ... Z (35)."""
    if not 1 <= instance <= 35:
        raise ValueError(f"instance {instance} has no single-character name")
    return str(instance) if instance <= 9 else chr(ord("A") + instance - 10)


def orientation(yaw_rad: float) -> tuple[int, float, float]:
    """Nearest of the 8 stock yaw orientations (0 forward, 1 forward-right, ... 7 forward-left).

    A yaw exactly between two steps goes to the clockwise one. Returns (orient, orient_deg, error_deg).
    """
    yaw_deg = math.degrees(yaw_rad) % 360.0
    orient = int(math.floor((yaw_deg + 22.5) / 45.0)) % 8
    err = (yaw_deg - 45.0 * orient + 180.0) % 360.0 - 180.0
    return orient, 45.0 * orient, err


def stock_selection(genome) -> list[int]:
    """The enabled sensors stock firmware holds (9 instances after the altitude one), in genome order.

    With more, keep one sensor per 45 deg orientation first (the one nearest its orientation), then the
    rest by smallest quantisation error, so the kept sensors look all round rather than to one side.
    """
    enabled = [i for i, s in enumerate(genome.sensors) if s.enabled]
    room = STOCK_INSTANCES - ALTITUDE_INSTANCE
    if len(enabled) <= room:
        return enabled
    err = {g: abs(orientation(genome.sensors[g].yaw_rad)[2]) for g in enabled}
    best: dict[int, int] = {}
    for g in sorted(enabled, key=lambda g: (err[g], g)):
        best.setdefault(orientation(genome.sensors[g].yaw_rad)[0], g)
    chosen = set(best.values())
    for g in sorted(enabled, key=lambda g: (err[g], g)):
        if len(chosen) >= room:
            break
        chosen.add(g)
    return sorted(chosen)


def rangefinder_instances(genome, firmware: str = "spoc-fork") -> tuple[RangefinderInstance, ...]:
    """Every rangefinder instance of the copter, altitude sonar first (instance 1, gene None, ORIENT 25).

    `spoc-fork`: every enabled sensor (genome order) is instance 2, 3, ...; `ardupilot` (stock): the
    sensors `stock_selection` keeps. ORIENT is the nearest 45 deg step of the sensor's yaw.
    """
    if firmware not in FIRMWARES:
        raise ValueError(f"firmware must be one of {', '.join(FIRMWARES)} (got {firmware!r})")
    genes = ([i for i, s in enumerate(genome.sensors) if s.enabled] if firmware == "spoc-fork"
             else stock_selection(genome))
    rows = [RangefinderInstance(ALTITUDE_INSTANCE, None, ORIENT_DOWN)]
    rows += [RangefinderInstance(ALTITUDE_INSTANCE + 1 + k, g, orientation(genome.sensors[g].yaw_rad)[0])
             for k, g in enumerate(genes)]
    return tuple(rows)
