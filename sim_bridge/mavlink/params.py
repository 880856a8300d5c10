"""The vehicle's parameter table: with the ArduPilot identity exactly the stock FINken file of the export for the
vehicle's firmware (`spoc_fleet.core.fc_params.stock_parameters`); with PX4 the `spoc-fork` set plus PX4 ids.

A ground station reads the copter's configuration as it would from the real flight controller.
Values travel in PARAM_VALUE's float: PX4 packs integers bit for bit, ArduPilot casts them.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission

log = logging.getLogger("sim_bridge.mavlink")

INT_TYPES = {mav.MAV_PARAM_TYPE_UINT8, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_UINT16, mav.MAV_PARAM_TYPE_INT16,
             mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT32}


@dataclass
class ParamEntry:
    name: str
    value: float
    mav_type: int


def genome_params(genome: Genome, mission: Mission) -> list[ParamEntry]:
    """The export's `spoc-fork` flavour (SWARM_* and RNGFND*), as the real FINken's flight controller holds them."""
    from spoc_fleet.core.fc_params import fork_parameters

    return [ParamEntry(p.name, float(p.value), int(p.mav_type)) for p in fork_parameters(genome, mission)]


def stock_params(genome: Genome, mission: Mission, firmware: str, sysid: int) -> list[ParamEntry]:
    """The stock-firmware FINken file for one copter, as `spoc-export params --flavour ardupilot` writes it."""
    from spoc_fleet.core.fc_params import stock_parameters

    return [ParamEntry(p.name, float(p.value), int(p.mav_type))
            for p in stock_parameters(genome, mission, firmware, sysid=sysid).params]


def ardupilot_identity_params(sysid: int, takeoff_alt_m: float) -> list[ParamEntry]:
    """ArduPilot identity with the spoc-fork firmware: the ids a 4.5/4.6-era fork holds beside the fork's file."""
    return [ParamEntry("SYSID_THISMAV", sysid, mav.MAV_PARAM_TYPE_INT16),
            ParamEntry("FRAME_CLASS", 1, mav.MAV_PARAM_TYPE_INT8),  # 1 = quad
            ParamEntry("PILOT_TKOFF_ALT", takeoff_alt_m * 100.0, mav.MAV_PARAM_TYPE_REAL32)]  # cm in ArduPilot


def px4_params(sysid: int, takeoff_alt_m: float) -> list[ParamEntry]:
    return [ParamEntry("MAV_SYS_ID", sysid, mav.MAV_PARAM_TYPE_INT32),
            ParamEntry("MAV_TYPE", mav.MAV_TYPE_QUADROTOR, mav.MAV_PARAM_TYPE_INT32),
            ParamEntry("MIS_TAKEOFF_ALT", takeoff_alt_m, mav.MAV_PARAM_TYPE_REAL32)]


class ParamTable:
    """Ordered parameters with PARAM_VALUE encoding; names are at most 16 characters."""

    def __init__(self, entries: list[ParamEntry], bytewise: bool):
        seen = {}
        for e in entries:
            if len(e.name) > 16:
                raise ValueError(f"parameter name {e.name!r} is longer than 16 characters")
            seen[e.name] = ParamEntry(e.name, e.value, e.mav_type)  # own copy: a PARAM_SET is this vehicle's only
            # (a later entry wins over an earlier one of the same name: export over firmware default, identity last)
        self.entries = list(seen.values())
        self.index = {e.name: i for i, e in enumerate(self.entries)}
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self.entries)

    def get(self, name: str) -> float | None:
        i = self.index.get(name)
        return None if i is None else self.entries[i].value

    def wire_value(self, e: ParamEntry) -> float:
        if self.bytewise and e.mav_type in INT_TYPES:
            fmt = {mav.MAV_PARAM_TYPE_UINT8: "<Bxxx", mav.MAV_PARAM_TYPE_INT8: "<bxxx",
                   mav.MAV_PARAM_TYPE_UINT16: "<Hxx", mav.MAV_PARAM_TYPE_INT16: "<hxx",
                   mav.MAV_PARAM_TYPE_UINT32: "<I", mav.MAV_PARAM_TYPE_INT32: "<i"}[e.mav_type]
            return struct.unpack("<f", struct.pack(fmt, int(e.value)))[0]
        return float(e.value)

    def from_wire(self, wire: float, mav_type: int) -> float:
        if self.bytewise and mav_type in INT_TYPES:
            raw = struct.pack("<f", wire)
            fmt = {mav.MAV_PARAM_TYPE_UINT8: "<Bxxx", mav.MAV_PARAM_TYPE_INT8: "<bxxx",
                   mav.MAV_PARAM_TYPE_UINT16: "<Hxx", mav.MAV_PARAM_TYPE_INT16: "<hxx",
                   mav.MAV_PARAM_TYPE_UINT32: "<I", mav.MAV_PARAM_TYPE_INT32: "<i"}[mav_type]
            return float(struct.unpack(fmt, raw)[0])
        return float(wire)

    def set(self, name: str, wire: float, mav_type: int) -> ParamEntry | None:
        """Store a PARAM_SET value (kept in the parameter's own type); None for an unknown name or a bad value."""
        i = self.index.get(name)
        if i is None:
            return None
        e = self.entries[i]
        value = self.from_wire(wire, e.mav_type if mav_type not in INT_TYPES | {mav.MAV_PARAM_TYPE_REAL32}
                               else mav_type)
        if not math.isfinite(value):
            return None
        e.value = float(round(value)) if e.mav_type in INT_TYPES else value
        return e
