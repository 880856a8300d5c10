"""The core commands as a user runs them: real processes, real files."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from spoc_fleet.core.backend import BACKENDS
from spoc_fleet.core.mission import load_mission


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


@pytest.fixture(scope="module")
def short_mission_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("m") / "short.toml"
    p.write_text(load_mission().with_changes(scenario={"swarm_phase_s": 5.0}).to_toml())
    return p


def test_genome_new_and_show(tmp_path):
    ref = tmp_path / "ref.json"
    r = run("genome", "new", "--reference", "--ar", "III", "-o", ref)
    assert r.returncode == 0, r.stderr
    data = json.loads(ref.read_text())
    assert data["schema"] == "spoc.genome/2" and data["ar_function"] == "III" and len(data["sensors"]) == 16
    g = tmp_path / "g.json"
    assert run("genome", "new", "--random", "--seed", "4", "-o", g).returncode == 0
    g2 = tmp_path / "g2.json"
    run("genome", "new", "--random", "--seed", "4", "-o", g2)
    assert json.loads(g.read_text()) == json.loads(g2.read_text())  # a seed reproduces the genome
    png = tmp_path / "g.png"
    r = run("genome", "show", g, "--plot", png)
    assert r.returncode == 0, r.stderr
    assert "sensors enabled" in r.stdout and "fov" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_evaluate_json_plot_and_trajectory(tmp_path, short_mission_file):
    ref = tmp_path / "ref.json"
    run("genome", "new", "--reference", "--ar", "I", "-o", ref)
    png, csv_path, rrd = tmp_path / "paths.png", tmp_path / "t.csv", tmp_path / "run.rrd"
    r = run("evaluate", ref, "--mission", short_mission_file, "--repeats", "3", "--seed", "7", "--json",
            "--plot", png, "--trajectory-out", csv_path, "--rerun", rrd, "--workers", "1")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("aggregation", "motion", "collision_rate", "runs", "genome_sha256", "seed"):
        assert key in out
    assert len(out["runs"]["aggregation"]) == 3 and len(out["runs"]["collided"]) == 3
    assert 0 <= out["motion"] <= 1
    # cohesive flight: a first-class result, one per run, never with a collision
    assert out["success_rate"] == pytest.approx(sum(out["runs"]["success"]) / 3)
    assert not any(s and c for s, c in zip(out["runs"]["success"], out["runs"]["collided"]))
    assert out["cohesive_radius_m"] == pytest.approx(7.0)
    rows = list(csv.DictReader(csv_path.open()))
    assert list(rows[0]) == ["t_s", "copter", "north_m", "east_m", "down_m"]
    assert len(rows) == 51 * 7 and rows[0]["copter"] == "0" and float(rows[0]["north_m"]) == 0.0
    assert png.stat().st_size > 20_000
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert oct(rrd.stat().st_mode & 0o777) != "0o600"  # atomic writes keep the usual permissions
    again = json.loads(run("evaluate", ref, "--mission", short_mission_file, "-n", "3", "--seed", "7", "--json",
                           "--workers", "2").stdout)
    assert again["runs"] == out["runs"]  # seeded, and independent of the process split


def test_evaluate_set_changes_the_mission(tmp_path, short_mission_file):
    """`--set` changes one mission field like an edited file would, and says so in the result."""
    ref = tmp_path / "ref.json"
    run("genome", "new", "--reference", "--ar", "III", "-o", ref)
    base = ["evaluate", ref, "--mission", short_mission_file, "-n", "2", "--json", "--workers", "1"]
    plain = json.loads(run(*base).stdout)
    r = run(*base, "--set", "simulator.latency_s=0", "--set", "scenario.leader_force_n=0")
    assert r.returncode == 0, r.stderr
    changed = json.loads(r.stdout)
    assert changed["set"] == ["simulator.latency_s=0", "scenario.leader_force_n=0"] and plain["set"] == []
    assert changed["runs"]["aggregation"] != plain["runs"]["aggregation"]
    # the same change written into a mission file gives the same runs
    edited = tmp_path / "edited.toml"
    edited.write_text(load_mission(short_mission_file).with_changes(
        simulator={"latency_s": 0.0}, scenario={"leader_force_n": 0.0}).to_toml())
    from_file = json.loads(run("evaluate", ref, "--mission", edited, "-n", "2", "--json", "--workers", "1").stdout)
    assert from_file["runs"] == changed["runs"]
    # a bare word is a string: the fidelity switch needs no TOML quotes
    ideal = json.loads(run(*base, "--set", "simulator.fidelity=ideal").stdout)
    assert ideal["runs"]["aggregation"] != plain["runs"]["aggregation"]


def test_evaluate_table(tmp_path, short_mission_file):
    ref = tmp_path / "ref.json"
    run("genome", "new", "--reference", "-o", ref)
    r = run("evaluate", ref, "--mission", short_mission_file, "-n", "2")
    assert r.returncode == 0 and "aggregation quality" in r.stdout and "motion quality" in r.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["evaluate", "{bad}"], "pb"),
        (["evaluate", "{missing}"], "does not exist"),
        (["evaluate", "{ref}", "--repeats", "0"], "--repeats"),
        (["evaluate", "{ref}", "--backend", "gazebo"], "--backend"),
        (["evaluate", "{ref}", "--mission", "{badmission}"], "scenario.swarm_size"),
        (["evaluate", "{ref}", "--plot", "{nodir}/p.png"], "--plot"),
        (["evaluate", "{ref}", "--trajectory-out", "{nodir}/t.csv"], "--trajectory-out"),
        (["genome", "new", "--reference", "--ar", "IV", "-o", "{out}"], "--ar"),
        (["genome", "new", "-o", "{out}"], "--reference/--random"),
        (["genome", "show", "{notjson}"], "not JSON"),
        (["evaluate", "{ref}", "--repeats", "many"], "repeats"),
        (["evaluate", "{ref}", "--set", "simulator.latncy_s=0", "--plot", "{ref}.png"], "--set simulator.latncy_s"),
        (["evaluate", "{ref}", "--set", "simulator.latency_s=fast", "--json"], "--set simulator.latency_s"),
        (["evaluate", "{ref}", "--set", "simulator.latency_s=true"], "--set simulator.latency_s"),
        (["evaluate", "{ref}", "--set", "scenario.swarm_size=2.5"], "--set scenario.swarm_size"),
        (["evaluate", "{ref}", "--set", "sim.latency_s=0"], "--set sim.latency_s"),
        (["evaluate", "{ref}", "--set", "latency_s"], "KEY=VALUE"),
        (["evaluate", "{ref}", "--set", "simulator.fidelity=perfect"], "--set simulator.fidelity"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, needle):
    ref = tmp_path / "ref.json"
    run("genome", "new", "--reference", "-o", ref)
    bad = tmp_path / "bad.json"
    d = json.loads(ref.read_text())
    d["pb"] = -3
    bad.write_text(json.dumps(d))
    notjson = tmp_path / "x.json"
    notjson.write_text("{nope")
    badmission = tmp_path / "m.toml"
    badmission.write_text('schema = "spoc.mission/1"\n[scenario]\nswarm_size = -2\n')
    names = dict(ref=ref, bad=bad, missing=tmp_path / "missing.json", badmission=badmission, nodir=tmp_path / "nodir",
                 out=tmp_path / "out.json", notjson=notjson)
    before = set(tmp_path.iterdir())
    r = run(*[a.format(**names) for a in args])
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr + r.stdout
    assert "Traceback" not in r.stderr
    assert set(tmp_path.iterdir()) == before


def test_version_choices_and_exit_codes_in_help():
    """Both CLIs say their version; choice options list their values; --help states the exit codes."""
    import spoc_fleet

    for prog in (["-m", "spoc_fleet"], ["-m", "genome_export.cli"]):
        v = subprocess.run([sys.executable, *prog, "--version"], capture_output=True, text=True, timeout=120)
        assert v.returncode == 0 and v.stdout.strip().endswith(spoc_fleet.__version__), v.stdout + v.stderr
        h = subprocess.run([sys.executable, *prog, "--help"], capture_output=True, text=True, timeout=120)
        assert "Exit status: 0 done" in h.stdout and "2 bad input" in h.stdout and "130 interrupted" in h.stdout
    h = run("evaluate", "--help")
    assert "<" + "|".join(BACKENDS) + ">" in h.stdout  # the choices are the backend table's rows
    genome = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"
    bad = run("evaluate", genome, "--backend", "nope")
    assert bad.returncode == 2 and "--backend" in bad.stderr and "'batch', 'jsbsim', 'sitl'" in bad.stderr
