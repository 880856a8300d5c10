"""The agent's safety layer as a pure state machine: inputs in, a mode and an action out, every change an event.

Modes: wait (armed, hovering, before the start) -> swarm; swarm <-> hold (stale ranges);
failsafe_hold (coordinator lost; resumes if it returns in time, else land); geofence (brake, hold,
then land); land; killed; link_lost (stop streaming: the flight controller's failsafe takes over).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from spoc_fleet.core.mission import Mission
from spoc_fleet.core.modes import SafetyMode

# what the agent does in each mode, which modes end the flight and which are a warning: core.modes.SafetyMode
TERMINAL = frozenset(m for m in SafetyMode if m.terminal)
ABNORMAL = frozenset(m for m in SafetyMode if m.abnormal)


@dataclass(frozen=True)
class Transition:
    """One change of the safety mode, as a record (the event text is only how it is shown)."""

    from_mode: SafetyMode
    to_mode: SafetyMode
    why: str

    @property
    def level(self) -> str:
        """'warning' for a transition into an abnormal mode, else 'info'."""
        return "warning" if self.to_mode in ABNORMAL else "info"

    def __str__(self) -> str:
        return f"{self.from_mode} -> {self.to_mode}: {self.why}"


@dataclass(frozen=True)
class Inputs:
    now_s: float
    position_ned: tuple[float, float, float]
    ranges_age_s: float  # inf if none yet
    coordinator_age_s: float  # since the last coordinator heartbeat
    link_ok: bool = True
    command: str | None = None  # "start", "land", "kill" (to this copter or all)


@dataclass
class Decision:
    mode: SafetyMode
    action: str  # "hold", "swarm", "land", "kill", "stop"
    anchor_ne: tuple[float, float]
    events: list[Transition] = field(default_factory=list)


class SafetyLayer:
    """One copter's safety state. `home_ne` is the geofence centre (the formation centre)."""

    def __init__(self, mission: Mission, home_ne=(0.0, 0.0), sensor_period_s: float | None = None):
        self.mission = mission
        self.sf = mission.safety
        self.home_ne = (float(home_ne[0]), float(home_ne[1]))
        period = sensor_period_s or 1.0 / mission.sensors.update_rate_hz
        self.stale_after_s = self.sf.stale_range_periods * period
        self.mode = SafetyMode.WAIT
        self.anchor_ne: tuple[float, float] | None = None
        self._since_s = 0.0
        self._resume = SafetyMode.WAIT

    def _go(self, mode: SafetyMode, why: str, inp: Inputs, events: list[Transition], anchor: bool = False) -> None:
        events.append(Transition(self.mode, mode, why))
        self.mode = mode
        self._since_s = inp.now_s
        if anchor:
            self.anchor_ne = (float(inp.position_ned[0]), float(inp.position_ned[1]))

    def step(self, inp: Inputs) -> Decision:
        events: list[Transition] = []
        if self.anchor_ne is None:
            self.anchor_ne = (float(inp.position_ned[0]), float(inp.position_ned[1]))
        m = self.mode
        if m not in TERMINAL:
            if not inp.link_ok:
                self._go(SafetyMode.LINK_LOST, "MAVLink link lost; stop streaming, the flight controller's failsafe takes over",
                         inp, events)
            elif inp.command == "kill":
                self._go(SafetyMode.KILLED, "kill command from the coordinator", inp, events)
            elif inp.command == "land":
                self._go(SafetyMode.LAND, "land command from the coordinator", inp, events)
            else:
                self._guard(inp, events)
        return Decision(self.mode, self.mode.action, self.anchor_ne, events)

    def _guard(self, inp: Inputs, events: list[Transition]) -> None:
        sf = self.sf
        n, e, d = inp.position_ned
        dist = math.hypot(n - self.home_ne[0], e - self.home_ne[1])
        alt = -d
        if self.mode in (SafetyMode.FAILSAFE_HOLD, SafetyMode.GEOFENCE):
            if inp.now_s - self._since_s >= sf.hold_before_land_s:
                self._go(SafetyMode.LAND, f"held {sf.hold_before_land_s:.1f} s in {self.mode}", inp, events)
                return
            if self.mode == SafetyMode.FAILSAFE_HOLD and inp.coordinator_age_s <= sf.coordinator_timeout_s:
                self._go(self._resume, "coordinator heartbeat is back", inp, events, anchor=True)
            return
        # here the mode is wait, swarm or hold
        if dist > sf.geofence_radius_m or not sf.geofence_min_altitude_m <= alt <= sf.geofence_max_altitude_m:
            self._go(SafetyMode.GEOFENCE, f"geofence breach ({dist:.1f} m from home, altitude {alt:.1f} m): brake and hold",
                     inp, events, anchor=True)
            return
        if inp.coordinator_age_s > sf.coordinator_timeout_s:
            self._resume = SafetyMode.SWARM if self.mode == SafetyMode.HOLD else self.mode
            self._go(SafetyMode.FAILSAFE_HOLD, f"coordinator heartbeat lost for {inp.coordinator_age_s:.1f} s", inp, events,
                     anchor=True)
            return
        if self.mode == SafetyMode.WAIT and inp.command == "start":
            self._go(SafetyMode.SWARM, "synchronised start", inp, events)
        if self.mode == SafetyMode.SWARM and inp.ranges_age_s > self.stale_after_s:
            self._go(SafetyMode.HOLD, f"ranges stale ({inp.ranges_age_s:.2f} s > {self.stale_after_s:.2f} s): no swarm force",
                     inp, events, anchor=True)
        elif self.mode == SafetyMode.HOLD and inp.ranges_age_s <= self.stale_after_s:
            self._go(SafetyMode.SWARM, "ranges fresh again", inp, events)
