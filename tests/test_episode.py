"""The episode model (`spoc_fleet.core.episode`): one sensing glue and one collision rule for every simulator."""

import math

import numpy as np

from spoc_fleet.core.behaviour import world_bearing
from spoc_fleet.core.episode import collided_now, collisions, first_collision, sense
from spoc_fleet.core.genome import genome_arrays
from spoc_fleet.core.sensing import cone_ranges


def test_collision_rule_by_hand(mission):
    d = mission.vehicle.collision_distance_m
    alt = mission.scenario.collision_min_altitude_m
    apart = np.array([[0.0, 0.0, -alt - 1], [d + 0.01, 0.0, -alt - 1]])
    assert not collided_now(apart, mission)
    close = apart.copy()
    close[1, 0] = d - 0.01
    assert collided_now(close, mission)
    stacked = apart.copy()
    stacked[1, :2] = 0.0  # one above the other still collides: the rule is horizontal (thesis 6.1)
    stacked[1, 2] -= 5.0
    assert collided_now(stacked, mission)
    low = apart.copy()
    low[0, 2] = -alt + 0.01
    assert collided_now(low, mission)


def test_collisions_batch_equals_each_instant_and_first_time(mission, rng):
    pos = rng.uniform(-3, 3, (40, 5, 3))
    pos[..., 2] = -mission.scenario.collision_min_altitude_m - rng.uniform(-0.5, 3, (40, 5))
    hit = collisions(pos, mission)
    assert hit.shape == (40,)
    assert list(hit) == [collided_now(p, mission) for p in pos]
    assert hit.any() and not hit.all()
    times = np.arange(40) * 0.1
    assert first_collision(times, pos, mission) == (True, float(times[np.flatnonzero(hit)[0]]))
    assert first_collision(times, pos[~hit], mission)[0] is False


def test_sense_is_algorithm_3_at_the_world_bearing(mission, ref3, rng):
    pos = rng.uniform(-6, 6, (3, 7, 3))
    yaw = rng.uniform(0, 2 * math.pi, (3, 7))
    genes = genome_arrays([ref3], mission)
    readings, det, bearing = sense(pos, yaw, genes, mission)
    want_b = world_bearing(yaw, np.repeat(genes.yaw_rad, 3, axis=0))
    want_r, want_d = cone_ranges(pos, want_b, genes.half_fov_rad[:, None], genes.range_m[:, None],
                                 genes.enabled[:, None], mission.vehicle.frame_radius_m, mission.sensors.min_reading_m)
    np.testing.assert_array_equal(bearing, want_b)
    np.testing.assert_array_equal(readings, want_r)
    np.testing.assert_array_equal(det, want_d)
    assert det.any()
    noisy, det_n, _ = sense(pos, yaw, genes, mission, rng.standard_normal(readings.shape), rng.random(readings.shape))
    assert noisy.shape == readings.shape and not np.array_equal(noisy, readings)
