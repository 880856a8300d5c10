"""The `sitl` evaluation backend: each run is a whole `fly --sim` at speed 0 in lockstep.

World process (JSBSim FINkens behind MAVLink vehicles), one agent process per copter (MAVSDK), the
coordinator and a Zenoh router: the fleet software itself flies the scenario. Lockstep makes a run
depend only on its seed, so a run gives the flight `fly --sim --seed S` gives for the run seed, and the
same positions as the in-process `jsbsim` backend (it flies the same timeline; see docs/fly.md).
Slow (a few seconds of process start-up per run, then about real time or faster): for checking, not evolving.
"""

from __future__ import annotations

import asyncio
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Sequence

import numpy as np

from spoc_fleet.core.backend import PerRunBackend
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission


def validate(genomes: Sequence[Genome], mission: Mission, swarm_size: int | None = None) -> None:
    """What the JSBSim FINken cannot fly (the world is the same physics), and a genome whose stock FINken file
    cannot be built (the simulated vehicle serves it: e.g. more analog sonars than the board has inputs)."""
    from genome_export.params import genome_parameters
    from sim_bridge.jsbsim_backend import validate as jsbsim_validate

    jsbsim_validate(genomes, mission, swarm_size)
    for g in genomes:
        genome_parameters(g, mission, "ardupilot")


@contextmanager
def lockstep_flight(genome: Genome, mission: Mission, seed: int, swarm_size: int | None = None,
                    prefix: str = "spoc-sitl-"):
    """The SimFlight of one run (lockstep, speed 0, the run's seed) and its temporary folder holding the genome
    and the effective mission (the swarm size) every process of the flight reads; the folder goes afterwards."""
    from .launcher import SimFlight

    c = int(mission.scenario.swarm_size if swarm_size is None else swarm_size)
    m = mission.with_changes(scenario={"swarm_size": c})
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        gpath, mpath = Path(tmp) / "genome.json", Path(tmp) / "mission.toml"
        gpath.write_text(genome.to_json())
        mpath.write_text(m.to_toml())
        yield SimFlight(genome=genome, genome_path=gpath, mission=m, mission_path=mpath, copters=c, speed=0.0,
                        seed=int(seed), lockstep=True), Path(tmp)


def run_of(record, what: str) -> tuple:
    """A per-run backend's run from the coordinator's record: (positions (T, C, 3), collided, first_collision_s)."""
    if np.isnan(record.positions_ned).any():
        raise RuntimeError(f"{what}: a copter's poses are missing from the record")
    first = np.nan if record.first_collision_s is None else float(record.first_collision_s)
    return record.positions_ned, bool(record.collided), first


def fly_run(genome: Genome, mission: Mission, seed: int, swarm_size: int | None = None):
    """One lockstep flight; returns (positions (T, C, 3), collided, first_collision_s)."""
    from .launcher import fly_sim

    with lockstep_flight(genome, mission, seed, swarm_size) as (cfg, _):
        record = asyncio.run(fly_sim(cfg, progress=lambda text: None))
    return run_of(record, "sitl run")


# core.backend's contract: one lockstep flight per (genome, seed) pair
BACKEND = PerRunBackend(fly_run, validate)
