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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.evaluation import run_seed
from spoc_fleet.core.behaviour import AR_FUNCTIONS
from spoc_fleet.core.choices import ALGORITHMS, SEED_SCHEMES, check_choice
from spoc_fleet.core.genome import Genome, parse_genome, reference_genome
from spoc_fleet.core.mission import Mission

from .archive import Archive, archive_path
from .baselines import configurations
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
        m = a.mission()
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


def compare(campaign_dir: Path, evaluator, repeats: int = 31, seed: int = 0, alpha: float = 0.05,
            objectives=("aggregation", "motion"), seeds: str = "independent") -> dict:
    scheme = SEED_SCHEMES[check_choice(seeds, "seeds", SEED_SCHEMES)]
    test_id, scheme_text, test_text = scheme.test, scheme.scheme, scheme.test_text
    paired = seeds == "common"
    front, missions = pareto_candidates(campaign_dir, objectives)
    ars = sorted({r["ar_function"] for r in front} | set(AR_FUNCTIONS))
    refs = [{"label": f"reference AR{ar} {c}", "ar_function": ar, "swarm_size": c,
             "genome": reference_genome(ar).to_json()} for c in sorted(missions) for ar in ars]
    entries = [dict(r, kind="evolved") for r in front] + [dict(r, kind="reference") for r in refs]
    jobs = []
    for i, e in enumerate(entries):
        m, backend = missions[e["swarm_size"]]
        g = parse_genome(json.loads(e["genome"]))
        jobs += [Job(i, g, m, run_seed(seed, k, unit=None if paired else i), backend) for k in range(repeats)]
    samples = {i: {o: np.zeros(repeats) for o in ("aggregation", "motion", "cohesion", "collided", "success")}
               for i in range(len(entries))}
    pos = {}

    def store(reqs, res):
        for j, rq in enumerate(reqs):
            k = pos.setdefault(rq.key, 0)
            for o, arr in zip(("aggregation", "motion", "cohesion", "collided", "success"), res):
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
        d["mean"] = {o: float(np.mean(s[o])) for o in ("aggregation", "motion", "cohesion", "collided", "success")}
        d["success_rate"] = d["mean"]["success"]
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


# ---- SPOC against its baselines: hypervolume over independent runs (docs/evolution.md, "Baselines") ----
METHODS_SCHEMA = "spoc.compare-methods/1"
METHODS_TEST = ("one-sided Mann-Whitney U per experiment on the re-evaluated final hypervolume (SPOC greater), "
                "Holm-corrected over experiments; per AR function one-sided Wilcoxon signed-rank over the "
                "experiments' medians; success_tests: the same Mann-Whitney U + Holm on each run's best success "
                "rate (cohesive flight: the rate, on validation runs of its own, of the front member with the best "
                "rate over the re-evaluations)")


def vargha_delaney_a12(x, y) -> float:
    """P(X > Y) + P(X = Y)/2: 0.5 = no difference, 1 = every x above every y."""
    x, y = np.asarray(x, float)[:, None], np.asarray(y, float)[None, :]
    return float(((x > y).sum() + 0.5 * (x == y).sum()) / (x.size * y.size)) if x.size and y.size else float("nan")


def holm(p: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (same order)."""
    order = np.argsort(p)
    adj = np.empty(len(p))
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def _evaluate_means(jobs: list["Job"], evaluator, n: int) -> np.ndarray:
    """(n, 5) mean (aggregation, motion, cohesion, collided, success) per job key over its runs."""
    sums, counts = np.zeros((n, 5)), np.zeros(n)

    def store(reqs, res):
        for k, rq in enumerate(reqs):
            sums[rq.key] += [float(res[o][k]) for o in range(5)]
            counts[rq.key] += 1

    evaluator.evaluate(jobs, store)
    return sums / np.maximum(counts, 1)[:, None]


def reevaluate_fronts(results: list[dict], evaluator, repeats: int, seed: int, validate: int = 0) -> None:
    """Evaluate each run's final front `repeats` times with common seeds; add per member the means and per run
    `final_hypervolume` (of the means, against the run's reference point): a front judged on fresh runs, so
    a method whose front holds one lucky evaluation per member is not favoured over one that re-evaluates.

    Best success rate: the member with the best rate over those runs (ties: the lower mean aggregation) is the
    run's pick; with `validate` > 0 the pick flies `validate` further runs on seeds of their own and
    `best_success_rate` is its rate there. The maximum over a front of rates each estimated from a few runs is
    biased upwards (the larger the front, the more), so the rate that picked the member is not the one reported;
    `front_best_success_rate` keeps it."""
    from .selection import hypervolume

    missions: dict[str, Mission] = {}
    seeds = [run_seed(seed, k) for k in range(repeats)]
    jobs, where = [], []
    for i, r in enumerate(results):
        m = missions.setdefault(r["mission_toml"], r["mission"])  # one object per mission: one batch
        for j, member in enumerate(r["front"]):
            g = parse_genome(json.loads(member["genome"]))
            jobs += [Job(len(where), g, m, s, r["backend"]) for s in seeds]
            where.append((i, j))
    means = _evaluate_means(jobs, evaluator, len(where))
    for (i, j), mean in zip(where, means):
        results[i]["front"][j]["mean"] = dict(zip(("aggregation", "motion", "cohesion", "collided", "success"), mean.tolist()))
    picks = []
    for r in results:
        objs = tuple(r["hypervolume_objectives"])
        vals = np.array([[m["mean"][o] for o in objs] for m in r["front"]], float).reshape(-1, len(objs))
        r["final_hypervolume"] = hypervolume(vals, objs, r["hypervolume_point"])
        r["archive_hypervolume"] = float(r["hypervolume"][-1]) if len(r["hypervolume"]) else 0.0
        pick = min(range(len(r["front"])), default=None,
                   key=lambda k: (-r["front"][k]["mean"]["success"], r["front"][k]["mean"]["aggregation"]))
        r["front_best_success_rate"] = r["front"][pick]["mean"]["success"] if pick is not None else 0.0
        r["best_success_rate"] = r["front_best_success_rate"]
        r["best_success_pick"] = None if pick is None else r["front"][pick]["id"]
        picks.append(pick)
    if validate > 0:  # the picks on seeds the picking did not see
        vseeds = [run_seed(seed, repeats + k) for k in range(validate)]
        vjobs = [Job(i, parse_genome(json.loads(r["front"][k]["genome"])), missions[r["mission_toml"]], s,
                     r["backend"]) for i, (r, k) in enumerate(zip(results, picks)) if k is not None for s in vseeds]
        vmeans = _evaluate_means(vjobs, evaluator, len(results))
        for i, (r, k) in enumerate(zip(results, picks)):
            r["best_success_rate"] = float(vmeans[i, 4]) if k is not None else 0.0
            r["best_success_validation_runs"] = validate


def method_statistics(results: list[dict], alpha: float = 0.05) -> dict:
    """Per experiment: each method's final hypervolumes over its runs and SPOC's test against each baseline;
    per AR function: how many experiments SPOC wins and the Wilcoxon test over their medians."""
    from scipy.stats import mannwhitneyu, wilcoxon

    configs = configurations(results)
    methods = [m for m in ALGORITHMS if any(r["method"] == m for r in results)]
    baselines = [m for m in methods if m != "spoc"]
    exps = []
    for c in configs:
        hv = {m: [r["final_hypervolume"] for r in results if r["configuration"] == c and r["method"] == m]
              for m in methods}
        arch = {m: [r["archive_hypervolume"] for r in results if r["configuration"] == c and r["method"] == m]
                for m in methods}
        ok = {m: [r["best_success_rate"] for r in results if r["configuration"] == c and r["method"] == m
                  and r.get("best_success_rate") is not None] for m in methods}
        e = {"configuration": c, "ar_function": next(r["ar_function"] for r in results if r["configuration"] == c),
             "methods": {}, "tests": {}, "success_tests": {}}
        for m in methods:
            q1, med, q3 = np.quantile(hv[m], [0.25, 0.5, 0.75]) if hv[m] else (np.nan,) * 3
            spent = sorted({int(r["evaluations"][-1]) for r in results if r["configuration"] == c
                            and r["method"] == m and len(r.get("evaluations", ()))})
            e["methods"][m] = {"runs": len(hv[m]), "evaluations": spent, "final_hypervolume": hv[m], "median": float(med),
                               "q1": float(q1), "q3": float(q3), "best_success_rate": ok[m],
                               "best_success_rate_median": float(np.median(ok[m])) if ok[m] else float("nan"),
                               "archive_hypervolume_median":
                               float(np.median(arch[m])) if arch[m] else float("nan")}
        for b in baselines:
            x, y = hv.get("spoc", []), hv[b]
            p = float(mannwhitneyu(x, y, alternative="greater").pvalue) if len(x) > 1 and len(y) > 1 else float("nan")
            p_worse = float(mannwhitneyu(x, y, alternative="less").pvalue) if len(x) > 1 and len(y) > 1 else float("nan")
            e["tests"][b] = {"p": p, "p_spoc_worse": p_worse, "a12": vargha_delaney_a12(x, y),
                             "median_ratio": float(np.median(x) / np.median(y)) if y and np.median(y) > 0 else float("nan")}
            xs, ys = ok.get("spoc", []), ok[b]
            if len(xs) > 1 and len(ys) > 1:  # identical samples (e.g. every run 0 %) are no evidence: p = 1
                p_ok = float(mannwhitneyu(xs, ys, alternative="greater").pvalue) if len(set(xs) | set(ys)) > 1 else 1.0
                e["success_tests"][b] = {"p": p_ok, "a12": vargha_delaney_a12(xs, ys)}
        exps.append(e)
    for b in baselines:  # Holm over the experiments, per baseline
        ps = [e["tests"][b]["p"] for e in exps]
        if all(np.isfinite(ps)):
            for e, ph in zip(exps, holm(ps)):
                e["tests"][b]["p_holm"] = ph
        tested = [e for e in exps if b in e["success_tests"]]
        for e, ph in zip(tested, holm([e["success_tests"][b]["p"] for e in tested])):
            e["success_tests"][b]["p_holm"] = ph
    by_ar = {}
    for ar in sorted({e["ar_function"] for e in exps}, key=len):
        group = [e for e in exps if e["ar_function"] == ar]
        by_ar[ar] = {}
        for b in baselines:
            s = np.array([e["methods"]["spoc"]["median"] for e in group])
            o = np.array([e["methods"][b]["median"] for e in group])
            d = s - o
            p = float(wilcoxon(d, alternative="greater").pvalue) if len(d) > 1 and np.any(d != 0) else float("nan")
            by_ar[ar][b] = {
                "experiments": len(group),
                "spoc_better": sum(e["tests"][b]["p"] < alpha for e in group),
                "spoc_worse": sum(e["tests"][b]["p_spoc_worse"] < alpha for e in group),
                "median_ratio": float(np.median(s / np.where(o > 0, o, np.nan))),
                "median_difference": float(np.median(d)), "p_wilcoxon": p}
    return {"methods": methods, "experiments": exps, "by_ar_function": by_ar}


def compare_methods(results: list[dict], evaluator, repeats: int = 10, seed: int = 0, alpha: float = 0.05,
                    source: str = "", validate: int = 31) -> dict:
    """SPOC vs each baseline on the hypervolume of the final front, re-evaluated `repeats` times per member, and
    on the best success rate, the rate of each run's best member on `validate` further runs (`reevaluate_fronts`)."""
    reevaluate_fronts(results, evaluator, repeats, seed, validate)
    stats = method_statistics(results, alpha)
    runs = [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()
             if k not in ("mission_toml", "mission")} for r in results]
    for r in runs:
        for m in r["front"]:
            m["genome"] = json.loads(m["genome"])
    return {"schema": METHODS_SCHEMA, "version": spoc_fleet.__version__, "source": source, "repeats": repeats,
            "validation_runs": validate,
            "generations": sorted({r.get("generations") for r in results if r.get("generations")}),
            "seed": seed, "alpha": alpha, "hypervolume_ref": list(results[0]["hypervolume_ref"]) if results else [],
            "objectives": sorted({o for r in results for o in r["hypervolume_objectives"]},
                                 key=["aggregation", "motion", "success"].index),
            "test": METHODS_TEST, **stats, "runs": runs}
