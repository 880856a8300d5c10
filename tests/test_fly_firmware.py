"""The agent's knowledge of the flight controller: DISTANCE_SENSOR mapping, the heading check, the watchdog."""

from __future__ import annotations

import threading

import pytest

from genome_export.params import build_parameters
from spoc_fleet.core.rangefinders import rangefinder_instances
from spoc_fleet.fly.firmware import DistanceSensorMap, heading_problem
from spoc_fleet.fly.watchdog import ControlWatchdog
from spoc_fleet.core.genome import Genome


def test_distance_sensor_ids_map_through_the_instance_table(ref3):
    """ArduPilot's id = instance - 1 (GCS_Common.cpp send_distance_sensor); id 0 is the altitude sonar (instance 1),
    never a neighbour; the k-th enabled gene is instance k + 2 -> id k + 1 (not the gene index)."""
    d = ref3.model_dump(by_alias=True)
    d["sensors"][2]["yaw_rad"] = -1.0  # gene 2 disabled
    g = Genome.model_validate(d)
    assert not g.sensors[2].enabled
    m = DistanceSensorMap(g, "spoc-fork")
    assert m.genes(0, 25) == []  # the downward altitude sonar
    enabled = [i for i, s in enumerate(g.sensors) if s.enabled]
    for k, gene in enumerate(enabled):  # ids 10.. are the fork's 11th.. sonars (ULTRASOUND), not sectors
        r = m.table[k + 1]
        assert m.genes(k + 1, r.orient, 1) == [gene]
    assert m.genes(2, 0) == [1] and m.genes(3, 0) == [3]  # id = instance - 1, not the gene: gene 2 is disabled
    assert m.genes(len(enabled) + 1, 0) == []  # beyond the table
    assert m.genes(5, 100) == [5]  # the simulated PX4's custom-orientation message: id = gene


def test_proximity_sectors_map_to_the_genes_facing_them(ref3):
    """PRX1_TYPE = 4: id 10 + sector, orientation = sector (GCS_Common.cpp send_proximity); a sector's reading
    applies to the genes whose RNGFNDn_ORIENT is that sector."""
    m = DistanceSensorMap(ref3, "copter-4.6")
    table = rangefinder_instances(ref3, "copter-4.6")
    for sector in range(8):
        want = sorted(r.gene for r in table if r.gene is not None and r.orient == sector)
        assert sorted(m.genes(10 + sector, sector, 0)) == want  # LASER, as send_proximity says
    assert m.genes(0, 25) == []


def test_the_export_and_the_table_agree_on_instances(ref3, mission):
    """One table: the export's RNGFNDn_* names are the table's instances (both flavours)."""
    for flavour, firmware in (("spoc-fork", "spoc-fork"), ("ardupilot", "copter-4.6"), ("ardupilot", "copter-4.7")):
        pset = build_parameters(ref3, mission, flavour, firmware if flavour == "ardupilot" else "copter-4.6")
        rows = {r.gene: r.suffix for r in rangefinder_instances(ref3, firmware) if r.gene is not None}
        assert pset.instances == rows
        values = {p.name: p.value for p in pset.params}
        assert all(f"RNGFND{sfx}_TYPE" in values for sfx in rows.values())
        if flavour == "ardupilot":  # instance 1 is the downward altitude sonar
            assert values["RNGFND1_ORIENT"] == 25
        assert values["WP_YAW_BEHAVIOR"] == 0 and "GUID_TIMEOUT" in values


def test_heading_check_names_wp_yaw_behavior():
    assert heading_problem({"WP_YAW_BEHAVIOR": 0.0}) is None
    assert heading_problem({"SWARM_AP_PRM_A": 1.0}) is None  # not ArduPilot (PX4): nothing to check
    for v in (2.0, 1.0, 3.0, float("nan")):
        p = heading_problem({"WP_YAW_BEHAVIOR": v})
        assert p.startswith("WP_YAW_BEHAVIOR: copter has") and "must be 0" in p


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_watchdog_fires_once_when_ticks_stop_and_never_while_they_come():
    clock, fired = FakeClock(), []
    done = threading.Event()
    wd = ControlWatchdog(1.0, lambda age: (fired.append(age), done.set()), clock=clock)
    try:
        clock.t = 5.0  # not armed yet (before offboard): no action however long
        assert not done.wait(0.3)
        wd.arm()
        for _ in range(20):  # ticking every 0.5 s of its clock: never fires
            clock.t += 0.5
            wd.tick()
        assert not done.wait(0.3)
        clock.t += 1.5  # the loop stalls
        assert done.wait(10.0)
        assert len(fired) == 1 and fired[0] == pytest.approx(1.5)
        clock.t += 10.0
        assert not wd.fired.wait(0) or len(fired) == 1  # once only
    finally:
        wd.close()


def test_a_refused_take_off_is_one_clear_event_with_the_flight_controllers_reason(ref3, mission, caplog):
    """Real MAVSDK against the simulated ArduPilot: a take-off it refuses (not armed) becomes one error naming
    the action, MAVSDK's result and the flight controller's own STATUSTEXT."""
    import asyncio
    import logging

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_udp_base, world_factory
    from spoc_fleet.fly.agent import Agent, AgentSettings
    from spoc_fleet.fly.firmware import request_message_rates

    base = free_udp_base(1)
    rt = SimRuntime(ref3, mission, SimConfig(n_copters=1, base_port=base, zenoh=False), world_factory=world_factory())

    async def scenario():
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            await asyncio.wait_for(m.add_any_connection(f"udpin://0.0.0.0:{base}"), 10.0)
            system = await asyncio.wait_for(m.first_autopilot(timeout_s=30.0), 35.0)
            tel, act = TelemetryAsync(system), ActionAsync(system)
            await request_message_rates(tel, distance_sensor=False)
            agent = Agent(AgentSettings(copter_id=0, connection="", genome=ref3, mission=mission))
            texts = asyncio.create_task(agent._status_text_task(tel))
            try:
                with pytest.raises(RuntimeError) as err:
                    await agent._vehicle_action(act.takeoff(), "take off")
            finally:
                texts.cancel()
            return str(err.value)
        finally:
            m.destroy()

    try:
        rt.start()
        with caplog.at_level(logging.WARNING, logger="spoc_fleet.agent"):
            text = asyncio.run(scenario())
    finally:
        rt.close()
    assert text.startswith("take off refused by the flight controller: ") and "Takeoff: not armed" in text, text
    assert sum("refused by the flight controller" in r.getMessage() for r in caplog.records) == 1
