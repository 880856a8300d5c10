"""The motor mix: every rotor inside [0, Tmax]; exact when feasible; roll/pitch before collective before yaw."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_bridge.control import Mixer
from sim_bridge.control.kernel import mix_thrusts
from sim_bridge.jsbsim.params import load_params

P = load_params()
M = Mixer(P.rotor_positions_body_m(), P.motors.rotor_spin_ccw, P.motors.yaw_torque_per_thrust_m,
          P.motors.max_thrust_per_motor_n, P.motors.thrust_expo)
TMAX = M.max_thrust_n


def mixed(collective, tau):
    out = np.empty(4)
    mix_thrusts(collective, tau[0], tau[1], tau[2], M.mix, TMAX, out)
    return out


def test_allocation_round_trip():
    thrusts = np.array([1.0, 1.5, 0.7, 2.0])
    wrench = M.allocation @ thrusts
    np.testing.assert_allclose(mixed(wrench[0], wrench[1:]), thrusts, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(0, 4 * TMAX), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.1, 0.1))
def test_rotors_stay_inside_their_range_and_feasible_requests_are_exact(collective, tx, ty, tz):
    out = mixed(collective, (tx, ty, tz))
    assert np.all(out >= -1e-12) and np.all(out <= TMAX + 1e-12)
    ideal = M.mix @ np.array([collective, tx, ty, tz])
    if np.all(ideal >= 0) and np.all(ideal <= TMAX):
        np.testing.assert_allclose(out, ideal, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.5 * TMAX, 3.5 * TMAX), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-1.0, 1.0))
def test_yaw_never_costs_roll_pitch_or_collective(collective, tx, ty, tz):
    """Small roll/pitch torques at a mid collective fit; any yaw demand then leaves them and the collective exact."""
    out = mixed(collective, (tx, ty, tz))
    wrench = M.allocation @ out
    no_yaw = M.mix @ np.array([collective, tx, ty, 0.0])
    if np.all(no_yaw >= 0) and np.all(no_yaw <= TMAX):
        np.testing.assert_allclose(wrench[:3], [collective, tx, ty], atol=1e-9)
        assert abs(wrench[3]) <= abs(tz) + 1e-12 and wrench[3] * tz >= -1e-15  # same sense, never more


def test_roll_pitch_win_over_collective_at_the_top():
    """Full collective and a roll torque: the collective gives way, the roll torque is kept."""
    out = mixed(4 * TMAX, (0.2, 0.0, 0.0))
    wrench = M.allocation @ out
    assert abs(wrench[1] - 0.2) < 1e-9
    assert wrench[0] < 4 * TMAX
