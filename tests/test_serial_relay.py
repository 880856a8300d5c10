"""The world's relay between an agent and its firmware's SERIAL2 (sim_bridge.serial_relay), over real TCP sockets:
free, it forwards at once; ticked, it holds what the agent sends until the world stands and releases it, the
answered setpoint only, command retries dropped; the firmware's bytes always go straight to the agent."""

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_bridge.serial_relay import SerialRelay, split_frames

MAV = mav.MAVLink(None, srcSystem=245, srcComponent=191)


def command(cmd: int, confirmation: int = 0) -> bytes:
    return MAV.command_long_encode(1, 1, cmd, confirmation, 1, 0, 0, 0, 0, 0, 0).pack(MAV)


def setpoint(a_n: float, a_e: float, a_d: float) -> bytes:
    return MAV.set_position_target_local_ned_encode(0, 1, 1, 1, 3135, 0, 0, 0, 0, 0, 0, a_n, a_e, a_d, 0, 0).pack(MAV)


def heartbeat() -> bytes:
    return MAV.heartbeat_encode(6, 8, 0, 0, 4).pack(MAV)


def read_frames(sock: socket.socket, relay: SerialRelay, wait_s: float = 0.5) -> list:
    """What arrives on `sock` within wait_s while the relay is served (the world's thread polls it at every frame)."""
    sock.settimeout(0.01)
    buf = bytearray()
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        relay.poll(0.01)
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        if not data:
            break
        buf += data
    parser = mav.MAVLink(None)
    return [parser.decode(bytearray(f)) for f in split_frames(buf)]


def until(ok, relay: SerialRelay, wait_s: float = 5.0) -> bool:
    end = time.monotonic() + wait_s
    while not ok() and time.monotonic() < end:
        relay.poll(0.01)
    return ok()


@pytest.fixture
def relay_pair():
    fw_listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    fw_listen.bind(("127.0.0.1", 0))
    fw_listen.listen(1)
    relay = SerialRelay([fw_listen.getsockname()[1]])
    agent = socket.create_connection(("127.0.0.1", relay.ports[0]), timeout=5)
    assert until(relay.all_connected, relay)  # the relay accepted the agent and connected to the firmware
    fw_listen.settimeout(5)
    firmware, _ = fw_listen.accept()
    try:
        yield relay, relay.endpoints[0], agent, firmware
    finally:
        relay.close()
        for s in (agent, firmware, fw_listen):
            s.close()


def test_free_forwards_at_once_both_ways(relay_pair):
    relay, _ep, agent, firmware = relay_pair
    agent.sendall(heartbeat() + setpoint(0.5, 0, 0))
    got = read_frames(firmware, relay)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED"]
    firmware.sendall(MAV.command_ack_encode(400, 0).pack(MAV))
    assert [m.get_type() for m in read_frames(agent, relay)] == ["COMMAND_ACK"]


def test_ticked_holds_until_released_with_the_answered_setpoint_only(relay_pair):
    relay, ep, agent, firmware = relay_pair
    ep.ticked = True
    agent.sendall(setpoint(0.1, 0, 0) + heartbeat() + setpoint(0.25, -0.5, 0.125) + command(400) + command(400, 1)
                  + setpoint(0.1, 0, 0))
    assert until(lambda: ep.has_commands((400,)) and ep.has_setpoint((0.25, -0.5, 0.125)), relay)
    assert not ep.has_commands((400, 400))  # the retry (confirmation 1) was dropped
    assert not ep.has_setpoint((0.3, 0, 0))
    assert read_frames(firmware, relay, 0.3) == []  # nothing while the world runs
    ep.release((0.25, -0.5, 0.125))
    got = read_frames(firmware, relay)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    assert (got[1].afx, got[1].afy, got[1].afz) == (0.25, -0.5, 0.125)
    assert got[2].command == 400 and got[2].confirmation == 0
    assert ep.counts["dropped_setpoints"] == 2 and ep.counts["dropped_retries"] == 1
    firmware.sendall(MAV.command_ack_encode(400, 0).pack(MAV))  # the firmware's side is never held
    assert [m.get_type() for m in read_frames(agent, relay)] == ["COMMAND_ACK"]


def test_a_ticked_agent_keeps_the_firmwares_gcs_failsafe_fed_in_sim_time(relay_pair):
    """MAVSDK's heartbeat is wall-timed (1 Hz); a world at 6x real time would give the firmware one per 6 s of sim
    time, past FS_GCS_TIMEOUT (5 s). At each stand the agent answered, its last HEARTBEAT goes again if none went
    for a second of sim time; a stand it did not answer gets none."""
    relay, ep, agent, firmware = relay_pair
    ep.ticked = True
    agent.sendall(heartbeat())
    assert until(lambda: ep.heartbeat is not None, relay)
    kinds = []
    for t_s in (3.0, 3.5, 4.0, 5.0, 6.0):  # ticks at sim times; one wall heartbeat, at the first
        ep.release(None, t_s)
        kinds.append([m.get_type() for m in read_frames(firmware, relay, 0.2)])
    assert kinds == [["HEARTBEAT"], [], ["HEARTBEAT"], ["HEARTBEAT"], ["HEARTBEAT"]]
    assert ep.counts["heartbeats_repeated"] == 3  # the first was the agent's own, held for the stand
    ep.release(None, None)  # the agent did not answer the 7.0 s tick: the firmware's failsafe is told the truth
    ep.release(None, None)
    assert read_frames(firmware, relay, 0.3) == []


def test_between_stands_the_firmware_gets_a_heartbeat_each_sim_second_while_the_agents_own_still_come(
        relay_pair, monkeypatch):
    """The world runs free before tick 0 and through the landing: at 6x real time MAVSDK's wall-timed heartbeats
    were 6 s of sim apart there. The relay repeats the agent's last one each sim second while the agent's own still
    come in wall time (AGENT_ALIVE_WALL_S), and stops once they stop: a dead agent still trips the failsafe."""
    monkeypatch.setattr("sim_bridge.serial_relay.AGENT_ALIVE_WALL_S", 1.0)
    relay, ep, agent, firmware = relay_pair
    agent.sendall(heartbeat())
    assert [m.get_type() for m in read_frames(firmware, relay, 0.2)] == ["HEARTBEAT"]  # free: forwarded at once
    kinds = []
    for t_s in (10.0, 10.5, 11.0, 11.5, 12.0, 13.0):  # the world's feeds at these sim times, within 1 s of wall
        relay.feed_heartbeats(t_s)
        kinds.append([m.get_type() for m in read_frames(firmware, relay, 0.02)])
    assert kinds == [[], [], ["HEARTBEAT"], [], ["HEARTBEAT"], ["HEARTBEAT"]]  # the first: the agent's own went
    assert ep.counts["heartbeats_repeated"] == 3 and ep.counts["heartbeat_gap_max_s"] == 1.0
    time.sleep(1.1)  # the agent's heartbeats have stopped (in wall time)
    for t_s in (14.0, 15.0, 20.0):
        relay.feed_heartbeats(t_s)
    assert read_frames(firmware, relay, 0.2) == [] and ep.counts["heartbeats_repeated"] == 3
    agent.sendall(heartbeat())  # it is back: its own goes at once, and the gap it left is measured
    assert [m.get_type() for m in read_frames(firmware, relay, 0.2)] == ["HEARTBEAT"]
    relay.feed_heartbeats(21.0)
    assert ep.counts["heartbeat_gap_max_s"] == 8.0
    ep.ticked = True  # ticked: the world's stands decide (test above), feeding does nothing
    relay.feed_heartbeats(30.0)
    assert read_frames(firmware, relay, 0.2) == []


def wait_for(sock: socket.socket, relay: SerialRelay, kind: str, wait_s: float = 5.0) -> float:
    """Serve the relay until a `kind` message arrives on `sock`; the wall seconds it took."""
    t0, buf = time.perf_counter(), bytearray()
    parser = mav.MAVLink(None)
    while time.perf_counter() - t0 < wait_s:
        relay.poll(0.0005)
        try:
            buf += sock.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            continue
        if any(parser.decode(bytearray(f)).get_type() == kind for f in split_frames(buf)):
            return time.perf_counter() - t0
    raise AssertionError(f"no {kind} within {wait_s} s")


def test_the_agents_bytes_never_wait_for_a_delayed_ack(relay_pair):
    """MAVSDK's TCP client leaves Nagle on: a setpoint sent right after a heartbeat waits for the heartbeat's ACK,
    which the receiving kernel delays 40 ms when nothing goes back. The relay ACKs at once (TCP_QUICKACK)."""
    relay, _ep, agent, firmware = relay_pair  # the agent's socket is a plain one: Nagle on, as MAVSDK's
    waits_s = []
    for _ in range(20):
        agent.sendall(heartbeat())
        time.sleep(0.002)
        agent.sendall(setpoint(0.1, 0, 0))
        waits_s.append(wait_for(firmware, relay, "SET_POSITION_TARGET_LOCAL_NED"))
        firmware.sendall(heartbeat())  # the firmware's telemetry, forwarded to the agent
        wait_for(agent, relay, "HEARTBEAT")
        time.sleep(0.01)
    median_s = sorted(waits_s)[len(waits_s) // 2]
    assert median_s < 0.02, f"median {1e3 * median_s:.1f} ms: the agent's bytes waited for a delayed ACK"
