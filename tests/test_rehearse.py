"""`spoc-fleet rehearse`: a secure fleet made by `fleet init`, flown whole on this machine while intruders try.

The router is `spoc-fleet router`, the copters are the JSBSim world behind pty serial links, each agent is
started from its own bundle by its systemd unit's ExecStart, the coordinator uses the fleet's [coordinator]
credentials; every link is mutual TLS with user/password and the ACL. Intruders (no credentials, a copter's
credentials, an expired and a foreign certificate) attack during the flight: each attempt is refused or has
no effect on any copter, the flight completes, the router's log names them, nothing is left running.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from test_fleet_security import _client, _leaf, _open
from test_fly_sim import leftovers
from spoc_fleet.core.messages import CommandMessage, PoseMessage, RangesMessage, command_key, pose_key, ranges_key


def spoc(*args, **kw):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=120, **kw)


class Intruders(threading.Thread):
    """Attack the rehearsal's router from outside the fleet's process tree until told to stop."""

    def __init__(self, ep: str, fd: Path, tmp: Path):
        super().__init__(daemon=True)
        self.ep, self.fd, self.tmp = ep, fd, tmp
        self.stop = threading.Event()
        self.admitted: list[str] = []  # sessions the router let in that should not have been
        self.attempts = 0
        self.commands_seen = 0  # by a copter's credentials subscribed to the command stream (allowed, harmless)

    def run(self):
        fd, pw2 = self.fd, (self.fd / "copters/2/zenoh.password").read_text().strip()
        for what, cfg in {
            "no credentials": _client(self.ep, fd, None, None, None),
            "expired certificate": _client(self.ep, fd, _leaf(fd, self.tmp / "expired", "copter-2", expired=True),
                                           "copter-2", pw2),
            "foreign certificate": _client(self.ep, fd, _leaf(fd, self.tmp / "foreign", "copter-2", foreign=True),
                                           "copter-2", pw2),
        }.items():
            try:
                _open(cfg).close()
                self.admitted.append(what)
            except zenoh.ZError:
                pass
        s = _open(_client(self.ep, fd, str(fd / "copters/2/copter"), "copter-2", pw2))  # a copter's own, misused
        try:
            s.declare_subscriber(command_key("lab"), lambda _smp: setattr(self, "commands_seen",
                                                                           self.commands_seen + 1))
            while not self.stop.wait(0.2):
                s.put(command_key("lab"), CommandMessage(time_s=1.0, source="intruder", command="kill").to_bytes())
                s.put(ranges_key("lab", 1), RangesMessage(copter_id=1, time_s=1.0, source="intruder", sensor_index=(0,),
                                                          ranges_m=(0.3,), max_range_m=(7.0,)).to_bytes())
                s.put(pose_key("lab", 3), PoseMessage(copter_id=3, time_s=1.0, source="intruder",
                                                      position_ned_m=(0.0, 0.0, -1.0), velocity_ned_mps=(0, 0, 0),
                                                      attitude_rpy_rad=(0, 0, 0)).to_bytes())
                self.attempts += 1
        finally:
            s.close()


@pytest.mark.slow
def test_rehearsal_of_three_copters_flies_securely_and_intruders_get_nowhere(tmp_path):
    fd = tmp_path / "lab"
    r = spoc("fleet", "init", "--name", "lab", "--copters", 3, "-o", fd, "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "run"
    env = dict(os.environ, TMPDIR=str(tmp_path), COLUMNS="240")  # every temporary file of the run under tmp_path
    proc = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "rehearse", "--fleet", str(fd / "fleet.toml"),
                             "--duration", "4", "--out", str(out), "--logs"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    lines, intruders = [], None
    try:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"router listening on (tls/127\.0\.0\.1:\d+)", line)
            if m and intruders is None:
                intruders = Intruders(m.group(1), fd, tmp_path)
                intruders.start()
        code = proc.wait(600)
    finally:
        if proc.poll() is None:
            proc.kill()
        if intruders is not None:
            intruders.stop.set()
            intruders.join(30)
    stdout, stderr = "".join(lines), proc.stderr.read()
    assert code == 0, stdout[-3000:] + stderr[-3000:]
    assert intruders is not None and intruders.admitted == [] and intruders.attempts > 20

    # the flight: the same run folder as fly --sim, every copter flew the swarm phase and landed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rehearsal"] is True and summary["copters"] == 3 and summary["fleet"] == "lab"
    for name in ("trajectory.csv", "summary.json", "paths.png", "run.rrd", "genome.json", "mission.toml"):
        assert (out / name).stat().st_size > 0, name
    assert not summary["objectives"]["collided"]
    texts = [e["text"] for e in summary["events"]]
    landed = {e["source"] for e in summary["events"] if e["text"] == "landed"}
    assert len(landed) == 3, summary["events"]
    assert not any("kill" in t and "command" in t and "intruder" in t for t in texts)
    for cid in (1, 2, 3):
        log = (out / "logs" / f"agent-{cid}.log").read_text()
        assert "kill" not in log.lower(), log[-2000:]
        assert "INSECURE" not in log
    rows = (out / "trajectory.csv").read_text().splitlines()[1:]
    assert len(rows) == 3 * 41
    alts = [-float(r.split(",")[4]) for r in rows]
    assert min(alts) > 4.0  # every copter at altitude for the whole swarm phase: nobody was killed or moved

    # every link through the router was mutual TLS + auth + ACL, and the router names each intrusion
    router = (out / "logs" / "router.log").read_text()
    assert "TLS mutual, auth on, ACL on" in stdout
    for needle in ("peer sent no certificates", "certificate expired", "UnknownIssuer",
                   "ACL refused: user 'copter-2' (certificate 'copter-2') may not put on spoc/lab/cmd/command",
                   "ACL refused: user 'copter-2' (certificate 'copter-2') may not put on spoc/lab/copter/1/ranges",
                   "ACL refused: user 'copter-2' (certificate 'copter-2') may not put on spoc/lab/copter/3/pose"):
        assert needle in router, f"{needle!r} not in the router's log:\n{router[-3000:]}"
    legit = [line for line in router.splitlines() if "ACL refused" in line and "copter-2" not in line]
    assert legit == [], legit  # the fleet's own participants were never refused anything

    # nothing left behind: no process of this run, the router's port free again
    assert leftovers(tmp_path) == []
    port = int(re.search(r"tls/127\.0\.0\.1:(\d+)", stdout).group(1))
    with socket.socket() as s:  # no listener left on it (connections the router closed may linger in TIME_WAIT)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("spoc-")) == []


def test_rehearse_refuses_an_insecure_fleet_and_bad_options(tmp_path):
    finken = Path(__file__).resolve().parents[1] / "missions" / "fleets" / "finken.toml"
    r = spoc("rehearse", "--fleet", finken)
    assert r.returncode == 2 and "TLS" in r.stderr and "fleet init" in r.stderr
    fd = tmp_path / "lab"
    assert spoc("fleet", "init", "--name", "lab", "--copters", 2, "-o", fd).returncode == 0
    r = spoc("rehearse", "--fleet", fd / "fleet.toml", "--fault", "kill-agent:7@1", "--out", tmp_path / "o")
    assert r.returncode == 2 and "--fault" in r.stderr and not (tmp_path / "o").exists()
    r = spoc("rehearse", "--fleet", fd / "fleet.toml", "--fault", "mute-ranges:1@1")
    assert r.returncode == 2 and "mute-ranges" in r.stderr
    r = spoc("rehearse", "--fleet", fd / "fleet.toml", "--duration", "1")
    assert r.returncode == 2 and "--duration" in r.stderr
