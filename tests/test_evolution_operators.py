"""SPOC's variation operators on hand-made individuals (thesis 4.3.2)."""

import math
import random

import numpy as np
import pytest

from spoc_fleet.evolution.experiment import Evolution
from spoc_fleet.evolution.operators import (
    Chromosome, breed_pair, crossover_ar, crossover_sensor, make_toolbox, mutate_ar, mutate_sensor, python_random,
    repair_ar3, sensor_sigmas,
)
from spoc_fleet.core.genome import TWO_PI
from spoc_fleet.core.mission import SensorCatalogue

CAT = SensorCatalogue()


def hand_made(tag: float, ar="I", pa=1.0, pb=2.0, n=16) -> Chromosome:
    """Sensor i of individual `tag`: yaw i*0.3 + tag/100, fov 20 + tag, range 3 + tag/10 (all distinguishable)."""
    return Chromosome(ar, [pa, pb], [[i * 0.3 + tag / 100, 20.0 + tag, 3.0 + tag / 10] for i in range(n)])


def test_sensor_crossover_moves_whole_sensors_and_never_ar_genes():
    a, b = hand_made(1, pa=1, pb=2), hand_made(2, pa=5, pb=6)
    exchanged_any = False
    for seed in range(50):
        with python_random(seed):
            c, d = crossover_sensor(a, b)
        assert c.ar == a.ar and d.ar == b.ar  # only the phase's genes change
        for i in range(16):
            assert c.sensors[i] in (a.sensors[i], b.sensors[i])  # a sensor stays whole (atomic)
            assert {tuple(c.sensors[i]), tuple(d.sensors[i])} == {tuple(a.sensors[i]), tuple(b.sensors[i])}
        swapped = [i for i in range(16) if c.sensors[i] == b.sensors[i]]
        if swapped:
            exchanged_any = True
            assert swapped == list(range(swapped[0], swapped[-1] + 1))  # two-point: one contiguous block
    assert exchanged_any
    assert a.sensors == hand_made(1).sensors  # parents untouched (operators are pure)


def test_ar_crossover_swaps_pb_only():
    a, b = hand_made(1, pa=1, pb=2), hand_made(2, pa=5, pb=6)
    with python_random(0):
        c, d = crossover_ar(a, b)
    assert c.ar == [1, 6] and d.ar == [5, 2]
    assert c.sensors == a.sensors and d.sensors == b.sensors


def test_sensor_mutation_rate_is_per_individual_and_touches_only_sensor_genes():
    a = hand_made(3, pa=1, pb=2)
    mutated_genes, mutated_inds, trials = 0, 0, 4000
    with python_random(1):
        for _ in range(trials):
            c = mutate_sensor(a, rate=0.3, scale=0.25, catalogue=CAT)
            assert c.ar == a.ar
            diff = sum(x != y for s, t in zip(c.sensors, a.sensors) for x, y in zip(s, t))
            mutated_genes += diff
            mutated_inds += diff > 0
            assert c.mutated == (diff > 0)
    # P_M / 48 per gene -> on average P_M = 0.3 mutated genes per individual
    assert mutated_genes / trials == pytest.approx(0.3, abs=0.03)
    assert mutated_inds / trials == pytest.approx(1 - (1 - 0.3 / 48) ** 48, abs=0.03)


def test_ar_mutation_rate_is_normalised_to_two_genes():
    a = hand_made(3, ar="I", pa=4.0, pb=5.0)
    genes, trials = 0, 4000
    with python_random(2):
        for _ in range(trials):
            c = mutate_ar(a, rate=0.3, scale=0.25, init_range=10.0)
            assert c.sensors == a.sensors
            genes += (c.ar[0] != 4.0) + (c.ar[1] != 5.0)
    assert genes / trials == pytest.approx(0.3, abs=0.03)  # P_M / 2 per gene


def test_sigma_follows_the_gene_range():
    yaw, fov, rng_m = sensor_sigmas(CAT, 0.25)
    assert yaw == pytest.approx(0.25 * TWO_PI)
    assert fov == pytest.approx(0.25 * (CAT.fov_deg_max - CAT.fov_deg_min))
    assert rng_m == pytest.approx(0.25 * (CAT.range_m_max - CAT.range_m_min))
    # empirical sigma of the AR step: p * init_range
    a = hand_made(0, ar="I", pa=50.0, pb=50.0)
    steps = []
    with python_random(3):
        for _ in range(3000):
            c = mutate_ar(a, rate=1.0, scale=0.25, init_range=10.0)
            steps += [x - 50.0 for x in c.ar if x != 50.0]
    assert np.std(steps) == pytest.approx(2.5, rel=0.08)


def test_clipping_keeps_fov_range_in_catalogue_and_ar_genes_non_negative():
    a = Chromosome("I", [0.01, 0.02], [[1.0, CAT.fov_deg_max - 0.1, CAT.range_m_min + 0.01] for _ in range(16)])
    with python_random(4):
        for _ in range(300):
            c = mutate_sensor(a, rate=48.0, scale=0.5, catalogue=CAT)  # every gene mutates
            for yaw, fov, r in c.sensors:
                assert CAT.fov_deg_min <= fov <= CAT.fov_deg_max
                assert CAT.range_m_min <= r <= CAT.range_m_max
            d = mutate_ar(a, rate=2.0, scale=0.5, init_range=10.0)
            assert min(d.ar) >= 0.0
    assert any(yaw < 0 or yaw >= TWO_PI for yaw, _, _ in c.sensors)  # yaw is not clipped


def test_yaw_leaving_its_range_disables_the_sensor():
    a = hand_made(0)
    a.sensors[0][0] = TWO_PI - 1e-3
    with python_random(5):
        for _ in range(500):
            c = mutate_sensor(a, rate=48.0, scale=0.5, catalogue=CAT)
            g = c.to_genome()
            yaws = [s[0] for s in c.sensors]
            assert list(g.enabled) == [0 <= y < TWO_PI for y in yaws]
            if not g.enabled[0]:
                break
    assert not g.enabled[0] and g.n_enabled < 16
    assert len(g.sensors) == 16  # disabled sensors stay in the genome (they may come back)


def test_ar3_swap_rule():
    c = repair_ar3(Chromosome("III", [5.0, 2.0], []))
    assert c.ar == [2.0, 5.0]
    assert repair_ar3(Chromosome("I", [5.0, 2.0], [])).ar == [5.0, 2.0]  # other functions never swap
    a, b = hand_made(1, ar="III", pa=1.0, pb=9.0), hand_made(2, ar="III", pa=8.0, pb=8.5)
    evo = Evolution(ar_function="III", mutation_rate=0.3)
    tb = make_toolbox(evo, CAT)
    with python_random(6):
        c, d = breed_pair(tb, "ar", a, b)  # crossover gives (1, 8.5) and (8, 9)...
        for _ in range(200):
            c, d = breed_pair(tb, "ar", hand_made(1, ar="III", pa=1.0, pb=1.2), hand_made(2, ar="III", pa=8.0, pb=8.1))
            for x in (c, d):
                assert x.ar[0] <= x.ar[1]
                x.to_genome()  # the genome model accepts it (AR III needs Pb >= Pa)


def test_phase_decides_which_genes_change():
    evo = Evolution(ar_function="I", mutation_rate=1.0)
    tb = make_toolbox(evo, CAT)
    a, b = hand_made(1, pa=1, pb=2), hand_made(2, pa=3, pb=4)
    with python_random(7):
        for _ in range(50):
            c, d = breed_pair(tb, "sensor", a, b)
            assert c.ar == a.ar and d.ar == b.ar
            c, d = breed_pair(tb, "ar", a, b)
            assert c.sensors == a.sensors and d.sensors == b.sensors


def test_python_random_is_reproducible_and_leaves_the_global_random_alone():
    random.seed(99)
    expected = random.random()
    random.seed(99)
    a = hand_made(1)
    with python_random(1):
        x = mutate_ar(a, 1.0, 0.25, 10.0).ar
    with python_random(1):
        assert mutate_ar(a, 1.0, 0.25, 10.0).ar == x
    assert random.random() == expected  # the global generator was neither drawn from nor reseeded
    assert x != a.ar
    with pytest.raises(RuntimeError, match="python_random"):  # an operator outside a seeded block is a bug
        mutate_ar(a, 1.0, 0.25, 10.0)


def test_breeding_is_unmoved_by_other_threads_drawing_from_random():
    """A Dask worker's own threads (heartbeat jitter, tornado callbacks) call Python's global `random`
    while a task breeds; the children must not depend on it (it made Dask and lockstep archives differ)."""
    import threading

    tb = make_toolbox(Evolution(mutation_rate=1.0), CAT)
    parents = [hand_made(t) for t in range(4)]

    def children(seed):
        out = []
        with python_random(seed):
            for k in range(200):
                for phase in ("sensor", "ar"):
                    a, b = breed_pair(tb, phase, parents[k % 4], parents[(k + 1) % 4])
                    out += [a.sensors, a.ar, b.sensors, b.ar]
        return out

    quiet = children(7)
    stop = threading.Event()

    def noise():
        while not stop.is_set():
            random.random()

    threads = [threading.Thread(target=noise) for _ in range(2)]
    for t in threads:
        t.start()
    try:
        busy = [children(7) for _ in range(5)]
    finally:
        stop.set()
        for t in threads:
            t.join()
    assert all(b == quiet for b in busy)
    random.seed(7)  # and the draws are the ones the global generator seeded alike gives (archives unchanged)
    with python_random(7):
        assert mutate_ar(parents[0], 1.0, 0.25, 10.0).ar == _global_mutate_ar(parents[0])


def _global_mutate_ar(c):
    from deap import tools

    random.seed(7)
    ar = list(c.ar)
    tools.mutGaussian(ar, 0.0, 0.25 * 10.0, 1.0 / len(ar))
    return [max(0.0, g) for g in ar]
