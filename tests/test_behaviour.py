import math

import numpy as np
import pytest

from spoc_fleet.core.behaviour import AR_I, AR_II, AR_III, acceleration_command, ar_force, limit_norm, swarm_force, world_bearing
from spoc_fleet.core.genome import ar3_pc


def test_ar3_is_zero_at_the_comfort_distance():
    for pa, pb, d in [(1.0, 2.0, 3.5), (0.3, 7.0, 2.0), (4.0, 4.5, 5.0)]:
        pc = ar3_pc(pa, pb, d)
        assert ar_force(AR_III, d, pa, pb, pc) == pytest.approx(0.0, abs=1e-12)
        assert ar_force(AR_III, 0.5 * d, pa, pb, pc) < 0  # repels inside d
        assert ar_force(AR_III, 1.5 * d, pa, pb, pc) > 0  # attracts beyond d


def test_ar3_erratum_form_is_not_the_printed_one():
    """The thesis prints Pc = d^2 ln(Pb/Pa); with it F(d) != 0 (DESIGN.md erratum)."""
    pa, pb, d = 1.0, 2.0, 3.5
    printed = d * d * math.log(pb / pa)
    assert abs(ar_force(AR_III, d, pa, pb, printed)) > 0.1


def test_ar1_and_ar2_zero_crossings():
    assert ar_force(AR_I, math.sqrt(1 / 2), 2.0, 1.0, np.inf) == pytest.approx(0.0, abs=1e-12)
    assert ar_force(AR_II, 0.5, 2.0, 1.0, np.inf) == pytest.approx(0.0, abs=1e-12)
    # formulas as printed: I = r (Pa - Pb/r^2), II = r (Pa/r - Pb/r^2)
    r = 3.0
    assert ar_force(AR_I, r, 2.0, 1.0, 0) == pytest.approx(r * (2 - 1 / r**2))
    assert ar_force(AR_II, r, 2.0, 1.0, 0) == pytest.approx(r * (2 / r - 1 / r**2))


def test_ar3_limits_pa_equal_pb_and_pa_zero_are_finite():
    assert ar3_pc(2.0, 2.0, 3.5) == np.inf
    assert ar3_pc(0.0, 2.0, 3.5) == 0.0
    assert np.isfinite(ar_force(AR_III, 2.0, 2.0, 2.0, ar3_pc(2.0, 2.0, 3.5)))
    assert np.isfinite(ar_force(AR_III, 2.0, 0.0, 2.0, ar3_pc(0.0, 2.0, 3.5)))


@pytest.mark.parametrize("copter_yaw_deg", [0, 37, 90, 180, 271])
@pytest.mark.parametrize("sensor_yaw_deg", [0, 45, 135, 200, 330])
def test_positive_force_accelerates_towards_the_sensed_copter(copter_yaw_deg, sensor_yaw_deg):
    """A copter seen by sensor s at distance r lies along bearing copter_yaw + sensor_yaw (NED, clockwise)."""
    cy, sy = math.radians(copter_yaw_deg), math.radians(sensor_yaw_deg)
    bearing = world_bearing(np.array([[cy]]), np.array([[sy]]))  # (1, 1, 1)
    other_dir = np.array([math.cos(cy + sy), math.sin(cy + sy)])  # unit vector north, east to the other copter
    readings = np.array([[[3.0]]])
    for ar, pa, pb, sign in [(AR_I, 2.0, 1.0, 1), (AR_I, 0.01, 5.0, -1), (AR_II, 0.0, 3.0, -1)]:
        f = swarm_force(np.array([ar]), np.array([pa]), np.array([pb]), np.array([np.inf]), readings,
                        np.array([[[True]]]), bearing)[0, 0]
        assert np.dot(f, other_dir) * sign > 0
        assert abs(f[0] * other_dir[1] - f[1] * other_dir[0]) < 1e-9  # along the line of sight


def test_undetected_sensors_add_nothing_and_leader_force_is_added():
    bearing = np.zeros((1, 2, 3))
    readings = np.full((1, 2, 3), 2.0)
    detected = np.zeros((1, 2, 3), dtype=bool)
    leader = np.zeros((1, 2, 2))
    leader[0, 0] = [0.5, 0.5]
    f = swarm_force(np.array([AR_I]), np.array([2.0]), np.array([1.0]), np.array([np.inf]), readings, detected,
                    bearing, leader)
    np.testing.assert_allclose(f[0], [[0.5, 0.5], [0.0, 0.0]])


def test_acceleration_is_force_over_mass_and_limited():
    f = np.array([[[1.0, 0.0], [30.0, 40.0]]])
    a = acceleration_command(f, np.array([0.5]), 3.0)
    np.testing.assert_allclose(a[0, 0], [2.0, 0.0])
    assert np.linalg.norm(a[0, 1]) == pytest.approx(3.0)
    np.testing.assert_allclose(a[0, 1] / 3.0, [0.6, 0.8])
    np.testing.assert_allclose(limit_norm(np.zeros((2, 2)), 1.0), 0.0)
