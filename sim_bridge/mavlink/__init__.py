"""The MAVLink face of the simulated copters: one autopilot per copter on its own UDP socket."""

from .identity import ARDUPILOT, IDENTITIES, PX4, Identity
from .params import ParamEntry, ParamTable
from .vehicle import SETPOINT_TIMEOUT_S, MavlinkVehicle

__all__ = ["ARDUPILOT", "PX4", "IDENTITIES", "Identity", "ParamEntry", "ParamTable", "MavlinkVehicle",
           "SETPOINT_TIMEOUT_S"]
