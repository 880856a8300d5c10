"""The JSBSim evaluation backend: real JSBSim FINkens, their flight controller and the agent's control law."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.batch import formation, simulate as batch_simulate
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.backend import backend
from spoc_fleet.evaluation import BACKENDS, evaluate
from spoc_fleet.core.genome import Genome, Sensor, reference_genome


@pytest.fixture(scope="module")
def tiny(mission):
    """3 s swarm phase (31 samples, enough for the 25-sample window): the fastest mission the objectives accept."""
    return mission.with_changes(scenario={"swarm_phase_s": 3.0})


@pytest.fixture(scope="module")
def tiny_runs(tiny, ref3):
    """Seeds 11, 11, 12 in one call: determinism and seed dependence from one batch."""
    return backend("jsbsim").simulate([ref3, ref3, ref3], tiny, [11, 11, 12])


def test_registered_lazily_and_batch_path_stays_free_of_jsbsim():
    code = ("import sys; from spoc_fleet.evaluation import BACKENDS, evaluate; import spoc_fleet.cli; "
            "assert 'jsbsim' in BACKENDS; "
            "assert 'jsbsim' not in sys.modules and 'sim_bridge.jsbsim_backend' not in sys.modules, 'imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_trajectory_has_the_batch_shape_and_starts_at_the_formation(tiny, tiny_runs, ref3):
    batch = batch_simulate([ref3], tiny, [11])
    assert tiny_runs.positions_ned.shape[1:] == batch.positions_ned.shape[1:] == (31, 7, 3)
    np.testing.assert_allclose(tiny_runs.times_s, batch.times_s)
    assert tiny_runs.times_s[0] == 0.0 and tiny_runs.times_s[-1] == pytest.approx(3.0)
    start = tiny_runs.positions_ned[:, 0]  # (B, C, 3) at the start of the swarm phase
    want = formation(7, tiny)
    # the fleet's ready barrier (the agent's take-off check): within 0.25 m and 0.25 m/s of the altitude, then
    # held in offboard mode until the start; gusts during the take-off move them a few cm sideways
    assert np.abs(start[..., 2] - want[:, 2]).max() < 0.25
    assert np.linalg.norm(start[..., :2] - want[:, :2], axis=-1).max() < 0.15
    assert np.all(np.isfinite(tiny_runs.positions_ned))


def test_deterministic_per_seed(tiny_runs):
    p = tiny_runs.positions_ned
    np.testing.assert_array_equal(p[0], p[1])  # same seed, same flight, bit for bit
    assert np.abs(p[0] - p[2]).max() > 1e-3  # another seed: other gusts and sonar noise
    o = tiny_runs.objectives
    assert o.aggregation[0] == o.aggregation[1] and o.motion[0] == o.motion[1]


def test_no_sensors_no_force_followers_hold_and_leader_leaves(tiny):
    """With every sonar disabled only the leader's 1 N acts: the followers stay put, the leader flies north-east."""
    blind = Genome(ar_function="I", pa=2.0, pb=1.0, sensors=(Sensor(yaw_rad=-1.0, fov_deg=20.0, range_m=5.0),))
    r = backend("jsbsim").simulate([blind], tiny, [3])
    p = r.positions_ned[0]
    follower_drift = np.linalg.norm(p[-1, 1:, :2] - p[0, 1:, :2], axis=-1)
    assert follower_drift.max() < 0.3  # gusts only
    lead = p[-1, 0, :2] - p[0, 0, :2]
    heading = np.degrees(np.arctan2(lead[1], lead[0]))
    assert heading == pytest.approx(45.0, abs=5.0)
    # a = F/m = 1 N / 0.472 kg = 2.1 m/s^2 for 3 s: at least half of 0.5 a t^2 (lag and latency eat the rest)
    assert np.linalg.norm(lead) > 0.5 * 0.5 * (1.0 / blind.mass_kg(tiny.vehicle, tiny.sensors)) * 9
    assert not r.collided[0]


def test_collision_by_altitude_floor(tiny):
    """A copter below collision_min_altitude_m collides (thesis 6.1), with no copter near another."""
    blind = Genome(ar_function="I", pa=2.0, pb=1.0, sensors=(Sensor(yaw_rad=-1.0, fov_deg=20.0, range_m=5.0),))
    # the ready barrier lets a copter start up to 5 cm below 5 m, and it climbs into the altitude from below
    low = tiny.with_changes(scenario={"collision_min_altitude_m": 4.999})
    r = backend("jsbsim").simulate([blind], low, [5], swarm_size=2)
    assert (-r.positions_ned[0, ..., 2]).min() < 4.999
    assert r.collided[0] and r.first_collision_s[0] < 1.0
    assert r.objectives.motion[0] < 0.2 + 1e-9  # penalised
    far = tiny.with_changes(scenario={"collision_min_altitude_m": 0.0})
    assert not backend("jsbsim").simulate([blind], far, [5], swarm_size=2).collided[0]


def test_evaluate_through_the_api_matches_the_backend(tiny, ref3):
    (rs,) = evaluate([ref3], tiny, repeats=2, seed=4, backend="jsbsim", workers=1)
    direct = backend("jsbsim").simulate([ref3, ref3], tiny, rs.seeds)
    np.testing.assert_array_equal(rs.aggregation, direct.objectives.aggregation)
    assert rs.summary()["collision_rate"] in (0.0, 0.5, 1.0)


@pytest.mark.parametrize("change, field", [
    (dict(swarm_size=51), "swarm_size"),
    (dict(swarm_size=0), "swarm_size"),
])
def test_validate_rejects_swarm_sizes(tiny, ref3, change, field):
    with pytest.raises(SpocInputError) as e:
        backend("jsbsim").validate([ref3], tiny, change["swarm_size"])
    assert e.value.field == field


@pytest.mark.parametrize("switch", [{"sensing": "true-neighbours"}, {"control": "velocity"},
                                    {"reciprocal_sensing": True}, {"ar3_short_range": "held-at-peak"}])
def test_validate_rejects_the_batch_only_model_switches(tiny, ref3, switch):
    with pytest.raises(SpocInputError) as e:
        backend("jsbsim").validate([ref3], tiny.with_changes(simulator=switch))
    assert e.value.field == f"simulator.{next(iter(switch))}"


def test_validate_rejects_a_genome_too_heavy_to_fly(mission, ref3):
    heavy = mission.with_changes(sensors={"sensor_kg": 0.2})  # 16 sonars of 200 g: 3.7 kg on a 1.6 kg-lift frame
    with pytest.raises(SpocInputError, match="cannot fly"):
        backend("jsbsim").validate([ref3], heavy)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=180)


@pytest.mark.parametrize("mission_changes, extra, needle", [
    ({}, ["--swarm", "51"], "[1, 50]"),
    ({"vehicle": {"rotor_count": 6}}, [], "vehicle.rotor_count"),
    ({"sensors": {"sensor_kg": 0.2}}, [], "cannot fly"),
    ({}, ["--backend", "jsbsimm"], "--backend"),
])
def test_evaluate_backend_jsbsim_bad_input_exits_2(tmp_path, mission, mission_changes, extra, needle):
    m = tmp_path / "m.toml"
    m.write_text(mission.with_changes(**mission_changes).to_toml())
    g = tmp_path / "g.json"
    g.write_text(reference_genome("III").to_json())
    out = tmp_path / "r.csv"
    r = run_cli("evaluate", g, "--mission", m, "--backend", "jsbsim", "-n", "2", "--workers", "2",
                "--trajectory-out", out, *extra)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_evaluate_backend_jsbsim_cli_json(tmp_path, tiny):
    m = tmp_path / "m.toml"
    m.write_text(tiny.with_changes(scenario={"swarm_size": 3}).to_toml())
    g = tmp_path / "g.json"
    g.write_text(reference_genome("I").to_json())
    r = run_cli("evaluate", g, "--mission", m, "--backend", "jsbsim", "-n", "2", "--json", "--workers", "2")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["backend"] == "jsbsim" and d["swarm_size"] == 3 and len(d["runs"]["aggregation"]) == 2


@pytest.mark.slow
def test_reference_genome_objectives_fall_in_the_stated_band(mission, ref3):
    """The thesis scenario, 60 s, reference AR III (docs/reality-gap.md states this band and why).

    The 2.5 m ring lies well inside AR III's 3.5 m comfort distance and the leader's 1 N pushes it into the ring,
    so the neighbours are thrown at each other: every run collides within the first few seconds (the batch
    backend agrees). The collision penalty then scales motion by 0.2, and the copters, out of each other's 7 m
    sonar range, fly on straight (raw motion ~1): motion in [0.18, 0.20]. Nothing brakes a copter the controller's
    drag feed-forward lets coast, so they spread to 50-200 m from the centre: cohesion (x 1.8) in [80, 450] m.
    """
    r = backend("jsbsim").simulate([ref3, ref3], mission, [1, 2])
    o = r.objectives
    assert r.positions_ned.shape == (2, 601, 7, 3)
    assert np.all(o.collided) and np.all(r.first_collision_s < 10.0)
    assert np.all((o.motion >= 0.18) & (o.motion <= 0.20)), o.motion
    assert np.all((o.cohesion >= 80) & (o.cohesion <= 450)), o.cohesion
