import math

import numpy as np
import pytest

from spoc_fleet.core.sensing import cone_ranges, sonar_noise, true_neighbours

R = 0.18  # frame radius


def sense(others_ne, sensor_yaw_deg=0.0, fov_deg=30.0, range_m=7.0, enabled=True, copter_yaw_deg=0.0,
          frame_radius=R, min_reading=0.0):
    """One sensing copter at the origin, facing copter_yaw, with one sensor; others at the given (north, east)."""
    pos = np.zeros((1, 1 + len(others_ne), 3))
    if others_ne:
        pos[0, 1:, :2] = others_ne
    c = pos.shape[1]
    bearing = np.full((1, c, 1), math.radians(copter_yaw_deg + sensor_yaw_deg))
    r, d = cone_ranges(pos, bearing, math.radians(fov_deg) / 2, range_m, enabled, frame_radius, min_reading)
    return r[0, 0, 0], d[0, 0, 0]


def test_inside_the_cone_reads_the_distance_from_the_mounting_point():
    r, d = sense([(3.0, 0.0)])
    assert d and r == pytest.approx(3.0 - R)


def test_outside_the_half_angle_is_not_seen():
    # 20 deg off-axis with a 30 deg cone (half-angle 15 deg); 10 deg off-axis is seen
    far = (3 * math.cos(math.radians(20)), 3 * math.sin(math.radians(20)))
    near = (3 * math.cos(math.radians(10)), 3 * math.sin(math.radians(10)))
    assert not sense([far])[1]
    assert sense([near])[1]


def test_behind_the_sensor_is_not_seen():
    r, d = sense([(-3.0, 0.0)])
    assert not d and r == 7.0


def test_beyond_range_reads_max_range():
    r, d = sense([(7.5, 0.0)], range_m=7.0)
    assert not d and r == 7.0


def test_nearest_of_several_wins():
    r, d = sense([(5.0, 0.0), (2.0, 0.1), (4.0, -0.1)])
    assert d and r == pytest.approx(math.hypot(2.0 - R, 0.1))


def test_disabled_sensor_sees_nothing():
    r, d = sense([(3.0, 0.0)], enabled=False)
    assert not d and r == 7.0


def test_mounting_point_offset_changes_the_cone_apex():
    """A copter just beside the frame: inside the cone from the centre, outside from the mounting point."""
    target = (0.3, 0.1)  # 18 deg off the axis from the centre, 39 deg from the mounting point at 0.18 m
    assert sense([target], fov_deg=60.0, frame_radius=0.0)[1]
    assert not sense([target], fov_deg=60.0, frame_radius=R)[1]


def test_sensor_yaw_and_copter_yaw_add_up():
    # sensor at 90 deg (right) on a copter facing 90 deg (east) looks south
    assert sense([(-3.0, 0.0)], sensor_yaw_deg=90, copter_yaw_deg=90)[1]
    assert not sense([(0.0, 3.0)], sensor_yaw_deg=90, copter_yaw_deg=90)[1]


def test_height_difference_counts_in_the_cone_and_distance():
    pos = np.zeros((1, 2, 3))
    pos[0, 1] = [3.0, 0.0, -1.0]
    r, d = cone_ranges(pos, np.zeros((1, 2, 1)), math.radians(40) / 2, 7.0, True, R)
    assert d[0, 0, 0] and r[0, 0, 0] == pytest.approx(math.hypot(3 - R, 1.0))
    r, d = cone_ranges(pos, np.zeros((1, 2, 1)), math.radians(20) / 2, 7.0, True, R)
    assert not d[0, 0, 0]


def test_a_copter_does_not_sense_itself_and_min_reading_clamps():
    r, d = sense([(R + 0.05, 0.0)], min_reading=0.1524)
    assert d and r == pytest.approx(0.1524)
    assert not sense([])[1]


def test_batch_of_many_matches_rows_alone(rng):
    b, c, s = 5, 6, 16
    pos = rng.uniform(-5, 5, (b, c, 3))
    pos[..., 2] = -5
    bearing = rng.uniform(0, 2 * np.pi, (b, c, s))
    half = rng.uniform(0.1, 0.7, (b, 1, s))
    rmax = rng.uniform(1, 7, (b, 1, s))
    en = rng.random((b, 1, s)) > 0.2
    r_all, d_all = cone_ranges(pos, bearing, half, rmax, en, R)
    for i in range(b):
        r1, d1 = cone_ranges(pos[i : i + 1], bearing[i : i + 1], half[i : i + 1], rmax[i : i + 1], en[i : i + 1], R)
        np.testing.assert_array_equal(r_all[i], r1[0])
        np.testing.assert_array_equal(d_all[i], d1[0])


def test_cone_test_agrees_with_a_plain_loop(rng):
    """Algorithm 3 written as the thesis's loops, on random scenes."""
    c, s = 7, 16
    for _ in range(5):
        pos = rng.uniform(-6, 6, (1, c, 3))
        pos[..., 2] = rng.uniform(-5.5, -4.5, c)
        bearing = rng.uniform(0, 2 * np.pi, (1, c, s))
        half = rng.uniform(0.1, 0.8, s)
        rmax = rng.uniform(1, 7.65, s)
        got, _ = cone_ranges(pos, bearing, half, rmax, True, R)
        for ci in range(c):
            for si in range(s):
                axis = np.array([math.cos(bearing[0, ci, si]), math.sin(bearing[0, ci, si]), 0.0])
                mount = pos[0, ci] + R * axis
                dmin = rmax[si]
                for j in range(c):
                    if j == ci:
                        continue
                    v = pos[0, j] - mount
                    phi = math.acos(np.clip(np.dot(v, axis) / np.linalg.norm(v), -1, 1))
                    if phi < half[si] and np.linalg.norm(v) < dmin:
                        dmin = np.linalg.norm(v)
                assert got[0, ci, si] == pytest.approx(dmin, rel=1e-9)


def test_sonar_noise_dropout_and_range(mission):
    cat = mission.sensors
    readings = np.full((4,), 3.0)
    det = np.array([True, True, True, False])
    normal = np.array([0.0, 0.0, 1000.0, 0.0])
    uniform = np.array([0.9, 0.0, 0.9, 0.9])
    r, d = sonar_noise(readings, det, 7.0, cat, normal, uniform)
    assert d.tolist() == [True, False, False, False]  # clean, dropout, pushed past range, not detected
    assert r[0] == pytest.approx(3.0) and r[1:].tolist() == [7.0, 7.0, 7.0]
    r, d = sonar_noise(np.array([3.0]), np.array([True]), 7.0, cat, np.array([1.0]), np.array([0.9]))
    assert r[0] == pytest.approx(3.0 + cat.noise_sd_m + cat.noise_sd_fraction * 3.0, abs=cat.resolution_m)


def test_true_neighbours_bearings():
    pos = np.array([[[0.0, 0.0, -5], [0.0, 2.0, -5]]])
    dist, det, syaw = true_neighbours(pos, np.array([[math.pi / 2, 0.0]]))
    assert det[0, 0, 1] and not det[0, 0, 0]
    assert dist[0, 0, 1] == pytest.approx(2.0)
    assert syaw[0, 0, 1] == pytest.approx(0.0)  # facing east, the other is straight ahead
    assert syaw[0, 1, 0] == pytest.approx(-math.pi / 2)  # copter 1 faces north; copter 0 is to its west
