"""Thesis 6.4 / RQ4: do evolved individuals beat the hand-designed reference?

The Pareto-optimal individuals of all experiments together (effective fitness over every
generation) and the reference individual for each AR function and swarm size are each
evaluated `repeats` (31) times; evolved individual E dominates reference R when one-sided tests
say E is better at p < alpha — in every objective (rule "all", DESIGN.md) or in one and worse in
none (rule "pareto"). The seed scheme decides the test (docs/evolution.md, "Paired or independent"):
"independent" (default) gives every entry its own seeds (the thesis's separate simulations) and the
test is Mann-Whitney U; "common" gives every entry the same seeds, so the samples are paired by seed
and the test is Wilcoxon signed-rank.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.evaluation import run_seed
from spoc_fleet.core.genome import Genome, parse_genome, reference_genome
from spoc_fleet.core.mission import Mission, parse_mission

from .archive import Archive, archive_path
from .campaign import experiment_folders
from .experiment import Experiment
from .selection import GOALS, front_ranks, mw_dominates

COMPARE_SCHEMA = "spoc.compare/1"


@dataclass(frozen=True)
class Job:
    key: int
    genome: Genome
    mission: Mission
    seed: int
    backend: str


def pareto_candidates(campaign_dir: Path, objectives=("aggregation", "motion")) -> tuple[list[dict], dict]:
    """The non-dominated individuals over all experiments' archives, and the mission of each swarm size."""
    rows, missions = [], {}
    for label, folder in experiment_folders(campaign_dir):
        a = Archive.open(archive_path(folder), readonly=True)
        meta = a.meta()
        exp = Experiment.model_validate(meta["experiment"])
        m = parse_mission(tomllib.loads(meta["mission"]), source=str(a.path))
        missions.setdefault(m.scenario.swarm_size, (m, exp.backend))
        for iid, age, agg, mot, coh, gj in a.con.execute(
                "SELECT id, age, fit_aggregation, fit_motion, fit_cohesion, genome FROM individuals WHERE age > 0"):
            rows.append({"experiment": label, "id": iid, "age": age, "aggregation": agg, "motion": mot,
                         "cohesion": coh, "genome": gj, "swarm_size": m.scenario.swarm_size,
                         "ar_function": exp.evolution.ar_function, "backend": exp.backend})
        a.close()
    if not rows:
        return [], missions
    vals = np.array([[r[o] for o in objectives] for r in rows], float)
    rank = front_ranks(vals, [GOALS[o] for o in objectives], max_needed=1)
    front = [r for r, k in zip(rows, rank) if k == 0]
    for r in front:
        r["archive_size"] = len(rows)
    return front, missions


SEED_SCHEMES = {
    "common": ("wilcoxon-signed-rank", "every entry meets the same seeds run_seed(seed, k), k < repeats (common "
               "random numbers): run k of two entries is a pair",
               "one-sided Wilcoxon signed-rank per objective on the per-seed differences (less for minimised, "
               "greater for maximised)"),
    "independent": ("mann-whitney-u", "entry i meets its own seeds run_seed(seed, k, unit=i): independent samples",
                    "one-sided Mann-Whitney U per objective (less for minimised, greater for maximised)"),
}


def compare(campaign_dir: Path, evaluator, repeats: int = 31, seed: int = 0, alpha: float = 0.05,
            objectives=("aggregation", "motion"), seeds: str = "independent") -> dict:
    if seeds not in SEED_SCHEMES:
        raise ValueError(f"seed scheme must be one of {', '.join(SEED_SCHEMES)} (got {seeds!r})")
    test_id, scheme_text, test_text = SEED_SCHEMES[seeds]
    paired = seeds == "common"
    front, missions = pareto_candidates(campaign_dir, objectives)
    ars = sorted({r["ar_function"] for r in front} | {"I", "II", "III"})
    refs = [{"label": f"reference AR{ar} {c}", "ar_function": ar, "swarm_size": c,
             "genome": reference_genome(ar).to_json()} for c in sorted(missions) for ar in ars]
    entries = [dict(r, kind="evolved") for r in front] + [dict(r, kind="reference") for r in refs]
    jobs = []
    for i, e in enumerate(entries):
        m, backend = missions[e["swarm_size"]]
        g = parse_genome(json.loads(e["genome"]))
        jobs += [Job(i, g, m, run_seed(seed, k, unit=None if paired else i), backend) for k in range(repeats)]
    samples = {i: {o: np.zeros(repeats) for o in ("aggregation", "motion", "cohesion", "collided")}
               for i in range(len(entries))}
    pos = {}

    def store(reqs, res):
        for j, rq in enumerate(reqs):
            k = pos.setdefault(rq.key, 0)
            for o, arr in zip(("aggregation", "motion", "cohesion", "collided"), res):
                samples[rq.key][o][k] = arr[j]
            pos[rq.key] = k + 1

    evaluator.evaluate(jobs, store)
    ref_idx = [i for i, e in enumerate(entries) if e["kind"] == "reference"]
    out_entries = []
    for i, e in enumerate(entries):
        s = samples[i]
        d = {k: v for k, v in e.items() if k != "genome"}
        d["genome"] = json.loads(e["genome"])
        d["runs"] = {o: s[o].tolist() for o in s}
        d["mean"] = {o: float(np.mean(s[o])) for o in ("aggregation", "motion", "cohesion", "collided")}
        if e["kind"] == "evolved":
            for rule in ("all", "pareto"):
                dom = [entries[j]["label"] for j in ref_idx if mw_dominates(s, samples[j], objectives, alpha, rule, paired)]
                same = [j for j in ref_idx if entries[j]["swarm_size"] == e["swarm_size"]
                        and entries[j]["ar_function"] == e["ar_function"]]
                d[f"dominates_{rule}"] = dom
                d[f"dominates_all_references_{rule}"] = len(dom) == len(ref_idx)
                d[f"dominates_own_reference_{rule}"] = all(entries[j]["label"] in dom for j in same)
        out_entries.append(d)
    evolved = [d for d in out_entries if d["kind"] == "evolved"]
    return {
        "schema": COMPARE_SCHEMA, "version": spoc_fleet.__version__, "campaign": str(campaign_dir),
        "repeats": repeats, "seed": seed, "alpha": alpha, "objectives": list(objectives),
        "test": test_text, "test_id": test_id, "seed_scheme": seeds, "seed_scheme_description": scheme_text,
        "candidates": len(evolved), "archive_size": front[0]["archive_size"] if front else 0,
        "references": len(ref_idx),
        "dominating_all_references": {rule: sum(d[f"dominates_all_references_{rule}"] for d in evolved)
                                      for rule in ("all", "pareto")},
        "entries": out_entries,
    }
