"""Compiled inner loop of the batch simulator: the physics substeps between two control ticks.

Plain first-order dynamics per copter, so it lives here and not in spoc_fleet: the behaviour and
sensing (the rule-of-one functions) stay outside and are called once per control tick.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def physics_substeps(pos, vel, acc, gust, applied, gust_noise, step0, dt, alpha, drag, gust_decay, gust_kick,
                     max_speed, coll2, collided, first_collision, vel_tau=0.0, max_accel=0.0):
    """Advance every run by len(applied) physics steps, in place.

    pos (B, C, 3); vel, acc, gust (B, C, 2); applied (n, B, C, 2) the delayed acceleration command of each
    substep; gust_noise (B, N, C, 2) standard normal draws indexed by the global step; collided (B,) and
    first_collision (B,) are updated when two centres come closer than sqrt(coll2).
    vel_tau > 0 (the model switch control = "velocity"): `applied` is a velocity setpoint, and the commanded
    acceleration is (setpoint - velocity) / vel_tau limited to max_accel.
    """
    n = applied.shape[0]
    nb, nc = pos.shape[0], pos.shape[1]
    target = np.empty(2)
    for k in range(n):
        step = step0 + k
        for b in range(nb):
            for c in range(nc):
                for a in range(2):
                    target[a] = applied[k, b, c, a]
                if vel_tau > 0.0:  # velocity control: a first-order velocity loop, acceleration-limited
                    for a in range(2):
                        target[a] = (target[a] - vel[b, c, a]) / vel_tau
                    norm2 = target[0] * target[0] + target[1] * target[1]
                    if norm2 > max_accel * max_accel:
                        scale = max_accel / math.sqrt(norm2)
                        target[0] *= scale
                        target[1] *= scale
                for a in range(2):
                    acc[b, c, a] += (target[a] - acc[b, c, a]) * alpha
                    gust[b, c, a] += -gust[b, c, a] * gust_decay + gust_kick * gust_noise[b, step, c, a]
                    vel[b, c, a] += (acc[b, c, a] - drag * vel[b, c, a] + gust[b, c, a]) * dt
                speed2 = vel[b, c, 0] * vel[b, c, 0] + vel[b, c, 1] * vel[b, c, 1]
                if speed2 > max_speed * max_speed:
                    scale = max_speed / math.sqrt(speed2)
                    vel[b, c, 0] *= scale
                    vel[b, c, 1] *= scale
                pos[b, c, 0] += vel[b, c, 0] * dt
                pos[b, c, 1] += vel[b, c, 1] * dt
            if not collided[b]:
                for i in range(nc):
                    for j in range(i + 1, nc):
                        dx = pos[b, i, 0] - pos[b, j, 0]
                        dy = pos[b, i, 1] - pos[b, j, 1]
                        if dx * dx + dy * dy < coll2:
                            collided[b] = True
                            first_collision[b] = (step + 1) * dt
    return None
