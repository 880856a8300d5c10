"""`fly --sim --arducopter PATH`: real ArduCopter SITL firmwares on one JSBSim world (sim_bridge.json_world), the
agents on their SERIAL2, lockstep once ready; bad input refused before anything starts; faults."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

from sim_bridge.ardupilot_json import SERVO_16, MAGIC_16
from sim_bridge.json_world import JsonWorld, fdm_reply, rangefinder_genes
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import reference_genome
from spoc_fleet.core.mission import load_mission
from spoc_fleet.fly.realfw import JSON_RANGEFINDERS, finken_params, pdef_names, resolve_firmware

REFERENCE = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"
MARK = "SPOC_TEST_FLIGHT"


def fake_binary(path: Path, banner: bytes) -> Path:
    path.write_bytes(b"\x7fELF " + banner + b" Starting SITL input\n")
    path.chmod(0o755)
    return path


def mine(marker: str) -> list[int]:
    """Processes whose command line or environment names `marker` (the firmware's argv does not name the test)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if marker.encode() in (d / "cmdline").read_bytes() or marker.encode() in (d / "environ").read_bytes():
                    out.append(int(d.name))
            except OSError:
                continue
    return out


def leftovers(marker: str, wait_s: float = 15.0) -> list[int]:
    end = time.monotonic() + wait_s
    while mine(marker) and time.monotonic() < end:
        time.sleep(0.2)
    return mine(marker)


def diagnosis(run: Path) -> str:
    """What a failed real-firmware flight left (run with --logs): the events that were no routine, each copter's
    last traced state, the tails of the world's and agents' logs. So a CI failure says why, not only that."""
    out = []
    try:
        s = json.loads((run / "summary.json").read_text())
        out += [f"{e['time_s']} {e['source']}: {e['text']}" for e in s.get("events", [])
                if e["level"] != "info" or e["text"].startswith(("armed", "ready"))]
    except (OSError, ValueError) as exc:
        out.append(f"no summary.json: {exc}")
    logs = run / "logs"
    try:
        rows = list(csv.DictReader((logs / "world-trace.csv").open()))
        last = {r["copter"]: r for r in rows}
        out += [f"copter {c} at {r['time_s']} s: down {r['down_m']} m, vd {r['vd_mps']} m/s, pwm {r['pwm_max_us']}"
                for c, r in sorted(last.items())]
    except (OSError, KeyError) as exc:
        out.append(f"no world trace: {exc}")
    for log_file in sorted(logs.rglob("*.log")):  # the world's, the agents', each firmware's own output
        out.append(f"--- {log_file.relative_to(logs)}: " + " | ".join(log_file.read_text(errors="replace").splitlines()[-12:]))
    return "\n".join(out)[-6000:]


GCS_GAP_MAX_S = 2.5  # sim: the relay's heartbeats come each second (boot stands: up to 2 s apart); FS_GCS_TIMEOUT 5 s


def gcs_starved(run: Path) -> list[str]:
    """What says a firmware's GCS failsafe went hungry: its "GCS Failsafe" STATUSTEXTs as the agents' MAVSDK logged
    them, and a copter whose heartbeats reached it more than GCS_GAP_MAX_S of sim time apart (the relay's
    `heartbeat_gap_max_s`, in the world's closing line). None in a healthy flight at any speed of the world (the relay
    keeps the failsafe fed in sim time, sim_bridge.serial_relay); the gap shows a starving relay on a machine too slow
    to run the world past FS_GCS_TIMEOUT's 5x real time."""
    logs = run / "logs"
    out = [f"{f.name}: {line}" for f in sorted(logs.glob("agent-*.log"))
           for line in f.read_text(errors="replace").splitlines() if "GCS Failsafe" in line or "GCS failsafe" in line]
    closing = [line for line in (logs / "world.log").read_text(errors="replace").splitlines()
               if line.startswith("stopped at sim time")]
    assert closing, "the world's log has no closing line with its counts"
    relay = json.loads(closing[-1].split(": ", 1)[1])["relay"]
    return out + [f"copter {c}: heartbeats {r['heartbeat_gap_max_s']} s of sim apart" for c, r in sorted(relay.items())
                  if r["heartbeat_gap_max_s"] > GCS_GAP_MAX_S]


def fly(tmp_path, *args, timeout=900, wait=True):
    genome = tmp_path / "genome.json"
    genome.write_text(REFERENCE.read_text())
    argv = [sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--genome", str(genome), "--out",
            str(tmp_path / "run"), *map(str, args)]
    env = dict(os.environ, **{MARK: str(tmp_path)})
    if not wait:
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=tmp_path, env=env)


TAKE_OFF_STALL = ("did not get ready", "failed before take-off")


def stalled_before_the_swarm_phase(output: str) -> bool:
    said = " ".join(output.split())
    return "swarm phase starts" not in said and any(x in said for x in TAKE_OFF_STALL)


def fly_again_after_a_stall(tmp_path, output: str) -> None:
    """A take-off that never reaches the swarm phase is no failure of what these tests test (the dies-or-hangs and
    Ctrl-C paths, the same seed): it is reported as a warning with its diagnosis (in the run's warnings summary) and
    the flight is flown once more; its folder is kept beside as run-stalled. Two causes were found and fixed (issue
    23: SITL's RC mode switch taking GUIDED back, docs/fly.md "The rare take-off stall"; the GCS failsafe starved in
    sim time, sim_bridge.serial_relay); a stall twice in a row fails the test."""
    warnings.warn(f"real-firmware take-off stalled, flying once more: {' '.join(output.split())[-1500:]}\n"
                  + diagnosis(tmp_path / "run"))
    if (tmp_path / "run").exists():
        (tmp_path / "run").rename(tmp_path / "run-stalled")


def fly_through(tmp_path, *args, **kw) -> subprocess.CompletedProcess:
    """`fly`, once more after a take-off stall (`fly_again_after_a_stall`)."""
    r = fly(tmp_path, *args, **kw)
    if r.returncode != 0 and stalled_before_the_swarm_phase(r.stdout + r.stderr):
        fly_again_after_a_stall(tmp_path, r.stdout + r.stderr)
        r = fly(tmp_path, *args, **kw)
    return r


# ---- refused before anything starts ---------------------------------------------------------------------------
def test_a_path_that_is_no_arducopter_is_one_line_exit_2_and_nothing_starts(tmp_path):
    script = tmp_path / "not-ardu"
    script.write_text("#!/bin/sh\necho hello\n")
    script.chmod(0o755)
    cases = [(tmp_path / "missing", "does not exist"), (tmp_path, "not an executable"),
             (script, "is not ArduCopter"),
             (fake_binary(tmp_path / "old", b"ArduCopter V4.3.7 (12345678)"), "no facts file.*--pdef"),
             (fake_binary(tmp_path / "dev", b"ArduCopter V4.7.0-dev (90700977)"), "development build.*--pdef")]
    for path, why in cases:
        r = fly(tmp_path, "--arducopter", path, "--copters", 1, timeout=60)
        assert r.returncode == 2, (path, r.stdout, r.stderr)
        lines = [x for x in r.stderr.strip().splitlines() if x.strip()]
        assert "--arducopter" in r.stderr and __import__("re").search(why, r.stderr.replace("\n", " ")), r.stderr
        assert len(lines) <= 3, r.stderr  # one message (rich may wrap it)
        assert not (tmp_path / "run").exists()
    assert leftovers(str(tmp_path), 1.0) == []


def test_resolve_firmware_checks_facts_and_metadata(tmp_path, arducopter, arducopter_pdef):
    old = fake_binary(tmp_path / "old", b"ArduCopter V4.3.7 (12345678)")
    with pytest.raises(SpocInputError, match="no facts file"):
        resolve_firmware(old)
    fw = resolve_firmware(old, arducopter_pdef)  # metadata given: the nearest facts, limited to its names
    assert fw.facts == "copter-4.5" and any("no facts file" in n for n in fw.notes)
    bad = tmp_path / "bad.xml"
    bad.write_text("<html/>")
    with pytest.raises(SpocInputError, match="--pdef.*not ArduPilot parameter metadata"):
        resolve_firmware(old, bad)
    fw = resolve_firmware(arducopter.path, arducopter_pdef)
    assert fw.facts == "copter-4.7" and fw.binary.version == "4.7.0-dev" and "MAV_SYSID" in fw.names


def test_the_finken_file_for_sitl_is_quad_x_with_sitl_rangefinders_and_only_the_binarys_names(arducopter,
                                                                                             arducopter_pdef):
    fw = resolve_firmware(arducopter.path, arducopter_pdef)
    names = pdef_names(arducopter_pdef)
    params, left_out, off = finken_params(reference_genome(), load_mission(), fw, sysid=3)
    by = {p.name: p.value for p in params}
    assert by["FRAME_CLASS"] == 1 and by["FRAME_TYPE"] == 1  # quad-X (copter.parm says FRAME_TYPE 0 = plus)
    assert by["MAV_SYSID"] == 3 and by["MAV_GCS_SYSID"] == 3
    assert set(by) <= names
    assert "ATC_ANGLE_MAX" in left_out and "PILOT_TKO_ALT_M" in left_out  # 4.7 renames this build predates
    for k in range(1, JSON_RANGEFINDERS + 1):
        assert by[f"RNGFND{k}_TYPE"] == 100  # SITL: the JSON reply's rng_k
    assert by["RNGFND7_TYPE"] == 0 and "RNGFND7_ORIENT" not in by and "RNGFND7" in off
    assert [p.name for p in params][-2:] == ["MAV_SYSID", "MAV_GCS_SYSID"] or \
        {p.name for p in params[-2:]} == {"MAV_SYSID", "MAV_GCS_SYSID"}


# ---- the world's side of the JSON protocol, with real sockets ------------------------------------------------
class FakeFirmware:
    """What SIM_JSON.cpp does, in Python: one servo packet per frame from its own socket, wait for the reply."""

    def __init__(self, port: int, pwm: int = 1000):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(2.0)
        self.port, self.pwm, self.count = port, pwm, 0
        self.replies: list[dict] = []

    def frame(self) -> None:
        self.sock.sendto(SERVO_16.pack(MAGIC_16, 1200, self.count, *([self.pwm] * 4 + [0] * 12)), ("127.0.0.1", self.port))

    def answer(self) -> dict:
        data = self.sock.recv(4096)
        self.replies.append(json.loads(data))
        self.count += 1
        return self.replies[-1]


def test_the_world_steps_every_copter_together_and_answers_each_frame_once(mission):
    g = reference_genome()
    w = JsonWorld(g, mission.with_changes(scenario={"swarm_size": 2}), 2, rangefinder_genes=rangefinder_genes(g, "copter-4.7"))
    fws = [FakeFirmware(p) for p in w.ports]
    stop = threading.Event()
    try:
        fws[0].frame()
        t = threading.Thread(target=lambda: (w.wait_frames(stop), w.step(), w.reply_all()))
        t.start()
        time.sleep(0.3)
        assert w.steps == 0  # copter 1 has not sent its frame: nobody is stepped
        fws[0].frame()  # a re-send of the same frame: not a second frame
        fws[1].frame()
        t.join(5)
        assert w.steps == 1
        r0, r1 = fws[0].answer(), fws[1].answer()
        assert r0["timestamp"] == r1["timestamp"] == pytest.approx(1 / 800)
        with pytest.raises(socket.timeout):
            fws[0].sock.settimeout(0.3)
            fws[0].sock.recv(4096)  # the re-send was not answered twice
        for key in ("imu", "position", "velocity", "quaternion", "rng_1", "rng_6"):
            assert key in r0
        assert r0["imu"]["accel_body"][2] == pytest.approx(-9.80665, abs=0.5)  # at rest: an IMU reads -g
        assert r0["rng_1"] == pytest.approx(0.05, abs=0.02)  # the altitude sonar on the ground
    finally:
        stop.set()
        w.close()


def _fly_fake_firmwares(mission, answer_ahead: bool, duration_s: float = 0.3) -> tuple[list[list[bytes]], dict]:
    """Two FakeFirmwares whose motor outputs change every frame, served by a JsonWorldRuntime until `duration_s`:
    every reply each one read, in order, and the world's stats."""
    from sim_bridge.json_world import JsonWorldRuntime

    g = reference_genome()
    w = JsonWorld(g, mission.with_changes(scenario={"swarm_size": 2}), 2, answer_ahead=answer_ahead,
                  rangefinder_genes=rangefinder_genes(g, "copter-4.7"))
    rt = JsonWorldRuntime(w)
    fws = [FakeFirmware(p) for p in w.ports]
    got: list[list[bytes]] = [[], []]

    def peer(i: int) -> None:
        f = fws[i]
        f.sock.settimeout(1.0)
        while True:
            f.pwm = 1100 + 97 * ((f.count * (i + 3)) % 9)  # a different output each frame: each one matters
            f.frame()
            try:
                got[i].append(f.sock.recv(4096))
            except socket.timeout:
                return
            f.count += 1

    peers = [threading.Thread(target=peer, args=(i,)) for i in range(2)]
    for t in peers:
        t.start()
    try:
        rt.run(duration_s)
    finally:
        rt.close()
        for t in peers:
            t.join(5)
    return got, rt.stats()


def test_answering_the_next_frame_ahead_gives_each_firmware_the_same_replies(mission):
    """The world answers a firmware's next frame together with this one where that reply needs nothing the frame
    carries (inside a JSBSim step, not at a tick), and steps each copter and formats its replies as its frame comes:
    the firmwares read the very bytes, in the same order, as frame by frame with all copters stepped together, so
    the flight is the same."""
    ahead, stats = _fly_fake_firmwares(mission, True)
    plain, plain_stats = _fly_fake_firmwares(mission, False)
    assert len(plain[0]) == len(plain[1]) == 240  # 0.3 s of 800 Hz frames
    assert ahead == plain
    assert json.loads(ahead[0][-1])["timestamp"] == pytest.approx(0.3)
    n_ahead = stats["links"][0].get("ahead", 0)
    assert 110 <= n_ahead < 120 and "ahead" not in plain_stats["links"][0]  # one frame in two, but not at ticks
    assert stats["links"][0]["prepared"] == 120  # stepped and formatted as its frame came: every JSBSim step's first


def test_a_silent_firmware_is_declared_gone_and_the_others_go_on(mission, monkeypatch):
    import sim_bridge.json_world as jw

    g = reference_genome()
    w = JsonWorld(g, mission.with_changes(scenario={"swarm_size": 2}), 2)
    fws = [FakeFirmware(p) for p in w.ports]
    stop = threading.Event()
    try:
        for f in fws:
            f.frame()
        assert w.wait_frames(stop)
        w.step()
        w.reply_all()
        for f in fws:
            f.answer()
        monkeypatch.setattr(jw, "DEAD_AFTER_S", 0.5)
        fws[0].frame()  # copter 1 stops sending
        t0 = time.monotonic()
        assert w.wait_frames(stop)
        assert 0.4 < time.monotonic() - t0 < 3.0
        assert w.links[1].dead_at_s == pytest.approx(w.time_s) and w.links[0].alive
        assert w.silences == 1  # what the runtime names to the fleet (TickMessage.silent_copters, an error event)
        w.step()
        w.reply_all()
        assert fws[0].answer()["timestamp"] == pytest.approx(2 / 800)
    finally:
        w.close()


def test_reply_is_the_specific_force_in_the_body_frame():
    import math

    state = [0, 0, -5, 0, 0, 0, math.radians(30), 0, 0, 0, 0, 0]  # hovering, rolled 30 deg, not accelerating
    r = json.loads(fdm_reply(1.0, state, [0.0, 0.0, 0.0], ""))
    fx, fy, fz = r["imu"]["accel_body"]
    assert fx == pytest.approx(0, abs=1e-9)
    assert fy == pytest.approx(-9.80665 * math.sin(math.radians(30)))
    assert fz == pytest.approx(-9.80665 * math.cos(math.radians(30)))


# ---- real firmware, end to end --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_three_real_firmwares_fly_the_mission_on_one_world(tmp_path, arducopter, arducopter_pdef):
    r = fly_through(tmp_path, "--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--copters", 3, "--duration",
                    15, "--speed", 0, "--seed", 5, "--logs")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:] + diagnosis(tmp_path / "run")
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    fw = s["firmware"]
    assert {v["version"] + " " + v["type"] for v in fw["autopilot_version"].values()} == {"4.7.0 dev"}
    assert len(fw["autopilot_version"]) == 3 and fw["deaths"] == []
    rows = list(csv.DictReader((tmp_path / "run" / "trajectory.csv").open()))
    assert {r["copter"] for r in rows} == {"0", "1", "2"}
    assert all(-6.0 < float(r["down_m"]) < -4.0 for r in rows)  # at the mission altitude the whole swarm phase
    assert s["clock"]["sim_s"] >= 15
    assert gcs_starved(tmp_path / "run") == []
    assert leftovers(str(tmp_path)) == []


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_a_firmware_that_dies_or_hangs_mid_flight_is_named_the_others_land_exit_1(tmp_path, arducopter,
                                                                                  arducopter_pdef):
    """Copter 1's firmware process is killed, copter 2's stopped (SIGSTOP: alive and silent, as a hung firmware).
    Both are named with when; copter 0 flies on through the world's 5 s wait for the silent one (its link is
    judged on sim time) and lands; exit 1, every process gone."""
    r = fly_through(tmp_path, "--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--copters", 3, "--duration",
                    10, "--speed", 0, "--fault", "kill-firmware:1@3", "--fault", "freeze-firmware:2@5", "--logs")
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:] + diagnosis(tmp_path / "run")
    err = " ".join(r.stderr.split())
    assert "firmware died mid-flight: copter 1 (status" in err and "copter 2 (hangs: silent" in err, err
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    deaths = s["firmware"]["deaths"]
    assert [(d["copter_id"], d["how"]) for d in deaths] == [(1, "exited"), (2, "silent")], deaths
    assert all(d["sim_time_s"] > 0 for d in deaths)
    texts = [(e["source"], e["text"]) for e in s["events"]]
    assert any("ArduCopter SITL of copter 1 exited" in t for _, t in texts)
    assert any(src == "copter 2" and "its firmware sent no physics frame" in t for src, t in texts), texts
    assert not any(src == "copter 0" and "link lost" in t for src, t in texts), texts
    assert any(e["source"] == "copter 0" and e["text"] == "landed" for e in s["events"]) or \
        (s["copter_status"].get("0") or {}).get("phase") == "landed", (s["copter_status"], s["events"])
    assert leftovers(str(tmp_path)) == []


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_ctrl_c_lands_everyone_and_leaves_no_process(tmp_path, arducopter, arducopter_pdef):
    for attempt in (1, 2):
        p = fly(tmp_path, "--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--copters", 2, "--duration",
                60, "--speed", 0, "--logs", wait=False)
        try:
            end = time.monotonic() + 600  # boot, EKF, take-off: not timed against anything but a hang
            seen = ""
            while "swarm phase starts" not in seen and time.monotonic() < end and p.poll() is None:
                seen += p.stdout.readline()
            if "swarm phase starts" not in seen:
                try:
                    out, err = p.communicate(timeout=300)  # it lands and writes its summary; then say why
                    seen += out + err
                except subprocess.TimeoutExpired:
                    pass
                if attempt == 1 and p.poll() is not None and stalled_before_the_swarm_phase(seen):
                    fly_again_after_a_stall(tmp_path, seen)
                    continue
            assert "swarm phase starts" in seen, seen[-3000:] + diagnosis(tmp_path / "run")
            assert len(mine(str(tmp_path))) >= 2 + 2 + 1  # firmwares, agents, world (and mavsdk servers)
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=120)
            seen += out
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        break
    assert "command land" in seen, seen[-3000:]
    assert gcs_starved(tmp_path / "run") == []  # 2 copters at --speed 0 ran 6x real time in CI
    assert leftovers(str(tmp_path)) == []


def _trace(run: Path) -> dict:
    """{(time_s, copter): row} of a run's world trace (logs/world-trace.csv: exact states at 10 Hz from the first
    frame)."""
    return {(r["time_s"], r["copter"]): r for r in csv.DictReader((run / "logs" / "world-trace.csv").open())}


STATE = ("north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "roll_rad", "pitch_rad", "yaw_rad", "pwm_max_us")


def _flight(d: Path, arducopter, arducopter_pdef, speed: float = 0.0) -> tuple[dict, dict]:
    d.mkdir()
    r = fly_through(d, "--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--copters", 3, "--duration", 15,
                    "--speed", speed, "--seed", 5, "--logs", timeout=1500)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:] + diagnosis(d / "run")
    assert gcs_starved(d / "run") == []
    assert leftovers(str(d)) == []
    return _trace(d / "run"), json.loads((d / "run" / "summary.json").read_text())


def _swarm_spread_m(a: tuple[dict, dict], b: tuple[dict, dict]) -> tuple[float, int]:
    """The largest position difference of any copter between two runs over run a's swarm phase (same sim instants)."""
    (ta, sa), (tb, _sb) = a, b
    t0, t1 = sa["start_sim_time_s"], sa["start_sim_time_s"] + sa["swarm_phase_s"]
    keys = [k for k in ta if k in tb and t0 - 1e-6 <= float(k[0]) <= t1 + 1e-6]
    spread = max(abs(float(ta[k][x]) - float(tb[k][x])) for k in keys for x in ("north_m", "east_m", "down_m"))
    return spread, len(keys)


@pytest.fixture(scope="module")
def speed0_flight(tmp_path_factory, arducopter, arducopter_pdef):
    return _flight(tmp_path_factory.mktemp("same-seed") / "a", arducopter, arducopter_pdef)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_same_seed_flies_the_same_flight(tmp_path, speed0_flight, arducopter, arducopter_pdef):
    """Two runs of one seed (3 copters, 15 s, --speed 0): the firmwares boot from the bench's eeprom at the world's
    first frame, every command the agents send reaches its firmware through the world's relay while the clock
    stands, at a tick decided on ticks and acks only: the same boot to the last bit and the same swarm phase within
    1 cm (measured: bit-equal; docs/fly.md, "Same seed, same flight?")."""
    a, b = speed0_flight, _flight(tmp_path / "b", arducopter, arducopter_pdef)
    (ta, sa), (tb, sb) = a, b
    assert all(r["restarts"] == "0" for t in (ta, tb) for r in t.values())  # no reboot in the flight: the bench had it
    first_motor = min(float(k[0]) for k, r in ta.items() if int(r["pwm_max_us"]) > 1000)
    boot = [k for k in ta if k in tb and float(k[0]) < first_motor]
    assert max(float(k[0]) for k in boot) > 30.0  # the EKF's start and the GPS fix are in it
    assert [k for k in sorted(boot) if any(ta[k][x] != tb[k][x] for x in STATE)] == []
    assert sa["start_sim_time_s"] == sb["start_sim_time_s"]
    spread, n = _swarm_spread_m(a, b)
    assert n >= 3 * 150  # every copter at 10 Hz over the 15 s swarm phase
    assert spread <= 0.01, f"{spread:.4g} m apart over the swarm phase"


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_same_seed_flies_the_same_at_speed_1_under_two_busy_loops(tmp_path, speed0_flight, arducopter,
                                                                     arducopter_pdef):
    """The flight does not depend on wall time: speed 1 with two busy loops on the machine flies what --speed 0
    flew (the swarm phase within 1 cm)."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        c = _flight(tmp_path / "c", arducopter, arducopter_pdef, speed=1.0)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    spread, n = _swarm_spread_m(speed0_flight, c)
    assert n >= 3 * 150
    assert spread <= 0.01, f"{spread:.4g} m apart over the swarm phase"
