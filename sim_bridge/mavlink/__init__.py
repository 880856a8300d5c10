"""The MAVLink face of the simulated copters: one autopilot per copter on its own UDP socket."""

from .identity import ARDUPILOT, IDENTITIES, PX4, Identity
from .identity import PX4_SETPOINT_TIMEOUT_S as SETPOINT_TIMEOUT_S
from .params import ParamEntry, ParamTable
from .vehicle import MavlinkVehicle

__all__ = ["ARDUPILOT", "PX4", "IDENTITIES", "Identity", "ParamEntry", "ParamTable", "MavlinkVehicle",
           "SETPOINT_TIMEOUT_S"]
