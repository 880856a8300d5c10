"""The flight controller's rangefinder instance table for a genome: which RNGFNDn is which sonar, and where it looks.

One table, used by the parameter export (which RNGFNDn_* a sensor gene becomes, with its I2C address or analog
pin), by the simulated ArduPilot (which DISTANCE_SENSOR `id` / `orientation` it sends) and by the companion
agent (which genome sensor a DISTANCE_SENSOR belongs to). Facts from ArduPilot (master @ 0013253, logic
unchanged since 4.1):

- `AP_RangeFinder`: instances RNGFND1..RNGFNDA (10 in stock firmware); `RNGFNDn_ORIENT` is a `Rotation`:
  0..7 = yaw 0, 45, ..., 315 deg (forward, forward-right, ...), 24 = up (PITCH_90), 25 = down (PITCH_270).
- `GCS_Common.cpp`, `GCS_MAVLINK::send_distance_sensor(sensor, instance)`: DISTANCE_SENSOR `id` =
  instance index (RNGFNDn -> n - 1), `orientation` = RNGFNDn_ORIENT, FOV 0, no quaternion.
- Instance 1 is the downward altitude sonar (the FINken's, thesis 2.1); the k-th held genome sensor
  (genome order) is instance k + 2. Stock firmware holds at most 9 proximity sonars (`stock_selection`).
- MaxBotix I2C (`AP_RangeFinder_MaxsonarI2CXL`) probes 0x70 unless `RNGFNDn_ADDR` is set, so each sonar gets
  its own 7-bit address; the analog driver needs `RNGFNDn_PIN` (default -1: never detected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Mapping

from .choices import INTERFACES, check_choice
from .errors import SpocInputError
from .firmware import FIRMWARE, FIRMWARES, STOCK_FIRMWARES, check_firmware  # noqa: F401 (re-exported)

ALTITUDE_INSTANCE = 1  # RNGFND1 measures altitude; proximity sensors start at instance 2
STOCK_INSTANCES = 10  # RNGFND1..RNGFNDA in stock ArduPilot
ORIENT_DOWN = 25  # ROTATION_PITCH_270
ORIENT_UP = 24  # ROTATION_PITCH_90
ORIENT_NAMES = ("forward", "forward-right", "right", "back-right", "back", "back-left", "left", "forward-left")
# 7-bit I2C addresses for the MaxBotix I2CXL sonars, in instance order: 0x70 (the factory address, 224 8-bit) and
# up, then down from 0x6F, skipping what the sonar refuses (datasheet PD11848: 8-bit 0, 80, 164, 170 = 7-bit 0x00,
# 0x28, 0x52, 0x55), the I2C-reserved 0x00-0x07 and 0x78-0x7F, and every address where ArduPilot itself probes or
# drives a device (ardupilot_i2c.toml, from ArduPilot's source, each row with its file and commit): the MaxBotix
# driver reads RNGFNDn_ADDR on every bus, so a clash is read by the rangefinder driver (SITL's LM2755 at 0x67 panics).
SONAR_REFUSED = frozenset({0x00, 0x28, 0x52, 0x55})
I2C_RESERVED = frozenset(range(0x00, 0x08)) | frozenset(range(0x78, 0x80))


def _i2c_table() -> dict:
    import tomllib
    from importlib import resources

    return tomllib.loads(resources.files("spoc_fleet.core").joinpath("ardupilot_i2c.toml").read_text("utf-8"))


def ardupilot_i2c_devices() -> dict[int, dict]:
    """address -> the row of ardupilot_i2c.toml (device, when ArduPilot talks to it, source repository@commit:path)."""
    data = _i2c_table()
    out: dict[int, dict] = {}
    for row in data["device"]:
        out[int(row["address"])] = dict(row, source=data["sources"][row["source"]])
    return out


def sonar_address_plan() -> tuple[int, ...]:
    """Every address a MaxBotix sonar may take here, in the order instances get them."""
    taken = set(ardupilot_i2c_devices()) | SONAR_REFUSED | I2C_RESERVED
    order = list(range(0x70, 0x78)) + list(range(0x6F, 0x07, -1))
    return tuple(a for a in order if a not in taken)


SITL_MAXSONAR_ADDRESSES = tuple(_i2c_table()["sitl_maxsonar"])  # what SITL simulates (libraries/SITL/SIM_I2C.cpp)
I2C_ADDRESSES = sonar_address_plan()[:10]  # 10 = STOCK_INSTANCES: 0x70-0x75, 0x6F, 0x6E, 0x5F, 0x5E

@dataclass(frozen=True)
class RangefinderInstance:
    """One RNGFNDn: which genome sensor it is (None = the downward altitude sonar) and how it is wired."""

    instance: int  # 1-based ArduPilot instance number (RNGFND<suffix>)
    gene: int | None  # genome sensor index; None for the downward altitude sonar
    orient: int  # RNGFNDn_ORIENT (Rotation enum)
    yaw_error_deg: float = 0.0  # sensor yaw minus the ORIENT direction (0 for the altitude sonar)
    interface: Literal[INTERFACES] | None = None  # None when the table was asked without wiring
    address: int | None = None  # 7-bit I2C address (RNGFNDn_ADDR)
    pin: int | None = None  # analog input (RNGFNDn_PIN)

    @property
    def suffix(self) -> str:
        return instance_suffix(self.instance)

    @property
    def prefix(self) -> str:
        return f"RNGFND{self.suffix}_"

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


def rangefinder_instances(genome, firmware: str = "spoc-fork", *, interfaces: Mapping[int | None, str] | None = None,
                          fc=None) -> tuple[RangefinderInstance, ...]:
    """Every rangefinder instance of the copter, altitude sonar first (instance 1, gene None, ORIENT 25).

    `spoc-fork`: every enabled sensor (genome order) is instance 2, 3, ...; stock firmware (`copter-4.x`):
    the sensors `stock_selection` keeps. ORIENT is the nearest 45 deg step of the sensor's yaw.
    With `interfaces` (gene or None -> "i2c" | "analog") each instance also gets its bus: distinct I2C
    addresses from I2C_ADDRESSES, analog pins from `fc.analog_pins` (a `FlightController`) in instance order;
    more analog sonars than pins is a SpocInputError naming both counts.
    """
    check_firmware(firmware, "firmware")
    genes = (stock_selection(genome) if FIRMWARE[firmware].stock
             else [i for i, s in enumerate(genome.sensors) if s.enabled])
    rows = [RangefinderInstance(ALTITUDE_INSTANCE, None, ORIENT_DOWN)]
    for k, g in enumerate(genes):
        orient, _deg, err = orientation(genome.sensors[g].yaw_rad)
        rows.append(RangefinderInstance(ALTITUDE_INSTANCE + 1 + k, g, orient, err))
    if interfaces is None:
        return tuple(rows)
    analog = [r for r in rows if interfaces[r.gene] == "analog"]
    pins_available = tuple(fc.analog_pins) if fc is not None else ()
    if len(analog) > len(pins_available):
        who = ", ".join("altitude sonar" if r.gene is None else f"gene {r.gene}" for r in analog)
        board = getattr(fc, "board", "(none)")
        raise SpocInputError("flight_controller.analog_pins",
                             f"the genome needs {len(analog)} analog inputs ({who}) but board {board!r} names "
                             f"{len(pins_available)} ({list(pins_available)}); add pins or use I2C sonars")
    i2c = [r for r in rows if interfaces[r.gene] == "i2c"]
    if len(i2c) > len(I2C_ADDRESSES):
        raise ValueError(f"{len(i2c)} I2C sonars but only {len(I2C_ADDRESSES)} addresses are chosen")
    pins, addresses = iter(pins_available), iter(I2C_ADDRESSES)
    out = []
    for r in rows:
        kind = interfaces[r.gene]
        check_choice(kind, f"interface of gene {r.gene}", INTERFACES)
        out.append(RangefinderInstance(r.instance, r.gene, r.orient, r.yaw_error_deg, kind,
                                       address=next(addresses) if kind == "i2c" else None,
                                       pin=next(pins) if kind == "analog" else None))
    return tuple(out)
