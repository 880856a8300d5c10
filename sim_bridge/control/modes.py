"""The compiled controller's numbering of the copter's flight modes (`spoc_fleet.core.modes.FlightMode`, the one
enum of the flight controller, the world and the MAVLink identities)."""

from __future__ import annotations

from spoc_fleet.core.modes import FlightMode

# the modes the compiled controller knows, in the order of its mode codes
CONTROLLER_MODES = (FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.LAND, FlightMode.GUIDED)


def controller_code(mode: FlightMode) -> int:
    """The compiled controller's mode number (`kernel`); BRAKE has none of its own (flown as HOLD with braking)."""
    return CONTROLLER_MODES.index(mode if mode is not FlightMode.BRAKE else FlightMode.HOLD)


__all__ = ["CONTROLLER_MODES", "FlightMode", "controller_code"]
