"""The companion proven on arm64: a Debian bookworm arm64 root (debootstrap, from Debian's packages) run under
QEMU user-mode emulation, the project's wheel installed there with the base set only, `spoc-export verify` of a
bundle made on this (x86-64) host, and `spoc-fleet agent` started from its bundle's systemd unit in the root,
flying one copter of a native `spoc-fleet sim` (MAVLink over UDP) through a native TLS router (mutual TLS,
user/password, ACL: a `fleet init` fleet) with the coordinator: take-off, swarm phase, landing, exit 0.

Slow: the root is cached between runs outside the clone (.ci/arm64_root.py; the first build takes 5-15 min on
2 cores, later runs reuse it and reinstall the project's wheel). Skips, saying why, only where debootstrap,
QEMU or binfmt cannot be had (not root, not installed); with CI=true it fails instead.
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / ".ci"))
import arm64_root  # noqa: E402

HEAVY = ("numba", "llvmlite", "scipy", "matplotlib", "jsbsim", "rerun", "dask", "distributed", "deap")
def test_the_debian_mirror_comes_from_this_machines_apt_sources(tmp_path):
    """Both apt formats; disabled, other-suite, security-only and cdrom entries are passed over."""
    apt = tmp_path / "apt"
    (apt / "sources.list.d").mkdir(parents=True)
    (apt / "sources.list").write_text("# deb http://old.example/debian bookworm main\n"
                                      "deb cdrom:[Debian 12]/ bookworm main\n"
                                      "deb [arch=amd64] http://one.example/debian bullseye main\n")
    (apt / "sources.list.d" / "a.sources").write_text(
        "Types: deb\nURIs: http://off.example/debian\nSuites: bookworm\nComponents: main\nEnabled: no\n\n"
        "Types: deb\nURIs: http://sec.example/debian-security\nSuites: bookworm-security\nComponents: main\n\n"
        "Types: deb deb-src\nURIs: https://mirror.example/debian\nSuites: bookworm bookworm-updates\n"
        "Components: main contrib\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n")
    assert arm64_root.debian_mirror(apt) == "https://mirror.example/debian"
    (apt / "sources.list").write_text("deb [signed-by=/k.gpg] http://line.example/debian bookworm main\n")
    assert arm64_root.debian_mirror(apt) == "http://line.example/debian"  # sources.list is read first, as apt does
    (apt / "sources.list").write_text("")
    (apt / "sources.list.d" / "a.sources").write_text("Types: deb\nURIs: http://x.example/ubuntu\nSuites: jammy\n"
                                                      "Components: main\n")
    with pytest.raises(RuntimeError, match="no apt source for Debian bookworm main"):
        arm64_root.debian_mirror(apt)


@pytest.fixture(scope="module")
def arm64() -> Path:
    why = arm64_root.missing()
    if why:
        if os.environ.get("CI") == "true":
            pytest.fail(f"the arm64 companion test cannot run in CI: {why}")
        pytest.skip(f"arm64 companion (debootstrap + QEMU user-mode emulation) unavailable: {why}")
    with arm64_root.prepared(progress=lambda text: print(text, flush=True)) as root:
        yield root


def in_root(root: Path, *argv, timeout_s: float = 900, **kw) -> subprocess.CompletedProcess:
    return arm64_root.in_root(root, *argv, timeout_s=timeout_s, check=False, **kw)


def spoc(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=300, **kw)


@pytest.fixture(scope="module")
def lab(arm64, tmp_path_factory) -> Path:
    """A secure one-copter fleet (`fleet init`: CA, certificates, passwords, router on loopback)."""
    fd = tmp_path_factory.mktemp("arm64-fleet") / "lab"
    r = spoc("fleet", "init", "--name", "lab", "--copters", 1, "-o", fd, "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    return fd


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_the_root_is_arm64_with_the_base_set_only_and_its_native_wheels_work(arm64):
    venv = arm64_root.VENV
    code = ("import platform, importlib.util as u, sys; print(platform.machine(), sys.version_info[:2]); "
            f"print([m for m in {HEAVY!r} if u.find_spec(m)])\n"
            # every native extension of the base set does real work: numpy, pydantic-core, cryptography (its
            # Rust/OpenSSL), zenoh (a session on loopback), MAVSDK's embedded C++ library (loaded, configured)
            "import numpy as np; assert float(np.linalg.norm(np.array([3.0, 4.0]))) == 5.0\n"
            "from spoc_fleet.core.genome import reference_genome; g = reference_genome('III'); "
            "assert len(g.sensors) == 16\n"
            "from cryptography.hazmat.primitives.asymmetric import ec; from cryptography.hazmat.primitives import "
            "hashes; k = ec.generate_private_key(ec.SECP256R1()); "
            "k.public_key().verify(k.sign(b'x', ec.ECDSA(hashes.SHA256())), b'x', ec.ECDSA(hashes.SHA256()))\n"
            "from spoc_fleet.core.bus import open_session; s = open_session(); s.put('spoc/arm64/probe', b'1'); "
            "s.close()\n"
            "from mavsdk.asyncio import Configuration, Mavsdk; from spoc_fleet.fly.agent import "
            "companion_configuration; m = Mavsdk(companion_configuration(Configuration, 3)); m.destroy()\n"
            "print('native ok')")
    r = in_root(arm64, f"{venv}/bin/python", "-c", code)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    lines = r.stdout.splitlines()
    assert lines[0] == "aarch64 (3, 11)", lines  # Raspberry Pi OS bookworm's CPU and interpreter
    assert lines[1] == "[]" and lines[-1] == "native ok", lines
    r = in_root(arm64, f"{venv}/bin/spoc-fleet", "--version")
    assert r.returncode == 0 and re.search(r"\d+\.\d+", r.stdout), r.stdout + r.stderr


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_a_bundle_made_on_the_host_verifies_in_the_root(arm64, lab, tmp_path):
    b = tmp_path / "bundle"
    r = subprocess.run([sys.executable, "-c", "from genome_export.cli import main; main()", "bundle",
                        str(ROOT / "missions" / "genomes" / "reference-ARIII.json"),
                        "--copter-id", "1", "--fleet", str(lab / "fleet.toml"), "-o", str(b)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    r = in_root(arm64, f"{arm64_root.VENV}/bin/spoc-export", "verify", b, "--fleet", lab / "fleet.toml")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    (b / "agent.toml").write_text((b / "agent.toml").read_text() + "\n")  # one byte changed: the manifest says so
    r = in_root(arm64, f"{arm64_root.VENV}/bin/spoc-export", "verify", b, "--fleet", lab / "fleet.toml")
    assert r.returncode == 1 and "agent.toml" in r.stdout + r.stderr, r.stdout + r.stderr


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_the_agent_in_the_root_flies_a_native_sim_copter_over_udp_and_tls(arm64, lab, tmp_path):
    from spoc_fleet.core.genome import reference_genome
    from spoc_fleet.core.mission import load_mission
    from spoc_fleet.fly.launcher import Rehearsal, rehearse

    g = reference_genome("III")
    m = load_mission().with_changes(scenario={"swarm_size": 1})
    (tmp_path / "g.json").write_text(g.to_json())
    (tmp_path / "m.toml").write_text(m.to_toml())
    logs, work = tmp_path / "logs", tmp_path / "work"
    logs.mkdir()
    work.mkdir()
    lines: list[str] = []
    cfg = Rehearsal(fleet_path=lab / "fleet.toml", genome=g, genome_path=tmp_path / "g.json", mission=m,
                    mission_path=tmp_path / "m.toml", duration_s=5.0, link="udp",
                    agent_wrapper=tuple(arm64_root.run_argv(arm64, [])))
    record = asyncio.run(rehearse(cfg, progress=lines.append, log_dir=logs, work_dir=work))
    log = (logs / "agent-1.log").read_text(errors="replace")
    assert record.agent_exit == {1: 0}, "\n".join(lines) + log[-3000:]
    assert record.statuses[1]["phase"] == "landed", record.statuses
    alt = -record.positions_ned[:, 0, 2]
    assert len(alt) >= 50 and alt.min() > 3.0, alt  # flew the swarm phase at take-off altitude, 10 Hz
    assert "INSECURE" not in log and "Traceback" not in log, log[-3000:]
    texts = [e["text"] for e in record.events]
    assert "landed" in texts, texts
    # the agent ran on the emulated CPU: its process was QEMU running the root's aarch64 interpreter
    unit = (work / "bundle-1" / "spoc-agent.service").read_text()
    assert f"ExecStart={arm64_root.VENV}/bin/spoc-fleet agent" in unit
