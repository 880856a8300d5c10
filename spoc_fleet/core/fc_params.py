"""Genome -> stock ArduPilot flight-controller parameters: the rangefinder instance table and the whole FINken file.

One mapping for everyone: `spoc-export params --flavour ardupilot` renders it, the simulated vehicle
(`spoc-fleet sim`, ArduPilot identity) serves it, and the coordinator's preflight compares a copter against it.

Firmware facts (names, units, ranges; `genome_export/firmware/copter-4.x.json`, generated from ArduPilot's
own metadata and source) decide the spelling per firmware:

| | copter-4.5, copter-4.6 | copter-4.7 |
| --- | --- | --- |
| rangefinder limits | `RNGFNDn_MIN_CM` / `_MAX_CM` (cm, INT16) | `RNGFNDn_MIN` / `_MAX` (m, REAL32; PR #27886) |
| system id, GCS id | `SYSID_THISMAV`, `SYSID_MYGCS` | `MAV_SYSID`, `MAV_GCS_SYSID` |
| tilt limit | `ANGLE_MAX` (cdeg) | `ATC_ANGLE_MAX` (deg) |
| take-off altitude | `PILOT_TKOFF_ALT` (cm) | `PILOT_TKO_ALT_M` (m) |
| companion stream rates | `SRn_*` (n = MAVLink channel) | `MAVm_*` (m = channel + 1) |

Instances come from the one table, `spoc_fleet.core.rangefinders.rangefinder_instances`: RNGFND1 is the
downward altitude sonar (gene None, ORIENT 25 = down), the held proximity sensors follow in genome order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .constants import GRAVITY_MPS2
from .errors import SpocInputError
from .firmware import DEFAULT_FIRMWARE, FIRMWARE, check_stock_firmware  # noqa: F401 (re-exported)

if TYPE_CHECKING:  # annotations only: the fleet file's [flight_controller] loads without numpy (lean companion)
    from .genome import Genome
    from .mission import Mission

from .rangefinders import (
    ORIENT_NAMES, SITL_MAXSONAR_ADDRESSES, STOCK_FIRMWARES, STOCK_INSTANCES, RangefinderInstance, check_firmware,
    instance_suffix, rangefinder_instances, stock_selection,
)

FIRMWARES = STOCK_FIRMWARES  # what the stock file can be written for

# MAV_PARAM_TYPE
REAL32, INT32, INT16, INT8 = 9, 6, 4, 2
INTEGER_TYPES = (INT8, INT16, INT32)

PRX_TYPE_RANGEFINDER = 4  # PRX1_TYPE: proximity built from the rangefinders
RNGFND_TYPE = {"analog": 1, "i2c": 2}  # AP_RangeFinder TYPE: 1 Analog, 2 MaxbotixI2C
ALTITUDE_PART = "MB1242"  # I2CXL-MaxSonar-EZ4: the narrowest I2C beam looks straight down
COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
COMPANION_SERIAL = 2  # the default FlightController.companion_serial: TELEM2 = SERIAL2


def sim_copter_sysid(index: int) -> int:
    """The one rule of a simulated fleet: the world's copter `index` (0-based, its Zenoh copter id) is MAVLink system
    id index + 1. The world's vehicles, `fly --sim`'s agents (`agent --sysid`), the coordinator's expected files and
    the export (`--sysid`) all take it from here. A real fleet's copter id is its system id (`[[copter]] id`)."""
    return int(index) + 1


def agent_system_id(copter_sysid: int) -> int:
    """The companion agent's MAVLink system id: the copter's own (component COMPANION_COMPONENT_ID, as a companion
    computer on the vehicle; MAVSDK `Configuration.create_manual(id, 191, True)` in the agent).

    `SYSID_MYGCS` / `MAV_GCS_SYSID` is set to it, so the GCS failsafe watches this copter's agent's heartbeats and
    nobody else's: ArduPilot counts a HEARTBEAT for the failsafe only when its source system is the GCS id
    (GCS_Common.cpp handle_heartbeat -> GCS::sysid_is_gcs), so a ground station (QGC, system 255) never keeps it
    quiet, and no other copter's agent does either.
    """
    return int(copter_sysid)


def is_gcs_sysid(params, gcs_param: str, sysid: int) -> bool:
    """GCS::sysid_is_gcs: does a message from system `sysid` come from "our GCS" (whose HEARTBEATs keep the GCS
    failsafe quiet, GCS_Common.cpp GCS_MAVLINK::handle_heartbeat -> sysid_mygcs_seen)? The GCS id parameter
    (`gcs_param`: SYSID_MYGCS up to 4.6, MAV_GCS_SYSID in 4.7; default 255), or in 4.7 the range up to
    MAV_GCS_SYSID_HI when that is above it (default 0: the one id). Any component of that system counts; the
    source system alone decides (ArduPilot/ardupilot GCS_Common.cpp @ 0009b323, GCS.cpp sysid_is_gcs)."""
    lo = params.get(gcs_param)
    lo = 255 if lo is None else int(lo)
    hi = params.get(gcs_param + "_HI")
    if hi is not None and int(hi) > lo:
        return lo <= int(sysid) <= int(hi)
    return int(sysid) == lo


# Unit -> how many of it make one SI unit (m, deg): the scaling a firmware's metadata implies for a value.
UNIT_PER_SI = {"m": 1.0, "cm": 100.0, "deg": 1.0, "cdeg": 100.0}


@dataclass(frozen=True)
class Naming:
    """How one firmware spells the parameters the FINken file writes, and in which units.

    `Naming("copter-4.7")` is a release the project knows (the rules above); `Naming.from_names(...)` is any firmware
    whose parameter metadata is given (`--pdef`): each spelling is the one that firmware declares, each unit the one
    its metadata gives (a dev build may have 4.7's MAV_SYSID with 4.6's ANGLE_MAX in cdeg)."""

    firmware: str
    sysid: str = ""
    gcs_sysid: str = ""
    angle_max: str = ""
    angle_max_unit: str = ""
    takeoff_alt: str = ""
    takeoff_alt_unit: str = ""
    rangefinder_metres: bool | None = None  # RNGFNDn_MIN/_MAX (m) rather than _MIN_CM/_MAX_CM (cm)
    mav_streams: bool | None = None  # MAVm_* stream rates (m = channel + 1) rather than SRn_*

    def __post_init__(self):
        new = self.firmware in FIRMWARE and FIRMWARE[self.firmware].new_names
        defaults = {"sysid": "MAV_SYSID" if new else "SYSID_THISMAV",
                    "gcs_sysid": "MAV_GCS_SYSID" if new else "SYSID_MYGCS",
                    "angle_max": "ATC_ANGLE_MAX" if new else "ANGLE_MAX", "angle_max_unit": "deg" if new else "cdeg",
                    "takeoff_alt": "PILOT_TKO_ALT_M" if new else "PILOT_TKOFF_ALT",
                    "takeoff_alt_unit": "m" if new else "cm", "rangefinder_metres": new, "mav_streams": new}
        for k, v in defaults.items():
            if getattr(self, k) in ("", None):
                object.__setattr__(self, k, v)

    @classmethod
    def from_names(cls, label: str, names, units) -> "Naming":
        """The spellings a firmware declares (`names`: a container of its parameter names; `units`: name -> unit or
        None, both from its apm.pdef.xml). A concept neither spelling of which it has is a SpocInputError."""
        def pick(*options):
            for o in options:
                if o in names:
                    return o
            raise SpocInputError("--pdef", f"{label} has none of {', '.join(options)}: not a Copter firmware the "
                                           "FINken file can be written for")

        def unit(name, allowed):
            u = units(name)
            if u not in allowed:
                raise SpocInputError("--pdef", f"{label} declares {name} in {u!r}; the export knows "
                                               f"{', '.join(allowed)}")
            return u

        angle, tko = pick("ATC_ANGLE_MAX", "ANGLE_MAX"), pick("PILOT_TKO_ALT_M", "PILOT_TKOFF_ALT")
        rng = pick("RNGFND1_MIN", "RNGFND1_MIN_CM")
        return cls(label, sysid=pick("MAV_SYSID", "SYSID_THISMAV"), gcs_sysid=pick("MAV_GCS_SYSID", "SYSID_MYGCS"),
                   angle_max=angle, angle_max_unit=unit(angle, ("deg", "cdeg")), takeoff_alt=tko,
                   takeoff_alt_unit=unit(tko, ("m", "cm")), rangefinder_metres=rng == "RNGFND1_MIN",
                   mav_streams=pick("MAV1_POSITION", "SR0_POSITION") == "MAV1_POSITION")

    @property
    def metres(self) -> bool:
        return bool(self.rangefinder_metres)

    def angle_max_value(self, deg: float) -> tuple[float, int]:
        """The tilt limit in the firmware's unit and storage type (AP_Float deg; AP_Int16 cdeg before 4.7)."""
        v = float(deg) * UNIT_PER_SI[self.angle_max_unit]
        return (v, REAL32) if self.angle_max_unit == "deg" else (float(round(v)), INT16)

    @property
    def takeoff_alt_per_m(self) -> float:
        """The take-off altitude a take-off without one climbs to: PILOT_TKOFF_ALT (cm) up to 4.6, PILOT_TKO_ALT_M
        (m) in 4.7 (ArduPilot/ParameterRepository Copter-4.7 metadata; what a 4.7 board reports)."""
        return UNIT_PER_SI[self.takeoff_alt_unit]

    def stream_prefix(self, serial_port: int) -> str:
        """Stream-rate group of SERIALn's MAVLink channel (assumes SERIAL0..n-1 all speak MAVLink, the default)."""
        return f"MAV{serial_port + 1}_" if self.mav_streams else f"SR{serial_port}_"

    def limits(self, prefix: str, min_m: float, max_m: float) -> list[tuple[str, float, int]]:
        if self.metres:
            return [(prefix + "MIN", round(min_m, 2), REAL32), (prefix + "MAX", round(max_m, 2), REAL32)]
        return [(prefix + "MIN_CM", float(round(min_m * 100)), INT16), (prefix + "MAX_CM", float(round(max_m * 100)), INT16)]


def renames() -> dict[str, tuple[str, ...]]:
    """name -> the other spellings of the same parameter across the releases the project knows, derived from the facts:
    `all_parameter_names` of copter-4.6 and copter-4.7 list the same parameters in the same order (facts files from
    ArduPilot/ParameterRepository @ 7f1915ca Copter-4.6 and @ 194a9e65 Copter-4.7, docs/export.md), so zipping them
    pairs each 4.7 spelling with its 4.6 one (SYSID_THISMAV / MAV_SYSID, ANGLE_MAX cdeg / ATC_ANGLE_MAX deg,
    PILOT_TKOFF_ALT cm / PILOT_TKO_ALT_M m, RNGFNDn_MIN_CM / RNGFNDn_MIN, SR2_* / MAV3_*)."""
    out: dict[str, set[str]] = {}
    old, new = all_parameter_names("copter-4.6"), all_parameter_names("copter-4.7")
    for a, b in zip(old, new):
        if a != b:
            out.setdefault(a, set()).add(b)
            out.setdefault(b, set()).add(a)
    return {k: tuple(sorted(v)) for k, v in out.items()}


# ---- the flight controller a fleet flies (the fleet file's [flight_controller]) ------------------
class FlightController(BaseModel):
    """The board the sonars are wired to: which analog inputs exist, which serial port the companion uses."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    board: str = Field("Pixhawk", min_length=1, description="board name, for the file's comments and the sheet")
    i2c_bus: int = Field(0, ge=0, le=3, description="external I2C connector the I2C sonars share (wiring note)")
    analog_pins: tuple[int, ...] = Field(
        (13, 14, 15), description="ArduPilot analog pin numbers (RNGFNDn_PIN) free for sonars, in wiring order; "
        "Pixhawk: 13 ADC4, 14 ADC3, 15 ADC6 (AP_RangeFinder PIN values)")
    companion_serial: int = Field(COMPANION_SERIAL, ge=1, le=7, description="SERIALn the companion computer is wired to")

    @field_validator("analog_pins")
    @classmethod
    def _pins(cls, v):
        bad = [p for p in v if not 0 <= p <= 127]
        if bad:
            raise ValueError(f"analog pins must lie in 0..127 (RNGFNDn_PIN range; got {bad})")
        if len(set(v)) != len(v):
            raise ValueError(f"analog pins must be distinct (got {list(v)})")
        return tuple(v)


# ---- the whole FINken flight-controller file -----------------------------------------------------
@dataclass(frozen=True)
class FcParam:
    """One parameter as the firmware holds it: value as float, MAV_PARAM_TYPE, optional comment line."""

    name: str
    value: float
    mav_type: int
    comment: str = ""


@dataclass(frozen=True)
class StockFile:
    firmware: str
    params: tuple[FcParam, ...]
    instances: tuple[RangefinderInstance, ...]
    not_held: tuple[int, ...]  # enabled genome sensors stock firmware has no instance for


GUIDED_TIMEOUT_S = 1.0  # the agent streams a setpoint at >= 10 Hz; a second without one stops the copter
TILT_LIMIT_DEG = 30.0  # above atan(a_max / g) of the mission's acceleration limit, with margin for wind
FS_GCS_LAND = 5  # FS_GCS_ENABLE 5 = Land
FENCE_TYPE_ALT_CIRCLE = 3  # bitmask: 0 max altitude + 1 circle centred on home
FENCE_ACTION_LAND = 2  # Always Land: a swarm should not fly home on crossing paths
WP_YAW_NEVER = 0  # WP_YAW_BEHAVIOR 0: never change yaw (the genome's sensor yaws are body-fixed)
FRAME_CLASS_QUAD = 1
# The FINken's rotors sit at 45/135/225/315 deg with ArduPilot's quad-X spins (sim_bridge/jsbsim/finken.toml): ArduPilot's
# FRAME_TYPE 1 = X (AP_MotorsMatrix::setup_quad_matrix; apm.pdef.xml FRAME_TYPE 0:Plus, 1:X). Without it a
# firmware keeps its own default: ArduPilot's SITL copter.parm says 0 (plus), which would mix the FINken wrongly.
FRAME_TYPE_X = 1
SERIAL_PROTOCOL_MAVLINK2 = 2
SERIAL_BAUD_921600 = 921
# Companion link stream rates (Hz): what the agent reads, nothing it does not.
COMPANION_STREAMS = (
    ("RAW_SENS", 0, "raw IMU/pressure: not used by the agent"),
    ("EXT_STAT", 2, "SYS_STATUS (health, battery) for the agent's preflight"),
    ("RC_CHAN", 0, "RC channels: not used by the agent"),
    ("POSITION", 10, "LOCAL_POSITION_NED + GLOBAL_POSITION_INT: the agent's pose at its 10 Hz control rate"),
    ("EXTRA1", 10, "ATTITUDE: heading for the body-fixed sonars"),
    ("EXTRA2", 0, "VFR_HUD: not used by the agent"),
    ("EXTRA3", 10, "DISTANCE_SENSOR (+ SYSTEM_TIME, BATTERY_STATUS): the sonar ranges at their 10 Hz"),
)


def stock_parameters(genome: Genome, mission: Mission, firmware: str = DEFAULT_FIRMWARE, *, sysid: int = 1,
                     fc: FlightController | None = None, catalogue=None, naming: Naming | None = None,
                     sitl: bool = False) -> StockFile:
    """The complete stock-ArduPilot file for one FINken: sonars, proximity, companion link, ids, failsafes, fence."""
    from .sonar_catalogue import RNGFND_TYPE_SITL, default_catalogue, suggest_part

    check_stock_firmware(firmware)
    if not 1 <= int(sysid) <= 255:
        raise SpocInputError("--sysid", f"must be a MAVLink system id in 1..255 (got {sysid})")
    fc = fc or FlightController()
    cat = catalogue or default_catalogue()
    names = naming or Naming(firmware)
    held = stock_selection(genome)
    parts = {g: suggest_part(genome.sensors[g], cat).part for g in held}
    alt_part = next(p for p in cat.part if p.part == ALTITUDE_PART)
    parts[None] = alt_part
    table = rangefinder_instances(genome, firmware, interfaces={g: p.interface for g, p in parts.items()}, fc=fc)
    out: list[FcParam] = []

    def add(name, value, mav_type, comment=""):
        out.append(FcParam(name, float(value), mav_type, comment))

    for r in table:
        part, pre = parts[r.gene], r.prefix
        if r.gene is None:
            what = f"downward altitude sonar, part {part.part} {part.name}"
            max_m = part.max_range_m
        else:
            s = genome.sensors[r.gene]
            what = (f"sensor gene {r.gene}: yaw {math.degrees(s.yaw_rad):.2f} deg cw from front -> ORIENT {r.orient} "
                    f"({ORIENT_NAMES[r.orient]}, {r.yaw_error_deg:+.1f} deg off), FOV {s.fov_deg:.1f} deg, "
                    f"range {s.range_m:.2f} m, part {part.part} {part.name}")
            max_m = min(s.range_m, part.max_range_m)
        if r.interface == "i2c":
            bus = f"I2C bus {fc.i2c_bus} address 0x{r.address:02X} (re-address the sonar first: docs/export.md)"
        else:
            bus = f"analog pin {r.pin} of {fc.board}"
        rtype = RNGFND_TYPE[r.interface]
        if sitl and not (r.interface == "i2c" and r.address in SITL_MAXSONAR_ADDRESSES):
            bus += (f"; SITL FILE: TYPE {RNGFND_TYPE_SITL} (SITL's own simulated rangefinder) in place of the real "
                    f"file's {rtype}: SITL simulates MaxBotix I2C sonars only at "
                    f"{', '.join(f'0x{a:02X}' for a in SITL_MAXSONAR_ADDRESSES)} (libraries/SITL/SIM_I2C.cpp), any "
                    f"other would fail arming 'Rangefinder {r.instance}: Not Detected'")
            rtype = RNGFND_TYPE_SITL
        add(pre + "TYPE", rtype, INT8, f"RNGFND{r.suffix} = {what}; {bus}")
        add(pre + "ORIENT", r.orient, INT8)
        if r.interface == "i2c":
            add(pre + "ADDR", r.address, INT8, "distinct per sonar: the MaxBotix I2C driver probes 0x70 when ADDR is 0")
        else:
            add(pre + "PIN", r.pin, INT8, "the analog driver never detects a sonar without a pin (default -1)")
            add(pre + "SCALING", part.analog_scaling_m_per_v, REAL32,
                "metres per volt of the AN output (datasheet, ratiometric to 5 V as RNGFNDn_RMETRIC = 1 reads it)")
        for name, value, t in names.limits(pre, part.min_range_m, max_m):
            add(name, value, t)
    add("PRX1_TYPE", PRX_TYPE_RANGEFINDER, INT8, "proximity (avoidance, DISTANCE_SENSOR fan) built from the rangefinders")

    port = fc.companion_serial
    add(f"SERIAL{port}_PROTOCOL", SERIAL_PROTOCOL_MAVLINK2, INT8, f"SERIAL{port} = the companion computer: MAVLink2")
    add(f"SERIAL{port}_BAUD", SERIAL_BAUD_921600, INT32, "921600 baud, the Pi's UART at the agent's connection string")
    sp = names.stream_prefix(port)
    for stream, hz, why in COMPANION_STREAMS:
        add(sp + stream, hz, INT16, f"companion link stream rate {hz} Hz: {why}")
    add("FS_GCS_ENABLE", FS_GCS_LAND, INT8, "land when the agent's heartbeats stop (GCS failsafe)")
    add("GUID_TIMEOUT", GUIDED_TIMEOUT_S, REAL32,
        f"stop in GUIDED after {GUIDED_TIMEOUT_S:g} s without a setpoint; the agent streams at >= 10 Hz")
    add("WP_YAW_BEHAVIOR", WP_YAW_NEVER, INT8, "never turn the copter: the evolved sonar yaws are fixed to the body")
    a_max = mission.simulator.max_accel_mps2
    tilt_note = f"; the mission's {a_max:g} m/s^2 needs {math.degrees(math.atan(a_max / GRAVITY_MPS2)):.0f} deg"
    v, t = names.angle_max_value(TILT_LIMIT_DEG)
    add(names.angle_max, v, t, f"tilt limit {TILT_LIMIT_DEG:g} deg{tilt_note}")
    sf = mission.safety
    add("FENCE_ENABLE", 1, INT8, "the flight controller's own fence backs up the agent's safety layer")
    add("FENCE_TYPE", FENCE_TYPE_ALT_CIRCLE, INT8, "max altitude + circle around home")
    add("FENCE_ACTION", FENCE_ACTION_LAND, INT8, "always land on a breach (no return-home flights through the swarm)")
    add("FENCE_RADIUS", sf.geofence_radius_m, REAL32, "mission [safety].geofence_radius_m")
    add("FENCE_ALT_MAX", sf.geofence_max_altitude_m, REAL32, "mission [safety].geofence_max_altitude_m")
    add("FRAME_CLASS", FRAME_CLASS_QUAD, INT8, "the FINken is a quad")
    add("FRAME_TYPE", FRAME_TYPE_X, INT8, "quad-X: rotors at 45/135/225/315 deg (motor 1 front right), ArduPilot's X")
    unit = names.takeoff_alt_unit
    add(names.takeoff_alt, round(mission.scenario.takeoff_altitude_m * names.takeoff_alt_per_m, 2), REAL32,
        f"take-off altitude ({unit}) of the mission, for a take-off that names none")
    # The ids last, the vehicle's own the very last: ArduPilot answers as the new MAV_SYSID / SYSID_THISMAV the
    # moment it is set (the confirming PARAM_VALUE already comes from the new id), and a ground station loading the
    # file in order (MAVProxy `param load`, QGC, Mission Planner) keeps addressing the id it connected to, so it
    # would lose every line after it.
    add(names.gcs_sysid, agent_system_id(sysid), INT16,
        "the companion agent's system id: the GCS failsafe watches heartbeats from this id only")
    add(names.sysid, int(sysid), INT16, "this copter's MAVLink system id (the fleet file's copter id); the last line: "
        "the vehicle answers as this id at once, so a ground station loading the file in order would lose what follows")
    not_held = tuple(i for i, s in enumerate(genome.sensors) if s.enabled and i not in held)
    return StockFile(firmware, tuple(out), tuple(table), not_held)


def all_parameter_names(firmware: str, fc: FlightController | None = None) -> list[str]:
    """Every name `stock_parameters` can write for a firmware (what the firmware facts must hold)."""
    names = Naming(check_stock_firmware(firmware))
    fc = fc or FlightController()
    out = []
    for i in range(1, STOCK_INSTANCES + 1):
        pre = f"RNGFND{instance_suffix(i)}_"
        out += [pre + k for k in ("TYPE", "ORIENT", "ADDR", "PIN", "SCALING")]
        out += [n for n, _v, _t in names.limits(pre, 0.0, 0.0)]
    port = fc.companion_serial
    out += ["PRX1_TYPE", f"SERIAL{port}_PROTOCOL", f"SERIAL{port}_BAUD"]
    out += [names.stream_prefix(port) + s for s, _hz, _w in COMPANION_STREAMS]
    out += [names.sysid, names.gcs_sysid, "FS_GCS_ENABLE", "GUID_TIMEOUT", "WP_YAW_BEHAVIOR", names.angle_max,
            "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_RADIUS", "FENCE_ALT_MAX", "FRAME_CLASS",
            "FRAME_TYPE", names.takeoff_alt]
    return out


# ---- the swarm-mode fork's file (thesis listing 5.1) ---------------------------------------------
def fork_parameters(genome: Genome, mission: Mission, *, catalogue=None, rangefinder_type: int | None = None
                    ) -> list[FcParam]:
    """The thesis's swarm-mode firmware's set: SWARM_AP_PRM_A/B/C, SWARM_AP_FUNC, (SWARM_AP_DAMP for a genome with
    damping), SWARM_N_SENSORS, and per enabled
    sensor RNGFNDx_YAW (rad), RNGFNDx_TYPE (the suggested part's driver, or `rangefinder_type`), RNGFNDx_MAX_CM;
    plus WP_YAW_BEHAVIOR and GUID_TIMEOUT, which flying by a companion's acceleration setpoints needs.

    WP_YAW_BEHAVIOR = 0: MAVSDK's set_acceleration_ned carries no yaw (type_mask 3135), and with the default 2
    ArduPilot turns the copter along its velocity (ArduCopter/autoyaw.cpp default_mode); 0 holds the heading the
    genome was evolved at. GUID_TIMEOUT = 1 s: without a setpoint for 1 s GUIDED stops the copter
    (mode_guided.cpp get_timeout_ms; default 3 s); the agent streams at >= 10 Hz."""
    from .behaviour import AR
    from .sonar_catalogue import suggest_part

    instances = {r.gene: r.suffix for r in rangefinder_instances(genome, "spoc-fork") if r.gene is not None}
    func = AR[genome.ar_function].id
    if AR[genome.ar_function].has_comfort_distance:
        pc = genome.pc(mission.behaviour)
        if not math.isfinite(pc):
            raise SpocInputError("pb", f"AR III with pa == pb ({genome.pa}) has no comfort distance, so Pc is infinite")
        pc_comment = f"Pc = d^2 / ln(Pb/Pa) with comfort distance d = {mission.behaviour.comfort_distance_m} m"
    else:
        pc, pc_comment = 0.0, f"Pc is used by an AR function with a comfort distance only (this genome is AR {genome.ar_function})"
    params = [
        FcParam("SWARM_AP_PRM_A", genome.pa, REAL32, "AR gene Pa"),
        FcParam("SWARM_AP_PRM_B", genome.pb, REAL32, "AR gene Pb"),
        FcParam("SWARM_AP_PRM_C", pc, REAL32, pc_comment),
        FcParam("SWARM_AP_FUNC", func, INT8, "AR function: 0 = I, 1 = II, 2 = III"),
        FcParam("SWARM_N_SENSORS", len(instances), INT8, "enabled proximity sonars"),
    ]
    if genome.damping_n_s_per_m:  # beyond the thesis (issue 24); an undamped genome's set is the listing's
        params.insert(4, FcParam("SWARM_AP_DAMP", genome.damping_n_s_per_m, REAL32,
                                 "damping gene, N s/m: the swarm force minus this x the copter's own velocity"))
    for gene, sfx in instances.items():
        s = genome.sensors[gene]
        p = suggest_part(s, catalogue).part
        pre = f"RNGFND{sfx}_"
        comment = (f"sensor gene {gene} -> RNGFND{sfx}: yaw {math.degrees(s.yaw_rad):.2f} deg cw from front, "
                   f"FOV {s.fov_deg:.1f} deg (not a firmware parameter), range {s.range_m:.2f} m, part {p.part} {p.name}")
        params.append(FcParam(pre + "YAW", s.yaw_rad, REAL32, comment))
        params.append(FcParam(pre + "TYPE", rangefinder_type if rangefinder_type is not None else p.rngfnd_type, INT8))
        params.append(FcParam(pre + "MAX_CM", round(s.range_m * 100), INT16))
    params.append(FcParam("WP_YAW_BEHAVIOR", WP_YAW_NEVER, INT8, "hold the heading: the agent's setpoints carry no yaw"))
    params.append(FcParam("GUID_TIMEOUT", GUIDED_TIMEOUT_S, REAL32,
                          f"stop {GUIDED_TIMEOUT_S:g} s after the last setpoint (agent streams at >= 10 Hz)"))
    return params
