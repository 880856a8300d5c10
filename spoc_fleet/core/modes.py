"""The closed sets of modes: what a copter's flight controller does (`FlightMode`) and what the companion agent's
safety layer is in (`SafetyMode`, with the action each mode takes). StrEnums, so a mode prints, logs and
serialises as its name ("hold") and compares equal to it.
"""

from __future__ import annotations

from enum import StrEnum


class FlightMode(StrEnum):
    """What the copter does, independent of any autopilot's numbering (each simulated vehicle's `Identity` maps
    these to its own custom_mode numbers; the compiled controller numbers them in sim_bridge.control.modes)."""

    IDLE = "idle"  # on the ground, disarmed or spinning at idle
    TAKEOFF = "takeoff"  # climbing to the take-off altitude
    HOLD = "hold"  # holding a position (brakes first when moving)
    LAND = "land"  # descending, disarms on touch-down
    GUIDED = "guided"  # following external position / velocity / acceleration setpoints
    BRAKE = "brake"  # the vehicle's stop-and-hold (the controller flies it as HOLD with braking)


class SafetyMode(StrEnum):
    """The agent's safety layer (spoc_fleet.fly.safety): wait -> swarm; swarm <-> hold (stale ranges);
    failsafe_hold (coordinator lost); geofence (brake, hold, then land); land; killed; link_lost."""

    WAIT = "wait"  # armed, hovering, before the start
    SWARM = "swarm"
    HOLD = "hold"  # ranges stale: no swarm force
    FAILSAFE_HOLD = "failsafe_hold"  # coordinator heartbeat lost; resumes if it returns in time, else land
    GEOFENCE = "geofence"
    LAND = "land"
    KILLED = "killed"
    LINK_LOST = "link_lost"  # stop streaming: the flight controller's own failsafe takes over

    @property
    def action(self) -> str:
        """What the agent does in this mode: hold, swarm, land, kill or stop."""
        return _SAFETY[self][0]

    @property
    def terminal(self) -> bool:
        return _SAFETY[self][1]

    @property
    def abnormal(self) -> bool:
        """Entering it is a warning."""
        return _SAFETY[self][2]


# mode -> (action, terminal, abnormal)
_SAFETY = {
    SafetyMode.WAIT: ("hold", False, False),
    SafetyMode.SWARM: ("swarm", False, False),
    SafetyMode.HOLD: ("hold", False, True),
    SafetyMode.FAILSAFE_HOLD: ("hold", False, True),
    SafetyMode.GEOFENCE: ("hold", False, True),
    SafetyMode.LAND: ("land", True, False),
    SafetyMode.KILLED: ("kill", True, True),
    SafetyMode.LINK_LOST: ("stop", True, True),
}
