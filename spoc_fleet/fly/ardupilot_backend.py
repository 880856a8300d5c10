"""The `ardupilot` evaluation backend: each run a real-firmware flight, `fly --sim --arducopter PATH` at speed 0.

One JSBSim world holding the mission's swarm (`sim_bridge.json_world`), one real ArduCopter SITL per copter
(`--model JSON`, its stock FINken file loaded over MAVLink), one agent per copter on its firmware's SERIAL2, the
coordinator: `spoc_fleet.fly.realfw.fly_sim_arducopter`, the very flight `fly --sim --arducopter` flies, seeded
with the run's seed (the world's gusts and sonar noise). The swarm phase the coordinator records is scored by
`core.backend.PerRunBackend` with `core.objectives.score`, as every backend is.

Each run boots its own firmwares (about 40 s of sim time to an EKF on GPS, before the take-off): a run depends on
its seed and not on the run before it. Not bit-for-bit: the firmware's boot is not lockstep (docs/fly.md), so
two runs of one seed start the swarm phase millimetres apart and an AR swarm amplifies that. Slow (minutes per
run on a shared 2-core machine): one run at a time (`BackendInfo.max_workers`), for the top level of the reality
gap (`calibrate --reality-gap N --arducopter PATH`), not for evolving.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from spoc_fleet.core.backend import PerRunBackend
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission

from .arducopter import ENV_VAR, HOW_TO_BUILD

log = logging.getLogger("spoc_fleet.fly.ardupilot_backend")
ARM_REFUSED = "arm refused by the flight controller"  # the agent's words for a refused MAV_CMD_COMPONENT_ARM_DISARM
LINK_LOST = "MAVLink link lost"  # the agent's words when MAVSDK stops hearing its firmware (starved under load)
ATTEMPTS = 2  # a run whose fleet failed to fly (a firmware that died, a copter that never got ready) flies again once


class FirmwareRefused(RuntimeError):
    """The real firmware will not fly this genome (its pre-arm checks refuse the genome's FINken file, e.g.
    `Arm: Proximity 0 deg, 0.58m (want > 0.6m)`): a finding about the genome on that firmware, not a fault."""


def _binary(arducopter: str | os.PathLike | None) -> Path:
    """The binary to fly: the option, else $SPOC_ARDUCOPTER, else bad input naming --arducopter."""
    if arducopter is not None:
        return Path(arducopter)
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR])
    raise SpocInputError("--arducopter", f"the ardupilot backend flies a real ArduCopter SITL: give --arducopter PATH "
                                         f"(or ${ENV_VAR}); {HOW_TO_BUILD}")


@functools.lru_cache(maxsize=8)
def _firmware(arducopter: Path, pdef: Path | None):
    from .realfw import resolve_firmware

    return resolve_firmware(arducopter, pdef)


def validate(genomes: Sequence[Genome], mission: Mission, swarm_size: int | None = None, *,
             arducopter=None, pdef=None) -> None:
    """The firmware (an ArduCopter SITL build with facts or metadata), what the JSBSim FINken cannot fly and a genome
    whose FINken file cannot be built for the firmware (more analog sonars than the board has inputs)."""
    from sim_bridge.jsbsim_backend import validate as jsbsim_validate

    from .realfw import finken_params

    fw = _firmware(_binary(arducopter), Path(pdef) if pdef is not None else None)
    jsbsim_validate(genomes, mission, swarm_size)
    for g in genomes:  # each firmware is given the genome's stock FINken file: it must build for the board
        finken_params(g, mission, fw, 1)


def fly_run(genome: Genome, mission: Mission, seed: int, swarm_size: int | None = None, *, arducopter=None,
            pdef=None):
    """One real-firmware flight of the swarm phase; returns (positions (T, C, 3), collided, first_collision_s).
    A flight that fails (not a refused preflight: that is the genome's) is flown again once, said on stderr."""
    from .coordinator import PreflightRefused

    for attempt in range(1, ATTEMPTS + 1):
        try:
            return _fly_once(genome, mission, seed, swarm_size, arducopter, pdef)
        except PreflightRefused:
            raise
        except (RuntimeError, TimeoutError) as exc:  # FleetNotReady, a dead firmware, poses missing
            if ARM_REFUSED in str(exc):  # the firmware's own pre-arm check, of this genome's file: not by chance
                raise FirmwareRefused(f"the firmware refuses to arm genome {genome.sha256()[:12]}: {exc}") from None
            if attempt == ATTEMPTS:
                raise
            log.warning("ardupilot run (seed %d) failed, flying it again: %s", seed, exc)


def _fly_once(genome, mission, seed, swarm_size, arducopter, pdef):
    from spoc_fleet.core.cli import run_async

    from .realfw import arducopter_mission, fly_sim_arducopter
    from .sitl_backend import lockstep_flight, run_of

    fw = _firmware(_binary(arducopter), Path(pdef) if pdef is not None else None)
    with lockstep_flight(genome, arducopter_mission(mission), seed, swarm_size, "spoc-ardupilot-") as (cfg, tmp):
        t0 = time.monotonic()
        # SIGINT/SIGTERM cancel the flight: the agents land, every process goes, exit 130. pymavlink (the
        # parameter load, its reboot) prints link notes with print(): stdout is the command's (`evaluate --json`)
        with contextlib.redirect_stdout(sys.stderr):
            record = run_async(fly_sim_arducopter(cfg, fw, tmp, progress=lambda text: None))
    wall_s = time.monotonic() - t0
    deaths = (getattr(record, "firmware", None) or {}).get("deaths")
    if deaths:
        raise RuntimeError(f"ardupilot run (seed {seed}): a firmware died mid-flight: {deaths}")
    clock = record.clock or {}
    lock = float(clock.get("wall_s") or 0.0)
    note = (f"boot to tick 0 and teardown {wall_s - lock:.0f} s, lockstep flight {lock:.0f} s at "
            f"{clock.get('sim_per_wall') or 0:.2f}x real time")
    end_s = record.start_sim_s + float(record.times_s[-1])
    faults = [e for e in record.events if e["level"] != "info" and record.start_sim_s <= e["time_s"] <= end_s]
    said = ", ".join(f"{e['source']} {e['text']} at {e['time_s'] - record.start_sim_s:.1f} s" for e in faults[:3])
    if any(LINK_LOST in e["text"] for e in faults):  # an agent stopped flying: not the genome's flight
        raise RuntimeError(f"ardupilot run (seed {seed}): an agent lost its MAVLink link in the swarm phase ({said})")
    if faults:  # what else went wrong while the objectives were recorded
        note += f"; in the swarm phase: {said}"
    return (*run_of(record, f"ardupilot run (seed {seed})"), note)


def configure(arducopter=None, pdef=None) -> PerRunBackend:
    """core.backend's contract for this binary (plain paths: a worker process rebuilds the same backend)."""
    opts = {"arducopter": arducopter, "pdef": pdef}
    return PerRunBackend(functools.partial(fly_run, **opts), functools.partial(validate, **opts))


# without options: the binary of $SPOC_ARDUCOPTER (validate says how to give one when there is none)
BACKEND = configure()
