"""Evaluate genomes on a simulator backend: runs = genomes x repeats, each run with its own seed.

Run seeds depend only on (seed, repeat), so every genome meets the same noise in repeat r
(common random numbers), and a run gives the same result alone or inside any batch.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .core.backend import BACKENDS, backend as get_backend
from .core.errors import SpocInputError
from .core.genome import Genome
from .core.mission import Mission
from .lifecycle import die_with_parent


def run_seed(seed: int, repeat: int, unit: int | None = None) -> int:
    """The seed of repeat `repeat` of an evaluation seeded with `seed`; shared by every genome (common random
    numbers) unless `unit` names the genome, which then meets seeds of its own (compare's independent scheme)."""
    entropy = [int(seed), int(repeat)] if unit is None else [int(seed), int(repeat), int(unit) + 1, 0x1D]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0] >> 1)


@dataclass(frozen=True)
class RunSet:
    """The runs of one genome: per-repeat objectives and, if asked for, trajectories."""

    genome: Genome
    seeds: list[int]
    aggregation: np.ndarray
    motion: np.ndarray
    cohesion: np.ndarray
    collided: np.ndarray
    success: np.ndarray  # cohesive flight per run (core.objectives.cohesive_flight)
    times_s: np.ndarray | None = None
    positions_ned: np.ndarray | None = None  # (R, T, C, 3)
    score: np.ndarray | None = None  # flight score per run (core.objectives.flight_score; 1 = cohesive flight)

    def summary(self) -> dict:
        def stats(x):
            return {"mean": float(np.mean(x)), "sd": float(np.std(x, ddof=1)) if len(x) > 1 else 0.0}

        return {
            "aggregation": stats(self.aggregation),
            "motion": stats(self.motion),
            "cohesion": stats(self.cohesion),
            "collision_rate": float(np.mean(self.collided)),
            "success_rate": float(np.mean(self.success)),
        }


def _run_chunk(args, progress=None):
    backend, genomes, mission, seeds, keep, options = args
    be = get_backend(backend, options)
    res = be.simulate(genomes, mission, seeds) if progress is None else be.simulate(genomes, mission, seeds,
                                                                                   progress=progress)
    o = res.objectives
    return (o.aggregation, o.motion, o.cohesion, o.collided, o.success, o.score, res.times_s,
            res.positions_ned if keep else None)


def evaluate_runs(
    genomes: Sequence[Genome],
    seeds: Sequence[int],
    mission: Mission,
    backend: str = "batch",
    workers: int = 1,
    keep_trajectories: bool = False,
    backend_options: dict | None = None,
    progress=None,
):
    """Evaluate run i = (genomes[i], seeds[i]); split across `workers` processes (at most the backend's
    `max_workers`). Returns per-run arrays (aggregation, motion, cohesion, collided, success, score), the record times
    and the trajectories (or None). `backend_options`: the backend's own (`--arducopter PATH`); `progress(done,
    total, line)`: a per-run backend's word after each run (its own line when the runs fly in this process)."""
    get_backend(backend, backend_options).validate(list(genomes), mission)  # bad input fails here, not in a worker
    n = len(genomes)
    per_run = BACKENDS[backend].per_run
    workers = max(1, min(workers, n, BACKENDS[backend].max_workers or n))
    # a per-run backend in a pool: one job per run, so that each finished run can be said
    bounds = np.arange(n + 1) if per_run and progress is not None and workers > 1 else \
        np.linspace(0, n, workers + 1).astype(int)
    jobs = [
        (backend, list(genomes[a:b]), mission, list(seeds[a:b]), keep_trajectories, backend_options)
        for a, b in zip(bounds[:-1], bounds[1:])
        if b > a
    ]
    if len(jobs) == 1 or workers == 1:
        parts = [_run_chunk(job, progress if per_run else None) for job in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_run_chunk, job) for job in jobs]
            if per_run and progress is not None:
                for done, fut in enumerate(as_completed(futures), 1):
                    fut.result()
                    progress(done, n, f"run {done}/{n} done ({workers} at once)")
            parts = [f.result() for f in futures]
    agg, mot, coh, col, ok, score = (np.concatenate([p[i] for p in parts]) for i in range(6))
    pos = np.concatenate([p[7] for p in parts]) if keep_trajectories else None
    return agg, mot, coh, col, ok, score, parts[0][6], pos


def evaluate(
    genomes: Sequence[Genome],
    mission: Mission,
    repeats: int = 1,
    seed: int = 0,
    backend: str = "batch",
    workers: int | None = None,
    keep_trajectories: bool = False,
    backend_options: dict | None = None,
    progress=None,
) -> list[RunSet]:
    """Evaluate each genome `repeats` times; the repeat seeds are shared across genomes (options and progress:
    `evaluate_runs`)."""
    if repeats < 1:
        raise SpocInputError("repeats", f"must be at least 1 (got {repeats})")
    workers = workers or os.cpu_count() or 1
    seeds = [run_seed(seed, r) for r in range(repeats)]
    flat_g = [g for g in genomes for _ in range(repeats)]
    flat_s = seeds * len(genomes)
    agg, mot, coh, col, ok, score, times, pos = evaluate_runs(flat_g, flat_s, mission, backend, workers, keep_trajectories,
                                                       backend_options, progress)
    out = []
    for i, g in enumerate(genomes):
        sl = slice(i * repeats, (i + 1) * repeats)
        out.append(
            RunSet(g, seeds, agg[sl], mot[sl], coh[sl], col[sl], ok[sl], times if keep_trajectories else None,
                   pos[sl] if pos is not None else None, score[sl])
        )
    return out
