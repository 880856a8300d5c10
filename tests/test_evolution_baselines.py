"""Baselines at SPOC's budget: random search and plain NSGA-II, equal evaluation counts, bad input."""

import json
import sqlite3

import numpy as np
import pytest
from evolution_helpers import campaign_file, cli, short_mission_file, small_experiment  # noqa: F401  (a fixture)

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
    run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool), np.zeros(n, bool),
                      np.zeros(n)))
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


def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, short_mission_file, capsys):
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
        for args, words in cases:  # in this process: no interpreter start-up per case
            out = tmp_path / f"out-{method}"
            code, err = run_main(capsys, "baseline", method, *args, "--out", out)
            assert code == 2, (args, err)
            assert words in err and len(err.strip().splitlines()) == 1, err
            assert not out.exists()
    r = cli("baseline", "random", "--like", tmp_path / "spoc", "--out", tmp_path / "o", "--budget", "0")  # the real CLI
    assert r.returncode == 2 and "--budget: must be at least 1" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def run_main(capsys, *args):
    """The CLI in this process: (exit status, stderr)."""
    from spoc_fleet.cli import main

    capsys.readouterr()
    try:
        main([str(a) for a in args])
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def test_hypervolume_over_evaluations_is_the_stored_one(tmp_path, short_mission_file, rng):
    from spoc_fleet.evolution.baselines import hypervolume_curve

    for method, budget in (("spoc", None), ("random", 27), ("nsga2", 23)):
        e = experiment(short_mission_file, algorithm=method, generations=3 if budget is None else -(-budget // 10),
                       budget=budget)
        run = EvolutionRun.start(tmp_path / method, e)
        while not run.done:
            feed(run, rng)
        x, y = hypervolume_curve(run.archive)
        stored = [r["hypervolume"] for r in run.archive.generation_rows()]
        assert y.tolist() == stored
        assert x.tolist() == {"spoc": [10, 20, 30], "random": [10, 20, 27], "nsga2": [10, 20, 23]}[method]


def test_method_statistics_names_the_winner():
    from spoc_fleet.evolution.compare import holm, method_statistics, vargha_delaney_a12

    rng = np.random.default_rng(5)
    results = []
    for (c, n), shift in ((("ARI 6 10", 6), 0.0), (("ARI 5 10", 5), 500.0)):  # listed out of order on purpose
        for m, mu in (("spoc", 5000 + shift), ("random", 5000.0)):
            results += [{"configuration": c, "ar_function": "I", "swarm_size": n, "init_range": 10.0, "method": m,
                         "final_hypervolume": float(rng.normal(mu, 50)), "archive_hypervolume": 0.0}
                        for _ in range(10)]
    st = method_statistics(results)
    a, b = st["experiments"]
    assert a["tests"]["random"]["p"] < 0.001 and a["tests"]["random"]["a12"] == 1.0
    assert b["tests"]["random"]["p"] > 0.01
    assert st["by_ar_function"]["I"]["random"]["spoc_better"] == 1
    assert st["by_ar_function"]["I"]["random"]["spoc_worse"] == 0
    assert vargha_delaney_a12([1, 2], [1, 2]) == 0.5
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def test_method_statistics_tests_the_best_success_rate_with_holm():
    """Cohesive flight is a result of its own: SPOC's best success rate per run against each baseline's."""
    from spoc_fleet.evolution.compare import method_statistics

    results = []
    for c, spoc_ok in (("ARI 7 10", [0.9, 0.8, 1.0, 0.9, 0.95, 0.85]), ("ARII 7 10", [0.0] * 6)):
        for m, rates in (("spoc", spoc_ok), ("random", [0.0] * 6)):
            results += [{"configuration": c, "ar_function": c.split()[0][2:], "swarm_size": 7, "init_range": 10.0,
                         "method": m, "final_hypervolume": 1.0,
                         "archive_hypervolume": 0.0, "best_success_rate": x} for x in rates]
    st = method_statistics(results)
    won, tied = (e["success_tests"]["random"] for e in st["experiments"])
    assert won["p"] < 0.01 and won["a12"] == 1.0 and won["p_holm"] == pytest.approx(min(1.0, 2 * won["p"]))
    assert tied["p"] == 1.0 and tied["p_holm"] == 1.0  # every run 0 % on both sides is no evidence either way
    assert st["experiments"][0]["methods"]["spoc"]["best_success_rate_median"] == pytest.approx(0.9)


@pytest.mark.slow
def test_study_compare_report_end_to_end(tmp_path, short_mission):
    """baseline study -> compare (hypervolume of each method, p-values) -> report (the comparison figures)."""
    camp = campaign_file(tmp_path, short_mission.with_changes(scenario={"swarm_size": 4}),
                         "population = 4\ngenerations = 2\nseed = 7", 'ar_function = ["I", "III"]\nswarm_size = [4]')
    out = tmp_path / "study"
    r = cli("baseline", "study", camp, "--out", out, "--seeds", "3", "--workers", "1")
    assert r.returncode == 0, r.stderr
    study = json.loads((out / "study.json").read_text())
    assert len(study["runs"]) == 2 * 3 * 3
    assert {n_evaluations(out / x["folder"]) for x in study["runs"]} == {8}  # equal budgets
    r = cli("compare", out, "--repeats", "2", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "p vs random" in r.stdout and "p vs nsga2" in r.stdout and "ARI 4 10" in r.stdout
    res = json.loads((out / "compare-methods.json").read_text())
    assert res["schema"] == "spoc.compare-methods/1" and res["hypervolume_ref"] == [10000.0, 0.0]
    for e in res["experiments"]:
        assert {m: d["runs"] for m, d in e["methods"].items()} == {"spoc": 3, "random": 3, "nsga2": 3}
        assert all(0 <= e["tests"][b]["p"] <= 1 for b in ("random", "nsga2"))
    r = cli("report", out)
    assert r.returncode == 0, r.stderr
    for f in ("methods_hypervolume.png", "methods_fronts.png", "methods_by_ar.png", "index.html"):
        assert (out / "report" / f).stat().st_size > 0
    # a single SPOC run beside a baseline made --like it
    one = out / "spoc" / "ARI-4-10-s0"
    r = cli("baseline", "random", "--like", one, "--out", tmp_path / "rnd", "--workers", "1")
    assert r.returncode == 0, r.stderr
    r = cli("report", one, "--baseline", tmp_path / "rnd")
    assert r.returncode == 0, r.stderr
    assert (one / "report" / "methods_hypervolume.png").exists()


def test_study_bad_input(tmp_path, capsys):
    from spoc_fleet.core.mission import default_mission_path

    camp = default_mission_path().parent / "experiments" / "thesis-main.toml"
    for args, words in ((("--seeds", "0"), "--seeds: must be at least 1"),
                        (("--methods", "random"), "--methods: needs spoc"),
                        (("--methods", "spoc,hillclimb"), "--methods: each must be one of"),
                        (("--generations", "0"), "--generations: must be at least 1")):
        code, err = run_main(capsys, "baseline", "study", camp, "--out", tmp_path / "s", *args)
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "s").exists()


def test_a_study_stopped_mid_way_is_cut_at_the_common_generation(tmp_path, short_mission_file, rng):
    """Runs one generation apart (a study killed while closing): every run is read after the same generation,
    with the front and hypervolume it had then."""
    from spoc_fleet.evolution.baselines import common_generation, run_result

    runs = {m: EvolutionRun.start(tmp_path / m, experiment(short_mission_file, algorithm=m, generations=4))
            for m in ("spoc", "random")}
    stored = {}
    for g in range(3):
        for m, run in runs.items():
            if g < 2 or m == "spoc":
                stored[(m, g)] = feed(run, rng).hypervolume
    assert common_generation([tmp_path / m for m in runs]) == 1
    for m in runs:
        r = run_result(tmp_path / m, upto=1)
        assert r["evaluations"].tolist() == [10, 20] and r["hypervolume"][-1] == stored[(m, 1)]
        from spoc_fleet.evolution.selection import hypervolume_2d

        hv = hypervolume_2d([d["aggregation"] for d in r["front"]], [d["motion"] for d in r["front"]])
        assert hv == pytest.approx(stored[(m, 1)])


def test_compare_methods_reevaluates_each_front(tmp_path, short_mission_file, rng):
    """In this process (the default suite): fronts re-evaluated on the simulator, a JSON-ready result."""
    from spoc_fleet.evolution.baselines import run_result
    from spoc_fleet.evolution.compare import compare_methods

    results = []
    for m in ("spoc", "random"):
        for k in range(2):
            run = EvolutionRun.start(tmp_path / f"{m}{k}", experiment(short_mission_file, algorithm=m, generations=2,
                                                                      seed=k))
            while not run.done:
                feed(run, rng)
            run.archive.close()
            results.append(dict(run_result(tmp_path / f"{m}{k}"), replicate=k))
    with Evaluator(workers=1) as ev:
        res = compare_methods(results, ev, repeats=1)
    json.dumps(res)
    (e,) = res["experiments"]
    assert e["methods"]["spoc"]["runs"] == 2 and e["methods"]["spoc"]["evaluations"] == [20]
    assert all(r["final_hypervolume"] >= 0 and all("mean" in m for m in r["front"]) for r in res["runs"])


PROBE_CHANGES = {  # probe file -> the settings it changes against the probes' control (and nothing else)
    "population-30": {"population": 30, "generations": 50},
    "sigma-0.1": {"mutation_scale": 0.1},
    "sigma-0.5": {"mutation_scale": 0.5},
    "penalty-strong": {},
}


@pytest.mark.parametrize("name", list(PROBE_CHANGES))
def test_setting_probes_change_one_setting_at_the_thesis_budget(name):
    """The shipped probes (README: which setting makes the difference) keep the full study's budget per run and
    change only the setting they name; the penalty probe changes only the mission's collision penalty."""
    from pathlib import Path

    from spoc_fleet.evolution.experiment import load_campaign

    probes = Path(__file__).parent.parent / "missions" / "experiments" / "probes"
    control, probe = (load_campaign(probes / f"{n}.toml") for n in ("reference", name))
    main = load_campaign(probes.parent / "thesis-main.toml").experiments()
    budget = {e.evolution.evaluations for e in main}
    assert {e.evolution.evaluations for e in probe.experiments()} == budget == {1500}
    a, b = control.evolution.model_dump(), probe.evolution.model_dump()
    assert {k: v for k, v in b.items() if a[k] != v} == PROBE_CHANGES[name]
    assert [e.label for e in probe.experiments()] == ["ARI 7 10", "ARII 7 10", "ARIII 7 10"]
    exp_c, exp_p = control.experiments()[0], probe.experiments()[0]
    mc, mp = exp_c.load_mission(), exp_p.load_mission()
    diff = {k: v for k, v in mp.scenario.model_dump().items() if mc.scenario.model_dump()[k] != v}
    assert diff == ({"penalty_minimised": 4.0, "penalty_maximised": 0.05} if name == "penalty-strong" else {})
    assert mc.model_dump(exclude={"scenario", "name", "description"}) == \
        mp.model_dump(exclude={"scenario", "name", "description"})
