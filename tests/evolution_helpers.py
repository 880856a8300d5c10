"""Shared by the evolution tests: the CLI, small experiments and campaign files on a short mission."""

import subprocess
import sys
from pathlib import Path

import pytest

from spoc_fleet.evolution.experiment import Experiment


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def short_mission_file(tmp_path, short_mission):
    """The short mission with 4 copters, as a file."""
    p = tmp_path / "short.toml"
    p.write_text(short_mission.with_changes(scenario={"swarm_size": 4}).to_toml())
    return p


def small_experiment(mission_file, **evo):
    return Experiment(mission=str(mission_file)).with_evolution(**{"swarm_size": 4, "generations": 4, **evo})


def campaign_file(folder: Path, mission, evolution: str, grid: str, name: str = "tiny") -> Path:
    """Write the mission and a spoc.campaign/1 file using it; `evolution`/`grid` are TOML table bodies."""
    mfile = folder / f"{name}-mission.toml"
    mfile.write_text(mission.to_toml())
    camp = folder / f"{name}.toml"
    camp.write_text(f'schema = "spoc.campaign/1"\nname = "{name}"\nmission = "{mfile}"\n'
                    f"[evolution]\n{evolution}\n[grid]\n{grid}\n")
    return camp
