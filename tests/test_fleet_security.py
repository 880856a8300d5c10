"""Secure by default: `fleet init` -> `fleet check`; insecure fleets refused; the shipped router refuses intruders.

Real parts only: the credentials are made by `spoc-fleet fleet init` (cryptography), the router is
`spoc-fleet router` (zenoh router mode in-process, a subprocess here), the sessions are real zenoh 1.x
sessions on loopback TLS, and the copter side decodes with the agent's own Inbox/BusDecoder.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from spoc_fleet.core import credentials
from spoc_fleet.core.fleet import fleet_security_gaps, load_fleet
from spoc_fleet.core.bus import Inbox
from spoc_fleet.core.messages import CommandMessage, PoseMessage, RangesMessage, command_key, pose_key, ranges_key

FINKEN = Path(__file__).resolve().parents[1] / "missions" / "fleets" / "finken.toml"
GENOME = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"


def spoc(*args, **kw):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=120, **kw)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet") / "lab"
    r = spoc("fleet", "init", "--name", "lab", "--copters", 3, "-o", d, "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    return d


def test_fleet_init_then_check_shows_tls_auth_and_acl_on(fleet_dir):
    r = spoc("fleet", "check", fleet_dir / "fleet.toml")
    assert r.returncode == 0, r.stdout + r.stderr
    out = " ".join(r.stdout.split())
    assert "TLS on (mutual), auth on, ACL on" in out and "secure: mutual TLS" in out and "INSECURE" not in out
    fl = load_fleet(fleet_dir / "fleet.toml")
    assert fleet_security_gaps(fl) == [] and [c.id for c in fl.copter] == [1, 2, 3]
    secrets = [fleet_dir / "ca/ca.key", fleet_dir / "router/router.key", fleet_dir / "router/users.txt",
               fleet_dir / "coordinator/coordinator.key", fleet_dir / "coordinator/zenoh.password"]
    secrets += [fleet_dir / f"copters/{i}/{n}" for i in (1, 2, 3) for n in ("copter.key", "zenoh.password")]
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in secrets)
    users = dict(line.split(":", 1) for line in (fleet_dir / "router/users.txt").read_text().split())
    assert set(users) == {"coordinator", "copter-1", "copter-2", "copter-3"} and len(set(users.values())) == 4
    assert users["copter-2"] == (fleet_dir / "copters/2/zenoh.password").read_text().strip()
    info = credentials.check_certificate(fleet_dir / "copters/2/copter.pem", fleet_dir / "ca/ca.pem",
                                         fleet_dir / "copters/2/copter.key", "copter-2")
    assert info.common_name == "copter-2"
    # a tampered credential is named by check (exit 1)
    (fleet_dir / "copters/3/copter.pem").rename(fleet_dir / "copters/3/copter.pem.bak")
    try:
        bad = spoc("fleet", "check", fleet_dir / "fleet.toml")
    finally:
        (fleet_dir / "copters/3/copter.pem.bak").rename(fleet_dir / "copters/3/copter.pem")
    assert bad.returncode == 1 and "does not exist" in bad.stdout


def test_fleet_init_bad_input_and_existing_folder(tmp_path):
    r = spoc("fleet", "init", "--name", "Lab Fleet", "--copters", 2, "-o", tmp_path / "x")
    assert r.returncode == 2 and "--name" in r.stderr and not (tmp_path / "x").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "a").write_text("1")
    r = spoc("fleet", "init", "--name", "lab", "--copters", 2, "-o", tmp_path / "full")
    assert r.returncode == 2 and "not an empty folder" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]  # nothing half-written beside it


def test_insecure_fleets_are_refused_unless_insecure(tmp_path):
    r = spoc("fly", "--fleet", FINKEN, "--genome", GENOME)
    assert r.returncode == 2, r.stderr
    err = " ".join(r.stderr.split())
    assert "not secure" in err and "TLS" in err and "authentication ([zenoh.auth]" in err and "the ACL ([acl]" in err
    assert "--insecure" in err
    # --insecure goes on, and says so (here it stops at the missing genome, before any network)
    r = spoc("fly", "--fleet", FINKEN, "--genome", tmp_path / "none.json", "--insecure")
    assert r.returncode == 2 and "WARNING: INSECURE fleet" in r.stderr and "none.json" in r.stderr
    # an agent config without TLS/auth (a bundle of the old fleet file) is refused too
    agent = tmp_path / "agent.toml"
    agent.write_text('schema = "spoc.agent/1"\ncopter_id = 1\nfleet = "finken"\n'
                     'connection = "serial:///dev/ttyAMA0:921600"\ngenome = "g.json"\nmission = "m.toml"\n'
                     '[zenoh]\nmode = "client"\nconnect = ["tcp/192.168.42.1:7447"]\n')
    r = spoc("agent", "--config", agent)
    assert r.returncode == 2 and "not secure" in r.stderr
    r = spoc("agent", "--connection", "serial:///dev/ttyAMA0:921600", "--copter-id", 1, "--genome", GENOME,
             "--fleet", "finken", "--zenoh-connect", "tcp/192.168.42.1:7447")
    assert r.returncode == 2 and "not secure" in r.stderr


# ---- the router we ship, and intruders -----------------------------------------------------------------------
def _client(ep: str, fleet_dir: Path, cert: str | None, user: str | None, password: str | None,
            ca: Path | None = None) -> dict:
    tls = {"root_ca_certificate": str(ca or fleet_dir / "ca/ca.pem")}
    if cert is not None:
        tls.update(enable_mtls=True, connect_certificate=f"{cert}.pem", connect_private_key=f"{cert}.key")
    cfg = {"mode": "client", "connect": {"endpoints": [ep], "timeout_ms": 2000},
           "scouting": {"multicast": {"enabled": False}}, "transport": {"link": {"tls": tls}}}
    if user is not None:
        cfg["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
    return cfg


def _open(cfg: dict):
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def _leaf(fleet_dir: Path, out: Path, cn: str, *, expired=False, foreign=False) -> str:
    """An expired certificate of the fleet's CA, or a certificate of another CA, for `cn`."""
    if foreign:
        ca_key, ca = credentials.make_ca("other")
    else:
        ca = x509.load_pem_x509_certificate((fleet_dir / "ca/ca.pem").read_bytes())
        ca_key = serialization.load_pem_private_key((fleet_dir / "ca/ca.key").read_bytes(), None)
    start = credentials._now() - dt.timedelta(days=10) if expired else None
    key, cert = credentials.make_leaf(ca_key, ca, cn, "lab", days=1 if expired else 30, not_before=start)
    credentials.write_key_pair(key, cert, Path(f"{out}.pem"), Path(f"{out}.key"))
    return str(out)


@pytest.fixture
def router(fleet_dir, tmp_path):
    """`spoc-fleet router --fleet` on a loopback TLS port; yields (endpoint, path of its log)."""
    ep = f"tls/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    p = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "router", "--fleet", str(fleet_dir / "fleet.toml"),
                          "--listen", ep], stdout=subprocess.PIPE, stderr=open(log, "wb"), text=True)
    try:
        line = p.stdout.readline()  # the router accepts connections once it printed this
        assert "router listening on" in line and "TLS mutual, auth on, ACL on" in line, line + log.read_text()
        yield ep, log
    finally:
        p.terminate()
        assert p.wait(30) == 0, log.read_text()[-2000:]
        p.stdout.close()


def test_router_refuses_every_intruder_and_its_log_names_them(fleet_dir, router, tmp_path):
    ep, log = router
    pw = {u: (fleet_dir / f"{d}/zenoh.password").read_text().strip()
          for u, d in (("coordinator", "coordinator"), ("copter-1", "copters/1"), ("copter-2", "copters/2"))}
    fd = fleet_dir

    # sessions without valid credentials are refused at the door
    door = {
        "no credentials at all": _client(ep, fd, None, None, None),
        "no client certificate": _client(ep, fd, None, "copter-2", pw["copter-2"]),
        "no password": _client(ep, fd, str(fd / "copters/2/copter"), None, None),
        "wrong password": _client(ep, fd, str(fd / "copters/2/copter"), "copter-2", "guess"),
        "expired certificate": _client(ep, fd, _leaf(fd, tmp_path / "expired", "copter-2", expired=True),
                                       "copter-2", pw["copter-2"]),
        "foreign certificate": _client(ep, fd, _leaf(fd, tmp_path / "foreign", "copter-2", foreign=True),
                                       "copter-2", pw["copter-2"]),
    }
    for what, cfg in door.items():
        with pytest.raises(zenoh.ZError):
            _open(cfg).close()
            pytest.fail(f"{what}: the router let it in")

    async def scenario():
        loop = asyncio.get_running_loop()
        sessions = []

        def as_(cert, user):
            s = _open(_client(ep, fd, str(fd / cert), user, pw[user.split(":")[0]]))
            sessions.append(s)
            return s

        try:
            copter1 = as_("copters/1/copter", "copter-1")  # the victim, listening as its agent does
            inbox = Inbox(copter1, "lab", loop)
            got = []
            for key in (command_key("lab"), ranges_key("lab", 1), pose_key("lab", 3)):
                inbox.subscribe(key, got.append)
            coordinator = as_("coordinator/coordinator", "coordinator")
            for _ in range(100):  # until the coordinator's link carries data
                coordinator.put(command_key("lab"), CommandMessage(time_s=1.0, source="c", command="takeoff").to_bytes())
                await asyncio.sleep(0.05)
                if got:
                    break
            assert got, "the coordinator's command never arrived"
            got.clear()
            copter2 = as_("copters/2/copter", "copter-2")  # a copter's own credentials, misused
            mixed = _open(_client(ep, fd, str(fd / "copters/1/copter"), "copter-2", pw["copter-2"]))  # cert != user
            sessions.append(mixed)
            spy_cmds = []
            for s, name in ((copter2, "copter-2"), (mixed, "mixed")):
                s.declare_subscriber(command_key("lab"), lambda smp, who=name: spy_cmds.append(who))
            await asyncio.sleep(0.3)
            for s in (copter2, mixed):
                s.put(command_key("lab"), CommandMessage(time_s=2.0, source="intruder", command="kill").to_bytes())
                s.put(ranges_key("lab", 1), RangesMessage(copter_id=1, time_s=2.0, source="intruder",
                                                          sensor_index=(0,), ranges_m=(0.5,),
                                                          max_range_m=(7.0,)).to_bytes())
                s.put(pose_key("lab", 3), PoseMessage(copter_id=3, time_s=2.0, source="intruder", position_ned_m=(0.0, 0.0, -5.0),
                                                      velocity_ned_mps=(0, 0, 0),
                                                      attitude_rpy_rad=(0, 0, 0)).to_bytes())
            coordinator.put(command_key("lab"), CommandMessage(time_s=3.0, source="c", command="land").to_bytes())
            await asyncio.sleep(1.0)
            inbox.close()
            return [type(m).__name__ + ":" + getattr(m, "command", getattr(m, "source", "")) for m in got], spy_cmds
        finally:
            for s in sessions:
                s.close()

    received, spied = asyncio.run(scenario())
    assert received == ["CommandMessage:land"], received  # no kill, no forged ranges, no forged pose
    # by design every authenticated participant may read the command stream (every copter must): that
    # subscription has no effect on any copter; a user with another copter's certificate may read but not publish
    assert "copter-2" in spied
    time.sleep(0.5)
    text = log.read_text()
    for needle in ("peer sent no certificates", "certificate expired", "UnknownIssuer", "authentication refused",
                   "ACL refused: user 'copter-2' (certificate 'copter-2') may not put on spoc/lab/cmd/command",
                   "may not put on spoc/lab/copter/1/ranges", "may not put on spoc/lab/copter/3/pose",
                   "ACL refused: user 'copter-2' (certificate 'copter-1') may not put on spoc/lab/copter/1/ranges"):
        assert needle in text, f"{needle!r} not in the router's log:\n{text[-3000:]}"


# ---- bundles carry exactly the copter's own credentials ------------------------------------------------------
def export(*args):
    return subprocess.run([sys.executable, "-m", "genome_export.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def test_bundle_carries_exactly_the_copters_credentials_and_verify_checks_them(fleet_dir, tmp_path):
    b = tmp_path / "b2"
    r = export("bundle", GENOME, "--fleet", fleet_dir / "fleet.toml", "--copter-id", 2, "-o", b)
    assert r.returncode == 0, r.stderr
    assert "not secure" not in r.stderr
    for name, src in (("ca.pem", "ca/ca.pem"), ("copter.pem", "copters/2/copter.pem"),
                      ("copter.key", "copters/2/copter.key"), ("zenoh.password", "copters/2/zenoh.password")):
        assert (b / name).read_bytes() == (fleet_dir / src).read_bytes()
    assert (b / "copter.key").stat().st_mode & 0o777 == 0o600 and (b / "zenoh.password").stat().st_mode & 0o777 == 0o600
    # nothing of the CA key, the router, the coordinator or another copter
    others = [p.read_bytes() for p in fleet_dir.rglob("*") if p.is_file() and "copters/2/" not in str(p)
              and p.name != "ca.pem"]
    assert not any(f.read_bytes() in others for f in b.iterdir())
    manifest = json.loads((b / "MANIFEST.json").read_text())
    assert {"ca.pem", "copter.pem", "copter.key", "zenoh.password"} <= set(manifest["files"])
    agent = (b / "agent.toml").read_text()
    assert 'user = "copter-2"' in agent and 'connect_private_key = "copter.key"' in agent

    ok = export("verify", b, "--fleet", fleet_dir / "fleet.toml")
    assert ok.returncode == 0 and "signed by the fleet's CA" in " ".join(ok.stdout.split()), ok.stderr
    other = tmp_path / "other"
    assert spoc("fleet", "init", "--name", "lab", "--copters", 3, "-o", other).returncode == 0
    foreign = export("verify", b, "--fleet", other / "fleet.toml")  # another fleet's CA: not ours
    assert foreign.returncode == 1 and "not the fleet's CA certificate" in foreign.stderr
    os.chmod(b / "copter.key", 0o644)
    loose = export("verify", b)
    assert loose.returncode == 1 and "readable by others" in loose.stderr
    os.chmod(b / "copter.key", 0o600)
    # a certificate of another CA slipped in with a matching manifest is still caught
    for name in ("ca.pem", "copter.pem", "copter.key"):
        src = other / {"ca.pem": "ca/ca.pem", "copter.pem": "copters/2/copter.pem",
                       "copter.key": "copters/2/copter.key"}[name]
        (b / name).write_bytes(src.read_bytes())
    from genome_export.bundle import sha256_file

    for name in ("ca.pem", "copter.pem", "copter.key"):
        manifest["files"][name]["sha256"] = sha256_file(b / name)
    (b / "MANIFEST.json").write_text(json.dumps(manifest))
    swapped = export("verify", b, "--fleet", fleet_dir / "fleet.toml")
    assert swapped.returncode == 1 and "not signed by the fleet's CA" in swapped.stderr


def test_bundle_of_an_insecure_fleet_says_the_agent_will_refuse_it(tmp_path):
    r = export("bundle", GENOME, "--copter-id", 1, "-o", tmp_path / "b")
    assert r.returncode == 0 and "not secure" in r.stderr
    assert "[zenoh.auth]" in " ".join(r.stderr.split())  # the table's name is shown, not eaten as markup
    assert not {"copter.key", "zenoh.password"} & {p.name for p in (tmp_path / "b").iterdir()}
