"""The copter's flight modes: one enum for the flight controller, the world and the MAVLink identities.

What the copter does, independent of any autopilot's numbering (each `Identity` maps these to its own
custom_mode numbers). A StrEnum, so a mode prints, logs and serialises as its name ("hold").
"""

from __future__ import annotations

from enum import StrEnum


class FlightMode(StrEnum):
    IDLE = "idle"  # on the ground, disarmed or spinning at idle
    TAKEOFF = "takeoff"  # climbing to the take-off altitude
    HOLD = "hold"  # holding a position (brakes first when moving)
    LAND = "land"  # descending, disarms on touch-down
    GUIDED = "guided"  # following external position / velocity / acceleration setpoints
    BRAKE = "brake"  # the vehicle's stop-and-hold (the controller flies it as HOLD with braking)

    @property
    def code(self) -> int:
        """The compiled controller's mode number (`kernel`); BRAKE has none of its own."""
        return CONTROLLER_MODES.index(self if self is not FlightMode.BRAKE else FlightMode.HOLD)


# the modes the compiled controller knows, in the order of its mode codes
CONTROLLER_MODES = (FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.LAND, FlightMode.GUIDED)
