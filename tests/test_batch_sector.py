"""The episode's sector lookup: a bearing's bin lists every sonar whose cone can hold that bearing."""

import math

import numpy as np

from sim_bridge.batch import episode as ep


def test_diamond_angle_is_monotone_in_the_true_angle_and_inverted_exactly():
    theta = np.sort(np.random.default_rng(0).uniform(0.0, 2.0 * math.pi, 20000))
    d = np.array([ep.diamond_angle(math.cos(t), math.sin(t)) for t in theta])
    assert d.min() >= 0.0 and d.max() < 4.0
    assert np.all(np.diff(d) >= 0.0)  # monotone: bins are angular intervals
    back = np.array([ep._diamond_to_rad(x) for x in d])
    assert np.allclose(back, theta, atol=1e-12)
    assert [ep.diamond_angle(u, v) for u, v in ((1, 0), (0, 1), (-1, 0), (0, -1))] == [0.0, 1.0, 2.0, 3.0]


def test_every_sonar_that_can_see_a_bearing_is_in_its_bin():
    rng = np.random.default_rng(1)
    for _ in range(200):
        ns = int(rng.integers(1, 17))
        yaw = rng.uniform(0.0, 2.0 * math.pi, ns)
        half = np.radians(rng.uniform(5.0, 120.0, ns)) / 2.0
        enabled = rng.random(ns) < 0.9
        start, members = ep._sector_table(yaw, half, enabled, ep.SECTOR_BINS)
        for t in rng.uniform(0.0, 2.0 * math.pi, 100):
            k = min(int(ep.diamond_angle(math.cos(t), math.sin(t)) * ep.SECTOR_BINS / 4.0), ep.SECTOR_BINS - 1)
            listed = set(members[start[k]:start[k + 1]].tolist())
            off = np.abs((t - yaw + math.pi) % (2.0 * math.pi) - math.pi)
            can_see = {s for s in range(ns) if enabled[s] and off[s] <= half[s]}
            assert can_see <= listed
        assert start[-1] < ep.SECTOR_BINS * max(1, enabled.sum())  # and it is a real filter, not every sonar
