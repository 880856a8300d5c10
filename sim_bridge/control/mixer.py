"""Motor mix for a multirotor with rotors thrusting along body -z: (thrust, torques) -> per-rotor thrust -> command."""

from __future__ import annotations

import numpy as np


class Mixer:
    """Allocation for R rotors at body positions `rotors_body_m` (R, 3) with yaw torque +-k_q T (CCW +)."""

    def __init__(self, rotors_body_m, spin_ccw, yaw_torque_per_thrust_m: float, max_thrust_n: float,
                 thrust_expo: float):
        r = np.asarray(rotors_body_m, dtype=float)
        s = np.where(np.asarray(spin_ccw, dtype=bool), 1.0, -1.0)
        # [T, tau_x, tau_y, tau_z] = A @ thrusts: r x (0, 0, -T) = (-y T, x T, 0), yaw +-k_q T
        self.allocation = np.vstack([np.ones(len(r)), -r[:, 1], r[:, 0], s * yaw_torque_per_thrust_m])
        self.mix = np.linalg.pinv(self.allocation)  # (R, 4)
        self.max_thrust_n = max_thrust_n
        self.expo = thrust_expo

    def thrusts(self, collective_n, torques_nm):
        """Per-rotor thrust (C, R) for (C,) collective and (C, 3) torques; attitude first when saturated."""
        per = collective_n / self.mix.shape[0]
        diff = torques_nm @ self.mix[:, 1:].T  # (C, R) differential part
        # if the torques alone need more than the motors' span, shrink yaw first, then everything
        span = diff.max(axis=1) - diff.min(axis=1)
        over = span > self.max_thrust_n
        if over.any():
            yaw_less = torques_nm * np.array([1.0, 1.0, 0.0])
            diff = np.where(over[:, None], yaw_less @ self.mix[:, 1:].T, diff)
            span = diff.max(axis=1) - diff.min(axis=1)
            scale = np.where(span > self.max_thrust_n, self.max_thrust_n / np.maximum(span, 1e-9), 1.0)
            diff = diff * scale[:, None]
        # shift the collective so that every rotor stays inside [0, Tmax]
        per = np.minimum(per, self.max_thrust_n - diff.max(axis=1))
        per = np.maximum(per, -diff.min(axis=1))
        return np.clip(per[:, None] + diff, 0.0, self.max_thrust_n)

    def commands(self, thrusts_n):
        """Motor command 0..1 giving each thrust (inverse of the model's MOT_THST_EXPO curve)."""
        f = np.clip(thrusts_n / self.max_thrust_n, 0.0, 1.0)
        e = self.expo
        if e == 0:
            return f
        return (-(1.0 - e) + np.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
