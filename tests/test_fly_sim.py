"""`spoc-fleet fly --sim` end to end: real world process, real agent processes with mavsdk, real Zenoh router."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


REFERENCE = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"


def fly(tmp_path, *args, timeout=240):
    """Run `fly --sim`; the genome is a copy under tmp_path, so every process of the flight names tmp_path."""
    out = tmp_path / "run"
    if "--genome" not in args:
        genome = tmp_path / "genome.json"
        genome.write_text(REFERENCE.read_text())
        args = ("--genome", genome) + tuple(args)
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--out", str(out), *map(str, args)],
                       capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    return r, out


def _processes_mentioning(marker: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if marker.encode() in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                continue
    return pids


def leftovers(tmp_path, wait_s: float = 10.0) -> list[int]:
    """Processes of this test's flight still running after it ended (what a flight must not leave behind)."""
    import time

    end = time.monotonic() + wait_s
    while _processes_mentioning(str(tmp_path)) and time.monotonic() < end:
        time.sleep(0.2)
    return _processes_mentioning(str(tmp_path))


def summary_of(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_short_flight_writes_a_complete_run_folder(tmp_path):
    r, out = fly(tmp_path, "--copters", 3, "--duration", 5, "--speed", 2)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "aggregation quality" in r.stdout and "motion quality" in r.stdout
    for name in ("trajectory.csv", "summary.json", "paths.png", "run.rrd", "genome.json", "mission.toml"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert list(rows[0]) == ["t_s", "copter", "north_m", "east_m", "down_m"]
    assert len(rows) == 51 * 3  # exactly the swarm phase at 10 Hz, t = 0 .. 5 s
    alt = [float(x["down_m"]) for x in rows]
    assert all(-5.6 < d < -4.4 for d in alt)  # flown at the mission altitude
    s = summary_of(out)
    assert s["schema"] == "spoc.flight/1" and s["copters"] == 3 and s["samples"] == 51
    assert set(s["objectives"]) >= {"aggregation", "motion", "cohesion", "collided"}
    assert 0 <= s["objectives"]["motion"] <= 1
    texts = [e["text"] for e in s["events"]]
    assert any("preflight passed" in t for t in texts) and any(t.startswith("command start") for t in texts)
    assert sum("wait -> swarm" in t for t in texts) == 3  # every copter started
    assert sum(t == "landed" for t in texts) == 3  # and landed
    # the faithful ArduPilot streams nothing unasked: every agent asked for its messages, and the exported
    # WP_YAW_BEHAVIOR = 0 held every heading (body-fixed sonars keep their bearings)
    assert sum(t.startswith("asked the flight controller for") for t in texts) == 3
    assert max(s["heading_drift_deg"].values()) < 3.0, s["heading_drift_deg"]
    assert s["latency"]["p50_ms"] is not None and s["latency"]["p50_ms"] < 50
    assert all(st["setpoints"] > 10 for st in s["copter_status"].values())
    assert s["versions"]["mavsdk"] and len(s["genome_sha256"]) == 64
    # each agent read its flight controller's AUTOPILOT_VERSION: the simulated copter-4.7 is release 4.7.1
    assert s["firmware_reported"] == {str(i): "4.7.1 release" for i in range(3)}, s["firmware_reported"]
    rerun = Path(sys.executable).parent / "rerun"
    v = subprocess.run([str(rerun), "rrd", "verify", str(out / "run.rrd")], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stderr
    assert leftovers(tmp_path) == []  # nothing left running


def test_bad_input_exits_2_and_flies_nothing(tmp_path):
    cases = [(["--copters", 0], "--copters"), (["--speed", -1], "--speed"), (["--speed", 21], "--speed"),
             (["--speed", 0, "--no-lockstep"], "--speed"), (["--lockstep-grace", 0], "--lockstep-grace"), (["--duration", 1], "--duration"),
             (["--fault", "explode:1@2"], "--fault"), (["--fault", "kill-agent:9@2", "--copters", 3], "--fault"),
             (["--genome", tmp_path / "missing.json"], "does not exist"), (["--ar", "V"], "--ar"),
             (["--autopilot", "betaflight"], "--autopilot")]
    for args, needle in cases:
        r, out = fly(tmp_path, *args, timeout=60)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert needle in r.stderr, (args, r.stderr)
        assert not out.exists()
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "old.txt").write_text("keep me")
    r, _ = fly(tmp_path, "--copters", 2, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr
    assert (tmp_path / "run" / "old.txt").read_text() == "keep me"
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--sim/--fleet" in r.stderr


@pytest.mark.parametrize("args,field", [
    (["--connection", "udpin://127.0.0.1:45991", "--copter-id", 0, "--genome", REFERENCE, "--sysid", 0], "--sysid"),
    (["--connection", "udpin://127.0.0.1:45991", "--copter-id", 0, "--genome", REFERENCE, "--sysid", 256], "--sysid"),
    (["--connection", "udpin://127.0.0.1:45991", "--copter-id", 255, "--genome", REFERENCE], "--sysid"),  # no default
    (["--config", "agent.toml", "--sysid", 3], "--config"),  # a bundle's copter id is its system id
])
def test_agent_system_id_bad_input_exits_2(tmp_path, args, field):
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "agent", *map(str, args)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("override", ["1:GUID_TIMEOUT=3", "1:WP_YAW_BEHAVIOR=2"])
def test_preflight_refuses_a_copter_whose_parameters_differ(tmp_path, override):
    """An exported parameter that differs, or ArduPilot's default WP_YAW_BEHAVIOR = 2 (the copter would yaw along
    its velocity): preflight refuses to take off and names the parameter."""
    r, out = fly(tmp_path, "--copters", 3, "--duration", 3, "--speed", 2, "--param-override", override)
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    name = override.split(":")[1].split("=")[0]
    assert f"copter 1: {name}" in r.stderr, r.stderr[-2000:]
    assert "copter 0" not in r.stderr and "copter 2" not in r.stderr
    assert not out.exists()
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_faults_one_agent_killed_one_muted_and_garbage(tmp_path):
    r, out = fly(tmp_path, "--copters", 4, "--duration", 8, "--speed", 2, "--fault", "kill-agent:3@2",
                 "--fault", "mute-ranges:2@2", "--fault", "garbage:1@1", timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = summary_of(out)
    ev = [(e["source"], e["text"]) for e in s["events"]]
    # the killed agent: reported, the run goes on and writes its folder
    assert any(src == "agent-3" and "exited" in t for src, t in ev)
    assert any(src == "copter 3" and "lost" in t for src, t in ev)
    assert any(src == "copter 3" and "out of lockstep" in t for src, t in ev)  # the world went on without it
    assert s["samples"] == 81
    # the muted copter holds: no swarm force without ranges
    assert any(src == "copter 2" and "swarm -> hold" in t and "stale" in t for src, t in ev)
    # garbage: dropped and counted by the agent and the coordinator, nobody crashed
    assert s["copter_status"]["1"]["dropped_messages"] > 0
    assert sum(s["dropped_messages"].values()) > 0
    for i in (0, 1, 2):
        assert any(src == f"copter {i}" and t == "landed" for src, t in ev), i
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_geofence_breach_brakes_holds_and_lands(tmp_path):
    from spoc_fleet.core.mission import load_mission

    m = load_mission().with_changes(safety={"geofence_radius_m": 4.0, "hold_before_land_s": 2.0},
                                    scenario={"leader_force_n": 2.0})
    mp = tmp_path / "small-fence.toml"
    mp.write_text(m.to_toml())
    # a 4 m fence is below stock ArduPilot's FENCE_RADIUS range (30 m), so the export refuses it for copter-4.x:
    # this tests the agent's own geofence, on the fork's parameter file (no FENCE_* in it)
    r, out = fly(tmp_path, "--copters", 2, "--duration", 10, "--speed", 2, "--mission", mp, "--firmware", "spoc-fork",
                 timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ev = [(e["source"], e["text"]) for e in summary_of(out)["events"]]
    i = next(k for k, (src, t) in enumerate(ev) if src == "copter 0" and "-> geofence" in t)
    assert any(src == "copter 0" and "geofence -> land" in t for src, t in ev[i:])
    assert any(src == "copter 0" and t == "landed" for src, t in ev[i:])


@pytest.mark.slow
def test_sim_in_the_loop_objectives_fall_in_the_spread_of_the_jsbsim_backend(tmp_path):
    """The same genome and mission: the flown run's objectives lie within (20 % around) the spread of the
    in-process JSBSim backend, which flies the same control law without processes, MAVLink or Zenoh."""
    from spoc_fleet.core.mission import load_mission

    m = load_mission().with_changes(scenario={"swarm_size": 3, "swarm_phase_s": 10.0})
    mp = tmp_path / "m3.toml"
    mp.write_text(m.to_toml())
    genome = REFERENCE
    ev = subprocess.run([sys.executable, "-m", "spoc_fleet", "evaluate", str(genome), "--mission", str(mp),
                         "--backend", "jsbsim", "-n", "12", "--json"], capture_output=True, text=True, timeout=300)
    assert ev.returncode == 0, ev.stderr
    runs = json.loads(ev.stdout)["runs"]
    r, out = fly(tmp_path, "--genome", genome, "--mission", mp, "--speed", 2, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    flown = summary_of(out)["objectives"]
    for key in ("aggregation", "motion", "cohesion"):
        lo, hi = min(runs[key]), max(runs[key])
        pad = 0.2 * (hi - lo) + 1e-6
        assert lo - pad <= flown[key] <= hi + pad, (key, flown[key], runs[key])


@pytest.mark.slow
def test_ctrl_c_mid_flight_leaves_no_process_behind(tmp_path):
    import signal
    import time

    genome = tmp_path / "unique-genome-for-this-test.json"
    genome.write_text((Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARI.json").read_text())
    p = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--copters", "3", "--genome",
                          str(genome), "--out", str(tmp_path / "run")], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    seen = []
    for line in p.stdout:  # until the copters are taking off
        seen.append(line)
        if "take-off" in line or "command takeoff" in line:
            break
    assert len(_processes_mentioning(genome.name)) >= 4  # the world and three agents are running
    p.send_signal(signal.SIGINT)
    rest = p.communicate(timeout=60)[0]
    assert p.returncode == 130, "".join(seen) + rest
    assert "interrupted" in rest
    deadline = time.monotonic() + 10
    while _processes_mentioning(genome.name) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _processes_mentioning(genome.name) == []
    assert not (tmp_path / "run").exists()  # nothing half-written


@pytest.mark.slow
def test_ranges_from_the_flight_controllers_distance_sensor_messages(tmp_path):
    """`--ranges mavlink`: the agents use the vehicles' DISTANCE_SENSOR stream (mavlink_direct), not Zenoh."""
    r, out = fly(tmp_path, "--copters", 3, "--duration", 5, "--speed", 2, "--ranges", "mavlink")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = summary_of(out)
    texts = [e["text"] for e in s["events"]]
    assert sum("wait -> swarm" in t for t in texts) == 3
    assert not any("stale" in t for t in texts)  # ranges kept coming, over MAVLink
    assert all(st["latency_ms"] is not None for st in s["copter_status"].values())
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_frozen_control_loop_while_mavsdk_streams_ends_in_hold(tmp_path):
    """The leader's agent freezes mid-flight (its event loop blocks; MAVSDK's threads keep resending the last
    acceleration every 50 ms, so no GUID_TIMEOUT fires): its watchdog stops offboard within its time (1 s) and
    the flight controller holds (LOITER); when the loop wakes up the agent lands."""
    freeze_at_s = 3.0
    # wall-clock pacing: in lockstep a frozen agent freezes the world's clock too (see the lockstep test below)
    r, out = fly(tmp_path, "--copters", 2, "--duration", 12, "--speed", 1, "--fault", f"freeze-agent:0@{freeze_at_s}",
                 "--no-lockstep", timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = summary_of(out)
    ev = [(e["source"], e["text"]) for e in s["events"] if e["source"] == "copter 0"]
    stalls = [t for _src, t in ev if t.startswith("watchdog: control loop stalled")]
    assert len(stalls) == 1, ev
    stalled_s = float(stalls[0].split("stalled for ")[1].split(" s")[0])
    assert 1.0 <= stalled_s < 3.0, stalls  # the watchdog time (1 s) plus its polling and a busy machine
    texts = [t for _src, t in ev]
    i = texts.index(stalls[0])
    assert texts[i + 1] == "watchdog: offboard stopped, the flight controller holds position", texts[i:]
    assert "control loop resumed after the watchdog held the copter: landing" in texts[i + 1:]
    assert "landed" in texts[i + 1:]
    # in the record: the leader, pushed at 1.8 m/s^2 before the freeze, stands still in the air while frozen
    rows = [r_ for r_ in csv.DictReader((out / "trajectory.csv").open()) if r_["copter"] == "0"]
    t = [float(x["t_s"]) for x in rows]
    ne = [(float(x["north_m"]), float(x["east_m"])) for x in rows]
    speeds = [(k, ((ne[k + 1][0] - ne[k][0]) ** 2 + (ne[k + 1][1] - ne[k][1]) ** 2) ** 0.5 / (t[k + 1] - t[k]))
              for k in range(len(t) - 1)]
    before = max(v for k, v in speeds if freeze_at_s - 1.0 <= t[k] <= freeze_at_s)
    # held: LOITER keeps it where it stopped; gusts and the hold loop move it a few decimetres (0.29 m seen on a
    # quiet machine), whereas a copter still following the last setpoint would cover > 5 m in the same 1.5 s
    window = [k for k in range(len(t)) if freeze_at_s + 4.5 <= t[k] <= freeze_at_s + 6.0]
    drift = max(((ne[k][0] - ne[window[0]][0]) ** 2 + (ne[k][1] - ne[window[0]][1]) ** 2) ** 0.5 for k in window)
    assert before > 1.0 and drift < 1.0, (before, drift)
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_fast_flight_outside_lockstep_trips_only_the_killed_agents_gcs_failsafe(tmp_path):
    """Every copter's flight controller watches its own agent: SYSID_MYGCS = the agent's system id (MAVSDK speaks
    as it, component 191). At --speed 8 without lockstep MAVSDK's 1 Hz wall-clock heartbeat is 8 sim s apart,
    beyond FS_GCS_TIMEOUT (5 s), and no live copter's failsafe fires; killing an agent (its heartbeats stop)
    lands its copter, and only that one, by the flight controller's GCS failsafe."""
    r, out = fly(tmp_path, "--copters", 3, "--duration", 64, "--speed", 8, "--no-lockstep",
                 "--fault", "kill-agent:1@2", timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ev = [(e["source"], e["text"]) for e in summary_of(out)["events"]]
    failsafes = [(src, t) for src, t in ev if "GCS failsafe" in t]
    assert failsafes == [("copter 1", "flight controller: GCS failsafe, landing (no heartbeat from system 2 "
                                      "for 5 s)")], failsafes
    for i in (0, 2):
        assert any(src == f"copter {i}" and t == "landed" for src, t in ev), i
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_a_take_off_that_times_out_says_where_the_copter_is_and_keeps_the_logs(tmp_path):
    """A fleet that does not get ready exits 1 with no run folder, but with --logs the flight's logs are kept under
    it (they say why), and the agent's one line names where its copter was against the ready barrier."""
    from spoc_fleet.core.mission import default_mission_path

    text = default_mission_path().read_text()
    assert "\ntakeoff_timeout_s = 60.0" in text
    mission = tmp_path / "impatient.toml"  # a climb to 5 m takes seconds: 1 s is not enough
    mission.write_text(text.replace("\ntakeoff_timeout_s = 60.0", "\ntakeoff_timeout_s = 1.0"))
    r, out = fly(tmp_path, "--copters", 2, "--duration", 5, "--mission", mission, "--logs")
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    said = " ".join((r.stdout + r.stderr).split())
    assert "did not get ready" in said
    assert __import__("re").search(r"not at 5\.0 m after 1 s: at \d+\.\d\d m, [+-]\d+\.\d\d m/s up", said), said
    assert not (out / "summary.json").exists()
    assert (out / "logs" / "world.log").stat().st_size > 0 and list((out / "logs").glob("agent-*.log"))
    assert leftovers(tmp_path) == []
