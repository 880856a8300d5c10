import math

import numpy as np
import pytest

from spoc_fleet.core.objectives import aggregation_quality, cohesion, cohesive_flight, motion_quality, score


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
    free = score(pos, [False, False], mission)
    hit = score(pos, [True, True], mission)
    np.testing.assert_allclose(hit.motion, free.motion * 0.2)
    np.testing.assert_allclose(hit.aggregation, free.aggregation * 1.8)
    np.testing.assert_allclose(hit.cohesion, free.cohesion * 1.8)
    assert hit.collided.all() and not free.collided.any()


def test_too_few_samples_is_an_error():
    with pytest.raises(ValueError):
        motion_quality(line(n=10), 25)
    assert math.isfinite(aggregation_quality(line(n=25), 25)[0])


# ---- cohesive flight (docs/evolution.md, "Cohesive flight") ----
HEADING = math.radians(45.0)
UNIT = np.array([math.cos(HEADING), math.sin(HEADING)])


def swarm(n=61, speed_mps=2.0, ring_m=2.5, c=7, rate_hz=10.0):
    """Leader (copter 0) at the centre of a ring of c - 1 followers; everyone moving at speed along 45 deg."""
    ang = 2 * np.pi * np.arange(c - 1) / (c - 1)
    start = np.zeros((c, 2))
    start[1:] = ring_m * np.stack([np.cos(ang), np.sin(ang)], -1)
    t = np.arange(n)[:, None, None] / rate_hz
    return (start[None] + t * speed_mps * UNIT)[None]  # (1, T, C, 2)


def cohesive(pos, collided=(False,), radius_m=7.0, follow=0.5, travel_m=7.0):
    return cohesive_flight(pos, list(collided), HEADING, radius_m, follow, travel_m, 25)[0]


def test_a_ring_moving_with_its_leader_is_cohesive_flight():
    assert cohesive(swarm())  # 12 m travelled, every copter 2.5 m from the centre


def test_a_collision_is_not_cohesive_flight():
    assert not cohesive(swarm(), collided=[True])


def test_a_scattering_swarm_is_not_cohesive_flight():
    pos = swarm()
    grow = 1.0 + np.arange(pos.shape[1]) / 10.0  # the ring grows to 7 x 2.5 m = 17.5 m
    centre = pos.mean(axis=2, keepdims=True)
    scattered = centre + (pos - centre) * grow[None, :, None, None]
    assert not cohesive(scattered)
    assert cohesive(scattered, radius_m=20.0)  # ... it is only the spread that fails it


def test_followers_that_stay_put_while_the_leader_leaves_are_not_cohesive_flight():
    pos = swarm(speed_mps=0.0)
    pos[0, :, 0] += np.arange(pos.shape[1])[:, None] * 0.1 * UNIT  # the leader alone leaves, 6 m in 6 s
    # the leader ends 5.1 m from the centre, inside the radius: the follow rule is what fails it
    assert not cohesive(pos, travel_m=0.0)
    assert cohesive(pos, follow=0.1, travel_m=0.0)


def test_a_swarm_that_holds_its_leader_still_is_not_cohesive_flight():
    assert not cohesive(swarm(speed_mps=0.0))  # no travel at all: the centre must move at least travel_m
    assert cohesive(swarm(speed_mps=0.0), travel_m=0.0)


def test_moving_against_the_heading_is_not_cohesive_flight():
    assert not cohesive(swarm(speed_mps=-2.0))


def test_score_applies_the_missions_radius(mission):
    pos = np.concatenate([swarm(), swarm(ring_m=8.0)])
    assert mission.cohesive_radius_m == pytest.approx(min(2 * 3.5, 7.65))
    o = score(pos, [False, False], mission)
    assert o.success.tolist() == [True, False]
    wide = mission.with_changes(success={"radius_m": 9.0})
    assert score(pos, [False, False], wide).success.tolist() == [True, True]
    assert score(pos, [True, False], wide).success.tolist() == [False, True]
