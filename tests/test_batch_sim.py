import math

import numpy as np
import pytest

from sim_bridge.batch import formation, simulate
from spoc_fleet.core.genome import Genome, Sensor, random_genome, reference_genome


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


def test_memory_is_the_recording_only_at_any_batch_size(short_mission, ref3):
    """Counter-based draws: nothing drawn up front, so a batch holds little beyond its recorded positions."""
    import tracemalloc

    simulate([ref3], short_mission, [0])  # compiled before measuring
    for n in (4, 64):
        tracemalloc.start()
        r = simulate([ref3] * n, short_mission, list(range(n)))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 2 * r.positions_ned.nbytes + 2_000_000, (n, peak, r.positions_ned.nbytes)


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


# --- model switches (docs/fidelity.md's ablation) ---------------------------------------------------------------

def test_default_switches_are_the_thesis_model(mission):
    assert mission.simulator.model_switches == {}
    m = mission.with_changes(simulator={"sensing": "true-neighbours", "control": "velocity"})
    assert m.simulator.model_switches == {"sensing": "true-neighbours", "control": "velocity"}


def test_velocity_control_flies_at_force_times_gain(mission, ref3):
    m = calm(mission, control="velocity", velocity_gain_mps_per_n=0.8).with_changes(
        scenario={"swarm_size": 1, "swarm_phase_s": 10.0})
    v = np.diff(simulate([ref3], m, [0]).positions_ned[0, :, 0, :2], axis=0) * 10
    # a velocity loop settles where setpoint - v = drag v tau / 1: v = g F / (1 + drag tau)
    expected = 0.8 * m.scenario.leader_force_n / (1 + m.simulator.drag_per_s * m.simulator.velocity_time_constant_s)
    assert np.linalg.norm(v[-1]) == pytest.approx(expected, rel=1e-3)
    acc = simulate([ref3], calm(mission).with_changes(scenario={"swarm_size": 1, "swarm_phase_s": 10.0}), [0])
    assert np.linalg.norm(np.diff(acc.positions_ned[0, -2:, 0, :2], axis=0)) * 10 > 2 * expected


def test_true_neighbour_sensing_sees_inside_the_blind_strips(mission):
    """Two copters 0.3 m apart on a line between two cone axes: cones miss them, true neighbours do not."""
    s = tuple(Sensor(yaw_rad=k * math.pi / 8, fov_deg=22.5, range_m=7.0) for k in range(16))
    g = Genome(ar_function="I", pa=0.0, pb=1.0, sensors=s)  # pure repulsion
    m = calm(mission, latency_s=0.0).with_changes(scenario={"swarm_size": 2, "leader_force_n": 0.0,
                                                            "swarm_phase_s": 3.0}, vehicle={"collision_distance_m": 0.0})
    b = math.pi / 16  # halfway between the axes at 0 and 22.5 deg: the 7 cm strip no cone covers
    init = np.array([[0.0, 0.0, -5.0], [0.3 * math.cos(b), 0.3 * math.sin(b), -5.0]])
    cones = simulate([g], m, [0], initial_positions_ned=init).positions_ned[0]
    true = simulate([g], m.with_changes(simulator={"sensing": "true-neighbours"}), [0],
                    initial_positions_ned=init).positions_ned[0]
    np.testing.assert_array_equal(cones[-1], init)  # nobody sensed anybody
    assert np.linalg.norm(true[-1, 0] - true[-1, 1]) > 0.6


def test_reciprocal_sensing_gives_the_unseeing_copter_the_reaction(mission):
    """Copter 0 looks east at copter 1, which looks away: only reciprocal sensing moves copter 1."""
    g = Genome(ar_function="I", pa=1.0, pb=0.0, sensors=(Sensor(yaw_rad=math.pi / 2, fov_deg=30, range_m=7.0),))
    m = calm(mission, latency_s=0.0).with_changes(scenario={"swarm_size": 2, "leader_force_n": 0.0,
                                                            "swarm_phase_s": 1.5, "objective_window": 3})
    init = np.array([[0.0, 0.0, -5.0], [0.0, 3.0, -5.0]])
    one = simulate([g], m, [0], initial_positions_ned=init).positions_ned[0, -1]
    both = simulate([g], m.with_changes(simulator={"reciprocal_sensing": True}), [0],
                    initial_positions_ned=init).positions_ned[0, -1]
    np.testing.assert_array_equal(one[1], init[1])  # copter 1 sensed nothing
    assert one[0, 1] > 0.5 and both[1, 1] < 2.5
    assert (both[0, 1] + both[1, 1]) / 2 == pytest.approx(1.5)  # action = reaction: the pair's centre holds


def test_reciprocal_sensing_adds_nothing_when_both_see_each_other(mission):
    """Two copters facing each other both detect: the reactions are already felt, nothing is mirrored."""
    g = Genome(ar_function="I", pa=1.0, pb=0.5, sensors=(Sensor(yaw_rad=math.pi / 2, fov_deg=30, range_m=7.0),
                                                        Sensor(yaw_rad=3 * math.pi / 2, fov_deg=30, range_m=7.0)))
    m = calm(mission, latency_s=0.0).with_changes(scenario={"swarm_size": 2, "leader_force_n": 0.0,
                                                            "swarm_phase_s": 1.5, "objective_window": 3})
    init = np.array([[0.0, 0.0, -5.0], [0.0, 3.0, -5.0]])
    one = simulate([g], m, [0], initial_positions_ned=init).positions_ned[0]
    both = simulate([g], m.with_changes(simulator={"reciprocal_sensing": True}), [0],
                    initial_positions_ned=init).positions_ned[0]
    assert one[-1, 0, 1] > 0.1  # they did sense each other
    np.testing.assert_array_equal(both, one)


def test_held_ar3_repulsion_stays_at_its_peak_below_it():
    from spoc_fleet.core.behaviour import AR_III, ar3_repulsion_peak_m, ar_force, swarm_force

    g = reference_genome("III")
    pc = 3.5**2 / math.log(g.pb / g.pa)
    r_peak = ar3_repulsion_peak_m(np.array([g.pa]), np.array([g.pb]), np.array([pc]), 3.5)[0]
    grid = np.linspace(0.01, 3.5, 3000)
    assert r_peak == pytest.approx(grid[np.argmin(ar_force(AR_III, grid, g.pa, g.pb, pc))], abs=0.01)
    args = (np.array([AR_III]), np.array([g.pa]), np.array([g.pb]), np.array([pc]))
    close = np.array([[[0.2]]])
    fade = swarm_force(*args, close, np.array([[[True]]]), np.zeros((1, 1, 1)))[0, 0, 0]
    held = swarm_force(*args, close, np.array([[[True]]]), np.zeros((1, 1, 1)), min_reading_m=[r_peak])[0, 0, 0]
    assert held == pytest.approx(ar_force(AR_III, r_peak, g.pa, g.pb, pc)) and held < 5 * fade < 0


def test_the_reference_swarm_stops_colliding_only_when_damped_and_sensing_truly(mission, ref3):
    """docs/fidelity.md in one test: the same 7 reference AR III copters, 10 s, 4 seeds."""
    m = mission.with_changes(scenario={"swarm_phase_s": 10.0})
    clean = calm(m, sensing="true-neighbours", control="velocity", latency_s=0.0, response_lag_s=0.0)
    seeds = [0, 1, 2, 3]
    assert simulate([ref3] * 4, m, seeds).collided.all()
    assert not simulate([ref3] * 4, clean, seeds).collided.any()
    assert simulate([ref3] * 4, clean.with_changes(simulator={"sensing": "cones"}), seeds).collided.all()
    assert simulate([ref3] * 4, clean.with_changes(simulator={"control": "acceleration"}), seeds).collided.all()
