"""Lockstep sim-in-the-loop (`fly --sim`): sim time is the only clock, so one seed flies one flight on a loaded
machine, at any speed, and the same run as the in-process JSBSim backend. Real processes throughout."""

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from test_fly_sim import REFERENCE, fly, leftovers, summary_of


def positions(out: Path) -> np.ndarray:
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    return np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])] for r in rows])


def mission_file(tmp_path, **scenario) -> Path:
    from spoc_fleet.core.mission import load_mission

    p = tmp_path / "m.toml"
    p.write_text(load_mission().with_changes(scenario=scenario).to_toml())
    return p


@pytest.mark.slow
def test_same_seed_same_flight_loaded_at_speed_1_quiet_at_speed_0_and_as_the_jsbsim_backend(tmp_path):
    """Done-when of issue 13: 3 copters, 10 s swarm phase, seed 5; two busy loops hog the CPU during the speed-1
    run. Every position sample agrees within 1 cm (speed 1 loaded, speed 4, speed 0), and the objectives with
    `evaluate --backend jsbsim --seed 5` within 1 %."""
    mp = mission_file(tmp_path, swarm_size=3, swarm_phase_s=10.0)
    (tmp_path / "loaded").mkdir()
    (tmp_path / "quiet").mkdir()
    (tmp_path / "four").mkdir()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        r1, out1 = fly(tmp_path / "loaded", "--mission", mp, "--speed", 1, "--seed", 5, timeout=600)
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)
    assert r1.returncode == 0, r1.stdout[-3000:] + r1.stderr[-3000:]
    r0, out0 = fly(tmp_path / "quiet", "--mission", mp, "--speed", 0, "--seed", 5, timeout=600)
    assert r0.returncode == 0, r0.stdout[-3000:] + r0.stderr[-3000:]
    r4, out4 = fly(tmp_path / "four", "--mission", mp, "--speed", 4, "--seed", 5, timeout=600)
    assert r4.returncode == 0, r4.stdout[-3000:] + r4.stderr[-3000:]
    p1, p0, p4 = positions(out1), positions(out0), positions(out4)
    assert p1.shape == p0.shape == p4.shape == (101 * 3, 3)
    assert np.abs(p1 - p0).max() <= 0.01, np.abs(p1 - p0).max()  # measured: 0.0
    assert np.abs(p4 - p0).max() <= 0.01, np.abs(p4 - p0).max()
    s1, s0 = summary_of(out1), summary_of(out0)
    assert s0["wall_s"] < s1["wall_s"], (s0["wall_s"], s1["wall_s"])  # speed 0 only waits for the answers
    for s in (s0, s1):
        texts = [e["text"] for e in s["events"]]
        assert not any("stale" in t or "out of lockstep" in t for t in texts)  # nobody fell behind the clock
    ev = subprocess.run([sys.executable, "-m", "spoc_fleet", "evaluate", str(REFERENCE), "--mission", str(mp),
                         "--backend", "jsbsim", "-n", "1", "--seed", "5", "--json",
                         "--trajectory-out", str(tmp_path / "ev.csv")], capture_output=True, text=True, timeout=600)
    assert ev.returncode == 0, ev.stderr
    e = json.loads(ev.stdout)
    for key in ("aggregation", "motion", "cohesion"):
        assert s0["objectives"][key] == pytest.approx(e[key], rel=0.01), key
    assert s0["objectives"]["collided"] == (e["collision_rate"] == 1.0)
    assert s0["success_rate"] == e["success_rate"] == float(s0["objectives"]["success"])
    ev_pos = np.array([[float(r["north_m"]), float(r["east_m"]), float(r["down_m"])]
                       for r in csv.DictReader((tmp_path / "ev.csv").open())])
    assert np.abs(ev_pos - p0).max() <= 0.01  # measured: 0.0 (bit for bit)
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_an_agent_that_stops_answering_is_left_out_and_its_copter_holds(tmp_path):
    """Copter 0's event loop freezes for 6 s of wall time; after the 2 s grace the world goes on without it
    (an event in the run folder), its vehicle ignores its setpoints and holds, as with a dead agent; the other
    flies on and lands."""
    r, out = fly(tmp_path, "--copters", 2, "--duration", 12, "--speed", 0, "--lockstep-grace", 2,
                 "--fault", "freeze-agent:0@3", timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = summary_of(out)
    ev = [(e["source"], e["text"]) for e in s["events"]]
    assert any(src == "copter 0" and "out of lockstep" in t and "holds" in t for src, t in ev), ev
    assert any(src == "copter 0" and t.startswith("lost") for src, t in ev)
    assert not any(src == "copter 1" and "out of lockstep" in t for src, t in ev)
    rows = [x for x in csv.DictReader((out / "trajectory.csv").open()) if x["copter"] == "0"]
    ne = np.array([[float(x["north_m"]), float(x["east_m"])] for x in rows])
    speed = np.linalg.norm(np.diff(ne, axis=0), axis=1) * 10.0
    assert speed[-20:].max() < 0.3, speed[-20:]  # held still at the end of the phase
    assert any(src == "copter 1" and t == "landed" for src, t in ev)  # the one still in lockstep lands
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_sitl_backend_in_the_reality_gap_agrees_with_jsbsim(tmp_path):
    """`calibrate --reality-gap 2 --sitl`: two random genomes flown through the whole fleet stack
    (`evaluate --backend sitl`) give JSBSim's objectives (to float rounding: the same flight)."""
    mp = mission_file(tmp_path, swarm_size=3, swarm_phase_s=3.0)
    js = tmp_path / "gap.json"
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "calibrate", "--mission", str(mp), "-o",
                        str(tmp_path / "cal.toml"), "--reality-gap", "2", "--repeats", "1", "--sitl", "--workers", "1",
                        "--gap-json", str(js)], capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    gap = json.loads(js.read_text())
    for o in ("aggregation", "motion", "cohesion"):
        assert f"sitl_{o}_max_rel_diff=" in r.stdout
        assert gap["sitl_vs_jsbsim"][o]["max_rel_diff"] < 0.01, gap["sitl_vs_jsbsim"]
        for g in gap["genomes"]:
            assert g[f"sitl_{o}"] == pytest.approx(g[f"jsbsim_{o}"], rel=0.01)


def test_world_stands_at_each_tick_until_answered_and_leaves_out_a_silent_participant(ref3, mission):
    """The world's gate with two participants written here (Zenoh only): the clock stands at tick 0 until both
    joined, stands at tick 1 until both answered, and after the grace goes on without the silent one (an event
    on its copter's key) while the other keeps answering."""
    import threading

    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_tcp_port, free_udp_base, world_factory
    from spoc_fleet.core.bus import open_bus, open_router
    from spoc_fleet.core.messages import AnswerMessage, TickMessage, answer_key, event_key, tick_key

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([ep])
    rt = SimRuntime(ref3, mission, SimConfig(n_copters=2, base_port=free_udp_base(2), speed=0.0, fleet="gate",
                                             zenoh_connect=(ep,), lockstep=True, lockstep_coordinator=False,
                                             lockstep_grace_s=3.0), world_factory=world_factory())
    session = open_bus(connect=[ep])
    pubs = [session.declare_publisher(answer_key("gate", f"copter-{i}")) for i in range(2)]
    ticks, events, got = [], [], threading.Event()

    def answer(i, tick, time_s):
        pubs[i].put(AnswerMessage(who=f"copter-{i}", tick=tick, time_s=time_s, phase="preflight").to_bytes())

    def on_tick(sample):
        t = TickMessage.model_validate_json(sample.payload.to_bytes())
        ticks.append(t)
        got.set()
        if t.tick >= 1:  # copter 1 answers every tick from 1 on; copter 0 never again
            answer(1, t.tick, t.time_s)

    subs = [session.declare_subscriber(tick_key("gate"), on_tick),
            session.declare_subscriber(event_key("gate", 0), lambda s: events.append(s.payload.to_bytes().decode()))]
    try:
        rt.start()
        assert got.wait(30)
        time.sleep(0.5)
        assert rt.world.time_s == 0.0 and ticks[-1].tick == 0  # standing until everyone joins
        answer(0, 0, 0.0)
        time.sleep(0.3)
        assert rt.world.time_s == 0.0  # one of two joined: still standing
        answer(1, 0, 0.0)
        end = time.monotonic() + 10
        while not any(t.tick == 1 for t in ticks) and time.monotonic() < end:
            time.sleep(0.01)
        t1 = next(t for t in ticks if t.tick == 1)
        assert t1.time_s == pytest.approx(0.1) and t1.phases == {"copter-0": "preflight", "copter-1": "preflight"}
        time.sleep(0.3)
        assert rt.world.time_s == pytest.approx(0.1)  # standing at tick 1: copter 0 has not answered
        end = time.monotonic() + 20
        while rt.world.time_s < 0.5 and time.monotonic() < end:  # after the grace it goes on without copter 0
            time.sleep(0.02)
        assert rt.world.time_s >= 0.5
        assert rt.gate.dropped == ["copter-0"] and rt.vehicles[0].lockstep_out and not rt.vehicles[1].lockstep_out
        assert any("out of lockstep" in e for e in events)
        assert any(t.dropped == ("copter-0",) for t in ticks)
    finally:
        for s in subs:
            s.undeclare()
        for p in pubs:
            p.undeclare()
        session.close()
        rt.close()
        router.close()


def test_a_slow_lockstep_run_keeps_every_mavlink_link_alive_in_wall_time(ref3, mission):
    """A participant answers every tick but 0.3 s of wall late (the world at ~0.3x real time, a loaded laptop):
    the sim-time 1 Hz HEARTBEAT alone would come > 3 s of wall apart and MAVSDK would call the link lost (it
    did: every agent of `fly --sim` stopped at once under load 9). The gate's wall-time keepalive spans ticks,
    so heartbeats reach the agent's port at most ~KEEPALIVE_S + one tick apart."""
    import threading

    from pymavlink import mavutil

    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_tcp_port, free_udp_base, world_factory
    from spoc_fleet.core.bus import open_bus, open_router
    from spoc_fleet.core.messages import AnswerMessage, TickMessage, answer_key, tick_key

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([ep])
    base = free_udp_base(1)
    rt = SimRuntime(ref3, mission, SimConfig(n_copters=1, base_port=base, speed=0.0, fleet="slow",
                                             zenoh_connect=(ep,), lockstep=True, lockstep_coordinator=False,
                                             lockstep_grace_s=30.0), world_factory=world_factory())
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=255, dialect="ardupilotmega")
    session = open_bus(connect=[ep])
    pub = session.declare_publisher(answer_key("slow", "copter-0"))
    latest: list[TickMessage] = []
    wake, stop = threading.Event(), threading.Event()

    def on_tick(sample):
        latest.append(TickMessage.model_validate_json(sample.payload.to_bytes()))
        wake.set()

    def answerer():  # one answer per tick, 0.3 s of wall after it came (tick 0 at once: joining)
        answered = -1
        while not stop.is_set():
            wake.wait(0.1)
            wake.clear()
            if not latest or latest[-1].tick <= answered:
                continue
            t = latest[-1]
            if t.tick > 0:
                time.sleep(0.3)
            pub.put(AnswerMessage(who="copter-0", tick=t.tick, time_s=t.time_s, phase="preflight").to_bytes())
            answered = t.tick

    sub = session.declare_subscriber(tick_key("slow"), on_tick)
    worker = threading.Thread(target=answerer, daemon=True)
    try:
        rt.start()
        worker.start()
        end = time.monotonic() + 600  # the first ticks load compiled code (a cold numba cache): not timed
        while rt.world.time_s < 0.5 and time.monotonic() < end:
            time.sleep(0.05)
        assert rt.world.time_s >= 0.5
        beats, sim0, end = [], rt.world.time_s, time.monotonic() + 8.0
        while time.monotonic() < end:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                beats.append(time.monotonic())
        sim_per_wall = (rt.world.time_s - sim0) / 8.0
        assert sim_per_wall < 0.34, sim_per_wall  # slow enough that sim-time heartbeats alone would be 3 s apart
        gaps = np.diff(beats)
        assert len(beats) >= 6 and gaps.max() < 1.5, (len(beats), gaps.round(2).tolist(), sim_per_wall)
    finally:
        stop.set()
        worker.join(5)
        sub.undeclare()
        pub.undeclare()
        session.close()
        rt.close()
        conn.close()
        router.close()


def test_in_lockstep_the_flight_controllers_link_is_judged_on_sim_time(ref3, mission):
    """A world that stands (it waits up to 5 s of wall time for a silent firmware) trips MAVSDK's 3 s wall-clock
    heartbeat rule for every agent; in lockstep the agent judges its link by its flight controller's HEARTBEATs
    on sim time instead, so only the copter whose firmware fell silent loses it."""
    from types import SimpleNamespace

    from spoc_fleet.fly.agent import FC_SILENT_S, Agent, AgentSettings

    a = Agent(AgentSettings(copter_id=0, connection="", genome=ref3, mission=mission))
    a.latest.link_ok = False  # MAVSDK: no heartbeat for 3 s of wall time
    assert not a.link_ok()  # not in lockstep: MAVSDK's verdict
    a.clock = SimpleNamespace(now_s=40.0)
    assert not a.link_ok()  # lockstep, before the first tick: still MAVSDK's
    a._first_tick_s = 40.0
    a.latest.fc_heartbeat_time_s = 12.0  # heard before the ticks began: the first tick counts as heard
    assert a.link_ok()
    a.clock.now_s = 40.0 + FC_SILENT_S
    assert a.link_ok()
    a.latest.fc_heartbeat_time_s = 43.0
    a.clock.now_s = 43.0 + FC_SILENT_S + 0.1  # silent for more than 3 s of sim time: lost, whatever MAVSDK says
    a.latest.link_ok = True
    assert not a.link_ok()


def test_a_guided_the_firmware_left_is_seen_on_a_later_heartbeat(ref3, mission):
    """ArduCopter SITL sets its RC mode switch's mode (STABILIZE) when RC input first comes in, 3.9 s of sim time
    after boot: a GUIDED the agent got accepted before that is gone, and the copter would arm in STABILIZE and refuse
    the take-off. The agent judges the mode on a HEARTBEAT sent a full period after GUIDED was accepted."""
    from spoc_fleet.fly.agent import COPTER_GUIDED, Agent, AgentSettings

    a = Agent(AgentSettings(copter_id=0, connection="", genome=ref3, mission=mission))
    la = a.latest
    la.custom_mode, la.fc_heartbeat_time_s = 0, 3.5  # STABILIZE
    assert not a._left_guided(None)  # GUIDED not taken yet: nothing to judge
    assert not a._left_guided(3.0)  # a heartbeat within a period of the change: maybe sent before it
    la.fc_heartbeat_time_s = 4.5
    assert a._left_guided(3.0)
    la.custom_mode = COPTER_GUIDED
    assert not a._left_guided(3.0)
