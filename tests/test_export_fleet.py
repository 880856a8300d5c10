"""Fleet (`spoc.fleet/1`) and agent (`spoc.agent/1`) config files; the Zenoh config they render is real zenoh's."""

from __future__ import annotations

import json
import socket
from importlib import resources
from pathlib import Path

import pytest
import zenoh

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import Acl, Zenoh, load_agent_config, load_fleet, parse_agent_config, parse_fleet

FINKEN = Path(str(resources.files("missions").joinpath("fleets/finken.toml")))


def fleet_data(**changes):
    data = {"schema": "spoc.fleet/1", "name": "lab", "zenoh": {"connect": ["tcp/127.0.0.1:7447"]},
            "copter": [{"id": 1, "connection": "serial:///dev/ttyAMA0:921600"},
                       {"id": 2, "connection": "udpin://0.0.0.0:14541", "ranges_source": "zenoh"}]}
    data.update(changes)
    return data


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_shipped_finken_fleet_loads():
    f = load_fleet(FINKEN)
    assert f.name == "finken" and [c.id for c in f.copter] == list(range(1, 8))
    assert all(c.connection == "serial:///dev/ttyAMA0:921600" for c in f.copter)
    assert f.zenoh.mode == "client" and f.zenoh.multicast_scouting is False


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"schema": "spoc.fleet/2"}, "schema"),
        ({"name": "Lab Fleet"}, "name"),
        ({"zenoh": {"connect": ["192.168.1.1:7447"]}}, "zenoh.connect"),
        ({"zenoh": {}}, "zenoh"),
        ({"zenoh": {"connect": ["tls/10.0.0.1:7447"]}}, "zenoh"),
        ({"copter": [{"id": 1, "connection": "/dev/ttyAMA0"}]}, "copter[0].connection"),
        ({"copter": [{"id": 1, "connection": "udpin://0.0.0.0:1"}, {"id": 1, "connection": "udpin://0.0.0.0:2"}]},
         "(file)"),
        ({"copter": []}, "copter"),
        ({"copter": [{"id": 0, "connection": "udpin://0.0.0.0:1"}]}, "copter[0].id"),
        ({"acl": {"enabled": True}}, "(file)"),
        ({"zenoh": {"connect": ["tcp/127.0.0.1:7447"], "auth": {"user": "u"}}}, "zenoh.auth"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_fleet_files_name_the_field(changes, field):
    with pytest.raises(SpocInputError) as exc:
        parse_fleet(fleet_data(**changes), "lab.toml")
    assert exc.value.field == field, str(exc.value)


def test_missing_fleet_file_and_unknown_copter(tmp_path):
    with pytest.raises(SpocInputError, match="does not exist"):
        load_fleet(tmp_path / "none.toml")
    with pytest.raises(SpocInputError) as exc:
        parse_fleet(fleet_data()).copter_by_id(9)
    assert exc.value.field == "--copter-id" and "ids: 1, 2" in str(exc.value)


def test_acl_keys_per_participant():
    acl = Acl()
    assert acl.publish_keys("lab", None) == ["spoc/lab/cmd/**"]
    assert acl.publish_keys("lab", 3) == ["spoc/lab/copter/3/**"]
    assert acl.user(3) == "copter-3" and acl.user(None) == "coordinator"


def test_rendered_zenoh_config_and_acl_open_a_real_session():
    z = Zenoh(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"])
    cfg = z.config_dict()
    cfg["access_control"] = Acl().access_control("lab", [1, 2])
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    try:
        assert str(session.zid())
    finally:
        session.close()
    # the same check rejects an ACL zenoh does not understand (so the test above can fail)
    cfg["access_control"]["rules"][0]["messages"] = ["shout"]
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def test_auth_password_file_is_read_at_render_time(tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    z = Zenoh(connect=["tcp/127.0.0.1:7447"], auth={"user": "copter-1", "password_file": str(pw)})
    assert z.config_dict()["transport"]["auth"]["usrpwd"] == {"user": "copter-1", "password": "s3cret"}


def agent_data(**changes):
    data = {"schema": "spoc.agent/1", "copter_id": 2, "fleet": "lab", "connection": "udpin://0.0.0.0:14541",
            "genome": "genome.json", "mission": "mission.toml", "ranges_source": "zenoh",
            "zenoh": {"mode": "peer", "connect": ["tcp/127.0.0.1:7447"]}}
    data.update(changes)
    return data


def test_agent_config_round_trip_and_relative_paths(tmp_path):
    cfg = parse_agent_config(agent_data())
    path = tmp_path / "sub" / "agent.toml"
    path.parent.mkdir()
    path.write_text(cfg.to_toml())
    back = load_agent_config(path)
    assert back == cfg
    assert back.resolve(path, back.genome) == path.parent.resolve() / "genome.json"
    assert back.resolve(path, "/abs/g.json") == Path("/abs/g.json")


@pytest.mark.parametrize(
    "changes, field",
    [({"ranges_source": "sonar"}, "ranges_source"), ({"copter_id": 300}, "copter_id"),
     ({"connection": "COM3"}, "connection"), ({"schema": "spoc.fleet/1"}, "schema")],
)
def test_bad_agent_config(changes, field):
    with pytest.raises(SpocInputError) as exc:
        parse_agent_config(agent_data(**changes), "agent.toml")
    assert exc.value.field == field


def _wait(pred, timeout_s=10.0):
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not pred():
        time.sleep(0.05)
    return pred()


@pytest.mark.parametrize("enabled", [True, False])
def test_acl_lets_only_the_coordinator_command_and_each_copter_its_own_keys(tmp_path, enabled):
    """Real zenoh sessions on loopback: a listener enforcing the rendered ACL, a copter and the coordinator."""
    import time

    (tmp_path / "users").write_text("coordinator:cpw\ncopter-1:pw1\ncopter-2:pw2\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    acl = Acl(enabled=enabled)
    hub = Zenoh(mode="peer", listen=[ep], auth={"user": "hub", "password": "hpw",
                                                "dictionary_file": str(tmp_path / "users")}).config_dict()
    hub["access_control"] = acl.access_control("lab", [1, 2])
    sessions = [zenoh.open(zenoh.Config.from_json5(json.dumps(hub)))]
    got = []
    sessions[0].declare_subscriber("spoc/lab/**", lambda s: got.append((str(s.key_expr), s.payload.to_string())))

    def join(user, pw):
        cfg = Zenoh(mode="peer", connect=[ep], auth={"user": user, "password": pw}).config_dict()
        sessions.append(zenoh.open(zenoh.Config.from_json5(json.dumps(cfg))))
        return sessions[-1]

    try:
        copter, coordinator = join("copter-1", "pw1"), join("coordinator", "cpw")
        # wait until both links carry data (a probe on an allowed key from each)
        assert _wait(lambda: (copter.put("spoc/lab/copter/1/probe", "p"), coordinator.put("spoc/lab/cmd/probe", "p"),
                              {k for k, _ in got} >= {"spoc/lab/copter/1/probe", "spoc/lab/cmd/probe"})[-1])
        got.clear()
        copter.put("spoc/lab/cmd/start", "copter")
        copter.put("spoc/lab/copter/1/state", "copter")
        copter.put("spoc/lab/copter/2/state", "copter")
        coordinator.put("spoc/lab/cmd/start", "coordinator")
        coordinator.put("spoc/lab/copter/1/state", "coordinator")
        assert _wait(lambda: len([g for g in got if not g[0].endswith("/probe")]) >= (2 if enabled else 5))
        time.sleep(0.3)  # anything that should have been dropped would have arrived by now
    finally:
        for s in sessions:
            s.close()
    got = [g for g in got if not g[0].endswith("/probe")]  # late probes from the wait loop
    expected = {("spoc/lab/cmd/start", "coordinator"), ("spoc/lab/copter/1/state", "copter")}
    if enabled:
        assert set(got) == expected
    else:  # without enforcement the same traffic all arrives: the check above can fail
        assert set(got) > expected and ("spoc/lab/cmd/start", "copter") in got
