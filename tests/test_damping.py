"""The damping gene (issue 24): the control term, its file format, the stability it buys, the shipped genome."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spoc_fleet.core.behaviour import damped_force_scalar
from spoc_fleet.core.control import swarm_acceleration
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import GENOME_SCHEMA, copter_genes, genome_arrays, load_genome, parse_genome, reference_genome
from spoc_fleet.core.mission import load_mission
from spoc_fleet.feasibility import stability_bound_n_per_m, success_rates, uniform_genome

ROOT = Path(__file__).resolve().parent.parent
COHESIVE = ROOT / "missions" / "genomes" / "cohesive-ARI.json"
# genes hashes of the shipped references as spoc.genome/1 computed them (commit f4bdfca, before the damping gene)
V1_SHA256 = {"I": "306e04eff79b685383fe9e4d17a85f52eec94914edc0c11c137a6008673ce8c6",
             "II": "61bbc7dbd2d7e558179a8e5d5821b5f35ab32ddb5b7e9369d783b12d06845299",
             "III": "e8b89363190546498a132edb22d667ecf2d1d1eb34ed3531abdea23655041124"}


def test_damped_force_scalar_subtracts_damping_n_s_per_m_times_own_velocity_mps():
    assert damped_force_scalar(1.0, -2.0, 0.5, 4.0, 0.0) == (1.0, -2.0)
    fx, fy = damped_force_scalar(1.0, -2.0, 0.5, 4.0, 0.8)
    assert math.isclose(fx, 1.0 - 0.4) and math.isclose(fy, -2.0 - 3.2)


def test_swarm_acceleration_mps2_damps_the_copters_own_velocity(mission):
    """The agent's control law (the JSBSim backend and `fly --sim` fly it): no readings, no leader force, a
    copter moving north at 1 m/s with damping 1 N s/m brakes at 1 N / its mass; without damping nothing."""
    g = reference_genome("I")
    s = len(g.sensors)
    for damping, expected in ((0.0, 0.0), (1.0, -1.0)):
        genes = copter_genes(g.model_copy(update={"damping_n_s_per_m": damping}), mission)
        ax, ay = swarm_acceleration(genes, [7.0] * s, [False] * s, 0.0, False, mission, (1.0, 0.0))
        assert math.isclose(ax, expected / genes.mass_kg) and ay == 0.0


def test_a_version_1_genome_reads_as_damping_0_with_its_old_hash():
    for ar, sha in V1_SHA256.items():
        path = ROOT / "missions" / "genomes" / f"reference-AR{ar}.json"
        data = json.loads(path.read_text())
        assert data["schema"] == "spoc.genome/1" and "damping_n_s_per_m" not in data  # as version 1 wrote it
        g = load_genome(path)
        assert g.schema_ == GENOME_SCHEMA == "spoc.genome/2" and g.damping_n_s_per_m == 0.0 and g.sha256() == sha
        assert "damping_n_s_per_m" not in json.loads(g.to_json())  # an undamped genome's file keeps its genes
        assert g == reference_genome(ar).model_copy(update={"meta": g.meta})


def test_a_damped_genome_round_trips_and_its_hash_holds_the_damping():
    g = reference_genome("III").model_copy(update={"damping_n_s_per_m": 0.7})
    again = parse_genome(json.loads(g.to_json()))
    assert again.damping_n_s_per_m == 0.7 and again.sha256() == g.sha256() != reference_genome("III").sha256()
    with pytest.raises(SpocInputError, match="damping_n_s_per_m"):
        parse_genome({**json.loads(g.to_json()), "damping_n_s_per_m": -1.0})
    with pytest.raises(SpocInputError, match="damping_n_s_per_m"):  # a version 1 reader never knew the field
        parse_genome({**json.loads(g.to_json()), "schema": "spoc.genome/1", "damping_n_s_per_m": "x"})
    assert genome_arrays([g, reference_genome("III")], load_mission()).damping_n_s_per_m.tolist() == [0.7, 0.0]


def test_damping_raises_the_stability_bound_of_the_delayed_spring_n_per_m():
    """Measured first: the thesis model's loop (0.1 s latency, 0.3 s lag, 0.25 /s drag, 0.548 kg) is stable up to
    0.36 N/m without damping, 2.6 N/m with 1 N s/m; far too much damping alone is unstable again."""
    bound = [stability_bound_n_per_m(0.1, 0.3, 0.25, 0.548, c) for c in (0.0, 0.3, 1.0, 3.0)]
    assert 0.3 < bound[0] < 0.4 and 1.0 < bound[1] < 1.2 and 2.5 < bound[2] < 2.7 and bound[3] > 4.0
    assert stability_bound_n_per_m(0.1, 0.3, 0.25, 0.548, 8.0) < bound[0]


def _poles(k, c, latency_s=0.1, lag_s=0.3, drag_per_s=0.25, mass_kg=0.548):
    """Poles of m s (s + drag) (1 + s lag) + (k + c s) e^(-s latency) = 0, the delay as a (2, 2) Pade approximant."""
    t = latency_s
    num, den = np.array([t * t / 12, -t / 2, 1.0]), np.array([t * t / 12, t / 2, 1.0])
    plant = np.polymul(np.polymul([lag_s, 1.0], [mass_kg, mass_kg * drag_per_s, 0.0]), den)
    return np.roots(np.polyadd(plant, np.polymul([c, k], num)))


@pytest.mark.parametrize("damping_n_s_per_m", [0.3, 1.0])
def test_the_damped_bound_separates_stable_from_unstable_poles(damping_n_s_per_m):
    k = stability_bound_n_per_m(0.1, 0.3, 0.25, 0.548, damping_n_s_per_m)
    assert _poles(0.95 * k, damping_n_s_per_m).real.max() < 0 < _poles(1.05 * k, damping_n_s_per_m).real.max()


def test_damping_turns_the_colliding_genome_cohesive_in_the_batch_at_1_n(mission):
    """The same AR genes and sensors in the shipped thesis model (1 N leader, 7 copters): without damping every
    run collides; with the shipped genome's 1 N s/m every run is cohesive flight."""
    g = load_genome(COHESIVE)
    ok0, col0 = success_rates([g.model_copy(update={"damping_n_s_per_m": 0.0})], mission, 6)
    ok1, col1 = success_rates([g], mission, 6)
    assert ok0.mean() == 0 and col0.mean() >= 0.8
    assert ok1.mean() == 1 and col1.mean() == 0


def test_the_shipped_cohesive_genome_flies_cohesive_flight_in_at_least_90_percent_of_31_batch_runs(mission):
    g = load_genome(COHESIVE, mission.sensors)
    assert g.damping_n_s_per_m > 0 and g.meta["found_by"] and g.meta["mission"]
    ok, _ = success_rates([g], mission, 31, seed=31)  # seeds the search never saw
    assert ok.mean() >= 0.9
    assert g == uniform_genome("I", 16, 55.0, 7.65, 0.1, 2.5).model_copy(
        update={"damping_n_s_per_m": 1.0, "meta": g.meta})  # what its meta says it is


def test_the_default_genome_of_fly_sim_is_the_shipped_cohesive_one_and_installed(mission):
    from spoc_fleet.core.genome import default_genome_path

    p = default_genome_path()
    assert p.resolve() == COHESIVE.resolve() and load_genome(p, mission.sensors).damping_n_s_per_m > 0
    assert "genomes/*.json" in (ROOT / "pyproject.toml").read_text()  # package data: an installed copy has it


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_fly_sim_without_a_genome_flies_the_cohesive_genome_cohesively(tmp_path):
    """The README's first command: `fly --sim` with no --genome flies the shipped cohesive genome (7 copters, the
    thesis mission, 60 s) and the flight is cohesive flight; --reference flies the thesis's reference instead."""
    import subprocess
    import sys

    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--speed", "0", "--out", str(out)],
                       capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["genome_sha256"] == load_genome(COHESIVE).sha256() and s["copters"] == 7
    assert s["objectives"]["success"] and s["success_rate"] == 1.0 and not s["objectives"]["collided"]


def test_the_export_carries_the_damping_gene_and_undamped_sets_stay_the_listings(tmp_path, mission):
    """spoc-fork (what the simulated vehicle serves and the coordinator checks): SWARM_AP_DAMP in N s/m for a
    damped genome, absent for the thesis's references; the mounting sheet prints it."""
    import subprocess
    import sys

    from genome_export.params import genome_parameters

    names = [p.name for p in genome_parameters(reference_genome("III"), mission)]
    assert "SWARM_AP_DAMP" not in names and names[:5] == ["SWARM_AP_PRM_A", "SWARM_AP_PRM_B", "SWARM_AP_PRM_C",
                                                          "SWARM_AP_FUNC", "SWARM_N_SENSORS"]
    out = tmp_path / "copter.param"
    r = subprocess.run([str(Path(sys.executable).parent / "spoc-export"), "params", str(COHESIVE), "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = dict(line.split(",") for line in out.read_text().splitlines() if line and not line.startswith("#"))
    assert float(lines["SWARM_AP_DAMP"]) == load_genome(COHESIVE).damping_n_s_per_m == 1.0
    assert lines["SWARM_AP_FUNC"] == "0" and int(lines["SWARM_N_SENSORS"]) == 16
    sheet = tmp_path / "sheet.pdf"
    r = subprocess.run([str(Path(sys.executable).parent / "spoc-export"), "sheet", str(COHESIVE), "-o", str(sheet)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and sheet.read_bytes().startswith(b"%PDF"), r.stderr


def test_random_genome_draws_the_damping_gene_last_so_the_thesis_draw_is_unchanged(mission):
    from spoc_fleet.core.genome import random_genome

    a = random_genome(np.random.default_rng(5), mission.sensors, "III", 10.0)
    b = random_genome(np.random.default_rng(5), mission.sensors, "III", 10.0, damping_range_n_s_per_m=2.0)
    assert a.damping_n_s_per_m == 0.0 and 0.0 < b.damping_n_s_per_m < 2.0
    assert a == b.model_copy(update={"damping_n_s_per_m": 0.0})


def test_the_damping_gene_evolves_with_the_ar_genes_and_stays_out_when_not_asked(mission):
    from spoc_fleet.evolution.experiment import Evolution
    from spoc_fleet.evolution.operators import Chromosome, crossover_ar, make_toolbox, mutate_ar, python_random

    g = load_genome(COHESIVE)
    assert Chromosome.from_genome(g).ar == [g.pa, g.pb] and Chromosome.from_genome(g).to_genome().damping_n_s_per_m == 0
    c = Chromosome.from_genome(g, damping=True)
    assert c.ar == [g.pa, g.pb, 1.0] and c.to_genome() == g.model_copy(update={"meta": {}})
    other = Chromosome.from_genome(reference_genome("I"), damping=True)  # damping 0
    with python_random(3):
        kids = [crossover_ar(c, other) for _ in range(20)]
        moved = [mutate_ar(c, 1.0, 0.25, 1.0, 2.0) for _ in range(200)]
    assert {k[0].ar[2] for k in kids} == {0.0}  # one cut point of [Pa, Pb, damping]: the damping always swaps
    d = np.array([m.ar[2] for m in moved])
    assert (d >= 0).all() and 0.2 < np.mean(d != 1.0) < 0.5 and 0.3 < np.std(d[d != 1.0]) < 0.7  # P 1/3, sigma 0.5
    assert make_toolbox(Evolution(damping_init_range_n_s_per_m=2.0), mission.sensors).mutate_ar.keywords[
        "damping_range_n_s_per_m"] == 2.0
    with pytest.raises(ValueError, match="damping_init_range_n_s_per_m"):
        Evolution(damping_init_range_n_s_per_m=-1.0)


@pytest.mark.slow
def test_the_jsbsim_backend_flies_the_cohesive_genome_cohesively(mission):
    """One level down (FINken model + flight controller, the agent's control law): 3 of 3 runs cohesive flight."""
    from spoc_fleet.evaluation import evaluate

    rs = evaluate([load_genome(COHESIVE)], mission, repeats=3, seed=0, backend="jsbsim", workers=1)[0]
    assert not rs.collided.any() and rs.success.all()


def test_ideal_fidelity_divides_the_velocity_by_one_plus_the_damping(mission):
    """Single-integrator kinematics (velocity = force, 1 m/s per N): force - c v = v gives v = force / (1 + c)."""
    from sim_bridge.batch.simulator import simulate

    m = mission.with_changes(simulator={"fidelity": "ideal"}, scenario={"swarm_size": 1, "swarm_phase_s": 3.0})
    g = reference_genome("I")
    free, damped = (simulate([g.model_copy(update={"damping_n_s_per_m": c})], m, [1]).positions_ned[0, :, 0, :2]
                    for c in (0.0, 1.5))
    np.testing.assert_allclose(damped[-1] - damped[0], (free[-1] - free[0]) / 2.5, rtol=1e-9)
    assert np.linalg.norm(free[-1] - free[0]) > 2.0  # the lone leader moved (1 N for 3 s)
