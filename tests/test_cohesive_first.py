"""Cohesive-first selection, the flight score and the warm start (issue 24, docs/evolution.md "Cohesive-first")."""

import json
import math
import sqlite3

import numpy as np
import pytest
from evolution_helpers import cli, short_mission_file, small_experiment  # noqa: F401  (a fixture)
from test_objectives import HEADING, UNIT, swarm

from spoc_fleet.core.objectives import cohesive_flight, flight_score
from spoc_fleet.evolution.baselines import Template, baseline_experiment
from spoc_fleet.evolution.ea import EvolutionRun
from spoc_fleet.evolution.selection import select_cohesive_first


def graded(pos, collided=(False,), radius_m=7.0, follow=0.5, travel_m=7.0):
    return flight_score(pos, list(collided), HEADING, radius_m, follow, travel_m, 25)[0]


def test_the_flight_score_is_one_exactly_for_cohesive_flight_and_graded_below():
    pos = swarm()
    assert graded(pos) == 1.0 and cohesive_flight(pos, [False], HEADING, 7.0, 0.5, 7.0, 25)[0]
    assert graded(pos, collided=[True]) == 0.0
    # a ring 2.5 m wide scores 1; spread over the radius: 7 / 10 for a 10 m ring, 7 / 14 for a 14 m ring
    assert graded(swarm(ring_m=10.0)) == pytest.approx(0.7) and graded(swarm(ring_m=14.0)) == pytest.approx(0.5)
    # half the travel required: 0.5 (12 m needed in 6 s at 2 m/s -> 6 m at 1 m/s of a 7 m minimum)
    assert graded(swarm(speed_mps=1.0), travel_m=12.0) == pytest.approx(0.5)
    assert graded(swarm(speed_mps=-2.0)) == 0.0  # backwards: no travel credit
    rng = np.random.default_rng(1)
    for _ in range(50):  # the score is 1 exactly when cohesive_flight says so, and in [0, 1) otherwise
        pos = swarm(ring_m=rng.uniform(1, 12), speed_mps=rng.uniform(-1, 3))
        pos[0, :, 0] += np.arange(pos.shape[1])[:, None] * rng.uniform(0, 0.3) * UNIT
        col = [bool(rng.uniform() < 0.2)]
        ok = cohesive_flight(pos, col, HEADING, 7.0, 0.5, 7.0, 25)[0]
        s = graded(pos, col)
        assert (s == 1.0) == ok and 0.0 <= s <= 1.0


def test_cohesive_first_takes_the_highest_flight_score_and_breaks_ties_by_nsga2():
    score = np.array([0.2, 1.0, 0.9, 1.0, 1.0, np.nan])
    # (aggregation, motion, age): among the tied at 1.0, row 4 is dominated by row 1 (same but older) and row 3
    values = np.array([[1, 1, 9], [5, 0.5, 9], [1, 1, 1], [2, 0.9, 1], [6, 0.4, 1], [0, 1, 9]], float)
    objs = ("aggregation", "motion", "age")
    assert select_cohesive_first(score, values, 2, objs) == [1, 3]
    assert sorted(select_cohesive_first(score, values, 4, objs)) == [1, 2, 3, 4]
    assert select_cohesive_first(score, values, 1, objs) in ([1], [3])
    assert 5 not in select_cohesive_first(score, values, 5, objs)  # unknown score (an old archive): last


def test_a_warm_start_draws_random_generations_then_selects_from_all(tmp_path, short_mission_file):
    exp = small_experiment(short_mission_file, generations=4, warm_start_generations=2, selection="cohesive-first",
                           success_objective=True)
    run = EvolutionRun.start(tmp_path / "r", exp)
    rng = np.random.default_rng(0)
    while not run.done:
        reqs = run.pending()
        n = len(reqs)
        score = rng.uniform(size=n)
        run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool),
                          score == 1.0, score))
        run.close()
        if run.generation == 2:  # the parents of generation 2: the best three by mean flight score of all 20
            best = run.archive.con.execute("SELECT id FROM individuals WHERE age > 0 ORDER BY fit_score DESC "
                                           "LIMIT 3").fetchall()
            assert sorted(run.archive.parents(1)) == sorted(i for (i,) in best)
    roles = run.archive.con.execute("SELECT generation, role FROM population ORDER BY generation, slot").fetchall()
    by_gen = {g: [r for gg, r in roles if gg == g] for g in range(4)}
    assert by_gen[0] == by_gen[1] == ["initial"] * 10  # the warm start: random genomes, nobody carried over
    assert by_gen[2][:3] == ["parent"] * 3 and "initial" not in by_gen[2]  # then SPOC's parents + offspring
    run.archive.close()


def test_baselines_are_textbook_whatever_spocs_options(short_mission_file):
    exp = small_experiment(short_mission_file, generations=6, warm_start_generations=2, selection="cohesive-first",
                           novel_children=True, restart_generations=3)
    for method in ("random", "nsga2"):
        e = baseline_experiment(Template(exp, exp.evolution.evaluations), method).evolution
        assert (e.selection, e.warm_start_generations, e.novel_children, e.restart_generations, e.evaluations) == \
            ("nsga2", 0, False, 0, 60)


def test_a_warm_start_must_leave_the_ea_a_generation(short_mission_file):
    with pytest.raises(Exception, match="warm_start_generations 4 leaves no generation"):
        small_experiment(short_mission_file, generations=4, warm_start_generations=4)
    assert math.isfinite(small_experiment(short_mission_file).evolution.warm_start_generations)


def _roles(tmp_path, name, mission_file, **evo):
    run = EvolutionRun.start(tmp_path / name, small_experiment(mission_file, generations=8, **evo))
    rng = np.random.default_rng(0)
    while not run.done:
        reqs = run.pending()
        n = len(reqs)
        run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool),
                          np.zeros(n, bool), rng.uniform(size=n)))
        run.close()
    roles = [r for (r,) in run.archive.con.execute("SELECT role FROM population WHERE generation < 8")]
    run.archive.close()
    return roles


def test_novel_children_are_never_clones_of_the_archive(tmp_path, short_mission_file):
    thesis = _roles(tmp_path, "thesis", short_mission_file)
    novel = _roles(tmp_path, "novel", short_mission_file, novel_children=True)
    assert thesis.count("clone") > 5  # the thesis's operators often give a parent back unchanged
    assert novel.count("clone") == 0 and novel.count("offspring") == 7 * 7 and novel.count("parent") == 3 * 7


def test_the_cli_options(tmp_path, short_mission_file):
    r = cli("evolve", "--out", tmp_path / "run", "--mission", short_mission_file, "--swarm", "4", "-g", "3",
            "--success", "--selection", "cohesive-first", "--warm-start", "1", "--novel-children", "--workers", "1")
    assert r.returncode == 0, r.stderr
    con = sqlite3.connect(tmp_path / "run" / "archive.sqlite")
    evo = json.loads(con.execute("SELECT value FROM meta WHERE key = 'experiment'").fetchone()[0])["evolution"]
    assert (evo["selection"], evo["warm_start_generations"], evo["novel_children"]) == ("cohesive-first", 1, True)
    scores = [s for (s,) in con.execute("SELECT score FROM evaluations")]
    assert len(scores) == 30 and all(0.0 <= s <= 1.0 for s in scores)  # every run's flight score is stored
    r = cli("evolve", "--out", tmp_path / "bad", "--mission", short_mission_file, "-g", "2", "--warm-start", "2")
    assert r.returncode == 2 and "warm_start_generations 2 leaves no generation" in r.stderr
    assert not (tmp_path / "bad" / "archive.sqlite").exists()
    r = cli("evolve", "--out", tmp_path / "bad", "--mission", short_mission_file, "--restart", "-1")
    assert r.returncode == 2 and "--restart: Input should be greater than or equal to 0 (got -1)" in r.stderr


def _fly(run, success_of):
    """Feed random objective values; success_of(generation) says whether every run of it was cohesive."""
    rng = np.random.default_rng(0)
    while not run.done:
        reqs = run.pending()
        n = len(reqs)
        ok = np.full(n, success_of(run.generation))
        run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool), ok,
                          np.where(ok, 1.0, rng.uniform(0, 0.9, n))))
        run.close()


def _random_generations(run) -> list[int]:
    return [g for g in range(run.evo.generations) if run._is_random(g)]


def test_a_restart_draws_random_generations_again_when_no_run_was_cohesive(tmp_path, short_mission_file):
    exp = small_experiment(short_mission_file, generations=10, warm_start_generations=2, restart_generations=2,
                           selection="cohesive-first")
    run = EvolutionRun.start(tmp_path / "never", exp)
    _fly(run, lambda g: False)
    assert _random_generations(run) == [0, 1, 4, 5, 8, 9]  # 2 random, 2 bred, no cohesive run: 2 random again ...
    # ... and after a restart the parents come only from what was born since
    first_new = run.archive.con.execute("SELECT MIN(id) FROM individuals WHERE generation_born >= 4").fetchone()[0]
    assert min(run.archive.parents(5)) >= first_new and min(run.archive.parents(7)) >= first_new
    run.archive.close()
    run = EvolutionRun.start(tmp_path / "found", exp)
    _fly(run, lambda g: g == 3)  # a cohesive generation in the epoch: no restart
    assert _random_generations(run) == [0, 1]
    run.archive.close()
