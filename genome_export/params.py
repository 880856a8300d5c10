"""ArduPilot parameters from a genome: the swarm-mode fork's set (thesis listing 5.1), stock ArduPilot, QGC files.

Three flavours:
- ``spoc-fork`` (default): what the thesis's swarm-mode firmware reads, and exactly what the simulated
  MAVLink vehicle serves over the parameter protocol: ``SWARM_AP_PRM_A/B/C``, ``SWARM_AP_FUNC``, ``SWARM_AP_DAMP``
  (N s/m; only for a genome with the damping gene, beyond the thesis),
  ``SWARM_N_SENSORS`` and per enabled sensor ``RNGFNDx_YAW``, ``RNGFNDx_TYPE``, ``RNGFNDx_MAX_CM``.
- ``ardupilot``: stock firmware (10 rangefinder instances, 8 horizontal orientations, proximity from
  rangefinders); the behaviour genes have no stock parameter and live in the genome the agent loads.
- ``qgc``: the ``spoc-fork`` set in QGroundControl's tab-separated ``.params`` format.

Units and choices (see docs/export.md):
- ``RNGFNDx_YAW`` is in **radians**, clockwise from the front, in [0, 2*pi): listing 5.1 shows radian
  values (1.4859..., 4.7296...), so that is what the fork's firmware reads; it is stored as float32.
- ``RNGFNDx_MAX_CM`` is an integer in cm (listing 5.1: 299, 519), the genome's range rounded to 1 cm.
- ``RNGFNDx_TYPE`` is the ArduPilot driver of the suggested part: 2 MaxbotixI2C for the I2CXL parts,
  1 Analog for LV/XL analog parts; ``rangefinder_type=100`` gives SITL as in the listing.
- The FOV is no firmware parameter (thesis 5.1.2: the force does not need it, and a name the firmware
  does not declare can never be set or read back); it is a comment in the files, on the mounting sheet
  and in the genome the bundle carries.
- Instance 1 stays the altitude rangefinder; the k-th enabled sensor (genome order) is instance k + 2,
  named 1-9 then A, B, C, ... (ArduPilot's name for its tenth instance is ``RNGFNDA_``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spoc_fleet.core.fc_params import (
    DEFAULT_FIRMWARE, FIRMWARES, INT8, INT16, INT32, INTEGER_TYPES, REAL32, FlightController, Naming,
    check_stock_firmware, fork_parameters, renames, stock_parameters,
)
from spoc_fleet.core.fc_params import FcParam as Param
from spoc_fleet.core.rangefinders import (
    ORIENT_NAMES, SITL_MAXSONAR_ADDRESSES, STOCK_INSTANCES, RangefinderInstance, instance_suffix, orientation, rangefinder_instances,
    stock_selection,
)
from spoc_fleet.core.choices import check_choice
from spoc_fleet.core.firmware import FLAVOUR, FLAVOURS
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.param_load import read_param_lines
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.sonar_catalogue import RNGFND_TYPE_SITL, Catalogue, suggest_part

from .firmware import check_params

PARAMS_SCHEMA = "spoc.params/1"



@dataclass(frozen=True)
class Quantisation:
    """A stock-firmware orientation: the sensor's yaw snapped to the nearest 45 deg step."""

    gene: int
    instance: str
    yaw_deg: float
    orient: int
    orient_deg: float
    error_deg: float  # yaw - orient angle, wrapped to (-180, 180]


@dataclass(frozen=True)
class ParamSet:
    flavour: str
    firmware: str
    params: tuple[Param, ...]
    instances: dict  # genome sensor index -> instance suffix ("2".."9","A",...) for the sensors written
    quantisation: tuple[Quantisation, ...] = ()
    not_held: tuple[int, ...] = ()  # enabled genome sensors stock firmware has no instance for
    notes: tuple[str, ...] = field(default_factory=tuple)
    sysid: int = 1  # the copter's MAVLink system id (QGC files carry it as VEHICLE_ID)
    table: tuple[RangefinderInstance, ...] = ()  # stock flavours: the rangefinder instance table


# ---- naming -------------------------------------------------------------------------------
def suffix_instance(suffix: str) -> int:
    return int(suffix) if suffix.isdigit() else ord(suffix.upper()) - ord("A") + 10


def sensor_instances(genome: Genome) -> dict[int, str]:
    """Genome sensor index -> rangefinder instance suffix, for the enabled sensors only (spoc-fork firmware)."""
    return {r.gene: r.suffix for r in rangefinder_instances(genome, "spoc-fork") if r.gene is not None}


# ---- numbers as the firmware stores them --------------------------------------------------
def float32(x: float) -> float:
    return float(np.float32(x))


def stored_value(value: float, mav_type: int) -> float:
    return float(int(round(value))) if mav_type in INTEGER_TYPES else float32(value)


def format_value(p: Param) -> str:
    """Text that parses back to exactly the stored value (shortest float32 repr for REAL32)."""
    if p.mav_type in INTEGER_TYPES:
        return str(int(round(p.value)))
    return np.format_float_positional(np.float32(p.value), unique=True, trim="-")


# ---- building -----------------------------------------------------------------------------
def build_parameters(
    genome: Genome,
    mission: Mission,
    flavour: str = "spoc-fork",
    firmware: str = DEFAULT_FIRMWARE,
    *,
    sysid: int = 1,
    fc: FlightController | None = None,
    catalogue: Catalogue | None = None,
    rangefinder_type: int | None = None,
    pdef=None,
    sitl: bool = False,
) -> ParamSet:
    """All parameters of one flavour plus what the builder must know (quantisation, sensors left out).

    `pdef` (`spoc_fleet.core.pdef.Pdef`, stock flavours): the file for exactly that firmware, names and units from
    its metadata, every value checked against it. `sitl` (stock flavours): the file a SITL copter arms with."""
    check_choice(flavour, "flavour", FLAVOURS)
    check_stock_firmware(firmware, "firmware")
    if not 1 <= int(sysid) <= 255:
        raise SpocInputError("--sysid", f"must be a MAVLink system id in 1..255 (got {sysid})")
    if not FLAVOUR[flavour].stock:
        instances = sensor_instances(genome)
        params = fork_parameters(genome, mission, catalogue=catalogue, rangefinder_type=rangefinder_type)
        notes = []
        for gene, sfx in instances.items():
            sug = suggest_part(genome.sensors[gene], catalogue)
            if not sug.covers:
                notes.append(f"{gene_note(genome, gene, sfx)}: {sug.note}")
        return ParamSet(flavour, firmware, tuple(params), instances, notes=tuple(notes), sysid=int(sysid))

    # stock ArduPilot: the whole FINken file from the one mapping in spoc_fleet.core.fc_params
    naming = None
    if pdef is not None:
        naming = Naming.from_names(Path(pdef.path).name, pdef.params, lambda n: pdef.params[n].units)
    stock = stock_parameters(genome, mission, firmware, sysid=sysid, fc=fc, catalogue=catalogue, naming=naming,
                             sitl=sitl)
    problems = check_params(stock.params, firmware, pdef)
    if problems:
        raise SpocInputError(problems[0][0], problems[0][1] + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    held = {r.gene: r.suffix for r in stock.instances if r.gene is not None}
    notes = []
    for gene, sfx in held.items():
        sug = suggest_part(genome.sensors[gene], catalogue)
        if not sug.covers:
            notes.append(f"{gene_note(genome, gene, sfx)}: {sug.note}")
    quant = tuple(Quantisation(r.gene, r.suffix, math.degrees(genome.sensors[r.gene].yaw_rad), r.orient,
                               45.0 * r.orient, r.yaw_error_deg) for r in stock.instances if r.gene is not None)
    seen: dict[int, str] = {}
    for q in quant:
        if q.orient in seen:
            notes.append(f"RNGFND{q.instance} and RNGFND{seen[q.orient]} share ORIENT {q.orient} "
                         f"({ORIENT_NAMES[q.orient]}): stock proximity keeps one reading per direction")
        else:
            seen[q.orient] = q.instance
    if stock.not_held:
        names = ", ".join(f"sensor gene {g} (yaw {math.degrees(genome.sensors[g].yaw_rad):.1f} deg)"
                          for g in stock.not_held)
        notes.append(f"stock ArduPilot has {STOCK_INSTANCES} rangefinder instances (RNGFND1 is altitude), so "
                     f"{len(stock.not_held)} sensor(s) cannot be held: {names}; the spoc-fork firmware or the agent's "
                     f"own ranges (ranges_source = \"zenoh\") must serve them. Kept: one sensor per orientation "
                     f"first; instance numbers here differ from the spoc-fork file (see the comments)")
    notes.append("stock firmware has no swarm parameters: the AR behaviour (function, Pa, Pb, Pc, damping) is read by the "
                 "companion agent from the genome file named in its config (agent.toml in the bundle)")
    if sitl:
        changed = [p.name for p in stock.params if p.name.endswith("_TYPE") and p.name.startswith("RNGFND")
                   and int(p.value) == RNGFND_TYPE_SITL]
        notes.append(f"SITL FILE, not for a real copter: it differs from the real file only in {', '.join(changed) or 'nothing'}"
                     f" = {RNGFND_TYPE_SITL} (SITL's own rangefinder): SITL simulates MaxBotix I2C sonars only at "
                     f"{', '.join(f'0x{a:02X}' for a in SITL_MAXSONAR_ADDRESSES)} (libraries/SITL/SIM_I2C.cpp), so "
                     f"every other sonar of the real file would fail arming 'Rangefinder N: Not Detected'")
    return ParamSet(flavour, firmware, stock.params, held, quant, stock.not_held, tuple(notes), int(sysid),
                    stock.instances)


def gene_note(genome: Genome, gene: int, suffix: str) -> str:
    return f"sensor gene {gene} (RNGFND{suffix}, yaw {math.degrees(genome.sensors[gene].yaw_rad):.1f} deg)"


def genome_parameters(genome: Genome, mission: Mission, flavour: str = "spoc-fork", firmware: str = DEFAULT_FIRMWARE,
                      *, sysid: int = 1, fc: FlightController | None = None) -> list[Param]:
    """The parameters of one flavour for a genome (the contract the sim vehicle and the fly coordinator use)."""
    return list(build_parameters(genome, mission, flavour, firmware, sysid=sysid, fc=fc).params)


def names_to_compare(expected: list[Param]) -> list[str]:
    """The names a copter must report for `compare_parameters(expected, ...)`: each expected name, then the other
    spellings of it (`renames()`), so that a copter lacking a name can be told which spelling it has instead."""
    other = renames()
    names = dict.fromkeys(p.name for p in expected)
    for p in expected:
        names.update(dict.fromkeys(other.get(p.name, ())))
    return list(names)


def missing_names(expected: list[Param], actual: dict[str, float]) -> dict[str, tuple[str, ...]]:
    """The names `expected` sets that the copter lacks -> the other spellings of each it has instead (`renames()`;
    empty: none). A name in another release's spelling means the file was made for another firmware."""
    other = renames()
    return {p.name: tuple(n for n in other.get(p.name, ()) if n in actual) for p in expected if p.name not in actual}


def compare_parameters(expected: list[Param], actual: dict[str, float]) -> list[str]:
    """Human-readable mismatches of a copter's parameters against the expected ones; [] when they agree.

    Tolerance is what the firmware stores: REAL32 values agree when they are the same float32 (within one
    float32 step, for values that went through text); integer types when they round to the same integer.
    Parameters the copter has beyond `expected` are not mismatches.
    """
    problems = []
    missing = missing_names(expected, actual)
    for p in expected:
        if p.name in missing:
            has = missing[p.name]
            hint = (f"; the copter has {', '.join(has)} instead: its firmware spells it as another release does "
                    f"(renames from the firmware facts, spoc_fleet.core.fc_params.renames), so the file is for another "
                    f"firmware: export it for this one with --pdef its apm.pdef.xml" if has else "")
            problems.append(f"{p.name}: missing on the copter (expected {format_value(p)}){hint}")
            continue
        a = actual[p.name]
        if a is None or not math.isfinite(float(a)):
            problems.append(f"{p.name}: copter has {a!r}, expected {format_value(p)}")
            continue
        if p.mav_type in INTEGER_TYPES:
            ok = int(round(float(a))) == int(round(p.value))
        else:
            e32, a32 = np.float32(p.value), np.float32(a)
            ok = bool(abs(a32 - e32) <= np.spacing(np.abs(e32)))
        if not ok:
            problems.append(f"{p.name}: copter has {float(a):g}, expected {format_value(p)}")
    return problems


# ---- files --------------------------------------------------------------------------------
def header_lines(genome: Genome, flavour: str, source: str, date: str, extra: list[str] | None = None) -> list[str]:
    from spoc_fleet.core import __version__

    lines = [
        f"{PARAMS_SCHEMA} flavour={flavour}: ArduPilot parameters for one SPOC genome",
        f"genome sha256: {genome.sha256()}",
        f"source: {source}",
        f"tool: spoc-export {__version__}",
        f"date: {date}",
        f"AR {genome.ar_function}, {genome.n_enabled} enabled sensors",
    ]
    return lines + list(extra or [])


def render_param_file(pset: ParamSet, header: list[str]) -> str:
    """`NAME,VALUE` lines (Mission Planner / MAVProxy / pymavlink mavparm), comments on their own lines."""
    out = [f"# {h}" for h in header]
    for note in pset.notes:
        out.append(f"# NOTE: {note}")
    for p in pset.params:
        if p.comment:
            out.append(f"# {p.comment}")
        out.append(f"{p.name},{format_value(p)}")
    return "\n".join(out) + "\n"


def render_qgc(pset: ParamSet, header: list[str], component_id: int = 1) -> str:
    """QGroundControl `.params`: `#` header, then VEHICLE_ID, COMP_ID, NAME, VALUE, TYPE separated by tabs."""
    out = [f"# {h}" for h in header]
    out += [f"# NOTE: {n}" for n in pset.notes]
    out += ["#", "# Vehicle-Id Component-Id Name Value Type"]
    for p in pset.params:
        out.append(f"{pset.sysid}\t{component_id}\t{p.name}\t{format_value(p)}\t{p.mav_type}")
    return "\n".join(out) + "\n"


def render(pset: ParamSet, header: list[str]) -> str:
    return render_qgc(pset, header) if FLAVOUR[pset.flavour].qgc else render_param_file(pset, header)


def parse_param_text(text: str, source: str = "(params)") -> dict[str, tuple[float, int | None]]:
    """Parse `.param` (NAME,VALUE or NAME VALUE) or QGC `.params` text: name -> (value, mav_type or None).

    The one parser is the loader's (`spoc_fleet.core.param_load.read_param_lines`, file order kept)."""
    return {p.name: (p.value, p.mav_type) for p in read_param_lines(text, source)}


def read_param_file(path: str | Path) -> dict[str, float]:
    p = Path(path)
    return {k: v for k, (v, _t) in parse_param_text(p.read_text(encoding="utf-8"), str(p)).items()}


def suggested_file_name(flavour: str) -> str:
    return FLAVOUR[flavour].file_name


__all__ = [
    "Param", "ParamSet", "Quantisation", "FLAVOURS", "FIRMWARES", "DEFAULT_FIRMWARE", "REAL32", "INT32", "INT16", "INT8",
    "genome_parameters", "build_parameters", "compare_parameters", "names_to_compare", "instance_suffix", "sensor_instances",
    "orientation", "format_value", "stored_value", "render", "render_param_file", "render_qgc",
    "parse_param_text", "read_param_file", "header_lines", "RNGFND_TYPE_SITL",
]
