"""A fresh venv with only the base install (what a FINken's Raspberry Pi gets) runs the companion's commands and
flies an agent against the sim world of the full install; commands of a missing extra say which one, exit 2.

Slow: builds the base venv once per session (`python3.11 -m venv` + `pip install -e <checkout>`, pip's cache).
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("numba", "llvmlite", "scipy", "matplotlib", "jsbsim", "rerun", "dask", "distributed", "deap")
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]  # building the venv on a busy 2-core box


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return env


@pytest.fixture(scope="session")
def base_venv(tmp_path_factory) -> Path:
    py = shutil.which("python3.11") or shutil.which("python3")
    venv = tmp_path_factory.mktemp("base-venv") / "venv"
    subprocess.run([py, "-m", "venv", str(venv)], check=True, timeout=300)
    r = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "--disable-pip-version-check", "-e", str(ROOT)],
                       capture_output=True, text=True, timeout=900, env=_env())
    if r.returncode != 0 and re.search(r"(No matching distribution|Could not fetch|connection)", r.stderr, re.I):
        pytest.skip(f"the package registry cannot be reached: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr[-3000:]
    return venv


def run(venv: Path, *argv, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / argv[0]), *map(str, argv[1:])], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env=_env())


def test_base_install_has_none_of_the_extras(base_venv):
    r = run(base_venv, "python", "-c", "import importlib.util as u, sys; "
            f"print([m for m in {HEAVY!r} if u.find_spec(m)])")
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_companion_commands_run_and_missing_extras_say_which(base_venv, tmp_path):
    assert run(base_venv, "spoc-fleet", "--help").returncode == 0
    r = run(base_venv, "spoc-fleet", "agent", "--help")
    assert r.returncode == 0 and "--config" in r.stdout, r.stderr
    r = run(base_venv, "spoc-fleet", "genome", "new", "--reference", "-o", tmp_path / "g.json")
    assert r.returncode == 0, r.stderr
    r = run(base_venv, "spoc-export", "params", tmp_path / "g.json", "-o", tmp_path / "swarm.param")
    assert r.returncode == 0, r.stderr
    for argv, extra in ((["evolve", "--ar", "II", "--out", tmp_path / "run"], "evolve"),
                        (["evaluate", tmp_path / "g.json", "-n", "1"], "sim"),
                        (["fly", "--sim", "--duration", "5", "--out", tmp_path / "fly"], "sim")):
        r = run(base_venv, "spoc-fleet", *argv, cwd=tmp_path)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and f"[{extra}] extra" in r.stderr, r.stderr
        assert f"pip install 'spoc-fleet[{extra}]'" in r.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "fly").exists()
    r = run(base_venv, "spoc-export", "sheet", tmp_path / "g.json", "-o", tmp_path / "s.pdf")
    assert r.returncode == 2 and "[viz] extra" in r.stderr and not (tmp_path / "s.pdf").exists(), r.stderr


def test_bundle_from_the_full_install_verifies_on_the_companion(base_venv, tmp_path):
    g = tmp_path / "g.json"
    subprocess.run([sys.executable, "-m", "spoc_fleet", "genome", "new", "--reference", "-o", g], check=True,
                   capture_output=True)
    b = tmp_path / "bundle"
    r = subprocess.run([sys.executable, "-c", "from genome_export.cli import main; main()", "bundle", str(g),
                        "--copter-id", "2", "--fleet", str(ROOT / "missions/fleets/finken.toml"), "-o", str(b),
                        "--install-dir", str(b), "--spoc-fleet-bin", str(base_venv / "bin" / "spoc-fleet")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    r = run(base_venv, "spoc-export", "verify", b)
    assert r.returncode == 0, r.stdout + r.stderr
    # the unit's ExecStart, as systemd runs it, in the base venv: it gets to the agent config and refuses the
    # shipped fleet's insecure bus (exit 2, one line), having imported none of the extras
    exec_start = next(ln for ln in (b / "spoc-agent.service").read_text().splitlines() if ln.startswith("ExecStart="))
    argv = exec_start.removeprefix("ExecStart=").split()
    assert argv[:2] == [str(base_venv / "bin" / "spoc-fleet"), "agent"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=dict(_env(), PYTHONPROFILEIMPORTTIME="1"))
    mods = {m.split(".")[0] for m in re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", r.stderr, re.M)}
    assert r.returncode == 2 and "not secure" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert {"spoc_fleet", "pydantic"} <= mods and not mods & set(HEAVY)
    (b / "agent.toml").write_text((b / "agent.toml").read_text() + "\n")
    assert run(base_venv, "spoc-export", "verify", b).returncode == 1


def test_agent_from_the_base_install_flies_the_sim_vehicle(base_venv, tmp_path, monkeypatch):
    """World and coordinator from the full install (this process), the agent from the base venv; the agent's
    log records every module it imported while flying (PYTHONPROFILEIMPORTTIME): none of the extras."""
    from spoc_fleet.fly.launcher import SimFlight, fly_sim
    from spoc_fleet.core.genome import reference_genome
    from spoc_fleet.core.mission import load_mission

    m = load_mission().with_changes(scenario={"swarm_size": 1})
    g = reference_genome("III")
    (tmp_path / "g.json").write_text(g.to_json())
    (tmp_path / "m.toml").write_text(m.to_toml())
    logs = tmp_path / "logs"
    logs.mkdir()
    monkeypatch.setenv("PYTHONPROFILEIMPORTTIME", "1")
    cfg = SimFlight(genome=g, genome_path=tmp_path / "g.json", mission=m, mission_path=tmp_path / "m.toml",
                    copters=1, duration_s=5.0, agent_command=(str(base_venv / "bin" / "spoc-fleet"),))
    record = asyncio.run(fly_sim(cfg, log_dir=logs))
    assert record.statuses[0]["phase"] == "landed", record.statuses
    alt = -record.positions_ned[:, 0, 2]
    assert len(alt) >= 50 and alt.min() > 3.0, alt  # flew the swarm phase at take-off altitude, 10 Hz
    agent_log = (logs / "agent-0.log").read_text()
    mods = set(re.findall(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", agent_log, re.M))
    assert {"spoc_fleet.fly.agent", "mavsdk.asyncio.plugins.offboard"} <= mods
    assert not {n.split(".")[0] for n in mods} & set(HEAVY)
