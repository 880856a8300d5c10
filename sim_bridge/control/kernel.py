"""The controller's per-step arithmetic for all copters, compiled with numba (the world's hot path).

One function, `update_all`, mutates the controller state arrays in place; `FlightController` owns them.
The gains arrive as the `ControllerGains` record (a NamedTuple of floats), read by name.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from spoc_fleet.core.constants import GRAVITY_MPS2 as GRAVITY  # a numba global where compiled

from .modes import FlightMode

# the controller's mode codes (numba globals), from the one FlightMode enum
IDLE, TAKEOFF, HOLD, LAND, GUIDED = (FlightMode.IDLE.code, FlightMode.TAKEOFF.code, FlightMode.HOLD.code,
                                     FlightMode.LAND.code, FlightMode.GUIDED.code)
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
def update_all(pos, vel, att, rates, feet, dt, G, mass, inertia, mix, max_thrust, expo,
               armed, mode, kind_h, kind_v, p_target, v_target, a_target, att_target, yaw_ref,
               p_ref, v_ref, a_ref, braking, climb_limit, int_vel, int_rate, prev_rates,
               land_timer, idle_timer, reinit, att_des, rates_des, accel_cmd, throttle, cmd, events):
    pos_xy_p = G.pos_xy_p
    vel_xy_p = G.vel_xy_p
    vel_xy_i = G.vel_xy_i
    vel_xy_i_max = G.vel_xy_i_max_mps2
    pos_z_p = G.pos_z_p
    vel_z_p = G.vel_z_p
    vel_z_i = G.vel_z_i
    vel_z_i_max = G.vel_z_i_max_mps2
    drag_ff = G.drag_ff_per_s
    att_p = G.att_p
    yaw_p = G.yaw_p
    rate_rp_p = G.rate_rp_p
    rate_rp_i = G.rate_rp_i
    rate_rp_d = G.rate_rp_d
    rate_y_p = G.rate_y_p
    rate_y_i = G.rate_y_i
    rate_i_max = G.rate_i_max_radps2
    max_rate_rp = G.max_rate_rp_radps
    max_rate_y = G.max_rate_y_radps
    tilt_max_deg = G.tilt_max_deg
    max_acc_xy = G.max_accel_xy_mps2
    max_v_xy = G.max_speed_xy_mps
    max_v_up = G.max_speed_up_mps
    max_v_dn = G.max_speed_down_mps
    max_acc_z = G.max_accel_z_mps2
    takeoff_speed = G.takeoff_speed_mps
    takeoff_done = G.takeoff_done_m
    land_speed = G.land_speed_mps
    land_detect = G.land_detect_s
    brake_done = G.brake_done_mps
    leash_m = G.leash_m
    leash_mps = G.leash_mps
    spin_arm = G.spin_arm
    spin_min = G.spin_min
    auto_disarm = G.auto_disarm_s
    vel_shape = G.vel_shape_per_s
    accel_shaping = G.accel_shaping_s
    n_rotors = mix.shape[0]
    tilt_max = math.radians(tilt_max_deg)
    tan_tilt = math.tan(tilt_max)
    thr = np.empty(n_rotors)
    shape_alpha = 1.0 if accel_shaping <= 0 else 1.0 - math.exp(-dt / accel_shaping)
    for i in range(pos.shape[0]):
        events[i] = EV_NONE
        on_ground = feet[i] >= 3
        vh = math.hypot(vel[i, 0], vel[i, 1])
        # ---- mode bookkeeping --------------------------------------------------------
        if mode[i] == TAKEOFF and abs(pos[i, 2] - p_target[i, 2]) < takeoff_done:
            mode[i] = HOLD
            braking[i] = False
            climb_limit[i] = max_v_up
            events[i] = EV_TAKEOFF_DONE
        if braking[i] and vh < brake_done:
            p_target[i, 0] = pos[i, 0]
            p_target[i, 1] = pos[i, 1]
            braking[i] = False
        still = on_ground and abs(vel[i, 2]) < 0.2
        land_timer[i] = land_timer[i] + dt if (mode[i] == LAND and still and armed[i]) else 0.0
        idle_timer[i] = idle_timer[i] + dt if (armed[i] and on_ground and mode[i] == IDLE) else 0.0
        if armed[i] and land_timer[i] >= land_detect:
            armed[i] = False
            mode[i] = IDLE
            events[i] = EV_LANDED
        elif armed[i] and auto_disarm > 0 and idle_timer[i] >= auto_disarm:
            armed[i] = False
            mode[i] = IDLE
            events[i] = EV_AUTO_DISARM
        flying = armed[i] and mode[i] != IDLE
        airborne = flying and not on_ground
        if not armed[i]:
            for k in range(n_rotors):
                cmd[i, k] = 0.0
            throttle[i] = 0.0
            for k in range(3):
                int_vel[i, k] = 0.0
                int_rate[i, k] = 0.0
                prev_rates[i, k] = rates[i, k]
                p_ref[i, k] = pos[i, k]
                v_ref[i, k] = vel[i, k]
            reinit[i] = False
            continue
        if reinit[i]:
            for k in range(3):
                p_ref[i, k] = pos[i, k]
                v_ref[i, k] = vel[i, k]
                if not flying:
                    int_vel[i, k] = 0.0
            reinit[i] = False

        # ---- references per axis ------------------------------------------------------
        # velocity and acceleration guidance shape a feasible reference: the reference acceleration follows its
        # goal (the acceleration target, or the velocity error times vel_shape) through a first-order lag of
        # accel_shaping_s, is limited, and integrates into the reference velocity and position (kept near the copter)
        goal = np.empty(3)
        for k in range(3):
            kind = kind_h[i] if k < 2 else kind_v[i]
            if kind == VEL:
                vt = land_speed if (k == 2 and mode[i] == LAND) else v_target[i, k]
                goal[k] = vel_shape * (vt - v_ref[i, k])
            elif kind == ACC:
                goal[k] = a_target[i, k]
            else:
                goal[k] = 0.0
        # the reference may use what the acceleration limit leaves after the drag feed-forward; it approaches the
        # speed limits smoothly: along the reference velocity, at most vel_shape x the margin left
        sp = math.hypot(v_ref[i, 0], v_ref[i, 1])
        _limit(goal, max(max_acc_xy - drag_ff * sp, 0.2 * max_acc_xy), -max_acc_z, max_acc_z)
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
            kind = kind_h[i] if k < 2 else kind_v[i]
            if kind == POS or kind == ATT:
                vr = 0.0
                ar = 0.0
                if braking[i] and k < 2:
                    pr = pos[i, k]
                else:
                    pr = p_target[i, k]
                ff[k] = 0.0
            else:
                vr = _clip(shaped[k], vel[i, k] - leash_mps, vel[i, k] + leash_mps)
                ar = (vr - v_ref[i, k]) / dt
                pr = _clip(p_ref[i, k] + vr * dt, pos[i, k] - leash_m, pos[i, k] + leash_m)
                # feed-forward the goal itself: the copter's own lag then matches the lag of the reference
                # (model following), so the feedback sees no error when the copter behaves as modelled
                ff[k] = goal[k] if vr == free[k] else ar
            p_ref[i, k] = pr
            v_ref[i, k] = vr
            a_ref[i, k] = ar
            v_cmd[k] = vr + (pos_xy_p if k < 2 else pos_z_p) * (pr - pos[i, k])
        _limit(v_cmd, max_v_xy, -climb_limit[i], max_v_dn)

        # ---- velocity PI -> acceleration command ------------------------------------------
        a_cmd = np.empty(3)
        for k in range(3):
            e = v_cmd[k] - vel[i, k]
            ki = vel_xy_i if k < 2 else vel_z_i
            kp = vel_xy_p if k < 2 else vel_z_p
            imax = (vel_xy_i_max if k < 2 else vel_z_i_max) / max(ki, 1e-9)
            if airborne:
                int_vel[i, k] = _clip(int_vel[i, k] + e * dt, -imax, imax)
            a_cmd[k] = ff[k] + kp * e + ki * int_vel[i, k]
            if k < 2:
                a_cmd[k] += drag_ff * v_ref[i, k]
        _limit(a_cmd, max_acc_xy, -max_acc_z, max_acc_z)
        grounded = on_ground and v_cmd[2] > -0.05 and a_cmd[2] > -0.5
        if grounded:  # on the ground and not climbing: no horizontal effort, do not tip over on the feet
            a_cmd[0] = 0.0
            a_cmd[1] = 0.0
        for k in range(3):
            accel_cmd[i, k] = a_cmd[k]

        # ---- thrust vector with tilt limit -> attitude target ---------------------------------
        fx, fy, fz = a_cmd[0], a_cmd[1], min(a_cmd[2] - GRAVITY, -0.2 * GRAVITY)
        fh = math.hypot(fx, fy)
        fh_max = -fz * tan_tilt
        if fh > fh_max:
            fx *= fh_max / fh
            fy *= fh_max / fh
        roll, pitch, yaw = att[i, 0], att[i, 1], att[i, 2]
        cy, sy = math.cos(yaw), math.sin(yaw)
        f_fwd = cy * fx + sy * fy
        f_right = -sy * fx + cy * fy
        f_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if kind_h[i] == ATT:
            roll_d, pitch_d = att_target[i, 0], att_target[i, 1]
        else:
            roll_d = math.asin(_clip(f_right / f_norm, -1.0, 1.0))
            pitch_d = math.atan2(-f_fwd, -fz)
        roll_d = _clip(roll_d, -tilt_max, tilt_max)
        pitch_d = _clip(pitch_d, -tilt_max, tilt_max)
        yaw_d = yaw if grounded else yaw_ref[i]
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        if kind_h[i] == ATT:  # attitude target: thrust for the vertical loop only
            thrust_acc = -fz / max(cp * cr, 0.5)
        else:  # the thrust vector projected on the body's actual thrust axis
            zbx, zby, zbz = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
            thrust_acc = -(fx * zbx + fy * zby + fz * zbz)
        collective = mass[i] * max(thrust_acc, 0.2 * GRAVITY)
        att_des[i, 0], att_des[i, 1], att_des[i, 2] = roll_d, pitch_d, yaw_d

        # ---- attitude P -> body rates ---------------------------------------------------------
        dphi = att_p * (roll_d - roll)
        dtheta = att_p * (pitch_d - pitch)
        dpsi = _clip(yaw_p * _wrap(yaw_d - yaw), -max_rate_y, max_rate_y)
        rd = (_clip(dphi - sp * dpsi, -max_rate_rp, max_rate_rp),
              _clip(cr * dtheta + sr * cp * dpsi, -max_rate_rp, max_rate_rp),
              _clip(-sr * dtheta + cr * cp * dpsi, -max_rate_y, max_rate_y))

        # ---- body-rate PID -> torques ---------------------------------------------------------
        tau = np.empty(3)
        for k in range(3):
            rates_des[i, k] = rd[k]
            e = rd[k] - rates[i, k]
            ki = rate_rp_i if k < 2 else rate_y_i
            kp = rate_rp_p if k < 2 else rate_y_p
            kd = rate_rp_d if k < 2 else 0.0
            if airborne:
                lim = rate_i_max / max(ki, 1e-9)
                int_rate[i, k] = _clip(int_rate[i, k] + e * dt, -lim, lim)
            else:
                int_rate[i, k] = 0.0
            dw = (rates[i, k] - prev_rates[i, k]) / dt
            prev_rates[i, k] = rates[i, k]
            tau[k] = inertia[i, k] * (kp * e + ki * int_rate[i, k] - kd * dw)
        if not flying:
            for k in range(3):
                int_vel[i, k] = 0.0

        # ---- mix ----------------------------------------------------------------------------
        mix_thrusts(collective, tau[0], tau[1], tau[2], mix, max_thrust, thr)
        ground_idle = mode[i] == IDLE or (grounded and mode[i] != TAKEOFF)
        total = 0.0
        for r in range(n_rotors):
            if ground_idle:
                u = spin_arm
            else:
                f = _clip(thr[r] / max_thrust, 0.0, 1.0)
                u = f if expo == 0 else (-(1.0 - expo) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * f)) / (2.0 * expo)
                u = max(u, spin_min)
            cmd[i, r] = u
            total += u
        throttle[i] = total / n_rotors
