"""Counter-based random draws for the compiled episode: a draw is a hash of (run key, stream, counters).

No generator state and no up-front arrays: the sonar noise of sensor s of copter i at tick k is
`sonar_draws(key, k, i, s)` wherever and whenever it is asked for, so a batch equals its runs one by one,
a draw that is not needed (a sensor that saw nothing) costs nothing, and memory does not grow with the
batch. The hash is the SplitMix64 finaliser (Steele, Lea & Flood 2014, "Fast splittable pseudorandom
number generators"), chained over the counters; uniforms take its top 53 bits, normals come from the
ziggurat method (Marsaglia & Tsang 2000, "The Ziggurat Method for Generating Random Variables", J. Stat.
Softw. 5(8), 128 layers), which needs no log or trig on 98.8 % of draws. Compiled with numba; callable
from Python too (bench/batch_throughput.py's plain loop, tests/test_batch_rng.py).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE = np.uint64(1)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53

STREAM_SONAR = 1  # (tick, copter, sensor): sonar error and dropout
STREAM_GUST = 2  # (physics step, copter, 0): gust kicks, north and east


@numba.njit(cache=True, inline="always")
def fmix64(z):
    """SplitMix64 finaliser: a bijective avalanche mix of one uint64."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@numba.njit(cache=True, inline="always")
def draw_u64(key, a, b, c):
    """The uint64 draw of counters (a, b, c) under `key` (a run's stream key)."""
    h = fmix64(np.uint64(key) + _GOLDEN * (np.uint64(a) + _ONE))  # uint64 throughout (numba: int + uint = float)
    h = fmix64(h + _GOLDEN * (np.uint64(b) + _ONE))
    return fmix64(h + _GOLDEN * (np.uint64(c) + _ONE))


@numba.njit(cache=True, inline="always")
def unit(h):
    """[0, 1) from the top 53 bits."""
    return np.int64(h >> _S11) * _TO_UNIT  # < 2^53: an exact int64, which converts in one instruction


@numba.njit(cache=True)
def stream_key(seed, stream):
    """The key of one stream of one run, from the run seed (any uint64)."""
    return fmix64(fmix64(np.uint64(seed)) + _GOLDEN * np.uint64(stream))


def _ziggurat_tables(layers=128, r=3.442619855899, v=9.91256303526217e-3):
    """Marsaglia & Tsang's tables for the normal: (k (int64 thresholds on 31-bit ints), w, f) per layer."""
    m1 = 2.0**31
    k, w, f = np.zeros(layers, np.int64), np.zeros(layers), np.zeros(layers)
    dn = tn = r
    q = v / math.exp(-0.5 * dn * dn)
    k[0], k[1] = int((dn / q) * m1), 0
    w[0], w[-1] = q / m1, dn / m1
    f[0], f[-1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(layers - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(v / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = int((dn / tn) * m1)
        tn = dn
        f[i], w[i] = math.exp(-0.5 * dn * dn), dn / m1
    return k, w, f


_ZK, _ZW, _ZF = _ziggurat_tables()
_ZR = 3.442619855899
_S32, _LOW7 = np.uint64(32), np.uint64(127)


@numba.njit(cache=True)
def normal(h):
    """A standard normal from draw h (ziggurat); a rejected draw moves on to fmix64(h + golden), deterministically."""
    while True:
        hz = np.int64(h >> _S32) - 2147483648  # signed 32-bit
        iz = np.int64(h & _LOW7)
        if abs(hz) < _ZK[iz]:
            return hz * _ZW[iz]
        x = hz * _ZW[iz]
        h = fmix64(h + _GOLDEN)
        if iz == 0:  # the tail beyond r (Marsaglia 1964)
            while True:
                xt = -math.log(1.0 - unit(h)) / _ZR
                h = fmix64(h + _GOLDEN)
                y = -math.log(1.0 - unit(h))
                h = fmix64(h + _GOLDEN)
                if y + y >= xt * xt:
                    return _ZR + xt if hz > 0 else -_ZR - xt
        if _ZF[iz] + unit(h) * (_ZF[iz - 1] - _ZF[iz]) < math.exp(-0.5 * x * x):
            return x
        h = fmix64(h + _GOLDEN)


@numba.njit(cache=True, inline="always")
def sonar_draws(key, tick, copter, sensor):
    """(standard normal, uniform [0, 1)) for one sonar reading: the error and the dropout draw."""
    h = draw_u64(key, tick, copter, sensor)
    return normal(h), unit(fmix64(h ^ _M2))


@numba.njit(cache=True, inline="always")
def gust_draws(key, step, copter):
    """Two standard normals (north, east) for one copter's gust at one physics step."""
    h = draw_u64(key, step, copter, 0)
    return normal(h), normal(fmix64(h ^ _M2))
