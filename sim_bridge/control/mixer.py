"""Control allocation for a multirotor whose rotors thrust along body -z (the mix itself runs in `kernel`)."""

from __future__ import annotations

import numpy as np


class Mixer:
    """R rotors at body positions `rotors_body_m` (R, 3), yaw torque +-k_q T (+ for CCW rotors).

    `allocation` maps rotor thrusts to [collective, tau_x, tau_y, tau_z]; `mix` (R, 4) is its inverse.
    """

    def __init__(self, rotors_body_m, spin_ccw, yaw_torque_per_thrust_m: float, max_thrust_n: float,
                 thrust_expo: float):
        r = np.asarray(rotors_body_m, dtype=float)
        s = np.where(np.asarray(spin_ccw, dtype=bool), 1.0, -1.0)
        # a rotor at r thrusting (0, 0, -T): torque r x F = (-y T, x T, 0); reaction yaw +-k_q T
        self.allocation = np.vstack([np.ones(len(r)), -r[:, 1], r[:, 0], s * yaw_torque_per_thrust_m])
        self.mix = np.ascontiguousarray(np.linalg.pinv(self.allocation))
        self.max_thrust_n = float(max_thrust_n)
        self.expo = float(thrust_expo)
