"""The controller's per-step arithmetic for all copters, compiled with numba (the world's hot path).

`update_all` takes the measured state and three records (`controller.py`), read by field name: the gains
(`ControllerGains`), the airframe (`Airframe`) and the controller's state (`ControllerState`, arrays it mutates in
place; `FlightController` owns it), each passed as its compiled twin (a numba structref over the same values). Per copter it runs the cascade's stages, each a small compiled
function: mode logic -> reference shaping and position P -> velocity PI -> thrust vector and attitude target ->
attitude P and body-rate PID -> mix.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from spoc_fleet.core.constants import GRAVITY_MPS2 as GRAVITY  # a numba global where compiled

from .modes import FlightMode, controller_code

# the controller's mode codes (numba globals), from the one FlightMode enum
IDLE, TAKEOFF, HOLD, LAND, GUIDED = (controller_code(m) for m in (FlightMode.IDLE, FlightMode.TAKEOFF, FlightMode.HOLD,
                                                                  FlightMode.LAND, FlightMode.GUIDED))
POS, VEL, ACC, ATT = 0, 1, 2, 3
EV_NONE, EV_TAKEOFF_DONE, EV_LANDED, EV_AUTO_DISARM = 0, 1, 2, 3


@numba.njit(cache=True, inline="always")
def _clip(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True, inline="always")
def _limit(v, h_max, z_lo, z_hi):
    """In place: the horizontal part of the 3-vector v to norm h_max, its vertical part to [z_lo, z_hi]."""
    n = math.hypot(v[0], v[1])
    if n > h_max:
        v[0] *= h_max / n
        v[1] *= h_max / n
    v[2] = _clip(v[2], z_lo, z_hi)


@numba.njit(cache=True, inline="always")
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def mix_thrusts(collective, tau_x, tau_y, tau_z, mix, max_thrust, out):
    """Rotor thrusts (into `out`, each in [0, max_thrust]) for a collective thrust and body torques.

    Exact when the inverse allocation fits every rotor; otherwise PX4-style priorities: roll/pitch first (scaled down together if they alone exceed the motors' span), then
    the collective (shifted so that every rotor fits), and yaw gets what is left — it never raises the
    collective. `mix` (R, 4) is the inverse allocation of `Mixer`; its collective column is 1/R for a
    symmetric layout.
    """
    n_rotors = mix.shape[0]
    feasible = True  # the exact inverse allocation, when every rotor can give it
    for r in range(n_rotors):
        out[r] = mix[r, 0] * collective + mix[r, 1] * tau_x + mix[r, 2] * tau_y + mix[r, 3] * tau_z
        feasible = feasible and 0.0 <= out[r] <= max_thrust
    if feasible:
        return
    rmax, rmin = -1e30, 1e30
    for r in range(n_rotors):
        d = mix[r, 1] * tau_x + mix[r, 2] * tau_y
        out[r] = d
        rmax = max(rmax, d)
        rmin = min(rmin, d)
    if rmax - rmin > max_thrust:
        sc = max_thrust / (rmax - rmin)
        for r in range(n_rotors):
            out[r] *= sc
        rmax *= sc
        rmin *= sc
    per = _clip(collective / n_rotors, -rmin, max_thrust - rmax)
    y_scale = 1.0
    for r in range(n_rotors):
        y = mix[r, 3] * tau_z
        if y > 1e-12:
            y_scale = min(y_scale, (max_thrust - per - out[r]) / y)
        elif y < -1e-12:
            y_scale = min(y_scale, (per + out[r]) / -y)
    y_scale = max(y_scale, 0.0)
    for r in range(n_rotors):
        out[r] = _clip(per + out[r] + y_scale * mix[r, 3] * tau_z, 0.0, max_thrust)


@numba.njit(cache=True)
def update_all(pos, vel, att, rates, feet, dt, g, air, s):
    """One controller step of every copter: measured pos, vel (C, 3) NED, att (C, 3) roll/pitch/yaw, rates (C, 3)
    FRD, feet (C,) feet on the ground, dt; the gains `g`, airframe `air` and state `s` records. Motor commands
    land in `s.cmd`, event codes in `s.event_codes`."""
    thr = np.empty(air.mix.shape[0])
    shape_alpha = 1.0 if g.accel_shaping_s <= 0 else 1.0 - math.exp(-dt / g.accel_shaping_s)
    for i in range(pos.shape[0]):
        on_ground = feet[i] >= 3
        if not _mode_logic(i, pos, vel, rates, on_ground, dt, g, s):
            continue
        flying = s.mode[i] != IDLE  # armed here
        airborne = flying and not on_ground
        v_cmd, ff = _position_loop(i, pos, vel, dt, shape_alpha, g, s)
        a_cmd, grounded = _velocity_loop(i, vel, v_cmd, ff, on_ground, airborne, dt, g, s)
        collective, roll_d, pitch_d, yaw_d = _thrust_attitude(i, att, a_cmd, grounded, g, air, s)
        tau = _rate_loop(i, att, rates, roll_d, pitch_d, yaw_d, airborne, dt, g, air, s)
        if not flying:
            for k in range(3):
                s.int_vel[i, k] = 0.0
        _mix(i, collective, tau, grounded, g, air, s, thr)


@numba.njit(cache=True)
def _mode_logic(i, pos, vel, rates, on_ground, dt, g, s):
    """Mode bookkeeping of copter i: take-off done, braking done, landed and idle timers, auto-disarm; a disarmed
    copter gets zero commands and its loops reset. False when it is disarmed (nothing more to compute)."""
    s.event_codes[i] = EV_NONE
    vh = math.hypot(vel[i, 0], vel[i, 1])
    mode, armed = s.mode, s.armed
    if mode[i] == TAKEOFF and abs(pos[i, 2] - s.p_target[i, 2]) < g.takeoff_done_m:
        mode[i] = HOLD
        s.braking[i] = False
        s.climb_limit[i] = g.max_speed_up_mps
        s.event_codes[i] = EV_TAKEOFF_DONE
    if s.braking[i] and vh < g.brake_done_mps:
        s.p_target[i, 0] = pos[i, 0]
        s.p_target[i, 1] = pos[i, 1]
        s.braking[i] = False
    still = on_ground and abs(vel[i, 2]) < 0.2
    s.land_timer[i] = s.land_timer[i] + dt if (mode[i] == LAND and still and armed[i]) else 0.0
    s.idle_timer[i] = s.idle_timer[i] + dt if (armed[i] and on_ground and mode[i] == IDLE) else 0.0
    if armed[i] and s.land_timer[i] >= g.land_detect_s:
        armed[i] = False
        mode[i] = IDLE
        s.event_codes[i] = EV_LANDED
    elif armed[i] and g.auto_disarm_s > 0 and s.idle_timer[i] >= g.auto_disarm_s:
        armed[i] = False
        mode[i] = IDLE
        s.event_codes[i] = EV_AUTO_DISARM
    flying = armed[i] and mode[i] != IDLE
    if not armed[i]:
        for k in range(s.cmd.shape[1]):
            s.cmd[i, k] = 0.0
        s.throttle[i] = 0.0
        for k in range(3):
            s.int_vel[i, k] = 0.0
            s.int_rate[i, k] = 0.0
            s.prev_rates[i, k] = rates[i, k]
            s.p_ref[i, k] = pos[i, k]
            s.v_ref[i, k] = vel[i, k]
        s.reinit[i] = False
        return False
    if s.reinit[i]:
        for k in range(3):
            s.p_ref[i, k] = pos[i, k]
            s.v_ref[i, k] = vel[i, k]
            if not flying:
                s.int_vel[i, k] = 0.0
        s.reinit[i] = False
    return True


@numba.njit(cache=True)
def _position_loop(i, pos, vel, dt, shape_alpha, g, s):
    """References per axis, then position P: the velocity command v_cmd (3,) and acceleration feed-forward ff (3,).

    Velocity and acceleration guidance shape a feasible reference: the reference acceleration follows its goal (the
    acceleration target, or the velocity error times vel_shape) through a first-order lag of accel_shaping_s, is
    limited, and integrates into the reference velocity and position (kept near the copter)."""
    vel_shape, max_v_xy, max_acc_xy, max_acc_z = (g.vel_shape_per_s, g.max_speed_xy_mps, g.max_accel_xy_mps2,
                                                  g.max_accel_z_mps2)
    max_v_up, max_v_dn = g.max_speed_up_mps, g.max_speed_down_mps
    v_ref, a_ref, p_ref = s.v_ref, s.a_ref, s.p_ref
    goal = np.empty(3)
    for k in range(3):
        kind = s.kind_h[i] if k < 2 else s.kind_v[i]
        if kind == VEL:
            vt = g.land_speed_mps if (k == 2 and s.mode[i] == LAND) else s.v_target[i, k]
            goal[k] = vel_shape * (vt - v_ref[i, k])
        elif kind == ACC:
            goal[k] = s.a_target[i, k]
        else:
            goal[k] = 0.0
    # the reference may use what the acceleration limit leaves after the drag feed-forward; it approaches the
    # speed limits smoothly: along the reference velocity, at most vel_shape x the margin left
    sp = math.hypot(v_ref[i, 0], v_ref[i, 1])
    _limit(goal, max(max_acc_xy - g.drag_ff_per_s * sp, 0.2 * max_acc_xy), -max_acc_z, max_acc_z)
    if sp > 1e-6:
        ux, uy = v_ref[i, 0] / sp, v_ref[i, 1] / sp
        along = goal[0] * ux + goal[1] * uy
        allowed = vel_shape * max(max_v_xy - sp, 0.0)
        if along > allowed:
            goal[0] -= (along - allowed) * ux
            goal[1] -= (along - allowed) * uy
    goal[2] = _clip(goal[2], -vel_shape * max(max_v_up + v_ref[i, 2], 0.0),
                    vel_shape * max(max_v_dn - v_ref[i, 2], 0.0))
    shaped = np.empty(3)
    free = np.empty(3)
    for k in range(3):
        shaped[k] = v_ref[i, k] + (a_ref[i, k] + (goal[k] - a_ref[i, k]) * shape_alpha) * dt
        free[k] = shaped[k]
    _limit(shaped, max_v_xy, -max_v_up, max_v_dn)
    v_cmd = np.empty(3)
    ff = np.empty(3)
    for k in range(3):
        kind = s.kind_h[i] if k < 2 else s.kind_v[i]
        if kind == POS or kind == ATT:
            vr = 0.0
            ar = 0.0
            if s.braking[i] and k < 2:
                pr = pos[i, k]
            else:
                pr = s.p_target[i, k]
            ff[k] = 0.0
        else:
            vr = _clip(shaped[k], vel[i, k] - g.leash_mps, vel[i, k] + g.leash_mps)
            ar = (vr - v_ref[i, k]) / dt
            pr = _clip(p_ref[i, k] + vr * dt, pos[i, k] - g.leash_m, pos[i, k] + g.leash_m)
            # feed-forward the goal itself: the copter's own lag then matches the lag of the reference
            # (model following), so the feedback sees no error when the copter behaves as modelled
            ff[k] = goal[k] if vr == free[k] else ar
        p_ref[i, k] = pr
        v_ref[i, k] = vr
        a_ref[i, k] = ar
        v_cmd[k] = vr + (g.pos_xy_p if k < 2 else g.pos_z_p) * (pr - pos[i, k])
    _limit(v_cmd, max_v_xy, -s.climb_limit[i], max_v_dn)
    return v_cmd, ff


@numba.njit(cache=True)
def _velocity_loop(i, vel, v_cmd, ff, on_ground, airborne, dt, g, s):
    """Velocity PI + feed-forward + drag feed-forward -> the limited acceleration command (3,), and whether the
    copter is grounded (on the ground and not climbing: no horizontal effort, so it does not tip over on its feet)."""
    a_cmd = np.empty(3)
    for k in range(3):
        e = v_cmd[k] - vel[i, k]
        ki = g.vel_xy_i if k < 2 else g.vel_z_i
        kp = g.vel_xy_p if k < 2 else g.vel_z_p
        imax = (g.vel_xy_i_max_mps2 if k < 2 else g.vel_z_i_max_mps2) / max(ki, 1e-9)
        if airborne:
            s.int_vel[i, k] = _clip(s.int_vel[i, k] + e * dt, -imax, imax)
        a_cmd[k] = ff[k] + kp * e + ki * s.int_vel[i, k]
        if k < 2:
            a_cmd[k] += g.drag_ff_per_s * s.v_ref[i, k]
    _limit(a_cmd, g.max_accel_xy_mps2, -g.max_accel_z_mps2, g.max_accel_z_mps2)
    grounded = on_ground and v_cmd[2] > -0.05 and a_cmd[2] > -0.5
    if grounded:
        a_cmd[0] = 0.0
        a_cmd[1] = 0.0
    for k in range(3):
        s.accel_cmd[i, k] = a_cmd[k]
    return a_cmd, grounded


@numba.njit(cache=True)
def _thrust_attitude(i, att, a_cmd, grounded, g, air, s):
    """Thrust vector with the tilt limit -> (collective thrust N, roll, pitch, yaw targets); an ATT target gives
    roll/pitch itself and thrust for the vertical loop only."""
    tilt_max = math.radians(g.tilt_max_deg)
    fx, fy, fz = a_cmd[0], a_cmd[1], min(a_cmd[2] - GRAVITY, -0.2 * GRAVITY)
    fh = math.hypot(fx, fy)
    fh_max = -fz * math.tan(tilt_max)
    if fh > fh_max:
        fx *= fh_max / fh
        fy *= fh_max / fh
    roll, pitch, yaw = att[i, 0], att[i, 1], att[i, 2]
    cy, sy = math.cos(yaw), math.sin(yaw)
    f_fwd = cy * fx + sy * fy
    f_right = -sy * fx + cy * fy
    f_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if s.kind_h[i] == ATT:
        roll_d, pitch_d = s.att_target[i, 0], s.att_target[i, 1]
    else:
        roll_d = math.asin(_clip(f_right / f_norm, -1.0, 1.0))
        pitch_d = math.atan2(-f_fwd, -fz)
    roll_d = _clip(roll_d, -tilt_max, tilt_max)
    pitch_d = _clip(pitch_d, -tilt_max, tilt_max)
    yaw_d = yaw if grounded else s.yaw_ref[i]
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    if s.kind_h[i] == ATT:
        thrust_acc = -fz / max(cp * cr, 0.5)
    else:  # the thrust vector projected on the body's actual thrust axis
        zbx, zby, zbz = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
        thrust_acc = -(fx * zbx + fy * zby + fz * zbz)
    collective = air.mass_kg[i] * max(thrust_acc, 0.2 * GRAVITY)
    s.att_des[i, 0], s.att_des[i, 1], s.att_des[i, 2] = roll_d, pitch_d, yaw_d
    return collective, roll_d, pitch_d, yaw_d


@numba.njit(cache=True)
def _rate_loop(i, att, rates, roll_d, pitch_d, yaw_d, airborne, dt, g, air, s):
    """Attitude P -> body-rate targets -> body-rate PID -> body torques tau (3,)."""
    roll, pitch, yaw = att[i, 0], att[i, 1], att[i, 2]
    max_rate_rp, max_rate_y = g.max_rate_rp_radps, g.max_rate_y_radps
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    dphi = g.att_p * (roll_d - roll)
    dtheta = g.att_p * (pitch_d - pitch)
    dpsi = _clip(g.yaw_p * _wrap(yaw_d - yaw), -max_rate_y, max_rate_y)
    rd = (_clip(dphi - sp * dpsi, -max_rate_rp, max_rate_rp),
          _clip(cr * dtheta + sr * cp * dpsi, -max_rate_rp, max_rate_rp),
          _clip(-sr * dtheta + cr * cp * dpsi, -max_rate_y, max_rate_y))
    tau = np.empty(3)
    for k in range(3):
        s.rates_des[i, k] = rd[k]
        e = rd[k] - rates[i, k]
        ki = g.rate_rp_i if k < 2 else g.rate_y_i
        kp = g.rate_rp_p if k < 2 else g.rate_y_p
        kd = g.rate_rp_d if k < 2 else 0.0
        if airborne:
            lim = g.rate_i_max_radps2 / max(ki, 1e-9)
            s.int_rate[i, k] = _clip(s.int_rate[i, k] + e * dt, -lim, lim)
        else:
            s.int_rate[i, k] = 0.0
        dw = (rates[i, k] - s.prev_rates[i, k]) / dt
        s.prev_rates[i, k] = rates[i, k]
        tau[k] = air.inertia_kg_m2[i, k] * (kp * e + ki * s.int_rate[i, k] - kd * dw)
    return tau


@numba.njit(cache=True)
def _mix(i, collective, tau, grounded, g, air, s, thr):
    """Rotor thrusts -> motor commands of copter i (the thrust curve inverted; spin_arm idle on the ground)."""
    max_thrust, expo = air.max_thrust_n, air.expo
    mix_thrusts(collective, tau[0], tau[1], tau[2], air.mix, max_thrust, thr)
    ground_idle = s.mode[i] == IDLE or (grounded and s.mode[i] != TAKEOFF)
    total = 0.0
    n_rotors = thr.shape[0]
    for r in range(n_rotors):
        if ground_idle:
            u = g.spin_arm
        else:
            f = _clip(thr[r] / max_thrust, 0.0, 1.0)
            u = f if expo == 0 else (-(1.0 - expo) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * f)) / (2.0 * expo)
            u = max(u, g.spin_min)
        s.cmd[i, r] = u
        total += u
    s.throttle[i] = total / n_rotors
