"""The real-hardware path against the sim vehicle: a serial link (a pty pair) between the agent and the
flight controller, and a coordinator that dies mid-flight. The pieces run as they would on a fleet:
the ground router, the world (standing in for the copters), agent processes, a coordinator."""

import asyncio
import signal
import subprocess
import sys
import time

import pytest

from sim_bridge.runtime import SimConfig, SimRuntime
from sim_helpers import free_tcp_port, free_udp_base, world_factory
from spoc_fleet.core.bus import open_bus, open_router
from spoc_fleet.fly.coordinator import Coordinator
from spoc_fleet.fly.serial_link import PtyRelay

SPEED = 2.0


@pytest.fixture
def fleet(ref3, mission, tmp_path):
    """A router, a running world of n copters connected to it, and a way to start agents."""
    made = {"procs": [], "rt": None}
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([ep])
    gpath = tmp_path / "g.json"
    gpath.write_text(ref3.to_json())

    def start_world(n, name, lockstep=False):
        base = free_udp_base(n)
        rt = SimRuntime(ref3, mission, SimConfig(n_copters=n, base_port=base, speed=SPEED, fleet=name,
                                                 zenoh_connect=(ep,), lockstep=lockstep, lockstep_grace_s=3.0),
                        world_factory=world_factory())
        made["rt"] = rt.start()
        return rt, base

    def start_agent(copter_id, connection, name, log, lockstep=False):
        p = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "agent", "--connection", connection, "--copter-id",
                              str(copter_id), "--genome", str(gpath), "--fleet", name, "--zenoh-connect", ep,
                              "--speed", str(SPEED), "-v"] + (["--lockstep"] if lockstep else []),
                             stdout=subprocess.DEVNULL, stderr=open(log, "wb"))
        made["procs"].append(p)
        return p

    yield ep, start_world, start_agent, gpath
    for p in made["procs"]:
        if p.poll() is None:
            p.kill()
        p.wait(10)
    if made["rt"] is not None:
        made["rt"].close()
    router.close()


@pytest.mark.slow
def test_agent_flies_over_a_serial_link(fleet, ref3, mission, tmp_path):
    ep, start_world, start_agent, _ = fleet
    rt, base = start_world(1, "serial")
    relay = PtyRelay(base)
    try:
        agent = start_agent(0, f"serial://{relay.slave_path}:921600", "serial", tmp_path / "agent.log")

        async def coordinate():
            session = open_bus(connect=[ep])
            try:
                coord = Coordinator(session, "serial", [0], ref3, mission, speed=SPEED, duration_s=3.0)
                return await coord.fly(ready_timeout_s=60)
            finally:
                session.close()

        record = asyncio.run(coordinate())
        assert agent.wait(30) == 0, (tmp_path / "agent.log").read_text()[-2000:]
    finally:
        relay.close()
    assert relay.bytes > 10_000  # MAVLink really went over the pty
    assert record.times_s.shape == (31,)
    assert (-record.positions_ned[:, 0, 2] > 4.4).all()  # flew the swarm phase at altitude
    log = (tmp_path / "agent.log").read_text()
    assert "connected to the flight controller on serial://" in log and "landed" in log


@pytest.mark.slow
@pytest.mark.parametrize("lockstep", [False, True], ids=["wall-clock", "lockstep"])
def test_agents_land_when_the_coordinator_dies(fleet, mission, tmp_path, lockstep):
    """Killed coordinator: the agents fail safe (hold, then land). In lockstep the world leaves the dead
    coordinator out after its grace and the agents count the heartbeat's age in sim time."""
    ep, start_world, start_agent, gpath = fleet
    rt, base = start_world(2, "orphan", lockstep)
    agents = [start_agent(i, f"udpin://0.0.0.0:{base + i}", "orphan", tmp_path / f"agent{i}.log", lockstep)
              for i in range(2)]
    script = (
        "import asyncio, sys\n"
        "from spoc_fleet.core.bus import open_bus\n"
        "from spoc_fleet.fly.coordinator import Coordinator\n"
        "from spoc_fleet.core.genome import load_genome\n"
        "from spoc_fleet.core.mission import load_mission\n"
        f"s = open_bus(connect=[{ep!r}])\n"
        f"c = Coordinator(s, 'orphan', [0, 1], load_genome({str(gpath)!r}), load_mission(), speed={SPEED}, "
        f"duration_s=60.0, lockstep={lockstep})\n"
        "asyncio.run(c.fly())\n")
    coord = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 90
        while time.monotonic() < end:  # until both fly the swarm phase
            if all("wait -> swarm" in (tmp_path / f"agent{i}.log").read_text() for i in range(2)):
                break
            time.sleep(0.2)
        else:
            pytest.fail("the swarm phase never started")
        time.sleep(1.0)
        coord.send_signal(signal.SIGKILL)
        coord.wait(5)
        for i, a in enumerate(agents):
            assert a.wait(60) == 0, (tmp_path / f"agent{i}.log").read_text()[-2000:]
    finally:
        if coord.poll() is None:
            coord.kill()
    for i in range(2):
        log = (tmp_path / f"agent{i}.log").read_text()
        assert "-> failsafe_hold: coordinator heartbeat lost" in log
        assert "failsafe_hold -> land" in log and "landed" in log
    for v in rt.world.vehicles:
        st = v.state()
        assert st.on_ground and -st.position_ned[2] < 0.3
    if lockstep:
        assert rt.gate.dropped == ["coordinator"]


@pytest.mark.slow
def test_sigterm_mid_flight_lands_before_the_agent_exits(fleet, ref3, mission, tmp_path):
    """`systemctl stop spoc-agent` in the air must not drop the copter."""
    ep, start_world, start_agent, _ = fleet
    rt, base = start_world(1, "stop")
    log = tmp_path / "agent.log"
    agent = start_agent(0, f"udpin://0.0.0.0:{base}", "stop", log)

    async def coordinate():
        session = open_bus(connect=[ep])
        coord = Coordinator(session, "stop", [0], ref3, mission, speed=SPEED, duration_s=60.0)
        task = asyncio.create_task(coord.fly(ready_timeout_s=60))
        try:
            end = time.monotonic() + 60
            while "wait -> swarm" not in log.read_text():
                assert time.monotonic() < end and not task.done(), "the swarm phase never started"
                await asyncio.sleep(0.2)
            agent.send_signal(signal.SIGTERM)
            code = await asyncio.get_running_loop().run_in_executor(None, agent.wait, 60)
            return code
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            session.close()

    assert asyncio.run(coordinate()) == 0, log.read_text()[-2000:]
    text = log.read_text()
    assert "asked to stop: landing first" in text and "landed" in text
    st = rt.world.vehicles[0].state()
    assert st.on_ground and -st.position_ned[2] < 0.3
