"""The compiled episode against the simulator it replaced (tests/data/batch_reference.json, made by
tests/data/make_batch_reference.py at commit e1a239a): same model, proven.

The swarm is chaotic and the random draws are now counter-based, so runs are not comparable one by one;
their objectives over 200 seeds must agree in distribution (two-sample KS, p > 0.01 per objective), and
without any noise the two must fly the same trajectories for the first 3 s.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from sim_bridge.batch import simulate
from spoc_fleet.evaluation import run_seed
from spoc_fleet.core.genome import parse_genome

REF = json.loads((Path(__file__).parent / "data" / "batch_reference.json").read_text())
NAMES = sorted(REF["genomes"])


@pytest.fixture(scope="module")
def runs(mission):
    seeds = [run_seed(REF["seed"] + 1, r) for r in range(REF["runs"])]  # other seeds than the reference's
    out = {}
    for name in NAMES:
        g = parse_genome(REF["genomes"][name]["genome"])
        out[name] = simulate([g] * len(seeds), mission, seeds).objectives
    return out


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("objective", ["aggregation", "motion", "cohesion"])
def test_objectives_agree_in_distribution_with_the_old_simulator(runs, name, objective):
    ref = np.array(REF["genomes"][name][objective])
    new = getattr(runs[name], objective)
    p = stats.ks_2samp(ref, new).pvalue
    assert p > 0.01, f"{name} {objective}: KS p = {p:.2g} (old mean {ref.mean():.4g}, new {new.mean():.4g})"


@pytest.mark.parametrize("name", NAMES)
def test_collision_rate_agrees_with_the_old_simulator(runs, name):
    ref = np.array(REF["genomes"][name]["collided"], bool)
    new = runs[name].collided
    table = [[ref.sum(), (~ref).sum()], [new.sum(), (~new).sum()]]
    assert stats.fisher_exact(table).pvalue > 0.01, (name, ref.mean(), new.mean())


def test_the_reference_tells_swarms_apart(runs):
    """The KS test can fail: two of the reference genomes differ clearly in distribution."""
    a = np.array(REF["genomes"]["reference_III"]["aggregation"])
    assert stats.ks_2samp(a, runs["random_III"].aggregation).pvalue < 1e-6


@pytest.mark.parametrize("name", NAMES)
def test_calm_trajectories_match_the_old_simulator(mission, name):
    g = parse_genome(REF["genomes"][name]["genome"])
    got = simulate([g], mission.with_changes(**REF["calm_changes"]), [0]).positions_ned[0, :, :, :2]
    np.testing.assert_allclose(got, np.array(REF["genomes"][name]["calm_3s_positions_ne"]), atol=1e-6)
