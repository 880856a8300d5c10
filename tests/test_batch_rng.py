"""The compiled episode's counter-based draws and its compiled copies of the spoc_fleet kernels."""

import numba
import numpy as np
from scipy import stats

from sim_bridge.batch import episode
from sim_bridge.batch.rng import STREAM_GUST, STREAM_SONAR, gust_draws, sonar_draws, stream_key
from spoc_fleet.core import behaviour, sensing


@numba.njit
def _many(seed, n):
    out = np.empty((n, 4))
    sk, gk = stream_key(seed, STREAM_SONAR), stream_key(seed, STREAM_GUST)
    for t in range(n):
        out[t, 0], out[t, 1] = sonar_draws(sk, t // 112, (t // 16) % 7, t % 16)
        out[t, 2], out[t, 3] = gust_draws(gk, t // 7, t % 7)
    return out


def test_draws_have_their_distributions():
    d = _many(np.uint64(2024), 200_000)
    for col in (0, 2, 3):
        assert stats.kstest(d[:, col], "norm").pvalue > 0.01
    assert stats.kstest(d[:, 1], "uniform").pvalue > 0.01
    tail = np.mean(np.abs(d[:, 2]) > 3.442619855899)  # the ziggurat's tail branch
    assert abs(tail - 2 * stats.norm.sf(3.442619855899)) < 2e-4


def test_draws_are_uncorrelated_across_counters_streams_and_seeds():
    a, b = _many(np.uint64(1), 50_000), _many(np.uint64(2), 50_000)
    pairs = [(a[:-1, 0], a[1:, 0]), (a[:, 0], a[:, 2]), (a[:, 2], a[:, 3]), (a[:, 0], b[:, 0]), (a[:, 1], a[:, 0])]
    for x, y in pairs:
        assert abs(np.corrcoef(x, y)[0, 1]) < 0.02


def test_a_draw_depends_only_on_its_key_and_counters():
    k = stream_key(np.uint64(7), STREAM_GUST)
    assert gust_draws(k, 5, 3) == gust_draws(k, 5, 3) != gust_draws(k, 5, 4)
    assert _many(np.uint64(7), 10)[3, 2] == _many(np.uint64(7), 1000)[3, 2]


def test_compiled_kernels_equal_the_numpy_api(rng):
    n = 2000
    rx, ry, rz = rng.uniform(-8, 8, (3, n))
    bearing = rng.uniform(0, 2 * np.pi, n)
    cos2 = np.cos(rng.uniform(0.05, 0.7, n)) ** 2
    rel2, cos_b, sin_b = rx * rx + ry * ry + rz * rz, np.cos(bearing), np.sin(bearing)
    d2, inside = sensing.cone_test(rx, ry, rel2, cos_b, sin_b, cos2, 0.18)
    assert 50 < inside.sum() < n - 50
    for i in range(n):
        di, ii = episode.cone_test(rx[i], ry[i], rel2[i], cos_b[i], sin_b[i], cos2[i], 0.18)
        assert di == d2[i] and ii == inside[i]
    r = rng.uniform(0.2, 7, n)
    normal, uniform = rng.standard_normal(n), rng.random(n)
    noisy, still = sensing.sonar_error(r, True, 7.0, normal, uniform, 0.02, 0.01, 0.01, 0.1524, 0.05)
    ar, pa, pb = rng.integers(0, 3, n), rng.uniform(0, 10, n), rng.uniform(0, 10, n)
    pc = np.where(rng.random(n) < 0.1, np.where(rng.random(n) < 0.5, 0.0, np.inf), rng.uniform(1, 20, n))
    f = behaviour.ar_force(ar, r, pa, pb, pc)
    for i in range(n):
        assert episode.sonar_error(r[i], True, 7.0, normal[i], uniform[i], 0.02, 0.01, 0.01, 0.1524, 0.05) == \
            (noisy[i], still[i])
        np.testing.assert_allclose(episode.ar_magnitude(ar[i], r[i], pa[i], pb[i], pc[i]), f[i], rtol=1e-12, atol=1e-12)  # exp: libm vs numpy
    fx, fy = rng.normal(0, 3, (2, n))
    acc = behaviour.acceleration_command(np.stack([fx, fy], -1)[:, None, :], np.full(n, 0.5), 3.0)[:, 0]
    for i in range(n):
        np.testing.assert_allclose(episode.acceleration_scalar(fx[i], fy[i], 0.5, 3.0), acc[i], rtol=1e-15)
