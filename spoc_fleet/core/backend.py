"""The simulator backends: one table of what exists, one contract every backend keeps, one result record.

The contract (`Backend`): `validate(genomes, mission, swarm_size)` checks the input in the calling process and
raises `SpocInputError` naming the field before any work or worker starts; `simulate(genomes, mission, seeds,
swarm_size)` flies run i = (genomes[i], seeds[i]) and returns a `BatchResult`: positions recorded at the mission's
record rate from the start of the swarm phase, (B, T, C, 3) NED, per-run collision flags and times, and the
objectives scored by `core.objectives.score`. A run depends on its seed alone (the same seed, the same flight),
whatever else is in the batch. Each backend lives in its own module and exposes `BACKEND`, an object keeping the
contract; `BACKENDS` below is the only place that names them (strings, so the core imports no simulator).
A backend with `options` (the real firmware's binary) is built by its module's `configure(**options)`; the
options are plain values (paths), so a configured backend is rebuilt the same in a worker process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol, Sequence

if TYPE_CHECKING:  # numpy and the records load with the backends, not with the core
    import numpy as np

    from .genome import Genome
    from .mission import Mission
    from .objectives import Objectives


@dataclass(frozen=True)
class BatchResult:
    """Runs of the swarm phase: positions recorded at the record rate, t = 0 .. swarm_phase_s."""

    times_s: "np.ndarray"  # (T,)
    positions_ned: "np.ndarray"  # (B, T, C, 3)
    collided: "np.ndarray"  # (B,) bool
    first_collision_s: "np.ndarray"  # (B,) nan where none
    objectives: "Objectives"


class Backend(Protocol):
    """What every simulator backend keeps (the module docstring states the contract)."""

    def validate(self, genomes: Sequence["Genome"], mission: "Mission", swarm_size: int | None = None) -> None: ...

    def simulate(self, genomes: Sequence["Genome"], mission: "Mission", seeds: Sequence[int],
                 swarm_size: int | None = None) -> BatchResult: ...


# One run as a per-run backend flies it: (positions (T, C, 3), collided, first_collision_s or nan[, a note for
# the progress line: where the run's time went]).
FlyRun = Callable[["Genome", "Mission", int, "int | None"], tuple]
# What a per-run backend says between runs: (runs done, runs in all, one line).
Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class PerRunBackend:
    """A backend that flies one run at a time (JSBSim in-process, the whole fleet stack, the real firmware)."""

    fly_run: FlyRun
    check: Callable[[Sequence["Genome"], "Mission", "int | None"], None]

    def validate(self, genomes, mission, swarm_size=None) -> None:
        self.check(list(genomes), mission, swarm_size)

    def simulate(self, genomes, mission, seeds, swarm_size=None, progress: Progress | None = None) -> BatchResult:
        import time

        import numpy as np

        from .objectives import score

        genomes, seeds = list(genomes), [int(s) for s in seeds]
        if len(genomes) != len(seeds):
            raise ValueError(f"{len(genomes)} genomes but {len(seeds)} seeds")
        self.validate(genomes, mission, swarm_size)
        runs = []
        for i, (g, s) in enumerate(zip(genomes, seeds)):
            t0 = time.monotonic()
            runs.append(self.fly_run(g, mission, s, swarm_size))
            if progress is not None:
                progress(i + 1, len(genomes), f"run {i + 1}/{len(genomes)} (genome {g.sha256()[:12]}, seed {s}): "
                                              f"{'collided' if runs[-1][1] else 'no collision'}, "
                                              f"{time.monotonic() - t0:.0f} s wall"
                                              + (f" ({runs[-1][3]})" if len(runs[-1]) > 3 else ""))
        pos = np.stack([r[0] for r in runs])
        collided = np.array([r[1] for r in runs], dtype=bool)
        first = np.array([r[2] for r in runs], dtype=float)
        times = np.arange(pos.shape[1]) / mission.scenario.record_rate_hz
        return BatchResult(times, pos, collided, first, score(pos, collided, mission))


@dataclass(frozen=True)
class BackendInfo:
    """A row of the backend table: where the backend lives and what a caller must know about it."""

    name: str
    module: str  # the module exposing BACKEND
    summary: str
    per_run: bool  # flies one run at a time (slow: for checking, not evolving)
    starts_processes: bool  # starts processes and sockets of its own (world, agents, firmware)
    options: tuple[str, ...] = ()  # what `configure` takes (the CLI option is `--` + the name)
    max_workers: int | None = None  # runs at once at most (None: one per core)


BACKENDS: dict[str, BackendInfo] = {b.name: b for b in (
    BackendInfo("batch", "sim_bridge.batch", "the vectorised simulator of the swarm phase (evolution)", False, False),
    BackendInfo("jsbsim", "sim_bridge.jsbsim_backend", "JSBSim FINkens and their flight controller, in-process, "
                "lockstep", True, False),
    BackendInfo("sitl", "spoc_fleet.fly.sitl_backend", "the whole fleet stack (world, one agent per copter, "
                "coordinator) in lockstep at speed 0", True, True),
    BackendInfo("ardupilot", "spoc_fleet.fly.ardupilot_backend", "real ArduCopter SITL firmware, one per copter, "
                "on one JSBSim world, with the whole fleet stack (fly --sim --arducopter) at speed 0", True, True,
                options=("arducopter", "pdef"), max_workers=1),
)}


def backend(name: str, options: Mapping[str, Any] | None = None) -> Backend:
    """The backend called `name` (its module imported on first use: jsbsim stays out of the batch path), built
    with `options` (None values are left out) when the backend takes them."""
    import importlib

    from .choices import check_choice
    from .errors import SpocInputError

    info = BACKENDS[check_choice(name, "backend", BACKENDS)]
    given = {k: v for k, v in (options or {}).items() if v is not None}
    for k in given:
        if k not in info.options:
            takers = [b.name for b in BACKENDS.values() if k in b.options]
            raise SpocInputError(f"--{k}", f"only with --backend {' or '.join(takers) or '(none)'} (not {name})")
    module = importlib.import_module(info.module)
    return module.configure(**given) if info.options else module.BACKEND
