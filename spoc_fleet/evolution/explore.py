"""Hyper-parameter exploration by successive halving (thesis 6.2, table A.1).

Every parameter set runs one co-evolution cycle (2C generations); the sets are ranked by NSGA-II
on the mean effective fitness of their population, the better floor(n/2) continue for another
cycle, and so on until one set remains: 54 -> 27 -> 13 -> 6 -> 3 -> 1, i.e. 1030 generations
instead of 54 x 50 = 2700. Each set keeps one archive that is simply extended from round to round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import write_json_atomic

from .ea import EvolutionRun, run_lockstep
from .experiment import Campaign, Experiment
from .selection import select_nsga2

EXPLORE_RESULT_SCHEMA = "spoc.explore-result/1"


@dataclass(frozen=True)
class Round:
    number: int
    sets: int
    generations: int  # per set, this round
    until_generation: int  # each surviving set's generation count at the end of the round

    @property
    def total(self) -> int:
        return self.sets * self.generations


def schedule(n_sets: int, round_generations: int, keep_fraction: float = 0.5) -> list[Round]:
    """Rounds until one set is left; the kept count rounds down (54 -> 27 -> 13 -> 6 -> 3 -> 1)."""
    rounds, n = [], n_sets
    while n > 1:
        k = len(rounds)
        rounds.append(Round(k + 1, n, round_generations, (k + 1) * round_generations))
        n = max(1, math.floor(n * keep_fraction))
    if not rounds:  # a single set: one round, nothing to choose
        rounds.append(Round(1, n_sets, round_generations, round_generations))
    return rounds


def parameter_sets(camp: Campaign) -> list[Experiment]:
    """The grid's sets, named `set 1` ... in file order (thesis table A.1 numbering)."""
    return [e.model_copy(update={"name": f"set {i + 1}"}) for i, e in enumerate(camp.experiments())]


def set_summary(e: Experiment) -> dict:
    ev = e.evolution
    return {"set": e.label, "population": ev.population, "parents": ev.parents,
            "reevaluation_rate": ev.reevaluation_rate, "mutation_rate": ev.mutation_rate,
            "mutation_scale": ev.mutation_scale, "seed": ev.seed}


def population_mean(run: EvolutionRun, generation: int) -> np.ndarray:
    """Mean effective fitness of a generation's population (the thesis's 'average fitness')."""
    objs = run.evo.objectives
    cols = ", ".join(f"AVG(fit_{o})" for o in objs)
    return np.array(run.archive.con.execute(f"SELECT {cols} FROM population WHERE generation = ?",
                                            (generation,)).fetchone(), float)


def explore(camp: Campaign, out_dir: Path, evaluator, resume: bool = False, on_round=None,
            on_generation=None) -> dict:
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not resume:
        raise SpocInputError("--out", f"{out_dir} is not empty; add --resume to continue an exploration there")
    out_dir.mkdir(parents=True, exist_ok=True)
    sets = parameter_sets(camp)
    round_gens = 2 * camp.evolution.cycle
    plan = schedule(len(sets), round_gens, camp.keep_fraction)
    alive = list(range(len(sets)))
    history = []
    for rd in plan:
        runs = []
        for i in alive:
            e = sets[i].with_evolution(generations=rd.until_generation)
            folder = out_dir / e.slug
            runs.append(EvolutionRun.start(folder, e, resume=(folder / "archive.sqlite").exists()))
        run_lockstep(runs, evaluator, on_generation=on_generation)
        means = np.array([population_mean(r, rd.until_generation - 1) for r in runs])
        keep = max(1, math.floor(len(alive) * camp.keep_fraction))
        objs = runs[0].evo.objectives
        chosen = sorted(select_nsga2(means, keep, objs))
        entry = {"round": rd.number, "generations": f"{rd.until_generation - rd.generations + 1}-{rd.until_generation}",
                 "sets": [dict(set_summary(sets[i]), mean={o: float(means[k][j]) for j, o in enumerate(objs)},
                               kept=k in chosen) for k, i in enumerate(alive)]}
        history.append(entry)
        for r in runs:
            r.archive.close()
        alive = [alive[k] for k in chosen]
        if on_round:
            on_round(entry)
    winner = set_summary(sets[alive[0]])
    result = {"schema": EXPLORE_RESULT_SCHEMA, "version": spoc_fleet.__version__, "name": camp.name,
              "schedule": [vars(r) | {"total": r.total} for r in plan],
              "total_generations": sum(r.total for r in plan), "rounds": history, "winner": winner}
    write_json_atomic(out_dir / "explore.json", result)
    return result
