"""`spoc-fleet rehearse --arducopter`: the dress rehearsal with real ArduCopter SITL instances as the flight
controllers, each loaded with its own bundle's parameter file the way a user loads it, flown twice in a row on the
same instances; bad input starts nothing; every process is gone at the end, also after Ctrl-C."""

from __future__ import annotations

import gzip
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from test_fly_sim import _processes_mentioning

REFERENCE = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"


def spoc(*args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kw)


def _processes_in(folder: Path) -> list[int]:
    """Processes whose command line names `folder` or whose working directory is inside it (a SITL instance)."""
    pids = set(_processes_mentioning(str(folder)))
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if str(Path(os.readlink(d / "cwd"))).startswith(str(folder)):
                    pids.add(int(d.name))
            except OSError:
                continue
    return sorted(pids)


def leftovers(folder: Path, wait_s: float = 15.0) -> list[int]:
    end = time.monotonic() + wait_s
    while _processes_in(folder) and time.monotonic() < end:
        time.sleep(0.2)
    return _processes_in(folder)


@pytest.fixture
def lab(tmp_path):
    """A secure fleet of three copters (fleet init: TLS, auth, ACL; each copter at its place in the formation)."""
    r = spoc("fleet", "init", "--name", "lab", "--copters", 3, "-o", tmp_path / "lab", "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    return tmp_path / "lab" / "fleet.toml"


def test_bad_firmware_inputs_start_nothing_and_write_nothing(tmp_path, lab, arducopter, arducopter_pdef):
    script = tmp_path / "arducopter"
    script.write_text("#!/bin/sh\necho ArduCopter\n")
    script.chmod(0o755)
    foreign = tmp_path / "foreign.xml.gz"
    foreign.write_bytes(gzip.compress(b"<html><body>not a parameter file</body></html>"))
    unreadable = tmp_path / "apm.pdef.xml"
    unreadable.write_text("<paramfile/>")
    unreadable.chmod(0)
    out, sitl_dir = tmp_path / "out", tmp_path / "sitl"
    cases = [
        (["--arducopter", tmp_path / "none"], "--arducopter", "does not exist"),
        (["--arducopter", lab], "--arducopter", "not an executable"),
        (["--arducopter", script], "--arducopter", "is not ArduCopter"),
        (["--arducopter", arducopter.path], "--pdef", "4.7.0-dev, not a release the project knows"),
        (["--arducopter", arducopter.path, "--pdef", foreign], "--pdef", str(foreign)),
        (["--arducopter", arducopter.path, "--pdef", tmp_path / "none.xml"], "--pdef", "none.xml"),
        (["--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--missions", 0], "--missions", "at least 1"),
        (["--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--origin", "north"], "--origin", "LAT,LON,ALT"),
        (["--arducopter", arducopter.path, "--pdef", arducopter_pdef, "--sitl-defaults", tmp_path / "no.parm"],
         "--sitl-defaults", "no.parm"),
        (["--pdef", arducopter_pdef], "--pdef", "give --arducopter"),
        (["--missions", 2], "--missions", "give --arducopter"),
    ]
    if os.geteuid() != 0:  # root reads a mode-0 file
        cases.append((["--arducopter", arducopter.path, "--pdef", unreadable], "--pdef", str(unreadable)))
    for args, option, text in cases:
        r = spoc("rehearse", "--fleet", lab, "--duration", 5, "--out", out, "--sitl-dir", sitl_dir, *args)
        err = " ".join(r.stderr.split())
        assert r.returncode == 2, (args, r.stdout[-1500:], r.stderr[-1500:])
        assert len(r.stderr.strip().splitlines()) <= 3 and option in err and text in err, (args, err)
        assert not out.exists() and not sitl_dir.exists(), args  # nothing written
        assert "Traceback" not in r.stderr
    assert leftovers(tmp_path, 0) == []  # nothing started


def test_copters_standing_on_each_other_are_bad_input(tmp_path, lab, arducopter, arducopter_pdef):
    """Separate SITL worlds with one home would be a collision at 0 s: the fleet's places are checked first."""
    text = lab.read_text()
    clashing = re.sub(r"home_ne_m = \[[^\]]*\]", "home_ne_m = [1.0, 1.0]", text)
    assert clashing != text
    lab.write_text(clashing)
    r = spoc("rehearse", "--fleet", lab, "--arducopter", arducopter.path, "--pdef", arducopter_pdef,
             "--out", tmp_path / "out")
    assert r.returncode == 2 and "home_ne_m" in r.stderr and "copters 1 and 2" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()
    r = spoc("fly", "--fleet", lab, "--genome", REFERENCE, "--out", tmp_path / "out")
    assert r.returncode == 2 and "home_ne_m" in r.stderr, r.stderr  # fly --fleet too: before any network


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_three_real_arducopters_rehearse_twice_on_the_same_instances(tmp_path, lab, arducopter, arducopter_pdef,
                                                                      arducopter_defaults):
    out, sitl_dir = tmp_path / "run", tmp_path / "sitl"
    parm = tmp_path / "copter.parm"  # a copy, so every SITL process names tmp_path in its command line
    parm.write_bytes(Path(arducopter_defaults).read_bytes())
    env = dict(os.environ, TMPDIR=str(tmp_path), COLUMNS="240")
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "rehearse", "--fleet", str(lab), "--genome",
                        str(REFERENCE), "--duration", "5", "--arducopter", str(arducopter.path), "--pdef",
                        str(arducopter_pdef), "--sitl-defaults", str(parm), "--sitl-dir", str(sitl_dir),
                        "--missions", "2", "--out", str(out), "--logs"],
                       capture_output=True, text=True, timeout=1800, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-3000:]
    # each copter got its bundle's file in file order, at the firmware's own system id 1, and answers as its id
    for cid in (1, 2, 3):
        assert re.search(rf"copter {cid}: \d+ parameters of ardupilot.param loaded in file order into the SITL "
                         rf"as system 1 .*it answers as system {cid}", " ".join(r.stdout.split())), r.stdout[-3000:]
    homes, last = None, None
    for k in (1, 2):
        folder = out / f"mission-{k}"
        s = json.loads((folder / "summary.json").read_text())
        assert s["rehearsal"] is True and s["sim"] is False and s["mission_of"] == [k, 2] and s["copters"] == 3
        assert s["security"] == "mutual TLS, user/password, ACL"
        assert s["firmware_reported"] == {str(c): "4.7.0 dev" for c in (1, 2, 3)}, s["firmware_reported"]
        assert not s["objectives"]["collided"], s["events"]
        landed = {e["source"] for e in s["events"] if e["text"] == "landed"}
        assert landed == {"copter 1", "copter 2", "copter 3"}, s["events"]
        assert not [e for e in s["events"] if e["level"] == "error"], s["events"]
        homes = np.array([s["arducopter"]["homes_ne_m"][str(c)] for c in (1, 2, 3)])
        rows = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)
        first = rows[rows[:, 0] == 0.0]
        assert (-first[:, 4] > 4.0).all()
        if k == 1:  # the pose frame: every SITL took off from its place in the formation around the origin
            np.testing.assert_allclose(first[:, 2:4], homes, atol=1.0)
        else:  # and the frame lasts: mission 2 takes off where mission 1 landed (the swarm had moved on), not at home
            assert (np.hypot(*(first[:, 2:4] - last[:, 2:4]).T) < 25.0).all(), (first, last)
        last = rows[rows[:, 0] == rows[:, 0].max()]
        for cid in (1, 2, 3):
            assert (folder / "logs" / f"agent-{cid}.log").stat().st_size > 0
    np.testing.assert_allclose(homes, [[0, 0], [2.5, 0], [-2.5, 0]], atol=0.02)  # fleet init's formation, 1.1 cm steps
    # the second mission's agents found the copters as the first left them: the same processes, no new load
    assert r.stdout.count("loaded in file order") == 3
    for cid in (1, 2, 3):
        assert (sitl_dir / f"copter-{cid}" / "eeprom.bin").stat().st_size > 0  # kept for the next command
    assert leftovers(tmp_path) == []


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_ctrl_c_stops_every_sitl_agent_and_router(tmp_path, arducopter, arducopter_pdef, arducopter_defaults):
    r = spoc("fleet", "init", "--name", "lab", "--copters", 2, "-o", tmp_path / "lab", "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    parm = tmp_path / "copter.parm"
    parm.write_bytes(Path(arducopter_defaults).read_bytes())
    env = dict(os.environ, TMPDIR=str(tmp_path), COLUMNS="240")
    proc = subprocess.Popen([sys.executable, "-m", "spoc_fleet", "rehearse", "--fleet", str(tmp_path / "lab/fleet.toml"),
                             "--duration", "30", "--arducopter", str(arducopter.path), "--pdef", str(arducopter_pdef),
                             "--sitl-defaults", str(parm), "--out", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    seen = []
    try:
        for line in proc.stdout:  # the moment everything runs: SITLs, router, agents
            seen.append(line)
            if "agents: 2 processes" in line:
                break
        assert any("agents: 2 processes" in s for s in seen), "".join(seen) + proc.stderr.read()
        running = _processes_in(tmp_path)
        assert len(running) >= 2 + 2 + 1, running  # two SITLs, two agents, the router (and the command itself)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 130, "".join(seen) + proc.stdout.read() + proc.stderr.read()
    assert leftovers(tmp_path) == []
    assert not (tmp_path / "run").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith("spoc-")] == []  # temporary folders gone


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_a_second_command_on_the_kept_sitl_folders_finds_the_copters_as_left(tmp_path, arducopter, arducopter_pdef,
                                                                            arducopter_defaults):
    """--sitl-dir: a user's next rehearsal boots the same copters (their eeprom: ids and parameters as loaded)."""
    r = spoc("fleet", "init", "--name", "lab", "--copters", 2, "-o", tmp_path / "lab", "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    parm = tmp_path / "copter.parm"
    parm.write_bytes(Path(arducopter_defaults).read_bytes())
    env = dict(os.environ, TMPDIR=str(tmp_path), COLUMNS="240")
    outs = []
    for k in (1, 2):
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "rehearse", "--fleet", str(tmp_path / "lab/fleet.toml"),
                            "--duration", "5", "--arducopter", str(arducopter.path), "--pdef", str(arducopter_pdef),
                            "--sitl-defaults", str(parm), "--sitl-dir", str(tmp_path / "sitl"),
                            "--out", str(tmp_path / f"run{k}")],
                           capture_output=True, text=True, timeout=1200, env=env, cwd=tmp_path)
        assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-3000:]
        outs.append(" ".join(r.stdout.split()))
        assert leftovers(tmp_path) == []  # the instances end with each command; their folders stay
    # the first command met fresh copters at system id 1; the second, copters that already answer as their ids
    assert re.search(r"copter 2: \d+ parameters of ardupilot.param loaded in file order into the SITL as system 1 \(",
                     outs[0]), outs[0][-3000:]
    assert re.search(r"copter 2: \d+ parameters of ardupilot.param loaded in file order into the SITL as system 2 \(",
                     outs[1]), outs[1][-3000:]
    s = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert not s["objectives"]["collided"] and s["firmware_reported"] == {"1": "4.7.0 dev", "2": "4.7.0 dev"}
