"""Zenoh security for a real fleet: with the fleet file's auth + ACL, only the coordinator commands the fleet.

Real zenoh sessions on loopback: a router enforcing the rendered ACL (the ground station's role),
the agent's own subscription code (Inbox + CommandMessage), the coordinator and intruders.
"""

import asyncio
import json
import socket

import pytest
import zenoh

from spoc_fleet.fleet import Acl, Zenoh
from spoc_fleet.fly.bus import Inbox
from spoc_fleet.messages import CommandMessage, command_key


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_as(ep, user, pw, mode="client"):
    cfg = Zenoh(mode=mode, connect=[ep], auth={"user": user, "password": pw}).config_dict()
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


@pytest.mark.parametrize("enforced", [True, False])
def test_only_the_coordinator_can_command_the_fleet(tmp_path, enforced):
    (tmp_path / "users").write_text("coordinator:cpw\ncopter-1:pw1\ncopter-2:pw2\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Zenoh(mode="peer", listen=[ep], auth={"user": "router", "password": "rpw",
                                                   "dictionary_file": str(tmp_path / "users")}).config_dict()
    router["mode"] = "router"
    router["access_control"] = Acl(enabled=enforced).access_control("lab", [1, 2])
    sessions = [zenoh.open(zenoh.Config.from_json5(json.dumps(router)))]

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
        cmd(intruder, "kill")  # a copter's credentials, but not the coordinator's
        cmd(coordinator, "land")
        await asyncio.sleep(0.5)
        inbox.close()
        return [m.command for m in got]

    try:
        received = asyncio.run(scenario())
        with pytest.raises(zenoh.ZError):  # a wrong password does not even get a session
            sessions.append(open_as(ep, "coordinator", "guess"))
    finally:
        for s in sessions:
            s.close()
    if enforced:
        assert received == ["land"]
    else:  # without the ACL the intruder's kill gets through: the check above can fail
        assert "kill" in received and "land" in received
