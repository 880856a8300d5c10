"""The FINken's embedded flight controller, vectorised over the copters of a world (batch first).

Cascade (ArduPilot/PX4 structure): reference (position / velocity / acceleration / attitude target, or the
take-off, hold and land modes) -> position P -> velocity PI + acceleration feed-forward -> acceleration limit ->
thrust vector with tilt limit -> attitude P -> body-rate PID -> motor mix. Every number is a field of
`ControllerGains` with where it comes from; tuned on the JSBSim FINken (docs/simulation-jsbsim.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernel import (ACC, ATT, EV_AUTO_DISARM, EV_LANDED, EV_TAKEOFF_DONE, GRAVITY, GUIDED, HOLD, IDLE, LAND, POS,
                     TAKEOFF, VEL, pack_gains, update_all)
from .mixer import Mixer

MODES = ("idle", "takeoff", "hold", "land", "guided")  # indexed by the kernel's mode codes
_EVENT_TEXT = {EV_TAKEOFF_DONE: "takeoff complete", EV_LANDED: "landed, disarmed",
               EV_AUTO_DISARM: "auto-disarm: idle on the ground"}
__all__ = ["ACC", "ATT", "GUIDED", "HOLD", "IDLE", "LAND", "MODES", "POS", "TAKEOFF", "VEL", "GRAVITY",
           "ControllerGains", "FlightController", "VehicleModel"]


@dataclass(frozen=True)
class ControllerGains:
    """Gains and limits. ArduPilot parameter names where the idea is the same; values tuned here unless noted."""

    pos_xy_p: float = 1.0  # PSC_POSXY_P = 1.0 (ArduPilot default)
    vel_xy_p: float = 2.5  # PSC_VELXY_P = 2.0 in ArduPilot; 2.5 here for a snappier acceleration tracking
    vel_xy_i: float = 1.0  # PSC_VELXY_I = 1.0 (ArduPilot default)
    vel_xy_i_max_mps2: float = 2.0  # integrator clamp, as an acceleration
    pos_z_p: float = 1.0  # PSC_POSZ_P = 1.0 (ArduPilot default)
    vel_z_p: float = 4.0  # PSC_VELZ_P = 5.0 in ArduPilot (which adds an accel loop); 4.0 here without one
    vel_z_i: float = 2.0
    vel_z_i_max_mps2: float = 3.0
    drag_ff_per_s: float = 0.25  # feed-forward of the model's rotor drag (finken.toml: c g = 0.25 1/s)
    att_p: float = 7.0  # ATC_ANG_RLL_P / _PIT_P = 4.5 in ArduPilot; 7 here (small, stiff quad)
    yaw_p: float = 4.5  # ATC_ANG_YAW_P = 4.5 (ArduPilot default)
    rate_rp_p: float = 30.0  # body-rate loop, angular acceleration per rate error [1/s]
    rate_rp_i: float = 15.0
    rate_rp_d: float = 0.6
    rate_y_p: float = 10.0
    rate_y_i: float = 0.5  # small: the yaw rate integrator otherwise winds up while the rotors saturate
    rate_i_max_radps2: float = 20.0
    max_rate_rp_radps: float = 3.5  # ~200 deg/s
    max_rate_y_radps: float = 1.57  # 90 deg/s (ArduPilot ATC_RATE_Y_MAX-like)
    tilt_max_deg: float = 30.0  # ANGLE_MAX = 3000 cdeg (ArduPilot default)
    max_accel_xy_mps2: float = 3.0  # mission simulator.max_accel_mps2
    max_speed_xy_mps: float = 5.0  # mission simulator.max_speed_mps
    max_speed_up_mps: float = 2.5  # PILOT_SPEED_UP / WPNAV_SPEED_UP = 250 cm/s
    max_speed_down_mps: float = 1.5  # WPNAV_SPEED_DN = 150 cm/s
    max_accel_z_mps2: float = 4.0  # vertical acceleration limit, both ways
    takeoff_speed_mps: float = 1.0  # climb rate of take-off (chosen: gentle, below WPNAV_SPEED_UP)
    takeoff_done_m: float = 0.1  # take-off complete within this of the altitude -> hold
    land_speed_mps: float = 0.5  # LAND_SPEED = 50 cm/s (ArduPilot default)
    land_detect_s: float = 1.0  # feet down and still this long in land -> disarm (ArduPilot: ~1 s)
    brake_done_mps: float = 0.2  # hold: brake until slower than this, then hold the position
    leash_m: float = 1.0  # velocity/acceleration guidance: reference kept within this of the copter
    leash_mps: float = 1.5  # acceleration guidance: reference velocity kept within this of the copter's
    spin_arm: float = 0.10  # MOT_SPIN_ARM = 0.10 (ArduPilot default)
    spin_min: float = 0.15  # MOT_SPIN_MIN = 0.15 (ArduPilot default)
    auto_disarm_s: float = 10.0  # DISARM_DELAY = 10 s: armed on the ground, not taking off -> disarm (0: never)
    vel_shape_per_s: float = 2.0  # velocity guidance: reference acceleration = this x velocity error (limited)
    accel_shaping_s: float = 0.15  # lag of the reference (model following): the FINken's own acceleration lag, tuned
    arm_max_tilt_deg: float = 25.0  # pre-arm "leaning" check (ArduPilot: ANGLE_MAX-based)
    arm_max_speed_mps: float = 0.5  # pre-arm: must not be moving

    @classmethod
    def for_mission(cls, mission, **changes) -> "ControllerGains":
        """Defaults with the mission's acceleration and speed limits."""
        sim = mission.simulator
        kw = {"max_accel_xy_mps2": sim.max_accel_mps2, "max_speed_xy_mps": sim.max_speed_mps}
        kw.update(changes)
        return cls(**kw)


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
        self._packed = pack_gains(gains)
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
            np.asarray(feet_down, dtype=np.int64), float(dt), self._packed, m.mass_kg, m.inertia_kg_m2,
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
