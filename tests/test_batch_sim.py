import math

import numpy as np
import pytest

from sim_bridge.batch import formation, simulate
from spoc_fleet.genome import Genome, Sensor, random_genome, reference_genome


def test_formation_is_the_thesis_one(mission):
    f = formation(7, mission)
    np.testing.assert_allclose(f[0], [0, 0, -mission.scenario.takeoff_altitude_m])
    np.testing.assert_allclose(np.linalg.norm(f[1:, :2], axis=1), 2.5)
    gaps = np.diff(np.unwrap(np.arctan2(f[1:, 1], f[1:, 0])))
    np.testing.assert_allclose(gaps, 2 * np.pi / 6)


def test_records_the_swarm_phase_at_the_record_rate(short_mission, ref3):
    r = simulate([ref3], short_mission, [0])
    assert r.positions_ned.shape == (1, 61, 7, 3)
    np.testing.assert_allclose(r.times_s, np.arange(61) / 10)
    np.testing.assert_allclose(r.positions_ned[0, 0], formation(7, short_mission))
    np.testing.assert_allclose(r.positions_ned[..., 2], -short_mission.scenario.takeoff_altitude_m)


def test_same_seed_is_bit_identical_and_other_seeds_differ(short_mission, ref3):
    a = simulate([ref3, ref3], short_mission, [5, 6])
    b = simulate([ref3, ref3], short_mission, [5, 6])
    np.testing.assert_array_equal(a.positions_ned, b.positions_ned)
    assert not np.array_equal(a.positions_ned[0], a.positions_ned[1])


def test_batch_equals_singles_with_mixed_ar_and_sensor_counts(short_mission):
    rng = np.random.default_rng(3)
    gs = [random_genome(rng, short_mission.sensors, ar) for ar in ("I", "II", "III", "I")]
    # fewer sensors: disable some in one genome, keep only five slots in another
    s = list(gs[1].sensors)
    s[2] = s[2].model_copy(update={"yaw_rad": 7.0})
    gs[1] = gs[1].model_copy(update={"sensors": tuple(s)})
    gs[3] = gs[3].model_copy(update={"sensors": gs[3].sensors[:5]})
    seeds = [11, 12, 13, 14]
    batch = simulate(gs, short_mission, seeds)
    for i, (g, sd) in enumerate(zip(gs, seeds)):
        single = simulate([g], short_mission, [sd])
        np.testing.assert_array_equal(batch.positions_ned[i], single.positions_ned[0])
        assert batch.collided[i] == single.collided[0]
        assert batch.objectives.aggregation[i] == single.objectives.aggregation[0]


def test_chunked_batches_equal_one_batch(short_mission, ref3, monkeypatch):
    import sim_bridge.batch.simulator as simmod

    whole = simulate([ref3] * 3, short_mission, [1, 2, 3])
    monkeypatch.setattr(simmod, "_MAX_DRAWS_PER_CHUNK", 1)  # one run per chunk
    parts = simulate([ref3] * 3, short_mission, [1, 2, 3])
    np.testing.assert_array_equal(whole.positions_ned, parts.positions_ned)
    np.testing.assert_array_equal(whole.objectives.motion, parts.objectives.motion)


def calm(mission, **sim):
    return mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0, **sim},
                                sensors={"noise_sd_m": 0.0, "noise_sd_fraction": 0.0, "dropout_probability": 0.0})


def test_lone_leader_accelerates_along_its_heading_to_the_speed_limit(mission, ref3):
    m = calm(mission).with_changes(scenario={"swarm_size": 1, "swarm_phase_s": 20.0})
    r = simulate([ref3], m, [0])
    p = r.positions_ned[0, :, 0, :2]
    v = np.diff(p, axis=0) * 10
    heading = math.degrees(math.atan2(v[-1, 1], v[-1, 0]))
    assert heading == pytest.approx(45.0, abs=1e-6)
    assert np.linalg.norm(v[-1]) == pytest.approx(m.simulator.max_speed_mps, rel=1e-3)
    # early on: a = F/m after the latency and lag
    a_expected = m.scenario.leader_force_n / ref3.mass_kg(m.vehicle, m.sensors)
    acc = np.linalg.norm(np.diff(v, axis=0) * 10, axis=1)
    assert acc[:1].max() < 0.6 * a_expected  # latency + lag: no full acceleration in the first 0.1 s
    assert acc[10:15].mean() == pytest.approx(a_expected, rel=0.25)  # ~1 s in: lag settled, drag still small


def test_latency_delays_the_response(mission, ref3):
    m = calm(mission).with_changes(scenario={"swarm_size": 1, "swarm_phase_s": 3.0})
    fast = simulate([ref3], m.with_changes(simulator={"latency_s": 0.0}), [0]).positions_ned[0, :, 0]
    slow = simulate([ref3], m.with_changes(simulator={"latency_s": 0.5}), [0]).positions_ned[0, :, 0]
    assert np.linalg.norm(fast[5, :2]) > 0
    assert np.linalg.norm(slow[5, :2]) == 0.0  # nothing happened yet after 0.5 s
    assert np.linalg.norm(slow[-1, :2]) < np.linalg.norm(fast[-1, :2])


def ideal(mission, **scenario):
    return mission.with_changes(simulator={"fidelity": "ideal"},
                                scenario={"leader_force_n": 0.0, "swarm_phase_s": 30.0, **scenario})


@pytest.mark.parametrize("ar, pa, pb, r_eq", [("I", 2.0, 1.0, math.sqrt(0.5)), ("II", 2.0, 3.0, 1.5),
                                              ("III", 1.0, 2.0, 3.5)])
def test_ideal_pair_settles_at_the_analytical_equilibrium(mission, ar, pa, pb, r_eq):
    g = Genome(ar_function=ar, pa=pa, pb=pb, sensors=())
    m = ideal(mission, swarm_size=2)
    init = np.array([[0.0, 0.0, -5.0], [2.5, 0.0, -5.0]])
    r = simulate([g], m, [0], initial_positions_ned=init)
    d = np.linalg.norm(r.positions_ned[0, -1, 0] - r.positions_ned[0, -1, 1])
    assert d == pytest.approx(r_eq, rel=1e-3)


def test_ideal_swarm_keeps_its_centre_and_aggregates(mission):
    """Gazi-Passino: with symmetric pairwise forces the centre of the swarm does not move."""
    g = Genome(ar_function="III", pa=1.0, pb=2.0, sensors=())
    m = ideal(mission, swarm_size=6)
    init = np.random.default_rng(0).uniform(-4, 4, (6, 3))
    init[:, 2] = -5.0
    r = simulate([g], m, [0], initial_positions_ned=init)
    centre = r.positions_ned[0, :, :, :2].mean(axis=1)
    np.testing.assert_allclose(centre, np.broadcast_to(centre[0], centre.shape), atol=1e-9)
    spread_start = np.linalg.norm(init[:, :2] - init[:, :2].mean(0), axis=1).std()
    assert r.objectives.aggregation[0] < spread_start**2
    assert not r.collided[0]


def test_ideal_mode_has_no_noise(mission):
    g = reference_genome("III")
    m = ideal(mission, swarm_phase_s=5.0)
    a = simulate([g], m, [1]).positions_ned
    b = simulate([g], m, [2]).positions_ned
    np.testing.assert_array_equal(a, b)


def test_collisions_are_detected_and_penalised(mission):
    """Two copters attracted head on with nothing to repel them collide."""
    g = Genome(ar_function="I", pa=5.0, pb=0.0, sensors=(Sensor(yaw_rad=math.pi / 2, fov_deg=60, range_m=7.0),
                                                        Sensor(yaw_rad=3 * math.pi / 2, fov_deg=60, range_m=7.0)))
    m = calm(mission).with_changes(scenario={"swarm_size": 2, "leader_force_n": 0.0, "swarm_phase_s": 10.0})
    init = np.array([[0.0, 0.0, -5.0], [0.0, 3.0, -5.0]])
    r = simulate([g], m, [0], initial_positions_ned=init)
    assert r.collided[0] and 0 < r.first_collision_s[0] < 10
    far = simulate([g], m.with_changes(vehicle={"collision_distance_m": 0.0}), [0], initial_positions_ned=init)
    assert not far.collided[0] and np.isnan(far.first_collision_s[0])
    assert r.objectives.motion[0] == pytest.approx(0.2 * far.objectives.motion[0])


def test_sensor_count_changes_behaviour(short_mission, ref3):
    blind = ref3.model_copy(update={"sensors": tuple(s.model_copy(update={"yaw_rad": -1.0}) for s in ref3.sensors)})
    r = simulate([blind], calm(short_mission).with_changes(scenario={"leader_force_n": 0.0}), [0])
    # nobody senses anything and nobody is pushed: the swarm hovers in place
    np.testing.assert_allclose(r.positions_ned[0, -1], r.positions_ned[0, 0], atol=1e-12)
