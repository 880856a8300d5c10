"""The closed sets that have no domain table of their own, and the one check every closed set's reader makes.

Each set is written once, as rows carrying what varies with a member; CLI choices (`core.cli.choice`),
validation messages (`check_choice`), pydantic field types (`Literal[NAMES]`) and the docs tables read the rows.
The sets with a domain of their own live there: AR functions (`core.behaviour.AR`), firmwares and autopilots
(`core.firmware`, with the export's parameter-file flavours), backends (`core.backend`), flight and safety modes (`core.modes`), file schemas (`core.schema`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from .errors import SpocInputError


def check_choice(value, field: str, allowed: Iterable[str], source: str | None = None, each: bool = False) -> str:
    """`value` if it is one of `allowed`, else the one message of every closed set:
    `FIELD: must be one of A, B, C (got 'x')` (`each must be one of` for one item of a list option)."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise SpocInputError(field, f"{'each ' if each else ''}must be one of {', '.join(allowed)} (got {value!r})",
                             source)
    return value


# ---- evolution: the algorithms, the survivor selection, the seed schemes of `compare` ----------------------
@dataclass(frozen=True)
class Algorithm:
    name: str  # as experiment files, archives and `baseline` / `--methods` spell it
    baseline: bool  # a competitor of SPOC's EA (`spoc-fleet baseline NAME`, docs/evolution.md "Baselines")
    summary: str  # `spoc-fleet baseline NAME --help`


ALGORITHM: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("spoc", False, "SPOC's EA (thesis Algorithm 2)."),
    Algorithm("random", True, "Random search: fresh random genomes (the initial population's distribution) at "
              "SPOC's budget."),
    Algorithm("nsga2", True, "Plain NSGA-II (mu + lambda, DEAP selNSGA2): SPOC's operators without archive, age or "
              "re-evaluation, at SPOC's budget."),
)}
ALGORITHMS = tuple(ALGORITHM)  # ("spoc", "random", "nsga2")
BASELINES = tuple(n for n, a in ALGORITHM.items() if a.baseline)

# the EA's parent selection: NSGA-II (the thesis), Mann-Whitney ranks, or the flight score first (issue 24)
SELECTIONS = ("nsga2", "mann-whitney", "cohesive-first")


@dataclass(frozen=True)
class SeedScheme:
    """How `compare` seeds the repeats of its entries, and the test that follows from it."""

    name: str
    test: str  # the test's id in compare.json
    scheme: str  # what the seeds are
    test_text: str  # the test as the report states it


SEED_SCHEMES: dict[str, SeedScheme] = {s.name: s for s in (
    SeedScheme("common", "wilcoxon-signed-rank", "every entry meets the same seeds run_seed(seed, k), k < repeats "
               "(common random numbers): run k of two entries is a pair",
               "one-sided Wilcoxon signed-rank per objective on the per-seed differences (less for minimised, "
               "greater for maximised)"),
    SeedScheme("independent", "mann-whitney-u", "entry i meets its own seeds run_seed(seed, k, unit=i): independent "
               "samples", "one-sided Mann-Whitney U per objective (less for minimised, greater for maximised)"),
)}

# ---- flying: where an agent's ranges come from, what world `spoc-fleet sim` runs ------------------------------
RANGES_SOURCES = ("zenoh", "mavlink")  # the world's Zenoh ranges (sim) or the flight controller's DISTANCE_SENSOR
WORLD_BACKENDS = ("mavlink", "ardupilot-json")  # sim's own MAVLink vehicles, or FINken physics for real firmware


@dataclass(frozen=True)
class FaultKind:
    """A fault `fly --sim` / `rehearse` injects on purpose (`--fault KIND:ID@T`, spoc_fleet.fly.launcher)."""

    name: str
    summary: str
    needs_firmware: bool  # a real firmware process to act on (fly --sim --arducopter)


FAULT: dict[str, FaultKind] = {f.name: f for f in (
    FaultKind("kill-agent", "the copter's agent process is killed (SIGKILL)", False),
    FaultKind("mute-ranges", "the copter's ranges stop arriving", False),
    FaultKind("garbage", "malformed messages on the copter's and the command keys", False),
    FaultKind("freeze-agent", "the agent's control loop blocks for a few seconds; its MAVSDK threads live on", False),
    FaultKind("kill-firmware", "the copter's ArduCopter SITL process is killed", True),
    FaultKind("freeze-firmware", "the copter's ArduCopter SITL process is stopped (SIGSTOP): it hangs, alive and "
              "silent", True),
)}
FAULTS = tuple(FAULT)

# ---- sonars: how a part is wired to the flight controller -------------------------------------------------------
INTERFACES = ("i2c", "analog")


# ---- export: the mounting sheet's paper (the parameter-file flavours are core.firmware.FLAVOUR) ----------------
PAPERS_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}  # (width, height)

__all__ = ["check_choice", "Algorithm", "ALGORITHM", "ALGORITHMS", "BASELINES", "SELECTIONS", "SeedScheme",
           "SEED_SCHEMES", "RANGES_SOURCES", "WORLD_BACKENDS", "FaultKind", "FAULT", "FAULTS", "INTERFACES", "PAPERS_MM"]
