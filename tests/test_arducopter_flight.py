"""The project's agent and coordinator against the real ArduCopter SITL (its own physics, model quad).

Budgets start at readiness: each test first waits until the firmware's EKF uses GPS (`Pilot.wait_gps`), which
takes tens of seconds on a cold start, then times what it tests."""

from __future__ import annotations

import time

import pytest

from arducopter_flight import agent_argv, agent_log, fleet_bus, flight_mission, fly, ready_sitl, write_mission
from genome_export.params import genome_parameters, names_to_compare
from spoc_fleet.fly.coordinator import FirmwareMismatch, PreflightRefused


@pytest.fixture
def sitl(arducopter, arducopter_defaults, tmp_path):
    """One real ArduCopter (SITL physics), the heading held (WP_YAW_BEHAVIOR 0, as the agent needs), ready to fly."""
    with ready_sitl(arducopter, arducopter_defaults, tmp_path / "fc", {"WP_YAW_BEHAVIOR": 0}) as sp:
        yield sp


def test_preflight_reads_the_whole_real_parameter_table_and_names_each_mismatch(sitl, ref3, mission, tmp_path):
    """The real firmware holds ~1500 parameters: the status answers the coordinator's request (the exported file's
    names), so preflight runs at once and names what differs, instead of a status that never validates."""
    s, _ = sitl
    m = flight_mission(mission)
    gpath, mpath = tmp_path / "g.json", write_mission(m, tmp_path / "m.toml")
    gpath.write_text(ref3.to_json())
    expected = genome_parameters(ref3, m, "ardupilot", "copter-4.7", sysid=1)
    with fleet_bus() as ep:
        t0 = time.monotonic()
        coord, outcome, codes = fly(ep, "real", {1: agent_argv(s.url(2), gpath, 1, ep, "real", mpath)}, ref3, m,
                                    tmp_path / "logs", expected=expected, ready_timeout_s=120.0)
        took = time.monotonic() - t0
    log = agent_log(tmp_path / "logs", 1)
    assert isinstance(outcome, PreflightRefused), (outcome, log[-3000:])
    st = coord.tracks[1].answer
    assert st.param_count > 1000, st.param_count  # the real table: ~1500 names
    assert set(st.params) <= set(names_to_compare(expected)) | {"WP_YAW_BEHAVIOR"}  # the names and their spellings
    text = str(outcome)
    # copter.parm configures no rangefinder; this dev build lacks the 4.7 release's renamed take-off altitude
    assert "copter 1: RNGFND1_TYPE: copter has 0" in text, text
    assert "missing on the copter" in text, text
    assert "PILOT_TKO_ALT_M: missing on the copter (expected 3); the copter has PILOT_TKOFF_ALT instead" in text, text
    assert "ATC_ANGLE_MAX: missing on the copter (expected 30); the copter has ANGLE_MAX instead" in text, text
    # typed: the firmware mismatch carries the flight controller's own AUTOPILOT_VERSION and the names it has
    assert isinstance(outcome, FirmwareMismatch), outcome
    (rep,) = outcome.reports
    assert rep.copter_id == 1 and rep.firmware.startswith("4.7.0"), rep
    assert rep.has_instead["PILOT_TKO_ALT_M"] == ("PILOT_TKOFF_ALT",) and rep.has_instead["ATC_ANGLE_MAX"] == \
        ("ANGLE_MAX",), rep
    assert "Dictionary should have at most" not in log and "dropped malformed" not in log, log[-2000:]
    assert codes == {1: 0}, (codes, log[-2000:])  # abort before take-off: the agent stays on the ground, exit 0
    assert took < 90.0, took  # connect, health, read ~1500 parameters, answer: seconds once the EKF is ready


def test_preflight_with_a_flight_controller_of_ten_thousand_parameters(ref3, mission, tmp_path):
    """A synthetic flight controller (the simulated ArduPilot, its table padded to 10 000 names): the agent reads
    them all, the status stays the request's size, and a mismatch in the last parameter is named."""
    from sim_bridge.mavlink.params import ParamEntry, ParamTable
    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_udp_base, wait_sim_time, world_factory
    from spoc_fleet.core.fc_params import REAL32, FcParam

    m = flight_mission(mission)
    gpath, mpath = tmp_path / "g.json", write_mission(m, tmp_path / "m.toml")
    gpath.write_text(ref3.to_json())
    base = free_udp_base(1)
    rt = SimRuntime(ref3, m, SimConfig(n_copters=1, base_port=base, zenoh=False), world_factory=world_factory())
    v = rt.vehicles[0]
    own = list(v.params.entries)
    pad = [ParamEntry(f"SYN_{k:05d}", float(k), REAL32) for k in range(10_000 - len(own))]
    v.params = ParamTable(own + pad, v.params.bytewise)
    assert len(v.params) == 10_000
    expected = genome_parameters(ref3, m, "ardupilot", "copter-4.7", sysid=1) + [
        FcParam(pad[-1].name, pad[-1].value + 1.0, REAL32), FcParam("SYN_ABSENT", 1.0, REAL32)]
    try:
        rt.start()
        wait_sim_time(rt, 0.3, timeout_s=600.0)  # compiled code loaded: nothing below includes a compile
        with fleet_bus() as ep:
            argv = agent_argv(f"udpin://0.0.0.0:{base}", gpath, 0, ep, "synthetic", mpath, sysid=1)
            coord, outcome, codes = fly(ep, "synthetic", {0: argv}, ref3, m, tmp_path / "logs", expected=expected,
                                        ready_timeout_s=120.0)
    finally:
        rt.close()
    log = agent_log(tmp_path / "logs", 0)
    assert isinstance(outcome, PreflightRefused), (outcome, log[-3000:])
    st = coord.tracks[0].answer
    assert st.param_count == 10_000, st.param_count
    assert len(st.params) == len(expected) - 1  # every requested name it has, nothing else
    assert len(st.to_bytes()) < 20_000
    problems = str(outcome).splitlines()[1:]
    assert [p.strip() for p in problems] == [f"copter 0: {pad[-1].name}: copter has {pad[-1].value:g}, expected "
                                             f"{pad[-1].value + 1:g}", "copter 0: SYN_ABSENT: missing on the copter "
                                             "(expected 1)"], problems
    assert codes == {0: 0}, (codes, log[-2000:])


@pytest.fixture
def watched_sitl(arducopter, arducopter_defaults, tmp_path):
    """A real ArduCopter whose GCS failsafe watches its agent (system 1, FS_GCS_ENABLE 1), heading held."""
    with ready_sitl(arducopter, arducopter_defaults, tmp_path / "fc",
                    {"WP_YAW_BEHAVIOR": 0, "FS_GCS_ENABLE": 1, "MAV_GCS_SYSID": 1}) as sp:
        yield sp


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_agent_arms_from_any_mode_a_flight_or_a_pilot_leaves(watched_sitl, ref3, mission, tmp_path):
    """BRAKE (MAVSDK's offboard.stop()), LAND (a landing, or a dead agent's GCS failsafe), LOITER, STABILIZE,
    ALT_HOLD: each mission switches to GUIDED, waits for the firmware's pre-arm checks, arms, takes off, flies its
    setpoints, lands and leaves the copter in GUIDED, from which the next mission right after arms too."""
    from pymavlink import mavutil

    s, pilot = watched_sitl
    m = flight_mission(mission)
    gpath, mpath = tmp_path / "g.json", write_mission(m, tmp_path / "m.toml")
    gpath.write_text(ref3.to_json())
    with fleet_bus() as ep:
        for k, start_mode in enumerate(["BRAKE", None, "LAND", "LOITER", "STABILIZE", "ALT_HOLD"]):
            if start_mode == "LAND":  # the previous agent is gone: its heartbeats stopped FS_GCS_TIMEOUT ago
                pilot.wait(lambda msg: msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
                           and msg.get_srcComponent() == 1
                           and msg.system_status == mavutil.mavlink.MAV_STATE_CRITICAL, 30.0, "the GCS failsafe on")
            if start_mode is not None:
                pilot.set_mode(start_mode)
            logs = tmp_path / f"mission-{k}"
            coord, outcome, codes = fly(ep, "modes", {1: agent_argv(s.url(2), gpath, 1, ep, "modes", mpath)}, ref3,
                                        m, logs, duration_s=2.0, ready_timeout_s=120.0)
            log = agent_log(logs, 1)
            assert not isinstance(outcome, Exception), (start_mode, outcome, log[-3000:])
            assert codes == {1: 0}, (start_mode, codes, log[-3000:])
            assert "armed, taking off" in log and "ready: hovering in offboard mode" in log, (start_mode, log[-3000:])
            assert coord.tracks[1].status.setpoints > 0
            hb = pilot.wait(lambda msg: msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
                            and msg.get_srcComponent() == 1, 5.0, "a HEARTBEAT")
            assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.custom_mode == 4, (start_mode, hb.custom_mode)  # GUIDED: the next mission arms from it
    assert not any("not armable" in t for t in pilot.texts), pilot.texts


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_a_copter_whose_arming_is_refused_stops_the_fleet_within_5_s(arducopter, arducopter_defaults, ref3, mission,
                                                                       tmp_path):
    """A real ArduCopter with a rangefinder that is not there (MaxBotix I2C at 0x72: SITL simulates 0x70/0x71 only)
    refuses to arm; its agent reports the firmware's words, and the coordinator lands the fleet within 5 s: the
    simulated copter beside it, already taking off, comes down. Not the take-off budget (300 s)."""
    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_udp_base, wait_sim_time, world_factory
    from spoc_fleet.fly.coordinator import CopterFailed

    m = flight_mission(mission)
    gpath, mpath = tmp_path / "g.json", write_mission(m, tmp_path / "m.toml")
    gpath.write_text(ref3.to_json())
    base = free_udp_base(1)
    rt = SimRuntime(ref3, m, SimConfig(n_copters=1, base_port=base, zenoh=False, sysids=(2,)),
                    world_factory=world_factory())
    with ready_sitl(arducopter, arducopter_defaults, tmp_path / "fc",
                    {"WP_YAW_BEHAVIOR": 0, "RNGFND1_TYPE": 2, "RNGFND1_ADDR": 0x72}) as (s, pilot):
        try:
            rt.start()
            wait_sim_time(rt, 0.3, timeout_s=600.0)
            with fleet_bus() as ep:
                agents = {1: agent_argv(s.url(2), gpath, 1, ep, "mixed", mpath),
                          2: agent_argv(f"udpin://0.0.0.0:{base}", gpath, 2, ep, "mixed", mpath)}
                coord, outcome, codes = fly(ep, "mixed", agents, ref3, m, tmp_path / "logs", ready_timeout_s=300.0)
            sim_state = rt.world.vehicles[0].state()
        finally:
            rt.close()
    logs = {i: agent_log(tmp_path / "logs", i) for i in (1, 2)}
    assert isinstance(outcome, CopterFailed), (outcome, logs[1][-3000:])
    assert outcome.copter_id == 1 and outcome.phase == "before take-off"
    assert "arm refused by the flight controller" in outcome.reason, outcome.reason
    assert "Rangefinder 1: Not Detected" in outcome.reason, outcome.reason  # ArduPilot's own words
    ev = coord.events
    refused = next(e for e in ev if e["source"] == "copter 1" and "arm refused" in e["text"])
    landing = next(e for e in ev if e["source"] == "coordinator" and e["text"].startswith("command land"))
    assert landing["time_s"] - refused["time_s"] < 5.0, (refused, landing)
    assert codes == {1: 1, 2: 0}, (codes, logs[2][-2000:])
    assert "landed" in logs[2] and "ready: hovering" not in logs[2].split("landing")[-1], logs[2][-2000:]
    assert not sim_state.armed and sim_state.on_ground
