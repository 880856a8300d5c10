"""Beyond the thesis: cohesion objective, Mann-Whitney selection, hypervolume per generation."""

import numpy as np
import pytest

from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep
from spoc_fleet.evolution.experiment import Experiment
from spoc_fleet.evolution.selection import hypervolume_2d, select_nsga2


def test_hypervolume_of_constructed_fronts():
    assert hypervolume_2d([1.0], [0.5], ref=(10.0, 0.0)) == pytest.approx(9 * 0.5)
    assert hypervolume_2d([1.0, 5.0], [0.5, 0.8], ref=(10.0, 0.0)) == pytest.approx(9 * 0.5 + 5 * 0.3)
    assert hypervolume_2d([11.0], [0.5], ref=(10.0, 0.0)) == 0.0  # outside the reference box


def test_cohesion_objective_changes_what_is_selected():
    # same aggregation and motion; only cohesion (minimised) separates rows 0 and 1; age equal
    vals = np.array([[1.0, 0.5, 9.0, 1], [1.0, 0.5, 1.0, 1], [2.0, 0.4, 5.0, 1]])
    assert select_nsga2(vals[:, [0, 1, 2, 3]], 1, ("aggregation", "motion", "cohesion", "age")) == [1]
    assert set(select_nsga2(vals[:, [0, 1, 3]], 2, ("aggregation", "motion", "age"))) == {0, 1}


@pytest.mark.parametrize("options", [{"cohesion_objective": True}, {"selection": "mann-whitney"}])
def test_runs_with_the_options(tmp_path, short_mission, options):
    mfile = tmp_path / "m.toml"
    mfile.write_text(short_mission.to_toml())
    exp = Experiment(mission=str(mfile)).with_evolution(swarm_size=3, generations=4, **options)
    run = EvolutionRun.start(tmp_path / "r", exp)
    with Evaluator(workers=1) as ev:
        run_lockstep([run], ev)
    rows = run.archive.generation_rows()
    assert len(rows) == 4 and all(r["hypervolume"] is not None and r["hypervolume"] >= 0 for r in rows)
    assert all(len(__import__("json").loads(r["parents"])) == 3 for r in rows)
    if options.get("cohesion_objective"):
        assert run.evo.objectives == ("aggregation", "motion", "cohesion")
        assert all(r["best_cohesion"] is not None for r in rows)
    front = run.front()
    assert front and all(d["age"] >= 1 for d in front)
