"""The FINken's embedded flight controller, vectorised over the copters of a world (batch first).

Cascade (ArduPilot/PX4 structure): reference (position / velocity / acceleration / attitude target, or the
take-off, hold and land modes) -> position P -> velocity PI + acceleration feed-forward -> acceleration limit ->
thrust vector with tilt limit -> attitude P -> body-rate PID -> motor mix. Every number is a field of
`ControllerGains`, read from the data file `sim_bridge/jsbsim/finken_gains.toml` beside the airframe with where
each comes from; tuned on the JSBSim FINken (docs/simulation-jsbsim.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import read_toml

from .kernel import (ACC, ATT, EV_AUTO_DISARM, EV_LANDED, EV_TAKEOFF_DONE, GRAVITY, GUIDED, HOLD, IDLE, LAND, POS,
                     TAKEOFF, VEL, update_all)
from .mixer import Mixer
from .modes import CONTROLLER_MODES

GAINS_SCHEMA = "spoc.gains/1"

MODES = CONTROLLER_MODES  # FlightMode by the kernel's mode code
_EVENT_TEXT = {EV_TAKEOFF_DONE: "takeoff complete", EV_LANDED: "landed, disarmed",
               EV_AUTO_DISARM: "auto-disarm: idle on the ground"}
__all__ = ["ACC", "ATT", "GUIDED", "HOLD", "IDLE", "LAND", "MODES", "POS", "TAKEOFF", "VEL", "GRAVITY",
           "ControllerGains", "FlightController", "VehicleModel"]


class ControllerGains(NamedTuple):
    """Gains and limits of the flight controller. The values, each with where it comes from, live in the data
    file `sim_bridge/jsbsim/finken_gains.toml` beside the airframe; `load()` reads and checks it. A record of
    floats, so the compiled step (`kernel.update_all`) takes it as it is and reads each gain by name."""

    pos_xy_p: float
    vel_xy_p: float
    vel_xy_i: float
    vel_xy_i_max_mps2: float
    pos_z_p: float
    vel_z_p: float
    vel_z_i: float
    vel_z_i_max_mps2: float
    drag_ff_per_s: float
    att_p: float
    yaw_p: float
    rate_rp_p: float
    rate_rp_i: float
    rate_rp_d: float
    rate_y_p: float
    rate_y_i: float
    rate_i_max_radps2: float
    max_rate_rp_radps: float
    max_rate_y_radps: float
    tilt_max_deg: float
    max_accel_xy_mps2: float
    max_speed_xy_mps: float
    max_speed_up_mps: float
    max_speed_down_mps: float
    max_accel_z_mps2: float
    takeoff_speed_mps: float
    takeoff_done_m: float
    land_speed_mps: float
    land_detect_s: float
    brake_done_mps: float
    leash_m: float
    leash_mps: float
    spin_arm: float
    spin_min: float
    auto_disarm_s: float
    vel_shape_per_s: float
    accel_shaping_s: float
    arm_max_tilt_deg: float
    arm_max_speed_mps: float

    @classmethod
    def load(cls, path: str | Path | None = None) -> "ControllerGains":
        """The gains file (None: the shipped FINken's): every field once, numbers only, schema spoc.gains/1."""
        return _load_gains(str(path) if path is not None else str(_default_gains_path()))

    @classmethod
    def for_mission(cls, mission, **changes) -> "ControllerGains":
        """The shipped gains with the mission's acceleration and speed limits."""
        sim = mission.simulator
        kw = {"max_accel_xy_mps2": sim.max_accel_mps2, "max_speed_xy_mps": sim.max_speed_mps}
        kw.update(changes)
        return cls.load()._replace(**{k: float(v) for k, v in kw.items()})


def _default_gains_path() -> Path:
    return Path(str(resources.files("sim_bridge.jsbsim").joinpath("finken_gains.toml")))


@lru_cache(maxsize=8)
def _load_gains(path: str) -> ControllerGains:
    data = dict(read_toml(path, "gains"))
    if data.pop("schema", None) != GAINS_SCHEMA:
        raise SpocInputError("schema", f"must be {GAINS_SCHEMA!r}", path)
    names = ControllerGains._fields
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise SpocInputError(unknown[0], f"is not a controller gain (allowed: {', '.join(names)})", path)
    for name in names:
        v = data.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SpocInputError(name, f"must be a finite number (got {v!r})", path)
    return ControllerGains(**{n: float(data[n]) for n in names})


@dataclass(frozen=True)
class VehicleModel:
    """What the controller knows of each copter (as a real autopilot would after set-up): (C,) mass, (C, 3) inertia."""

    mass_kg: np.ndarray
    inertia_kg_m2: np.ndarray
    mixer: Mixer


class FlightController:
    """Controller state for C copters; `update()` maps their states to motor commands (C, R)."""

    def __init__(self, model: VehicleModel, gains: ControllerGains, initial_pos_ned, initial_yaw_rad,
                 warm_up: bool = True):
        self.model = model
        self.gains = gains
        c = len(model.mass_kg)
        self.n = c
        self.armed = np.zeros(c, dtype=bool)
        self.mode = np.full(c, IDLE, dtype=np.int64)
        self.kind_h = np.full(c, POS, dtype=np.int64)
        self.kind_v = np.full(c, POS, dtype=np.int64)
        self.p_target = np.array(initial_pos_ned, dtype=float).reshape(c, 3).copy()
        self.v_target = np.zeros((c, 3))
        self.a_target = np.zeros((c, 3))
        self.att_target = np.zeros((c, 2))  # roll, pitch for ATT kind
        self.yaw_ref = np.array(initial_yaw_rad, dtype=float).reshape(c).copy()
        self.p_ref = self.p_target.copy()
        self.v_ref = np.zeros((c, 3))
        self.a_ref = np.zeros((c, 3))
        self.braking = np.zeros(c, dtype=bool)
        self.climb_limit = np.full(c, gains.max_speed_up_mps)
        self.int_vel = np.zeros((c, 3))
        self.int_rate = np.zeros((c, 3))
        self.prev_rates = np.zeros((c, 3))
        self.land_timer = np.zeros(c)
        self.idle_timer = np.zeros(c)
        self.reinit = np.ones(c, dtype=bool)  # start the reference from the measured state next update
        # diagnostics of the last update (for plots and the MAVLink vehicle)
        self.att_des = np.zeros((c, 3))
        self.rates_des = np.zeros((c, 3))
        self.accel_cmd = np.zeros((c, 3))
        self.throttle = np.zeros(c)
        self.events: list[tuple[int, str]] = []  # (copter index, what happened) since the last drain
        self._cmd = np.zeros((c, len(model.mixer.mix)))
        self._events = np.zeros(c, dtype=np.int64)
        if warm_up:
            self.warm_up()

    def warm_up(self) -> None:
        """Compile `update_all` (or load it from numba's cache) now, before any protocol timer starts: one update
        of a scratch controller with the same types, so this one's state is untouched. A cold numba cache costs
        tens of seconds here once, never inside a MAVLink or socket timeout."""
        scratch = FlightController(self.model, self.gains, self.p_target, self.yaw_ref, warm_up=False)
        zeros = np.zeros((self.n, 3))
        scratch.update(self.p_target, zeros, zeros, zeros, np.ones(self.n, dtype=np.int64), 1e-3)

    # ---- commands (one copter each) ----------------------------------------------------
    def set_kind(self, i: int, kind_h: int, kind_v: int) -> None:
        if self.kind_h[i] != kind_h or self.kind_v[i] != kind_v:
            self.reinit[i] = True
        self.kind_h[i], self.kind_v[i] = kind_h, kind_v

    # ---- the loop ----------------------------------------------------------------------
    def update(self, pos, vel, att, rates, feet_down, dt: float):
        """pos, vel (C, 3) NED; att (C, 3) roll/pitch/yaw; rates (C, 3) FRD; feet_down (C,) ints -> commands (C, R).

        The arithmetic is `kernel.update_all` (numba); this wrapper only turns its event codes into messages.
        """
        m = self.model
        update_all(
            np.ascontiguousarray(pos, dtype=float), np.ascontiguousarray(vel, dtype=float),
            np.ascontiguousarray(att, dtype=float), np.ascontiguousarray(rates, dtype=float),
            np.asarray(feet_down, dtype=np.int64), float(dt), self.gains, m.mass_kg, m.inertia_kg_m2,
            m.mixer.mix, m.mixer.max_thrust_n, m.mixer.expo,
            self.armed, self.mode, self.kind_h, self.kind_v, self.p_target, self.v_target, self.a_target,
            self.att_target, self.yaw_ref, self.p_ref, self.v_ref, self.a_ref, self.braking, self.climb_limit,
            self.int_vel, self.int_rate, self.prev_rates, self.land_timer, self.idle_timer, self.reinit,
            self.att_des, self.rates_des, self.accel_cmd, self.throttle, self._cmd, self._events,
        )
        if self._events.any():
            for i in np.flatnonzero(self._events):
                self.events.append((int(i), _EVENT_TEXT[int(self._events[i])]))
        return self._cmd

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev
