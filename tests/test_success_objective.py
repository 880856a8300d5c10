"""The success objective (issue 24): each evaluation's cohesive-flight success in the archive (spoc.archive/2; /3 adds the flight score), its
running mean as an objective, the hypervolume over it, and the study's best success rate measured on runs of its own."""

import json
import re
import shutil
import sqlite3

import numpy as np
import pytest
from evolution_helpers import cli, short_mission_file, small_experiment  # noqa: F401  (a fixture)

from spoc_fleet.evolution.archive import MIGRATE_1_TO_2, SCHEMA_SQL, Archive
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun
from spoc_fleet.evolution.selection import hypervolume, hypervolume_2d, select_nsga2


def feed(run, success):
    """Store the same objective values for every pending run and the given success per slot; close it."""
    reqs = run.pending()
    n = len(reqs)
    ok = np.array([success(r.slot) for r in reqs], bool)
    run.record(reqs, (np.full(n, 5.0), np.full(n, 0.5), np.full(n, 2.0), np.zeros(n, bool), ok, ok.astype(float)))
    return run.close()


def test_the_success_objective_is_the_running_success_rate(tmp_path, short_mission_file):
    exp = small_experiment(short_mission_file, success_objective=True, generations=3)
    assert exp.evolution.objectives == ("aggregation", "motion", "success")
    assert small_experiment(short_mission_file).evolution.objectives == ("aggregation", "motion")  # thesis default
    run = EvolutionRun.start(tmp_path / "run", exp)
    stats = feed(run, lambda slot: slot == 0)  # only slot 0 flew cohesively
    assert stats.best["success"] == 1.0
    assert stats.hypervolume == pytest.approx((10000 - 5.0) * 0.5 * 1.0)  # (aggregation, motion, success) volume
    rows = {r[0]: r for r in run.archive.evaluated()}
    ok_id = run.archive.population(0)[0][1]
    assert rows[ok_id][5] == 1.0 and all(r[5] == 0.0 for i, r in rows.items() if i != ok_id)
    # all objectives but success are equal: SPOC's parents (objectives + age) are the cohesive one and, by crowding,
    # others; the cohesive individual is always among them
    assert ok_id in run.archive.parents(0)
    feed(run, lambda slot: False)  # re-evaluated parents fail now: the rate of the first one halves
    (rate,) = run.archive.con.execute("SELECT fit_success FROM individuals WHERE id = ?", (ok_id,)).fetchone()
    assert rate == 0.5
    run.archive.close()


def test_selection_and_hypervolume_maximise_success():
    values = np.array([[5.0, 0.5, 0.2], [5.0, 0.5, 0.9], [5.0, 0.5, 0.4]])
    assert select_nsga2(values, 1, ("aggregation", "motion", "success")) == [1]
    assert hypervolume([[1.0, 0.5, 0.5]], ("aggregation", "motion", "success"),
                       {"aggregation": 10.0, "motion": 0.0, "success": 0.0}) == pytest.approx(9 * 0.5 * 0.5)
    assert hypervolume([[1.0, 0.5, 0.0]], ("aggregation", "motion", "success"),
                       {"aggregation": 10.0, "motion": 0.0, "success": 0.0}) == 0.0  # never cohesive: no volume
    assert hypervolume_2d([1.0, 5.0], [0.5, 0.8], ref=(10.0, 0.0)) == pytest.approx(9 * 0.5 + 5 * 0.3)


def _old_sql(version: int) -> str:
    """The schema as spoc.archive/`version` wrote it: /1 without success and score, /2 without score."""
    drop = ("score", "success") if version == 1 else ("score",)
    lines = [ln for ln in SCHEMA_SQL.splitlines()
             if not any(re.match(rf"\s*(fit_)?{c} (REAL|INTEGER)", ln) for c in drop)]
    return re.sub(r",(\s*--[^\n]*)?\n\)", r"\1\n)", "\n".join(lines))


def _old_archive(path, version=1):
    """An archive as spoc.archive/`version` wrote it, with one individual and one evaluation."""
    con = sqlite3.connect(path)
    old_sql = _old_sql(version)
    assert "score" not in old_sql and ("success" not in old_sql) == (version == 1)
    con.executescript(old_sql)
    con.execute(f"INSERT INTO meta VALUES ('schema', 'spoc.archive/{version}')")
    con.execute("INSERT INTO individuals (id, genome, genome_sha256, generation_born, phase_born, operator, n_sensors, "
                "age, fit_aggregation, fit_motion, fit_cohesion) VALUES (1, '{}', 'x', 0, 'init', 'random', 4, 1, "
                "2.0, 0.5, 1.0)")
    success = "" if version == 1 else ", 1"
    con.execute(f"INSERT INTO evaluations VALUES (0, 0, 1, 2.0, 0.5, 1.0, 0, 7, 'batch', NULL{success})")
    con.commit()
    con.close()


def test_a_version_1_archive_is_read_without_changing_it_and_migrated_when_opened_to_write(tmp_path):
    path = tmp_path / "archive.sqlite"
    _old_archive(path)
    before = path.read_bytes()
    a = Archive.open(path, readonly=True)  # report / compare: the file stays as it was
    assert a.meta()["schema"] == "spoc.archive/3"
    assert a.evaluated() == [(1, 1, 2.0, 0.5, 1.0, None, None)]
    assert a.histories([1])[1]["success"] == []  # not known, not "failed"
    a.close()
    assert path.read_bytes() == before
    a = Archive.open(path)  # resume: migrated in place, once
    cols = {r[1] for r in a.con.execute("PRAGMA table_info(evaluations)")}
    assert "success" in cols and a.meta()["schema"] == "spoc.archive/3"
    a.close()
    a = Archive.open(path)
    assert a.meta()["schema"] == "spoc.archive/3"
    a.close()
    assert len(MIGRATE_1_TO_2) == 3


def test_a_version_2_archive_gains_the_flight_score_columns_empty(tmp_path):
    path = tmp_path / "archive.sqlite"
    _old_archive(path, version=2)
    a = Archive.open(path)
    assert a.meta()["schema"] == "spoc.archive/3"
    assert a.con.execute("SELECT success, score FROM evaluations").fetchall() == [(1, None)]
    assert {"fit_score"} <= {r[1] for r in a.con.execute("PRAGMA table_info(individuals)")}
    a.close()


def test_the_best_success_rate_is_measured_on_runs_that_did_not_pick_it(tmp_path, short_mission_file):
    """The pick is the member with the best rate over the re-evaluations; its reported rate comes from `validate`
    further runs on other seeds, so a front of many members is not favoured by the maximum of noisy rates."""
    from spoc_fleet.evolution.baselines import run_result
    from spoc_fleet.evolution.compare import reevaluate_fronts

    rng = np.random.default_rng(0)
    run = EvolutionRun.start(tmp_path / "r", small_experiment(short_mission_file, success_objective=True,
                                                               generations=2))
    while not run.done:
        reqs = run.pending()
        n = len(reqs)
        run.record(reqs, (rng.uniform(0, 100, n), rng.uniform(0, 1, n), rng.uniform(0, 10, n), np.zeros(n, bool),
                          (ok := rng.uniform(size=n) < 0.5), ok.astype(float)))
        run.close()
    run.archive.close()
    picked, validated = dict(run_result(tmp_path / "r")), dict(run_result(tmp_path / "r"))
    assert picked["hypervolume_objectives"] == ["aggregation", "motion", "success"]
    with Evaluator(workers=1) as ev:
        reevaluate_fronts([picked], ev, repeats=2, seed=0, validate=0)
        reevaluate_fronts([validated], ev, repeats=2, seed=0, validate=3)
    best = max(m["mean"]["success"] for m in picked["front"])
    assert picked["best_success_rate"] == picked["front_best_success_rate"] == best
    assert validated["front_best_success_rate"] == best and validated["best_success_validation_runs"] == 3
    assert validated["best_success_rate"] * 3 == pytest.approx(round(validated["best_success_rate"] * 3))
    assert validated["best_success_pick"] in {m["id"] for m in validated["front"]}


def test_the_cli_options(tmp_path, short_mission_file):
    r = cli("evolve", "--out", tmp_path / "run", "--mission", short_mission_file, "--swarm", "4", "-g", "2",
            "--success", "--workers", "1")
    assert r.returncode == 0, r.stderr
    exp = json.loads(sqlite3.connect(tmp_path / "run" / "archive.sqlite").execute(
        "SELECT value FROM meta WHERE key = 'experiment'").fetchone()[0])
    assert exp["evolution"]["success_objective"] is True
    assert "success" in r.stdout
    front = json.loads((tmp_path / "run" / "summary.json").read_text())["front"]
    assert all(0.0 <= d["success"] <= 1.0 for d in front)
    shutil.rmtree(tmp_path / "run")
    r = cli("compare", tmp_path, "--baseline", tmp_path, "--validate", "-1")
    assert r.returncode == 2 and "--validate" in r.stderr
