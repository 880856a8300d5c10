"""The `ardupilot` backend: `evaluate --backend ardupilot --arducopter PATH` flies each run on real ArduCopter SITL
firmware (one per copter, one JSBSim world, the whole fleet stack); `calibrate --reality-gap N --arducopter PATH`
adds it as the top level of the reality gap. Bad input is one line, exit 2, nothing started."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from test_fly_arducopter import fake_binary, leftovers, mine

from spoc_fleet.core.backend import BACKENDS, backend
from spoc_fleet.core.episode import formation
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.mission import load_mission

REFERENCE = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"
MARK = "SPOC_TEST_ARDUPILOT_BACKEND"
SMALL = ["--set", "scenario.swarm_size=3", "--set", "scenario.swarm_phase_s=3"]  # 3 copters, 3 s swarm phase


def spoc(tmp_path, *args, timeout=1500, wait=True):
    argv = [sys.executable, "-m", "spoc_fleet", *map(str, args)]
    env = {k: v for k, v in os.environ.items() if k != "SPOC_ARDUCOPTER"}
    env[MARK] = str(tmp_path)
    if not wait:
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=env)


# ---- refused before anything starts (default suite) -----------------------------------------------------------
def test_the_backend_table_names_the_real_firmware_and_its_options(monkeypatch):
    info = BACKENDS["ardupilot"]
    assert info.per_run and info.starts_processes and info.options == ("arducopter", "pdef")
    assert info.max_workers == 1  # every run is N firmwares + world + agents: one at a time
    with pytest.raises(SpocInputError, match="--arducopter.*only with --backend ardupilot"):
        backend("batch", {"arducopter": "/bin/true"})
    monkeypatch.delenv("SPOC_ARDUCOPTER", raising=False)
    with pytest.raises(SpocInputError, match="--arducopter.*give --arducopter PATH"):
        backend("ardupilot", {}).validate([], load_mission(), 3)
    with pytest.raises(SpocInputError, match="--arducopter.*does not exist"):
        backend("ardupilot", {"arducopter": "/nonexistent/arducopter"}).validate([], load_mission(), 3)


def test_the_upper_levels_fly_only_genomes_whose_finken_file_builds_for_the_board(arducopter):
    """A random genome with more analog sonars than the Pixhawk's inputs has no stock FINken file: the simulated
    vehicle cannot serve it nor the firmware be given it. The reality gap draws past it; the backends refuse it."""
    from genome_export.params import genome_parameters
    from spoc_fleet.calibration import gap_genomes

    m = load_mission()
    plain, wired = gap_genomes(12, m, 0), gap_genomes(12, m, 0, wired=True)
    refused = []
    for g in plain:
        try:
            genome_parameters(g, m, "ardupilot")
        except SpocInputError as exc:
            refused.append((g, str(exc)))
    assert refused and all("analog inputs" in why for _, why in refused)  # seed 0 draws such genomes
    for g in wired:
        genome_parameters(g, m, "ardupilot")
    assert [g.ar_function for g in wired] == ["I", "II", "III"] * 4
    first_bad = plain.index(refused[0][0])
    assert [g.sha256() for g in wired[:first_bad]] == [g.sha256() for g in plain[:first_bad]]  # the same draws
    bad = refused[0][0]
    for name, opts in (("sitl", None), ("ardupilot", {"arducopter": arducopter.path})):
        with pytest.raises(SpocInputError, match="analog inputs"):
            backend(name, opts).validate([bad], m, 3)


def test_bad_firmware_input_is_one_line_exit_2_and_nothing_starts(tmp_path):
    script = tmp_path / "not-ardu"
    script.write_text("#!/bin/sh\necho hello\n")
    script.chmod(0o755)
    dev = fake_binary(tmp_path / "dev", b"ArduCopter V4.7.0-dev (90700977)")
    gap_json = tmp_path / "gap.json"
    ev = ["evaluate", REFERENCE, "-n", 1, "--json"]
    cases = [
        (ev + ["--backend", "ardupilot", "--arducopter", tmp_path / "missing"], "--arducopter", "does not exist"),
        (ev + ["--backend", "ardupilot", "--arducopter", tmp_path], "--arducopter", "not an executable"),
        (ev + ["--backend", "ardupilot", "--arducopter", script], "--arducopter", "is not ArduCopter"),
        (ev + ["--backend", "ardupilot", "--arducopter", dev], "--arducopter", "development build.*--pdef"),
        (ev + ["--backend", "ardupilot"], "--arducopter", "give --arducopter PATH"),
        (ev + ["--backend", "batch", "--arducopter", script], "--arducopter", "only with --backend ardupilot"),
        (ev + ["--backend", "ardupilot", "--pdef", tmp_path / "p.xml"], "--pdef", "only with --arducopter"),
        (["calibrate", "--arducopter", script], "--arducopter", "only with --reality-gap"),
        (["calibrate", "--reality-gap", 3, "--pdef", tmp_path / "p.xml"], "--pdef", "only with --arducopter"),
        (["calibrate", "--reality-gap", 3, "--arducopter", dev, "--gap-json", gap_json], "--arducopter",
         "development build.*--pdef"),
    ]
    for args, option, why in cases:
        t0 = time.monotonic()
        r = spoc(tmp_path, *args, timeout=120)
        text = r.stderr.replace("\n", " ")
        assert r.returncode == 2, (args, r.stdout[-2000:], r.stderr[-2000:])
        assert option in text and re.search(why, text), (args, r.stderr)
        assert len([x for x in r.stderr.splitlines() if x.strip()]) <= 4, r.stderr  # one message (rich may wrap it)
        assert r.stdout.strip() == "" and not gap_json.exists(), (args, r.stdout)
        assert time.monotonic() - t0 < 60  # refused before the calibration fit or any flight
    assert leftovers(str(tmp_path), wait_s=5.0) == []


# ---- the real firmware, end to end (slow) ---------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_evaluate_on_the_real_firmware_gives_objectives_and_success_rate(tmp_path, arducopter, arducopter_pdef):
    traj = tmp_path / "traj.csv"
    r = spoc(tmp_path, "evaluate", REFERENCE, "--backend", "ardupilot", "--arducopter", arducopter.path, "--pdef",
             arducopter_pdef, *SMALL, "-n", 2, "--seed", 3, "--json", "--trajectory-out", traj)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["backend"] == "ardupilot" and out["swarm_size"] == 3 and out["repeats"] == 2
    assert len(out["runs"]["seed"]) == 2 and len(set(out["runs"]["seed"])) == 2
    for o in ("aggregation", "motion", "cohesion"):
        assert len(out["runs"][o]) == 2 and all(math.isfinite(v) for v in out["runs"][o]), out["runs"]
    assert all(0.0 <= v <= 1.0 for v in out["runs"]["motion"])
    assert 0.0 < out["cohesion"] < 50.0  # 3 s of swarm from a 2.5 m ring
    assert 0.0 <= out["success_rate"] <= 1.0 and 0.0 <= out["collision_rate"] <= 1.0
    assert out["success_rate"] == np.mean(out["runs"]["success"])
    # the progress lines (stderr: --json keeps stdout for the object), with where each run's time went
    assert re.search(r"run 1/2 .*s wall \(boot to tick 0 and teardown \d+ s, lockstep flight \d+ s",
                     " ".join(r.stderr.split())), r.stderr  # rich wraps the line where its numbers put the edge
    assert "run 2/2" in r.stderr
    # the record is the swarm phase from its start: the copters stand in the formation at the take-off altitude
    m = load_mission()
    rows = [row for row in csv.DictReader(traj.open()) if float(row["t_s"]) == 0.0]
    start = np.array([[float(row["north_m"]), float(row["east_m"]), float(row["down_m"])] for row in rows])
    want = formation(3, m)
    assert start.shape == (3, 3)
    rel, rel_want = start[1:, :2] - start[0, :2], want[1:, :2] - want[0, :2]
    assert np.abs(rel - rel_want).max() < 0.6, (start, want)  # each firmware's position hold, not the batch's
    assert np.abs(start[:, 2] + m.scenario.takeoff_altitude_m).max() < 0.6, start
    assert leftovers(str(tmp_path)) == []


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_calibrate_reality_gap_with_the_real_firmware_as_the_top_level(tmp_path, arducopter, arducopter_pdef):
    fig, gap = tmp_path / "gap.png", tmp_path / "gap.json"
    r = spoc(tmp_path, "calibrate", "--reality-gap", 3, "--repeats", 1, *SMALL, "--arducopter", arducopter.path,
             "--pdef", arducopter_pdef, "--figure", fig, "--gap-json", gap)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    d = json.loads(gap.read_text())
    assert set(d["levels"]) == {"after~jsbsim", "jsbsim~ardupilot", "after~ardupilot", "before~ardupilot"}
    for rho in d["levels"].values():
        assert set(rho) == {"aggregation", "motion", "cohesion"}
        assert all((isinstance(v, float) and -1.0 <= v <= 1.0) or v is None or v != v for v in rho.values()), rho
    assert d["firmware"]["version"] == arducopter.version and d["set"] == ["scenario.swarm_size=3",
                                                                              "scenario.swarm_phase_s=3"]
    assert len(d["genomes"]) == 3 and all("ardupilot_cohesion" in g and g["ardupilot_cohesion"] > 0
                                          for g in d["genomes"])
    assert len(d["collision_rate"]["ardupilot"]) == 3
    assert d["wall_s"]["ardupilot"] > 0
    # the level table and its machine-readable lines; progress per run of the real firmware
    out = r.stdout.replace("\n", " ")
    for pair in ("after_jsbsim", "jsbsim_ardupilot", "after_ardupilot"):
        assert re.search(rf"level_{pair}_aggregation_spearman=-?[0-9.]+|level_{pair}_aggregation_spearman=nan", out)
    assert "ardupilot: genome 3/3, run 1/1 (genome" in " ".join(r.stdout.split())  # rich wraps where it likes
    assert fig.stat().st_size > 10_000 and fig.read_bytes()[:4] == b"\x89PNG"
    assert leftovers(str(tmp_path)) == []


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_ctrl_c_in_an_evaluation_on_the_real_firmware_leaves_no_process(tmp_path, arducopter, arducopter_pdef):
    p = spoc(tmp_path, "evaluate", REFERENCE, "--backend", "ardupilot", "--arducopter", arducopter.path, "--pdef",
             arducopter_pdef, "--set", "scenario.swarm_size=2", "-n", 2, "--json", wait=False)
    try:
        end = time.monotonic() + 600  # process start-up only: not timed against anything but a hang
        while time.monotonic() < end and p.poll() is None and not _firmware_running(str(tmp_path)):
            time.sleep(0.5)
        assert p.poll() is None, p.communicate()
        time.sleep(3.0)  # in the middle of the firmwares' boot
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err[-3000:]
    assert "interrupted" in err and "schema" not in out  # no result (pymavlink may say "EOF on TCP socket")
    assert leftovers(str(tmp_path)) == []


def _firmware_running(marker: str) -> bool:
    for pid in mine(marker):
        try:
            if b"arducopter" in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]:
                return True
        except OSError:
            continue
    return False


def test_a_signal_that_stopped_a_flight_exits_130_whatever_the_flight_then_says():
    """A flight that turns its cancel into another error ("the fleet did not get ready") was stopped by the
    signal all the same: run_async exits 130, so an evaluation does not fly its next run (seen: SIGTERM to a
    real-firmware reality gap, which flew on); without a signal the error is the caller's."""
    import asyncio
    import threading

    from spoc_fleet.core.cli import run_async

    async def flight():
        try:
            await asyncio.sleep(30)
        except asyncio.CancelledError:
            raise RuntimeError("copter 0 failed before take-off") from None

    threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()
    with pytest.raises(SystemExit) as exc:
        run_async(flight())
    assert exc.value.code == 130

    async def fails():
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        run_async(fails())
