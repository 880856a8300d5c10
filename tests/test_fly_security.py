"""Zenoh security for a real fleet: with the fleet file's auth + ACL, only the coordinator commands the fleet.

Real zenoh sessions on loopback: a router enforcing the ACL (the ground station's role, with the config
`spoc-fleet fleet router-config` writes), the agent's own subscription code (Inbox + CommandMessage),
the coordinator and an intruder holding a copter's credentials.
"""

import asyncio
import json
import socket
import subprocess
import sys

import pytest
import zenoh

from spoc_fleet.core.fleet import Acl, Zenoh
from spoc_fleet.core.bus import Inbox
from spoc_fleet.core.messages import CommandMessage, command_key

USERS = "coordinator:cpw\ncopter-1:pw1\ncopter-2:pw2\n"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_as(ep, user, pw, mode="client"):
    cfg = Zenoh(mode=mode, connect=[ep], auth={"user": user, "password": pw}).config_dict()
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def commands_received(router_cfg: dict, ep: str) -> list[str]:
    """Coordinator sends takeoff (until it arrives) then land; a copter-2 intruder sends kill in between."""
    sessions = [zenoh.open(zenoh.Config.from_json5(json.dumps(router_cfg)))]

    async def scenario():
        loop = asyncio.get_running_loop()
        agent = open_as(ep, "copter-1", "pw1")
        sessions.append(agent)
        inbox = Inbox(agent, "lab", loop)
        got = []
        inbox.subscribe(command_key("lab"), got.append)
        coordinator, intruder = open_as(ep, "coordinator", "cpw"), open_as(ep, "copter-2", "pw2")
        sessions.extend([coordinator, intruder])

        def cmd(who, what):
            who.put(command_key("lab"), CommandMessage(time_s=1.0, source=what, command=what).to_bytes())

        for _ in range(100):  # until the coordinator's link carries data
            cmd(coordinator, "takeoff")
            await asyncio.sleep(0.05)
            if got:
                break
        assert got, "the coordinator's command never arrived"
        got.clear()
        cmd(intruder, "kill")
        cmd(coordinator, "land")
        await asyncio.sleep(0.5)
        inbox.close()
        return [m.command for m in got]

    try:
        received = asyncio.run(scenario())
        with pytest.raises(zenoh.ZError):  # a wrong password does not even get a session
            sessions.append(open_as(ep, "coordinator", "guess"))
        return received
    finally:
        for s in sessions:
            s.close()


@pytest.mark.parametrize("enforced", [True, False])
def test_only_the_coordinator_can_command_the_fleet(tmp_path, enforced):
    (tmp_path / "users").write_text(USERS)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = {"mode": "router", "listen": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
              "transport": {"auth": {"usrpwd": {"dictionary_file": str(tmp_path / "users")}}},
              "access_control": Acl(enabled=enforced).access_control("lab", [1, 2])}
    received = commands_received(router, ep)
    if enforced:
        assert received == ["land"]
    else:  # without the ACL the intruder's kill gets through: the check above can fail
        assert "kill" in received and "land" in received


def test_router_config_from_the_fleet_file_enforces_the_acl(tmp_path):
    (tmp_path / "users").write_text(USERS)
    ep = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "fleet.toml").write_text(
        'schema = "spoc.fleet/1"\nname = "lab"\n[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7447"]\n'
        '[zenoh.auth]\nuser = "coordinator"\npassword = "cpw"\n[acl]\nenabled = true\n'
        '[[copter]]\nid = 1\nconnection = "serial:///dev/ttyAMA0:921600"\n'
        '[[copter]]\nid = 2\nconnection = "serial:///dev/ttyAMA0:921600"\n')
    out = tmp_path / "zenohd.json5"
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fleet", "router-config", str(tmp_path / "fleet.toml"),
                        "-o", str(out), "--listen", ep, "--users", str(tmp_path / "users")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert commands_received(json.loads(out.read_text()), ep) == ["land"]
    bad = subprocess.run([sys.executable, "-m", "spoc_fleet", "fleet", "router-config", str(tmp_path / "fleet.toml"),
                          "-o", str(tmp_path / "x.json5")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--users" in bad.stderr and not (tmp_path / "x.json5").exists()
