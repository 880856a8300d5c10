"""DISTANCE_SENSOR via the real firmware, end to end: the JSON world's sonar ranges (the reply's rng_1..rng_6) feed
ArduCopter SITL's rangefinders (RNGFNDn_TYPE 100, the FINken file as `fly --sim --arducopter` builds it), the
firmware sends them as DISTANCE_SENSOR on the companion link (the forward-to-left ones as proximity sectors, PRX1_TYPE
4), and the agent's reader (`spoc_fleet.fly.firmware.DistanceSensorMap`, what `agent --ranges mavlink` uses) maps them
back onto the genome's sensors: the same distances the world measured. Two FINkens on the ground in the mission's
formation (2.5 m apart), exact sonars. Slow: two SITLs boot (not timed)."""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import replace

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from spoc_fleet.core.fc_params import agent_system_id, sim_copter_sysid
from spoc_fleet.core.genome import reference_genome

BOOT_WALL_S = 600.0  # boot on a loaded machine: waited for, not a measured time


@contextlib.contextmanager
def firmwares_on_one_world(arducopter, pdef, mission, genome, tmp_path, n: int = 2):
    from sim_bridge.json_world import JsonWorld, JsonWorldRuntime, rangefinder_genes
    from spoc_fleet.fly.arducopter import ArduCopterSitl, SitlPorts
    from spoc_fleet.fly.realfw import (FIRMWARE_SPEEDUP, finken_params, home_of_site, param_file_text,
                                       resolve_firmware)

    fw = resolve_firmware(arducopter.path, pdef)
    world = JsonWorld(genome, mission, n, speed=1.0, rangefinder_genes=rangefinder_genes(genome, fw.facts))
    rt = JsonWorldRuntime(world, None)
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    sitls = []
    try:
        for i in range(n):
            params, _, _ = finken_params(genome, mission, fw, sim_copter_sysid(i))
            wd = tmp_path / f"fw{i}"
            wd.mkdir()
            (wd / "finken.param").write_text(param_file_text(params))
            sitls.append(ArduCopterSitl(fw.binary, wd, model="JSON:127.0.0.1", speedup=FIRMWARE_SPEEDUP,
                                        defaults=[fw.sitl_defaults, wd / "finken.param"], home=home_of_site(),
                                        wipe=True, ports=replace(SitlPorts.free(), sim_out=world.ports[i])).launch())
        for s in sitls:
            s.wait_ports(BOOT_WALL_S)
        yield world, sitls, fw
    finally:
        for s in sitls:
            s.stop()
        rt.stop()
        th.join(10)
        rt.close()


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_firmwares_distance_sensors_carry_the_worlds_ranges_to_the_agents_reader(tmp_path, arducopter,
                                                                                   arducopter_pdef, noiseless):
    from spoc_fleet.fly.firmware import DistanceSensorMap

    genome = reference_genome()
    mission = noiseless.with_changes(scenario={"swarm_size": 2})
    with firmwares_on_one_world(arducopter, arducopter_pdef, mission, genome, tmp_path) as (world, sitls, fw):
        served = {g for g in world.rangefinder_genes if g is not None}  # RNGFND2..6: the reply has rng_1..rng_6
        c = mavutil.mavlink_connection(sitls[0].pymavlink_url(2), source_system=agent_system_id(1),
                                       source_component=191, dialect="ardupilotmega")
        try:
            assert c.wait_heartbeat(timeout=BOOT_WALL_S) is not None
            c.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_DISTANCE_SENSOR,
                                    1e5, 0, 0, 0, 0, 0)
            reader = DistanceSensorMap(genome, fw.facts)
            got: dict[tuple[int, int], tuple[float, int]] = {}  # (id, orientation) -> (distance m, type)
            end = time.monotonic() + 120.0
            while time.monotonic() < end:  # the proximity filter settles within a few seconds of sim time
                m = c.recv_match(type="DISTANCE_SENSOR", blocking=True, timeout=1.0)
                if m is not None:
                    got[(m.id, m.orientation)] = (m.current_distance / 100.0, m.type)
                    if world.time_s > 20.0 and any(reader.genes(i, o, t) for (i, o), (_d, t) in got.items()):
                        break
            latest = world.ranges.latest_m.tolist()  # the copters stand still: these are what the firmware read
            altitude_m, seen = world.rng_m(0, latest)[0], latest[0]
        finally:
            c.close()
    assert any(seen[g] < genome.sensors[g].range_m for g in served)  # copter 0 sees copter 1 (2.32 m ahead)
    assert abs(got[(0, 25)][0] - altitude_m) <= 0.01, got  # RNGFND1, the downward altitude sonar (rng_1): 5 cm
    compared = 0
    for (i, orient), (dist_m, kind) in got.items():
        genes = [g for g in reader.genes(i, orient, kind) if g in served]
        if not genes:
            continue
        want = min(seen[g] for g in genes)  # a proximity sector reports its nearest rangefinder
        assert abs(dist_m - want) <= 0.02, (i, orient, dist_m, want, genes)
        compared += want < min(genome.sensors[g].range_m for g in genes)  # a reading of copter 1, not of nothing
    assert compared >= 1, got
