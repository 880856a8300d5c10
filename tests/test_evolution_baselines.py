"""Baselines at SPOC's budget: random search and plain NSGA-II, equal evaluation counts, bad input."""

import json
import sqlite3

import numpy as np
from evolution_helpers import cli, short_mission_file, small_experiment  # noqa: F401  (a fixture)

from spoc_fleet.evolution.archive import Archive
from spoc_fleet.evolution.baselines import like, open_baseline, study_plan
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep
from spoc_fleet.evolution.selection import select_nsga2


def experiment(mission_file, **evo):
    return small_experiment(mission_file, **{"generations": 3, **evo})


def feed(run, rng):
    """Store random objective values for the pending runs, then close the generation."""
    reqs = run.pending()
    n = len(reqs)
    run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool)))
    return run.close()


def n_evaluations(folder):
    con = sqlite3.connect(folder / "archive.sqlite")
    try:
        return con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
    finally:
        con.close()


def test_baselines_use_exactly_the_spoc_runs_evaluations(tmp_path, short_mission_file):
    """The budget is SPOC's evaluation count, re-evaluations included, and both baselines spend exactly it."""
    spoc = EvolutionRun.start(tmp_path / "spoc", experiment(short_mission_file))
    with Evaluator(workers=1) as ev:
        run_lockstep([spoc], ev)
    spoc.archive.close()
    reevaluated = sqlite3.connect(tmp_path / "spoc" / "archive.sqlite").execute(
        "SELECT COUNT(*) FROM population WHERE role = 'parent' AND generation < 3").fetchone()[0]
    assert reevaluated == 2 * 3  # M = 3 parents in generations 1 and 2: part of the budget
    (t,) = like(tmp_path / "spoc")
    assert t.budget == n_evaluations(tmp_path / "spoc") == 30
    for method in ("random", "nsga2"):
        r = cli("baseline", method, "--like", tmp_path / "spoc", "--out", tmp_path / method, "--workers", "1")
        assert r.returncode == 0, r.stderr
        assert n_evaluations(tmp_path / method) == 30
        a = Archive.open(tmp_path / method / "archive.sqlite", readonly=True)  # the same schema, readable
        meta = a.meta()
        assert meta["experiment"]["evolution"]["algorithm"] == method
        assert meta["mission"] == Archive.open(tmp_path / "spoc" / "archive.sqlite", readonly=True).meta()["mission"]
        assert (tmp_path / method / "summary.json").exists()
        a.close()
    # a budget that is no multiple of the population: the last generation is smaller
    r = cli("baseline", "random", "--like", tmp_path / "spoc", "--out", tmp_path / "b25", "--budget", "25",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert n_evaluations(tmp_path / "b25") == 25


def test_random_search_draws_every_member_fresh(tmp_path, short_mission_file, rng):
    e = experiment(short_mission_file, algorithm="random", generations=4)
    run = EvolutionRun.start(tmp_path / "r", e)
    for _ in range(4):
        s = feed(run, rng)
        assert s.parents == []
    con = run.archive.con
    assert con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0] == 40
    assert {r for (r,) in con.execute("SELECT DISTINCT operator FROM individuals")} == {"random"}
    assert con.execute("SELECT MAX(age) FROM individuals").fetchone()[0] == 1  # nobody evaluated twice
    assert {r for (r,) in con.execute("SELECT DISTINCT role FROM population")} == {"initial"}
    for (gj,) in con.execute("SELECT genome FROM individuals"):
        g = json.loads(gj)
        assert 0 <= g["pa"] <= 10 and 0 <= g["pb"] <= 10 and len(g["sensors"]) == 16


def test_plain_nsga2_keeps_n_survivors_without_archive_or_age(tmp_path, short_mission_file, rng):
    e = experiment(short_mission_file, algorithm="nsga2", generations=5)
    run = EvolutionRun.start(tmp_path / "n", e)
    survivors: list[int] = []
    for g in range(5):
        pop = [iid for _, iid, _ in run.archive.population(g)]
        s = feed(run, rng)
        pool = sorted(set(pop) | set(survivors))  # the previous survivors + this generation, not the archive
        rows = {r[0]: r for r in run.archive.evaluated()}
        vals = np.array([[rows[i][2], rows[i][3]] for i in pool])
        assert s.parents == [pool[k] for k in select_nsga2(vals, 10, ("aggregation", "motion"))]
        survivors = s.parents
        roles = {r for (r,) in run.archive.con.execute("SELECT role FROM population WHERE generation = ?", (g + 1,))}
        assert "parent" not in roles  # nobody is carried over to be re-evaluated
    ops = {r for (r,) in run.archive.con.execute("SELECT operator FROM individuals WHERE generation_born > 0")}
    assert ops <= {"cxTwoPoint(sensors)", "cxTwoPoint(sensors)+mutGaussian", "cxOnePoint(ar)",
                   "cxOnePoint(ar)+mutGaussian"}


def test_study_plan_gives_every_method_the_same_budget():
    from spoc_fleet.core.mission import default_mission_path

    plan = study_plan(default_mission_path().parent / "experiments" / "thesis-main.toml", 3,
                      ("spoc", "random", "nsga2"), generations=7)
    assert len(plan) == 3 * 18 * 3
    budget = {}
    for p in plan:
        budget.setdefault((p["configuration"], p["replicate"]), set()).add(p["experiment"].evolution.evaluations)
    assert all(b == {70} for b in budget.values())
    spoc_seeds = [p["seed"] for p in plan if p["method"] == "spoc"]
    assert len(set(spoc_seeds)) == len(spoc_seeds)  # independent runs


def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, short_mission_file):
    spoc = EvolutionRun.start(tmp_path / "spoc", experiment(short_mission_file, generations=1))
    spoc.archive.close()  # made, but no generation finished: a budget of 0
    (tmp_path / "plain").mkdir()
    (tmp_path / "fake").mkdir()
    (tmp_path / "fake" / "archive.sqlite").write_text("not a database")
    cases = [
        (("--like", tmp_path / "plain"), "not an archive"),
        (("--like", tmp_path / "fake"), "not an SQLite database"),
        (("--like", tmp_path / "nothing-here"), "does not exist"),
        (("--like", tmp_path / "spoc"), "--budget: must be at least 1 evaluation (got 0)"),
        (("--like", short_mission_file), "schema must be"),
        (("--like", tmp_path / "spoc", "--budget", "0"), "--budget: must be at least 1 evaluation (got 0)"),
    ]
    for method in ("random", "nsga2"):
        for args, words in cases:
            out = tmp_path / f"out-{method}"
            r = cli("baseline", method, *args, "--out", out)
            assert r.returncode == 2, (args, r.stdout, r.stderr)
            assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
            assert not out.exists()
