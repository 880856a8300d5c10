"""The EA's archive: selection from every individual, age and running mean, determinism, bad files."""

import json
import sqlite3

import numpy as np
import pytest

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.evolution.archive import Archive, archive_path, content_digest
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep
from spoc_fleet.evolution.selection import select_nsga2, select_nsga2_full
from evolution_helpers import cli, short_mission_file, small_experiment  # noqa: F401  (a fixture)


def feed(run, values_of):
    """Store hand-made objective values for the pending runs: values_of(individual_id, generation) -> (a, m, c)."""
    reqs = run.pending()
    vals = np.array([values_of(r.individual_id, r.generation) for r in reqs], float)
    run.record(reqs, (vals[:, 0], vals[:, 1], vals[:, 2], np.zeros(len(reqs), bool), np.zeros(len(reqs), bool),
                      np.zeros(len(reqs))))
    return run.close()


def test_nsga2_on_a_prefiltered_archive_equals_deap_on_all(rng):
    for trial in range(20):
        n = int(rng.integers(5, 300))
        vals = np.column_stack([rng.integers(0, 8, n), rng.random(n).round(1), rng.integers(1, 5, n)]).astype(float)
        k = int(rng.integers(1, min(n, 12)))
        objs = ("aggregation", "motion", "age")
        assert select_nsga2(vals, k, objs) == select_nsga2_full(vals, k, objs)


def test_running_mean_and_age(tmp_path, short_mission_file):
    run = EvolutionRun.start(tmp_path / "r", small_experiment(short_mission_file, generations=5))
    script = {0: 1.0, 1: 2.0, 2: 6.0, 3: 3.0, 4: 3.0}  # aggregation per generation, same for everyone
    for g in range(5):
        feed(run, lambda iid, gen: (script[gen], 0.5, 1.0))
    con = run.archive.con
    for iid, age, agg in con.execute("SELECT id, age, fit_aggregation FROM individuals WHERE age > 0"):
        evals = [r[0] for r in con.execute("SELECT generation FROM evaluations WHERE individual_id=? ORDER BY "
                                           "generation", (iid,))]
        assert age == len(evals)
        assert agg == pytest.approx(np.mean([script[g] for g in evals]))
    # someone was re-evaluated at least 3 times (parents go back into the population)
    assert con.execute("SELECT MAX(age) FROM individuals").fetchone()[0] >= 3
    # population snapshot = effective fitness at that generation
    row = con.execute("SELECT p.age, p.fit_aggregation FROM population p WHERE generation=2 AND role='parent' "
                      "ORDER BY slot").fetchone()
    assert row[0] >= 2


def test_parents_come_from_the_whole_archive(tmp_path, short_mission_file):
    run = EvolutionRun.start(tmp_path / "r", small_experiment(short_mission_file, generations=3))
    first_pop = [iid for _, iid, _ in run.archive.population(0)]
    star = first_pop[4]
    # generation 0: individual `star` is far better than anyone; it is kept as a parent, then (gen 1)
    # everyone else in the population is mediocre, so it must be re-selected from the archive
    s0 = feed(run, lambda iid, g: (0.1, 0.99, 1.0) if iid == star else (100.0, 0.1, 50.0))
    assert star in s0.parents
    s1 = feed(run, lambda iid, g: (0.1, 0.99, 1.0) if iid == star else (90.0, 0.2, 40.0))
    assert star in s1.parents
    e = run.evo
    assert len(s1.parents) == e.parents == 3
    pop2 = run.archive.con.execute("SELECT role, COUNT(*) FROM population WHERE generation = 2 GROUP BY role")
    roles = dict(pop2.fetchall())
    assert roles["parent"] == 3 and roles["offspring"] + roles.get("clone", 0) == 7
    # offspring record their parents, the phase and the operator
    kids = run.archive.con.execute("SELECT parent1, parent2, phase_born, operator, generation_born FROM individuals "
                                   "WHERE generation_born = 2").fetchall()
    assert len(kids) == roles["offspring"]
    # a child with the genes of an archive member is that member again (same id, older birth)
    for (born,) in run.archive.con.execute("SELECT i.generation_born FROM population p JOIN individuals i ON "
                                           "i.id = p.individual_id WHERE p.generation = 2 AND p.role = 'clone'"):
        assert born < 2
    shas = [r[0] for r in run.archive.con.execute("SELECT genome_sha256 FROM individuals")]
    assert len(shas) == len(set(shas))
    for p1, p2, phase, op, born in kids:
        assert p1 in s1.parents and p2 in s1.parents and p1 != p2
        assert phase == "sensor" and op.startswith("cxTwoPoint(sensors)")


def test_same_seed_same_archive_other_seed_other_archive(tmp_path, short_mission_file):
    digests = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        run = EvolutionRun.start(tmp_path / name, small_experiment(short_mission_file, seed=seed, generations=3))
        with Evaluator(workers=1) as ev:
            run_lockstep([run], ev)
        run.archive.close()
        digests.append(content_digest(archive_path(tmp_path / name)))
    assert digests[0] == digests[1]
    assert digests[0]["evaluations"] != digests[2]["evaluations"]
    assert len(digests[0]["evaluations"]) == 3 * 10


def test_extending_a_run_equals_running_it_long(tmp_path, short_mission_file, short_mission):
    long = EvolutionRun.start(tmp_path / "long", small_experiment(short_mission_file, generations=4))
    short = EvolutionRun.start(tmp_path / "short", small_experiment(short_mission_file, generations=2))
    with Evaluator(workers=1) as ev:
        run_lockstep([long, short], ev)
        short.archive.close()
        # editing the mission file meanwhile does not change the resumed run: it flies the stored mission
        short_mission_file.write_text(short_mission.with_changes(scenario={"leader_force_n": 3.0}).to_toml())
        short = EvolutionRun.start(tmp_path / "short", small_experiment(short_mission_file, generations=4), resume=True)
        run_lockstep([short], ev)
    assert content_digest(long.archive.path) == content_digest(short.archive.path)


def test_corrupt_and_foreign_databases_are_refused(tmp_path):
    junk = tmp_path / "junk" / "archive.sqlite"
    junk.parent.mkdir()
    junk.write_bytes(b"this is not a database at all" * 100)
    foreign = tmp_path / "foreign" / "archive.sqlite"
    foreign.parent.mkdir()
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE people (name TEXT)")
    con.commit()
    con.close()
    for path, words in ((junk, "not an SQLite database"), (foreign, "not a SPOC archive")):
        with pytest.raises(SpocInputError, match=words):
            Archive.open(path)
        r = cli("evolve", "--out", path.parent, "--resume", "--generations", "2")
        assert r.returncode == 2, r.stderr
        assert words in r.stderr and "Traceback" not in r.stderr


def test_damaged_archive_page_is_refused(tmp_path, short_mission_file):
    run = EvolutionRun.start(tmp_path / "r", small_experiment(short_mission_file, generations=2))
    with Evaluator(workers=1) as ev:
        run_lockstep([run], ev)
    run.archive.con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    run.archive.close()
    p = archive_path(tmp_path / "r")
    data = bytearray(p.read_bytes())
    page = 4096
    for i in range(2 * page + 200, min(len(data), 5 * page)):  # scribble over b-tree pages
        data[i] = (data[i] * 7 + 13) % 256
    p.write_bytes(bytes(data))
    r = cli("evolve", "--out", tmp_path / "r", "--resume")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "archive" in r.stderr and "Traceback" not in r.stderr


def test_resume_refuses_other_settings_and_new_run_refuses_existing(tmp_path, short_mission_file):
    out = tmp_path / "r"
    run = EvolutionRun.start(out, small_experiment(short_mission_file, generations=1))
    run.archive.close()
    r = cli("evolve", "--out", out, "--mission", short_mission_file, "--swarm", "4", "--generations", "1")
    assert r.returncode == 2 and "--resume" in r.stderr
    r = cli("evolve", "--out", out, "--resume", "--mission", short_mission_file, "--swarm", "4", "--seed", "9")
    assert r.returncode == 2 and "seed" in r.stderr


@pytest.mark.parametrize("text, field", [
    ('schema = "spoc.experiment/1"\n[evolution]\npopulation = 2\n', "evolution.population"),
    ('schema = "spoc.experiment/1"\n[evolution]\nmutation_rate = 1.5\n', "evolution.mutation_rate"),
    ('schema = "spoc.experiment/1"\n[evolution]\nar_function = "IV"\n', "evolution.ar_function"),
    ('schema = "spoc.experiment/1"\n[evolution]\nreevaluation_rate = "1/20"\n', "evolution"),
    ('schema = "spoc.experiment/1"\n[evolution]\npopulaton = 10\n', "evolution.populaton"),
    ('schema = "spoc.experiment/1"\nbackend = "gazebo"\n', "backend"),
    ('schema = "spoc.experiment/1"\nmission = "nowhere.toml"\n', "mission"),
    ('schema = "spoc.mission/1"\n', "schema"),
    ('[evolution\n', "(file)"),
])
def test_bad_experiment_files_exit_2_naming_the_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = cli("evolve", "--experiment", p, "--out", tmp_path / "out")
    assert r.returncode == 2, r.stdout + r.stderr
    assert field in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out" / "archive.sqlite").exists()


def test_evolve_command_writes_front_genomes(tmp_path, short_mission_file):
    out = tmp_path / "run"
    r = cli("evolve", "--out", out, "--mission", short_mission_file, "--swarm", "4", "--generations", "3",
            "--ar", "II", "--init-range", "25", "--seed", "2", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "non-dominated set" in r.stdout
    files = sorted((out / "front").glob("*.genome.json"))
    assert files
    g = json.loads(files[0].read_text())
    assert g["schema"] == "spoc.genome/2" and g["ar_function"] == "II"
    assert g["meta"]["experiment"] == "ARII 4 25" and "fitness" in g["meta"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == "spoc.evolution-summary/1" and summary["counts"]["evaluations"] == 30
    meta = Archive.open(archive_path(out)).meta()
    assert meta["schema"] == "spoc.archive/3" and meta["experiment"]["evolution"]["init_range"] == 25


def test_front_ranks_match_brute_force(rng):
    from spoc_fleet.evolution.selection import front_ranks

    for _ in range(30):
        n = int(rng.integers(1, 120))
        v = np.column_stack([rng.integers(0, 6, n), rng.integers(0, 6, n), rng.integers(0, 4, n)]).astype(float)
        w = v * np.array([-1.0, 1.0, 1.0])
        dom = (w[:, None] >= w[None]).all(-1) & (w[:, None] > w[None]).any(-1)
        expect = np.full(n, -1)
        left = np.ones(n, bool)
        r = 0
        while left.any():
            now = left & ~(dom & left[:, None]).any(0)
            expect[now] = r
            left &= ~now
            r += 1
        assert (front_ranks(v, [-1.0, 1.0, 1.0]) == expect).all()


def test_resume_with_more_generations_keeps_stored_settings(tmp_path, short_mission_file):
    out = tmp_path / "r"
    r = cli("evolve", "--out", out, "--mission", short_mission_file, "--swarm", "4", "--ar", "I", "--generations", "1",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    r = cli("evolve", "--out", out, "--resume", "--generations", "2", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "resuming at generation 2" in r.stdout and "ARI 4 10" in r.stdout
    con = sqlite3.connect(archive_path(out))
    assert con.execute("SELECT COUNT(*) FROM generations").fetchone()[0] == 2
