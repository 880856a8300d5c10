"""kill -9 in the middle of a generation, then --resume: nothing lost, nothing repeated, same archive."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib

import pytest
from evolution_helpers import campaign_file

from spoc_fleet.evolution.archive import archive_path, content_digest
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep
from spoc_fleet.evolution.experiment import Experiment
from spoc_fleet.core.mission import parse_mission

GENS, POP = 3, 30


def evolve_cmd(out, mission_file, *extra):
    return [sys.executable, "-m", "spoc_fleet", "evolve", "--out", str(out), "--mission", str(mission_file),
            "--swarm", "4", "--generations", str(GENS), "--population", str(POP), "--seed", "11",
            "--workers", "2", *extra]


def partial_generation(db):
    """(generation in progress, its evaluations stored) or None while nothing is readable."""
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.05)
        g = con.execute("SELECT COALESCE(MAX(generation) + 1, 0) FROM generations").fetchone()[0]
        n = con.execute("SELECT COUNT(*) FROM evaluations WHERE generation = ?", (g,)).fetchone()[0]
        con.close()
        return g, n
    except sqlite3.Error:
        return None


@pytest.fixture
def mission_file(tmp_path, short_mission):
    p = tmp_path / "short.toml"
    p.write_text(short_mission.with_changes(scenario={"swarm_phase_s": 12.0}).to_toml())
    return p


def test_sigkill_mid_generation_then_resume_equals_uninterrupted(tmp_path, mission_file):
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    exp = Experiment(mission=str(mission_file)).with_evolution(swarm_size=4, generations=GENS, population=POP, seed=11)
    run = EvolutionRun.start(ref, exp)  # the uninterrupted reference, in this process
    with Evaluator(workers=1) as ev:
        run_lockstep([run], ev)
    run.archive.close()

    proc = subprocess.Popen(evolve_cmd(cut, mission_file), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    db = archive_path(cut)
    killed_at = None
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        state = partial_generation(db) if db.exists() else None
        if state and state[0] >= 1 and 0 < state[1] < POP:  # some of generation g stored, not all
            os.kill(proc.pid, signal.SIGKILL)
            killed_at = state
            break
        time.sleep(0.002)
    proc.wait(timeout=60)
    assert killed_at is not None, "the run ended before a mid-generation kill could happen"
    assert proc.returncode == -signal.SIGKILL
    g, stored = killed_at
    after_kill = partial_generation(db)
    assert after_kill[0] == g and after_kill[1] >= stored  # committed evaluations survived the kill

    r = subprocess.run(evolve_cmd(cut, mission_file, "--resume"), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"resuming at generation {g + 1}" in r.stdout

    con = sqlite3.connect(db)
    # the evaluations stored before the kill were kept (session 1), only the missing ones were run again (session 2)
    sessions = dict(con.execute("SELECT session_id, COUNT(*) FROM evaluations WHERE generation = ? GROUP BY session_id",
                                (g,)).fetchall())
    assert sessions.get(1, 0) >= stored and sessions.get(2, 0) == POP - sessions[1]
    assert con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0] == GENS * POP
    con.close()
    assert content_digest(archive_path(ref)) == content_digest(db)


@pytest.mark.slow
def test_campaign_killed_at_random_moments_ends_with_the_same_archives(tmp_path, mission_file):
    import random

    gens, folders = 25, ("ARI-4-10", "ARI-4-25", "ARIII-4-10", "ARIII-4-25")
    camp = campaign_file(tmp_path, parse_mission(tomllib.loads(mission_file.read_text())),
                         f"generations = {gens}\npopulation = 12\nswarm_size = 4",
                         'ar_function = ["I", "III"]\ninit_range = [10, 25]', name="kills")
    base = [sys.executable, "-m", "spoc_fleet", "campaign", str(camp), "--workers", "2"]
    r = subprocess.run(base + ["--out", str(tmp_path / "ref")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "cut"

    def progress():
        """(closed generations over all experiments, evaluations stored) as far as readable now."""
        done = [partial_generation(archive_path(out / f)) for f in folders if archive_path(out / f).exists()]
        done = [d for d in done if d]
        return sum(d[0] for d in done), sum(d[1] for d in done)

    rnd = random.Random(7)
    thresholds = sorted(rnd.uniform(0.1, 0.9) * 4 * gens for _ in range(3))  # kill when the campaign passes these
    for threshold in thresholds:
        cmd = base + ["--out", str(out)] + (["--resume"] if (out / "campaign.json").exists() else [])
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.time() + 240
        while proc.poll() is None and time.time() < deadline:
            if progress()[0] >= threshold:
                os.kill(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.005)
        proc.wait(timeout=60)
        assert proc.returncode == -signal.SIGKILL, "the campaign ended before the kill"
        assert 0 < progress()[0] < 4 * gens
    r = subprocess.run(base + ["--out", str(out), "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for folder in folders:
        assert content_digest(archive_path(out / folder)) == content_digest(archive_path(tmp_path / "ref" / folder))
