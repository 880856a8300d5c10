"""The product end to end, as a user chains it: evolve -> a genome from the front -> export -> fly it."""

import json
import subprocess
import sys

import pytest


def spoc(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_evolve_export_and_fly_an_evolved_genome(tmp_path):
    r = spoc("evolve", "--ar", "I", "--swarm", "3", "--generations", "2", "--seed", "3", "--out", tmp_path / "ev")
    assert r.returncode == 0, r.stderr[-2000:]
    genome = sorted((tmp_path / "ev" / "front").glob("*.json"))[0]
    assert json.loads(genome.read_text())["schema"] == "spoc.genome/2"
    r = subprocess.run([sys.executable, "-c", "from genome_export.cli import main; main()", "bundle", str(genome),
                        "--copter-id", "1", "-o", str(tmp_path / "bundle")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "bundle" / "MANIFEST.json").exists() and (tmp_path / "bundle" / "spoc-fork.param").exists()
    r = spoc("fly", "--sim", "--genome", genome, "--copters", "3", "--duration", "3", "--speed", "2",
             "--out", tmp_path / "flight")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]  # the preflight accepted the evolved genome
    s = json.loads((tmp_path / "flight" / "summary.json").read_text())
    assert s["genome_sha256"] == json.loads((tmp_path / "bundle" / "MANIFEST.json").read_text())["genome_sha256"]
    assert s["samples"] == 31 and sum(e["text"] == "landed" for e in s["events"]) == 3
