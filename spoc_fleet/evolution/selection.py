"""Selection from the archive: DEAP's NSGA-II on effective fitness, and Mann-Whitney dominance.

`select_nsga2` gives exactly `deap.tools.selNSGA2` on the whole archive, but first drops (with
numpy) every individual outside the fronts NSGA-II can reach, so it stays fast when the archive
holds thousands of individuals.
"""

from __future__ import annotations

import numpy as np
from deap import base, tools
from scipy.stats import mannwhitneyu, wilcoxon

GOALS = {"aggregation": -1.0, "motion": 1.0, "cohesion": -1.0, "success": 1.0, "age": 1.0}


class _Candidate:
    __slots__ = ("index", "fitness")

    def __init__(self, index, fitness):
        self.index = index
        self.fitness = fitness


def fitness_class(objectives: tuple[str, ...]):
    """A DEAP Fitness with the weights of these objectives (-1 minimise, +1 maximise)."""
    return type("SpocFitness", (base.Fitness,), {"weights": tuple(GOALS[o] for o in objectives)})


def _first_front(w: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Non-dominated rows among w[idx] (all objectives maximised). In lexicographically descending
    order nothing can dominate an earlier row, so each row still standing joins the front and
    knocks out what it dominates: O(n * front) instead of O(n^2)."""
    order = idx[np.lexsort(-w[idx].T[::-1])]
    pts = w[order]
    alive = np.ones(len(order), bool)
    front = []
    i = 0
    while i < len(order):
        if alive[i]:
            front.append(order[i])
            p = pts[i]
            alive &= ~((p >= pts).all(axis=1) & (p > pts).any(axis=1))
        i += 1
    return np.array(sorted(front), dtype=int)


def front_ranks(values: np.ndarray, weights, max_needed: int | None = None) -> np.ndarray:
    """Non-domination rank (0 = first front) of each row; once `max_needed` rows are ranked the rest get -1."""
    w = np.asarray(values, float) * np.asarray(weights, float)  # maximise all
    rank = np.full(len(w), -1)
    remaining = np.arange(len(w))
    r = 0
    while remaining.size and (max_needed is None or (rank >= 0).sum() < max_needed):
        front = _first_front(w, remaining)
        rank[front] = r
        remaining = remaining[rank[remaining] < 0]
        r += 1
    return rank


def select_nsga2(values: np.ndarray, k: int, objectives: tuple[str, ...]) -> list[int]:
    """Indices of the k rows NSGA-II (DEAP selNSGA2) picks; `values` (n, objectives) in natural units."""
    values = np.asarray(values, float)
    weights = [GOALS[o] for o in objectives]
    rank = front_ranks(values, weights, max_needed=k)
    keep = np.flatnonzero(rank >= 0)  # archive order kept, so DEAP's tie-breaking is unchanged
    fit = fitness_class(objectives)
    cands = []
    for i in keep:
        f = fit()
        f.values = tuple(values[i])
        cands.append(_Candidate(int(i), f))
    return [c.index for c in tools.selNSGA2(cands, k)]


def select_nsga2_full(values: np.ndarray, k: int, objectives: tuple[str, ...]) -> list[int]:
    """Plain DEAP selNSGA2 on all rows (reference for tests)."""
    fit = fitness_class(objectives)
    cands = []
    for i, v in enumerate(np.asarray(values, float)):
        f = fit()
        f.values = tuple(v)
        cands.append(_Candidate(i, f))
    return [c.index for c in tools.selNSGA2(cands, k)]


def select_cohesive_first(score: np.ndarray, values: np.ndarray, k: int, objectives: tuple[str, ...]) -> list[int]:
    """Indices of k rows: the highest mean flight score first (how close the individual's runs came to cohesive
    flight, 1 = every run cohesive); rows tied at the cut are chosen by NSGA-II on `values` (SPOC's objectives
    and age: among equally cohesive individuals the better-evaluated and better-aggregating ones). Beyond the
    thesis (issue 24; docs/evolution.md "Cohesive-first selection")."""
    s = np.nan_to_num(np.asarray(score, float), nan=-1.0)
    cut = np.sort(s)[::-1][min(k, len(s)) - 1]
    above = np.flatnonzero(s > cut)
    tied = np.flatnonzero(s == cut)
    need = min(k, len(s)) - len(above)
    if need < len(tied):
        tied = tied[select_nsga2(np.asarray(values, float)[tied], need, objectives)]
    return [int(i) for i in above] + [int(i) for i in tied]


# ---- Mann-Whitney dominance (thesis 6.4 and its proposal in 7.2) --------------------------
def significantly_better(x, y, goal: float, alpha: float = 0.05, paired: bool = False) -> bool:
    """Is sample x better than y (less when minimised, greater when maximised) at p < alpha?

    Independent samples: one-sided Mann-Whitney U. Paired samples (x[k] and y[k] from the same seed, common random
    numbers): one-sided Wilcoxon signed-rank test on the differences x - y (zero differences dropped).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) == 0 or len(y) == 0:
        return False
    alt = "less" if goal < 0 else "greater"
    if not paired:
        return bool(mannwhitneyu(x, y, alternative=alt).pvalue < alpha)
    if len(x) != len(y):
        raise ValueError(f"paired samples need equal lengths (got {len(x)} and {len(y)})")
    d = x - y
    if not np.any(d != 0):
        return False
    return bool(wilcoxon(d, alternative=alt).pvalue < alpha)


def mw_better(x, y, goal: float, alpha: float = 0.05) -> bool:
    """One-sided Mann-Whitney U: is sample x better than y (less when minimised, greater when maximised)?"""
    return significantly_better(x, y, goal, alpha, paired=False)


def mw_dominates(a: dict, b: dict, objectives: tuple[str, ...], alpha: float = 0.05, rule: str = "all",
                 paired: bool = False) -> bool:
    """a, b: objective -> sample. rule "all": a is significantly better in every objective (DESIGN.md 6.4);
    rule "pareto": a is significantly better in at least one and significantly worse in none. With paired=True
    the samples are paired by seed and the per-objective test is Wilcoxon signed-rank instead of Mann-Whitney U."""
    better = [significantly_better(a[o], b[o], GOALS[o], alpha, paired) for o in objectives]
    if rule == "all":
        return all(better)
    worse = [significantly_better(b[o], a[o], GOALS[o], alpha, paired) for o in objectives]
    return any(better) and not any(worse)


def select_mann_whitney(histories: list[dict], means: np.ndarray, k: int, objectives: tuple[str, ...],
                        pool: int = 40, alpha: float = 0.05) -> list[int]:
    """Selection with Mann-Whitney dominance over fitness histories (thesis 7.2), no age objective.

    The pool is the `pool` best archive members by NSGA-II on mean fitness; inside it, fronts come
    from pairwise Mann-Whitney Pareto dominance of the histories, ties inside the last front are
    broken by crowding distance on the means (DEAP).
    """
    cand = select_nsga2(means, min(pool, len(means)), objectives)
    n = len(cand)
    dom = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(n):
            if i != j:
                dom[i, j] = mw_dominates(histories[cand[i]], histories[cand[j]], objectives, alpha, "pareto")
    count = dom.sum(0)
    chosen: list[int] = []
    done = np.zeros(n, bool)
    fit = fitness_class(objectives)
    while len(chosen) < k:
        front = np.flatnonzero((count == 0) & ~done)
        if front.size == 0:  # cycles cannot occur with a strict test, but stay safe
            front = np.flatnonzero(~done)
        if len(chosen) + front.size <= k:
            chosen += [cand[i] for i in front]
        else:
            cs = []
            for i in front:
                f = fit()
                f.values = tuple(means[cand[i]])
                cs.append(_Candidate(cand[i], f))
            tools.emo.assignCrowdingDist(cs)
            cs.sort(key=lambda c: c.fitness.crowding_dist, reverse=True)
            chosen += [c.index for c in cs[: k - len(chosen)]]
        done[front] = True
        count = count - dom[front].sum(0)
    return chosen


def hypervolume(points, objectives: tuple[str, ...], ref: dict[str, float]) -> float:
    """Volume dominated by the points (rows: values of `objectives` in natural units) up to the reference point
    `ref` (objective -> value); points not strictly better than the reference in every objective add nothing."""
    from deap.benchmarks.tools import hypervolume as deap_hypervolume

    goals = np.array([GOALS[o] for o in objectives])
    r = np.array([ref[o] for o in objectives], float)
    pts = np.asarray(points, float).reshape(-1, len(objectives))
    pts = pts[np.all((pts - r) * goals > 0, axis=1)]
    if not len(pts):
        return 0.0
    fit = fitness_class(objectives)
    cands = []
    for p in pts:
        f = fit()
        f.values = tuple(p)
        cands.append(_Candidate(0, f))
    return float(deap_hypervolume(cands, ref=-goals * r))  # DEAP minimises -wvalues


def hypervolume_2d(aggregation, motion, ref=(10000.0, 0.0)) -> float:
    """Area dominated by the (aggregation min, motion max) points up to the reference point."""
    return hypervolume(np.column_stack([aggregation, motion]) if len(aggregation) else np.empty((0, 2)),
                       ("aggregation", "motion"), {"aggregation": ref[0], "motion": ref[1]})
