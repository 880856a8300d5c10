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

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref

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
           "Airframe", "ControllerGains", "ControllerState", "FlightController", "VehicleModel"]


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


class Airframe(NamedTuple):
    """What the controller knows of the airframe: (C,) mass, (C, 3) inertia, the (R, 4) inverse allocation
    (`Mixer.mix`), one rotor's maximum thrust and the thrust curve's expo."""

    mass_kg: np.ndarray
    inertia_kg_m2: np.ndarray
    mix: np.ndarray
    max_thrust_n: float
    expo: float


class ControllerState(NamedTuple):
    """The controller's state for C copters, one array each (batch first), mutated in place by `update_all`.

    Commands (set by the world between updates): armed, mode (FlightMode codes), kind_h / kind_v (POS, VEL, ACC,
    ATT per axis group), the targets, yaw_ref, braking, climb_limit, reinit. Memory of the loops: the shaped
    references, integrators, previous rates, the landing and idle timers. Outputs of the last update: att_des,
    rates_des, accel_cmd, throttle, cmd (C, R) motor commands, event_codes (EV_* codes)."""

    armed: np.ndarray
    mode: np.ndarray
    kind_h: np.ndarray
    kind_v: np.ndarray
    p_target: np.ndarray
    v_target: np.ndarray
    a_target: np.ndarray
    att_target: np.ndarray
    yaw_ref: np.ndarray
    p_ref: np.ndarray
    v_ref: np.ndarray
    a_ref: np.ndarray
    braking: np.ndarray
    climb_limit: np.ndarray
    int_vel: np.ndarray
    int_rate: np.ndarray
    prev_rates: np.ndarray
    land_timer: np.ndarray
    idle_timer: np.ndarray
    reinit: np.ndarray
    att_des: np.ndarray
    rates_des: np.ndarray
    accel_cmd: np.ndarray
    throttle: np.ndarray
    cmd: np.ndarray
    event_codes: np.ndarray


# ---- the records' compiled twins --------------------------------------------------------
# numba types a NamedTuple argument field by field on every call (4-5 us for the gains or the state record: more
# than the whole step of 7 copters); a structref is typed by one attribute (0.6 us). So the kernel takes each record
# as a structref over the same values, made once per controller: the arrays are shared, never copied.


class _RecordType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


@structref.register
class _GainsType(_RecordType):
    pass


@structref.register
class _AirframeType(_RecordType):
    pass


@structref.register
class _StateType(_RecordType):
    pass


class _GainsRef(structref.StructRefProxy):
    pass


class _AirframeRef(structref.StructRefProxy):
    pass


class _StateRef(structref.StructRefProxy):
    pass


structref.define_proxy(_GainsRef, _GainsType, list(ControllerGains._fields))
structref.define_proxy(_AirframeRef, _AirframeType, list(Airframe._fields))
structref.define_proxy(_StateRef, _StateType, list(ControllerState._fields))


@numba.njit(cache=True)
def _compiled_records(gains, airframe, state):
    """The structref twins of the three records (compiled once, cached like the kernel)."""
    return _GainsRef(*gains), _AirframeRef(*airframe), _StateRef(*state)


@dataclass(frozen=True)
class VehicleModel:
    """What the controller knows of each copter (as a real autopilot would after set-up): (C,) mass, (C, 3) inertia."""

    mass_kg: np.ndarray
    inertia_kg_m2: np.ndarray
    mixer: Mixer


class FlightController:
    """Controller state for C copters; `update()` maps their states to motor commands (C, R).

    The state is one record, `self.state` (`kernel.ControllerState`, arrays batch first); its fields read as
    attributes too (`ctl.p_target[i] = ...` writes the copter's target in place)."""

    def __init__(self, model: VehicleModel, gains: ControllerGains, initial_pos_ned, initial_yaw_rad,
                 warm_up: bool = True):
        self.model = model
        self.gains = gains
        c = len(model.mass_kg)
        self.n = c
        p_target = np.array(initial_pos_ned, dtype=float).reshape(c, 3).copy()
        self.state = ControllerState(
            armed=np.zeros(c, dtype=bool),
            mode=np.full(c, IDLE, dtype=np.int64),
            kind_h=np.full(c, POS, dtype=np.int64),
            kind_v=np.full(c, POS, dtype=np.int64),
            p_target=p_target,
            v_target=np.zeros((c, 3)),
            a_target=np.zeros((c, 3)),
            att_target=np.zeros((c, 2)),  # roll, pitch for ATT kind
            yaw_ref=np.array(initial_yaw_rad, dtype=float).reshape(c).copy(),
            p_ref=p_target.copy(),
            v_ref=np.zeros((c, 3)),
            a_ref=np.zeros((c, 3)),
            braking=np.zeros(c, dtype=bool),
            climb_limit=np.full(c, gains.max_speed_up_mps),
            int_vel=np.zeros((c, 3)),
            int_rate=np.zeros((c, 3)),
            prev_rates=np.zeros((c, 3)),
            land_timer=np.zeros(c),
            idle_timer=np.zeros(c),
            reinit=np.ones(c, dtype=bool),  # start the reference from the measured state next update
            # diagnostics of the last update (for plots and the MAVLink vehicle)
            att_des=np.zeros((c, 3)),
            rates_des=np.zeros((c, 3)),
            accel_cmd=np.zeros((c, 3)),
            throttle=np.zeros(c),
            cmd=np.zeros((c, len(model.mixer.mix))),
            event_codes=np.zeros(c, dtype=np.int64),
        )
        self.airframe = Airframe(model.mass_kg, model.inertia_kg_m2, model.mixer.mix, model.mixer.max_thrust_n,
                                 model.mixer.expo)
        self._compiled = _compiled_records(self.gains, self.airframe, self.state)
        self.events: list[tuple[int, str]] = []  # (copter index, what happened) since the last drain
        if warm_up:
            self.warm_up()

    def __getattr__(self, name):  # the state record's fields as attributes (only reached for names not set here)
        state = self.__dict__.get("state")
        if state is not None and name in ControllerState._fields:
            return getattr(state, name)
        raise AttributeError(name)

    def __setattr__(self, name, value):
        if name in ControllerState._fields:
            raise AttributeError(f"{name} is a state array: write into it (ctl.{name}[i] = ...), do not replace it")
        if name in ("gains", "airframe", "state") and "_compiled" in self.__dict__:
            raise AttributeError(f"{name} is fixed at construction (the compiled step holds its twin)")
        object.__setattr__(self, name, value)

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
        s = self.state
        update_all(
            np.ascontiguousarray(pos, dtype=float), np.ascontiguousarray(vel, dtype=float),
            np.ascontiguousarray(att, dtype=float), np.ascontiguousarray(rates, dtype=float),
            np.asarray(feet_down, dtype=np.int64), float(dt), *self._compiled,
        )
        if s.event_codes.any():
            for i in np.flatnonzero(s.event_codes):
                self.events.append((int(i), _EVENT_TEXT[int(s.event_codes[i])]))
        return s.cmd

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev
