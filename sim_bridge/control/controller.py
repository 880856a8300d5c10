"""The FINken's embedded flight controller, vectorised over the copters of a world (batch first).

Cascade (ArduPilot/PX4 structure): reference (position / velocity / acceleration / attitude target, or the
take-off, hold and land modes) -> position P -> velocity PI + acceleration feed-forward -> acceleration limit ->
thrust vector with tilt limit -> attitude P -> body-rate PID -> motor mix. Every number is a field of
`ControllerGains` with where it comes from; tuned on the JSBSim FINken (docs/simulation-jsbsim.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mixer import Mixer

MODES = ("idle", "takeoff", "hold", "land", "guided")
IDLE, TAKEOFF, HOLD, LAND, GUIDED = range(5)
POS, VEL, ACC, ATT = range(4)  # kinds of reference, per axis group (horizontal, vertical)
GRAVITY = 9.80665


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
    rate_y_i: float = 2.0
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


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _limit_norm2(v, vmax):
    """Limit the norm of the first two columns of (C, k) to vmax (scalar or (C,))."""
    n = np.hypot(v[:, 0], v[:, 1])
    s = np.minimum(1.0, vmax / np.maximum(n, 1e-12))
    v[:, 0] *= s
    v[:, 1] *= s
    return v


class FlightController:
    """Controller state for C copters; `update()` maps their states to motor commands (C, R)."""

    def __init__(self, model: VehicleModel, gains: ControllerGains, initial_pos_ned, initial_yaw_rad):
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

    # ---- commands (one copter each) ----------------------------------------------------
    def set_kind(self, i: int, kind_h: int, kind_v: int) -> None:
        if self.kind_h[i] != kind_h or self.kind_v[i] != kind_v:
            self.reinit[i] = True
        self.kind_h[i], self.kind_v[i] = kind_h, kind_v

    # ---- the loop ----------------------------------------------------------------------
    def update(self, pos, vel, att, rates, feet_down, dt: float):
        """pos, vel (C, 3) NED; att (C, 3) roll/pitch/yaw; rates (C, 3) FRD; feet_down (C,) ints -> commands (C, R)."""
        g = self.gains
        c = self.n
        on_ground = feet_down >= 3
        flying_modes = self.armed & (self.mode != IDLE)

        # take-off completion, hold braking, landing and auto-disarm bookkeeping
        alt_err = np.abs(pos[:, 2] - self.p_target[:, 2])
        done = (self.mode == TAKEOFF) & (alt_err < g.takeoff_done_m)
        for i in np.flatnonzero(done):
            self.mode[i] = HOLD
            self.braking[i] = False
            self.climb_limit[i] = g.max_speed_up_mps
            self.events.append((int(i), "takeoff complete"))
        brake_over = self.braking & (np.hypot(vel[:, 0], vel[:, 1]) < g.brake_done_mps)
        if brake_over.any():
            self.p_target[brake_over, :2] = pos[brake_over, :2]
            self.braking[brake_over] = False
        still = on_ground & (np.abs(vel[:, 2]) < 0.2)
        self.land_timer = np.where((self.mode == LAND) & still & self.armed, self.land_timer + dt, 0.0)
        idle_ground = self.armed & on_ground & ((self.mode == IDLE) | (self.mode == LAND))
        self.idle_timer = np.where(self.armed & on_ground & (self.mode == IDLE), self.idle_timer + dt, 0.0)
        landed = self.land_timer >= g.land_detect_s
        timed_out = (g.auto_disarm_s > 0) & (self.idle_timer >= g.auto_disarm_s)
        for i in np.flatnonzero(landed | timed_out):
            self.armed[i] = False
            self.mode[i] = IDLE
            self.events.append((int(i), "landed, disarmed" if landed[i] else "auto-disarm: idle on the ground"))
        del idle_ground

        # references
        reinit = self.reinit
        if reinit.any():
            self.p_ref[reinit] = pos[reinit]
            self.v_ref[reinit] = vel[reinit]
            self.int_vel[reinit & ~flying_modes] = 0.0
            self.reinit[:] = False
        kh, kv = self.kind_h, self.kind_v
        braking = self.braking[:, None]
        # POS: reference is the target (hold: the copter itself while braking)
        p_pos = np.where(braking & (np.arange(3) < 2), pos, self.p_target)
        # VEL: reference velocity is the target, the reference position integrates it
        v_vel = self.v_target
        # ACC: integrate the acceleration target into velocity and position references
        a_acc = self.a_target.copy()
        _limit_norm2(a_acc, g.max_accel_xy_mps2)
        a_acc[:, 2] = np.clip(a_acc[:, 2], -g.max_accel_z_mps2, g.max_accel_z_mps2)
        v_acc = self.v_ref + a_acc * dt
        _limit_norm2(v_acc, g.max_speed_xy_mps)
        v_acc[:, 2] = np.clip(v_acc[:, 2], -g.max_speed_up_mps, g.max_speed_down_mps)
        v_acc = np.clip(v_acc, vel - g.leash_mps, vel + g.leash_mps)
        a_acc = (v_acc - self.v_ref) / dt
        if np.any(self.mode == LAND):
            land = self.mode == LAND
            v_vel = v_vel.copy()
            v_vel[land, 2] = g.land_speed_mps
        kind = np.stack([kh, kh, kv], axis=1)  # (C, 3) per axis
        v_ref = np.where(kind == VEL, v_vel, np.where(kind == ACC, v_acc, 0.0))
        a_ref = np.where(kind == ACC, a_acc, 0.0)
        p_int = np.clip(self.p_ref + v_ref * dt, pos - g.leash_m, pos + g.leash_m)
        p_ref = np.where(kind == POS, p_pos, p_int)
        self.p_ref, self.v_ref, self.a_ref = p_ref, v_ref, a_ref

        # position -> velocity command
        e_p = p_ref - pos
        v_cmd = v_ref + np.stack([g.pos_xy_p * e_p[:, 0], g.pos_xy_p * e_p[:, 1], g.pos_z_p * e_p[:, 2]], axis=1)
        v_cmd = _limit_norm2(v_cmd, g.max_speed_xy_mps)
        v_cmd[:, 2] = np.clip(v_cmd[:, 2], -self.climb_limit, g.max_speed_down_mps)
        # velocity -> acceleration command
        e_v = v_cmd - vel
        airborne = flying_modes & ~on_ground
        self.int_vel += np.where(airborne[:, None], e_v * dt, 0.0)
        ki = np.array([g.vel_xy_i, g.vel_xy_i, g.vel_z_i])
        imax = np.array([g.vel_xy_i_max_mps2, g.vel_xy_i_max_mps2, g.vel_z_i_max_mps2]) / np.maximum(ki, 1e-9)
        self.int_vel = np.clip(self.int_vel, -imax, imax)
        kp = np.array([g.vel_xy_p, g.vel_xy_p, g.vel_z_p])
        a_cmd = a_ref + kp * e_v + ki * self.int_vel
        a_cmd[:, :2] += g.drag_ff_per_s * v_ref[:, :2]
        a_cmd = _limit_norm2(a_cmd, g.max_accel_xy_mps2)
        a_cmd[:, 2] = np.clip(a_cmd[:, 2], -g.max_accel_z_mps2, g.max_accel_z_mps2)
        # on the ground and not climbing: no horizontal effort (do not tip over on the feet)
        grounded = on_ground & (v_cmd[:, 2] > -0.05) & (a_cmd[:, 2] > -0.5)
        a_cmd[grounded, :2] = 0.0
        self.accel_cmd = a_cmd

        # acceleration -> thrust vector (tilt limit) -> attitude target
        f = a_cmd.copy()
        f[:, 2] -= GRAVITY
        f[:, 2] = np.minimum(f[:, 2], -0.2 * GRAVITY)
        tmax = np.tan(np.radians(g.tilt_max_deg))
        _limit_norm2(f, -f[:, 2] * tmax)
        roll, pitch, yaw = att[:, 0], att[:, 1], att[:, 2]
        cy, sy = np.cos(yaw), np.sin(yaw)
        f_fwd = cy * f[:, 0] + sy * f[:, 1]
        f_right = -sy * f[:, 0] + cy * f[:, 1]
        f_norm = np.sqrt((f * f).sum(axis=1))
        roll_d = np.arcsin(np.clip(f_right / f_norm, -1.0, 1.0))
        pitch_d = np.arctan2(-f_fwd, -f[:, 2])
        att_mode = kh == ATT
        if att_mode.any():
            roll_d = np.where(att_mode, self.att_target[:, 0], roll_d)
            pitch_d = np.where(att_mode, self.att_target[:, 1], pitch_d)
        tilt_lim = np.radians(g.tilt_max_deg)
        roll_d = np.clip(roll_d, -tilt_lim, tilt_lim)
        pitch_d = np.clip(pitch_d, -tilt_lim, tilt_lim)
        yaw_d = np.where(grounded, yaw, self.yaw_ref)
        # collective: the thrust vector projected on the body's actual thrust axis
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        zb = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
        if att_mode.any():  # attitude targets: thrust for the vertical loop only
            f_proj = f[:, 2] / np.maximum(cp * cr, 0.5)
            thrust_acc = np.where(att_mode, -f_proj, -(f * zb).sum(axis=1))
        else:
            thrust_acc = -(f * zb).sum(axis=1)
        collective = self.model.mass_kg * np.maximum(thrust_acc, 0.2 * GRAVITY)
        self.att_des = np.stack([roll_d, pitch_d, yaw_d], axis=1)

        # attitude -> body rates
        e_roll, e_pitch, e_yaw = roll_d - roll, pitch_d - pitch, _wrap(yaw_d - yaw)
        dphi = g.att_p * e_roll
        dtheta = g.att_p * e_pitch
        dpsi = np.clip(g.yaw_p * e_yaw, -g.max_rate_y_radps, g.max_rate_y_radps)
        rates_d = np.stack([dphi - sp * dpsi, cr * dtheta + sr * cp * dpsi, -sr * dtheta + cr * cp * dpsi], axis=1)
        rates_d[:, :2] = np.clip(rates_d[:, :2], -g.max_rate_rp_radps, g.max_rate_rp_radps)
        rates_d[:, 2] = np.clip(rates_d[:, 2], -g.max_rate_y_radps, g.max_rate_y_radps)
        self.rates_des = rates_d

        # body rates -> angular acceleration -> torques
        e_w = rates_d - rates
        self.int_rate += np.where(airborne[:, None], e_w * dt, 0.0)
        rki = np.array([g.rate_rp_i, g.rate_rp_i, g.rate_y_i])
        rimax = g.rate_i_max_radps2 / np.maximum(rki, 1e-9)
        self.int_rate = np.clip(self.int_rate, -rimax, rimax)
        d_w = (rates - self.prev_rates) / dt
        self.prev_rates = rates.copy()
        rkp = np.array([g.rate_rp_p, g.rate_rp_p, g.rate_y_p])
        rkd = np.array([g.rate_rp_d, g.rate_rp_d, 0.0])
        alpha = rkp * e_w + rki * self.int_rate - rkd * d_w
        torques = self.model.inertia_kg_m2 * alpha

        # mix
        thrusts = self.model.mixer.thrusts(collective, torques)
        cmd = self.model.mixer.commands(thrusts)
        cmd = np.maximum(cmd, g.spin_min)
        ground_idle = self.armed & ((self.mode == IDLE) | (grounded & (self.mode != TAKEOFF)))
        cmd = np.where(ground_idle[:, None], g.spin_arm, cmd)
        cmd = np.where(self.armed[:, None], cmd, 0.0)
        # no integrator memory while sitting on the ground
        rest = ~airborne
        if rest.any():
            self.int_rate[rest] = 0.0
            self.int_vel[rest & ~flying_modes] = 0.0
        self.throttle = cmd.mean(axis=1)
        return cmd

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev
