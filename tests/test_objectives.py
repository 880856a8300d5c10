import math

import numpy as np
import pytest

from spoc_fleet.core.objectives import aggregation_quality, cohesion, motion_quality, score


def line(n=25, c=3, step=(0.3, 0.1)):
    t = np.arange(n)[:, None, None]
    start = np.arange(c)[None, :, None] * np.array([0.0, 2.0])
    return (start + t * np.array(step))[None]  # (1, T, C, 2)


def test_motion_quality_is_one_for_straight_lines():
    assert motion_quality(line(), 25)[0] == pytest.approx(1.0)


def test_motion_quality_is_lower_for_a_zigzag():
    zig = line().copy()
    zig[0, 1::2, :, 1] += 0.5
    m = motion_quality(zig, 25)[0]
    assert 0 < m < 0.9


def test_motion_quality_right_angles_score_half():
    # a staircase turns 90 deg at every middle point
    stair = np.array([[i // 2 + i % 2, i // 2] for i in range(25)], dtype=float)[None, :, None, :]
    assert motion_quality(stair, 25)[0] == pytest.approx(0.5)


def test_motion_quality_uses_the_window_and_23_pi():
    pos = line(n=40)
    pos[0, :15] = 0.0  # standing still before the window does not count
    assert motion_quality(pos, 25)[0] == pytest.approx(1.0)
    pos = line(n=25)
    pos[0, 12] = pos[0, 11]  # one standstill: two triples lose their angle
    assert motion_quality(pos, 25)[0] == pytest.approx(21 / 23)


def test_aggregation_is_zero_on_a_circle_around_the_centre():
    ang = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    ring = np.stack([3 * np.cos(ang), 3 * np.sin(ang)], -1)
    pos = np.broadcast_to(ring, (1, 25, 7, 2)) + np.arange(25)[None, :, None, None] * 0.2
    assert aggregation_quality(pos, 25)[0] == pytest.approx(0.0, abs=1e-12)
    assert cohesion(pos, 25)[0] == pytest.approx(3.0)


def test_aggregation_is_the_variance_of_centre_distances():
    pos = np.zeros((1, 25, 2, 2))
    pos[0, :, 1, 0] = 4.0  # centre at 2: distances 2 and 2 -> variance 0
    assert aggregation_quality(pos, 25)[0] == pytest.approx(0.0)
    pos = np.zeros((1, 25, 3, 2))
    pos[0, :, 1, 0] = 3.0
    pos[0, :, 2, 0] = -3.0
    # centre 0, distances 0, 3, 3: mean 2, variance ((4 + 1 + 1) / 3) = 2
    assert aggregation_quality(pos, 25)[0] == pytest.approx(2.0)


def test_collision_penalty(mission):
    pos = line(n=30)
    pos = np.concatenate([pos, pos + np.array([0.0, 0.5])], axis=0)
    pos[1, :, 1, 0] += 1.0
    free = score(pos, [False, False], mission.scenario)
    hit = score(pos, [True, True], mission.scenario)
    np.testing.assert_allclose(hit.motion, free.motion * 0.2)
    np.testing.assert_allclose(hit.aggregation, free.aggregation * 1.8)
    np.testing.assert_allclose(hit.cohesion, free.cohesion * 1.8)
    assert hit.collided.all() and not free.collided.any()


def test_too_few_samples_is_an_error():
    with pytest.raises(ValueError):
        motion_quality(line(n=10), 25)
    assert math.isfinite(aggregation_quality(line(n=25), 25)[0])
