"""The lockstep world: N copters stepped together, formation start, determinism per seed, independence."""

import math

import numpy as np
import pytest

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import reference_genome
from sim_bridge.batch import formation
from sim_bridge.world import World


def fly_some(w, seconds=4.0):
    for k, v in enumerate(w.vehicles):
        assert v.arm()[0]
        assert v.takeoff(2.0 + 0.5 * k)[0]
    w.run_until(seconds)


def snapshot(w):
    return np.concatenate([np.concatenate([s.position_ned, s.velocity_ned, s.attitude_rpy_rad, s.body_rates_rad_s,
                                           [s.throttle]]) for s in w.states()])


def test_default_world_is_the_formation_on_the_ground(mission):
    w = World(reference_genome(), mission)
    assert len(w.vehicles) == mission.scenario.swarm_size == 7
    expected = formation(7, mission)
    expected[:, 2] = 0.0
    np.testing.assert_allclose(w.positions_ned(), expected, atol=0.01)
    assert w.positions_ned().shape == (7, 3) and w.yaws_rad().shape == (7,)
    np.testing.assert_allclose(w.yaws_rad(), math.radians(mission.scenario.initial_yaw_deg), atol=1e-6)
    assert [v.copter_id for v in w.vehicles] == list(range(7))
    assert all(v.mass_kg == pytest.approx(0.548, abs=1e-6) for v in w.vehicles)
    assert all(s.on_ground and not s.armed and s.mode == "idle" for s in w.states())


def test_vehicles_step_in_lockstep(mission):
    w = World(reference_genome(), mission, n_copters=3, physics_rate_hz=400.0)
    assert w.dt_s == pytest.approx(1 / 400)
    fly_some(w, 1.0)
    w.step(7)
    assert w.steps == 407
    assert w.time_s == pytest.approx(407 / 400)
    assert all(s.time_s == w.time_s for s in w.states())
    # every JSBSim instance has run exactly the world's steps
    assert all(v.fdm.fdm.get_sim_time() == pytest.approx(w.time_s, abs=1e-9) for v in w.vehicles)
    assert all(not s.on_ground for s in w.states())  # all of them took off in the same second


def test_same_seed_same_run_other_seed_other_gusts(mission):
    assert mission.simulator.gust_accel_sd_mps2 > 0  # the thesis mission asks for gusts
    runs = []
    for seed in (7, 7, 8):
        w = World(reference_genome(), mission, n_copters=3, seed=seed)
        fly_some(w)
        runs.append(snapshot(w))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[0] - runs[2]).max() > 1e-4


def test_calm_mission_has_no_randomness(mission):
    calm = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})
    a, b = World(reference_genome(), calm, n_copters=2, seed=1), World(reference_genome(), calm, n_copters=2, seed=2)
    fly_some(a)
    fly_some(b)
    np.testing.assert_array_equal(snapshot(a), snapshot(b))


def test_copters_are_independent(mission):
    """Commanding copter 0 does not change copter 1 (each has its own model, controller slot and gust)."""
    calm = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})
    worlds = [World(reference_genome(), calm, n_copters=2) for _ in range(2)]
    for w in worlds:
        fly_some(w, 5.0)
    worlds[0].vehicles[0].set_velocity_target([1.0, 0.0, 0.0])
    for w in worlds:
        w.step(400)
    s0 = [w.vehicles[0].state() for w in worlds]
    s1 = [w.vehicles[1].state() for w in worlds]
    assert s0[0].velocity_ned[0] > 0.9 and abs(s0[1].velocity_ned[0]) < 0.05
    np.testing.assert_array_equal(s1[0].position_ned, s1[1].position_ned)


def test_airborne_start_holds_the_batch_formation(mission):
    """The batch simulator's start (formation at take-off altitude): armed, holding, a few cm of sag."""
    init = formation(5, mission)
    w = World(reference_genome(), mission, n_copters=5, initial_positions_ned=init, seed=3)
    assert all(s.armed and s.mode == "hold" for s in w.states())
    w.run_until(3.0)
    assert np.abs(w.positions_ned() - init).max() < 0.15


def test_gusts_push_but_the_controller_holds(mission):
    """Gusts (OU, sd 0.15 m/s^2) move a hovering copter a little; it stays near its hold point."""
    gusty = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.5})
    w = World(reference_genome(), gusty, n_copters=1, initial_positions_ned=[[0, 0, -5.0]], seed=4)
    w.run_until(2.0)
    tilts = []
    for _ in range(100):
        w.step(4)
        tilts.append(np.abs(w.vehicles[0].state().attitude_rpy_rad[:2]).max())
    assert max(tilts) > math.radians(0.5)  # the gusts are felt (the attitude works against them)
    assert np.linalg.norm(w.positions_ned()[0] - [0, 0, -5.0]) < 0.3


@pytest.mark.parametrize("kw, field", [
    ({"physics_rate_hz": 100.0}, "physics_rate_hz"),
    ({"n_copters": 0}, "n_copters"),
    ({"n_copters": 2, "initial_positions_ned": [[0, 0, 0]]}, "initial_positions_ned"),
])
def test_bad_world_arguments(mission, kw, field):
    with pytest.raises(SpocInputError) as exc:
        World(reference_genome(), mission, **kw)
    assert exc.value.field == field


def test_bad_targets_are_input_errors(mission):
    w = World(reference_genome(), mission, n_copters=1)
    v = w.vehicles[0]
    v.arm()
    with pytest.raises(SpocInputError):
        v.set_acceleration_target([1.0, float("nan"), 0.0])
    with pytest.raises(SpocInputError):
        v.set_velocity_target([1.0, 0.0])
