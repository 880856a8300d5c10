"""The flight-controller firmwares the project knows: one row each, read by the export, the simulated vehicles,
the agent and every `--firmware` / `--autopilot` option; and the parameter-file flavours the export writes for them
(`FLAVOUR`: the swarm fork's file or a stock firmware's, as .param or QGC .params).

A firmware that is not one of these (a dev build, a point release, a vendor fork) is described by its own
parameter metadata instead (`--pdef apm.pdef.xml`, `core.pdef`, `fc_params.Naming.from_names`).
"""

from __future__ import annotations

from dataclasses import dataclass

from .choices import check_choice


@dataclass(frozen=True)
class Firmware:
    name: str  # as options, fleet files and bundles spell it
    autopilot: str  # the autopilot family (its simulated vehicle: sim_bridge.mavlink.IDENTITIES)
    stock: bool  # an upstream release: the stock FINken file is written for it (else the swarm fork's own file)
    release: tuple[int, int, int] | None  # what a simulated vehicle reports in AUTOPILOT_VERSION (its facts' release)
    spells_like: str  # the release whose parameter spellings it has (the fork is a 4.x-era ArduPilot)
    new_names: bool  # 4.7's spellings: MAV_SYSID, MAV_GCS_SYSID, ATC_ANGLE_MAX (deg), PILOT_TKO_ALT_M, RNGFNDn_MIN (m)
    summary: str


# The releases: the facts files genome_export/firmware/copter-4.x.json say where each fact comes from
# (4.5: Copter-4.5.3's apm.pdef.xml; 4.6: defaults of a 4.6.3 board file; 4.7: a board file naming 4.7.1).
FIRMWARE: dict[str, Firmware] = {f.name: f for f in (
    Firmware("spoc-fork", "ardupilot", False, None, "copter-4.6", False,
             "the thesis's swarm firmware: every enabled sensor gets a rangefinder instance"),
    Firmware("copter-4.5", "ardupilot", True, (4, 5, 3), "copter-4.5", False, "stock ArduCopter 4.5"),
    Firmware("copter-4.6", "ardupilot", True, (4, 6, 3), "copter-4.6", False, "stock ArduCopter 4.6"),
    Firmware("copter-4.7", "ardupilot", True, (4, 7, 1), "copter-4.7", True, "stock ArduCopter 4.7"),
)}
FIRMWARES = tuple(FIRMWARE)
STOCK_FIRMWARES = tuple(n for n, f in FIRMWARE.items() if f.stock)
# The newest stable Copter with evidence here: ArduCopter 4.7.0 (tag Copter-4.7.0), flown and logged by
# third parties in Aug-Sep 2026 (see docs/export.md, "Firmware facts").
DEFAULT_FIRMWARE = "copter-4.7"
# The autopilots a simulated vehicle can stand for (sim_bridge.mavlink.IDENTITIES has one identity each).
AUTOPILOTS = ("ardupilot", "px4")


# The parameter files the export writes (`spoc-export params --flavour`): the swarm fork's or a stock firmware's,
# each as Mission Planner's .param or QGroundControl's .params.
@dataclass(frozen=True)
class Flavour:
    name: str  # as `spoc-export params --flavour` spells it
    stock: bool  # for stock ArduPilot (the stock FINken file: 4 sonars at 45 deg steps), else the swarm fork's
    qgc: bool  # QGroundControl's .params format, else Mission Planner's .param
    file_name: str  # the name the export suggests


FLAVOUR: dict[str, Flavour] = {f.name: f for f in (
    Flavour("spoc-fork", False, False, "spoc-fork.param"),
    Flavour("ardupilot", True, False, "ardupilot.param"),
    Flavour("qgc", False, True, "spoc-fork.params"),
    Flavour("qgc-ardupilot", True, True, "ardupilot.params"),
)}
FLAVOURS = tuple(FLAVOUR)
STOCK_FLAVOURS = tuple(n for n, f in FLAVOUR.items() if f.stock)


def check_firmware(firmware: str, field: str = "--firmware", allowed: tuple[str, ...] = FIRMWARES) -> str:
    return check_choice(firmware, field, allowed)


def check_stock_firmware(firmware: str, field: str = "--firmware") -> str:
    return check_firmware(firmware, field, STOCK_FIRMWARES)
