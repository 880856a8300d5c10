"""Baselines at SPOC's evaluation budget: random search and plain NSGA-II (docs/evolution.md, "Baselines").

Does SPOC's EA (archive of every individual, age objective, re-evaluated parents) find better
configurations than drawing random genomes, or than DEAP's textbook NSGA-II without archive and
age, with the same number of simulator runs? A baseline is an `EvolutionRun` with
`evolution.algorithm = "random" | "nsga2"`, so it writes the same archive (`spoc.archive/3`)
that `report` and `compare` read.

`like(path)`: the experiments and budgets a baseline copies from a SPOC run folder, a campaign
folder, or an experiment/campaign file. `open_study`: SPOC and the baselines over several
independent seeds of every experiment of a campaign, stepped in lockstep as one campaign.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.core.behaviour import AR
from spoc_fleet.core.choices import ALGORITHMS, BASELINES, check_choice
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import write_json_atomic
from spoc_fleet.core.mission import Mission

from .archive import ARCHIVE_FILE, Archive
from .campaign import CAMPAIGN_FILE, CAMPAIGN_RUN_SCHEMA, experiment_folders
from .ea import EvolutionRun
from .experiment import CAMPAIGN_SCHEMA, EXPERIMENT_SCHEMA, Experiment, load_campaign, load_experiment

STUDY_SCHEMA = "spoc.baseline-study/1"
STUDY_FILE = "study.json"


@dataclass(frozen=True)
class Template:
    """One experiment a baseline copies: its settings, its budget (evaluations) and, from a run, its mission."""

    experiment: Experiment
    budget: int
    mission: Mission | None = None
    source: str = ""


def stored_budget(archive: Archive) -> int:
    """Evaluations a SPOC run made in its closed generations (re-evaluations included)."""
    g = archive.closed_generations()
    return archive.con.execute("SELECT COUNT(*) FROM evaluations WHERE generation < ?", (g,)).fetchone()[0]


def _from_run(folder: Path) -> Template:
    a = Archive.open(folder / ARCHIVE_FILE, readonly=True)
    try:
        meta = a.meta()
        exp = Experiment.model_validate(meta["experiment"])
        mission = a.mission()
        budget = stored_budget(a)
    finally:
        a.close()
    if exp.evolution.algorithm != "spoc":
        raise SpocInputError("--like", f"{folder} is itself a {exp.evolution.algorithm} baseline; give a SPOC run")
    return Template(exp, budget, mission, str(folder))


def like(path: Path) -> list[Template]:
    """The experiments (with budgets) of a SPOC run folder, a campaign folder, or an experiment/campaign file."""
    path = Path(path)
    if not path.exists():
        raise SpocInputError("--like", f"{path} does not exist")
    if path.is_dir():
        if (path / CAMPAIGN_FILE).exists():
            return [_from_run(f) for _, f in experiment_folders(path)]
        if (path / ARCHIVE_FILE).exists():
            return [_from_run(path)]
        raise SpocInputError("--like", f"{path} is not an archive: the folder holds neither {ARCHIVE_FILE} "
                             f"(an evolve run) nor {CAMPAIGN_FILE} (a campaign)")
    try:
        schema = tomllib.loads(path.read_text(encoding="utf-8")).get("schema")
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        raise SpocInputError("--like", f"{path} is neither a run folder nor an experiment/campaign TOML file") from None
    if schema == CAMPAIGN_SCHEMA:
        exps = load_campaign(path).experiments()
    elif schema == EXPERIMENT_SCHEMA:
        exps = [load_experiment(path)]
    else:
        raise SpocInputError("--like", f"{path}: schema must be {EXPERIMENT_SCHEMA!r} or {CAMPAIGN_SCHEMA!r} "
                             f"(got {schema!r})")
    return [Template(e, e.evolution.evaluations, None, str(path)) for e in exps]


def baseline_experiment(t: Template, algorithm: str, budget: int | None = None, seed: int | None = None) -> Experiment:
    """The baseline's experiment: the template's settings, `algorithm`, exactly `budget` evaluations."""
    check_choice(algorithm, "method", BASELINES)
    b = t.budget if budget is None else budget
    if b < 1:
        where = f" ({t.source} holds no finished generation)" if budget is None else ""
        raise SpocInputError("--budget", f"must be at least 1 evaluation (got {b}){where}")
    e = t.experiment.evolution
    # SPOC's own options (its selection, warm start, novel children, restarts) are not the baseline's: a baseline is the textbook method
    changes = dict(algorithm=algorithm, budget=b, generations=math.ceil(b / e.population), selection="nsga2",
                   warm_start_generations=0, novel_children=False,
                   restart_generations=0)
    if seed is not None:
        changes["seed"] = seed
    return t.experiment.with_evolution(**changes).model_copy(update={"name": ""})


def _check_out(out: Path, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise SpocInputError("--out", f"{out} is a file; give a folder")
    if not out.parent.exists():
        raise SpocInputError("--out", f"folder {out.parent} does not exist")
    if out.exists() and any(out.iterdir()) and not resume:
        raise SpocInputError("--out", f"{out} is not empty; give a new folder (or --resume a baseline stored there)")


def open_baseline(templates: list[Template], algorithm: str, out: Path, budget: int | None = None,
                  seed: int | None = None, resume: bool = False) -> list[EvolutionRun]:
    """Runs of `algorithm` like the templates: one run folder for one template, else a campaign folder.
    Everything is checked before the first file is written."""
    out = Path(out)
    exps = [baseline_experiment(t, algorithm, budget, seed) for t in templates]
    _check_out(out, resume)
    if len(exps) == 1:
        t, e = templates[0], exps[0]
        return [EvolutionRun.start(out, e, resume=resume and (out / ARCHIVE_FILE).exists(), mission=t.mission)]
    out.mkdir(exist_ok=True)
    write_json_atomic(out / CAMPAIGN_FILE, {
        "schema": CAMPAIGN_RUN_SCHEMA, "name": f"{algorithm} like {templates[0].source}",
        "version": spoc_fleet.__version__, "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "baseline": {"algorithm": algorithm, "like": templates[0].source},
        "experiments": [{"label": e.label, "folder": e.slug, "seed": e.evolution.seed} for e in exps]})
    return [EvolutionRun.start(out / e.slug, e, resume=resume and (out / e.slug / ARCHIVE_FILE).exists(),
                               mission=t.mission) for t, e in zip(templates, exps)]


# ---- a study: every method x seeds x experiments ----------------------------------------
def study_plan(campaign_file: Path, seeds: int, methods: tuple[str, ...], generations: int | None = None) -> list[dict]:
    """(method, replicate, experiment) of a study. Replicate k of experiment i gets seed base + i + k * n, so
    every run of a method has its own seed; the methods share seeds (the same initial population)."""
    if seeds < 1:
        raise SpocInputError("--seeds", f"must be at least 1 (got {seeds})")
    for m in methods:
        check_choice(m, "--methods", ALGORITHMS, each=True)
    if "spoc" not in methods or len(methods) < 2:
        raise SpocInputError("--methods", "needs spoc and at least one baseline")
    base = load_campaign(campaign_file).experiments()
    if generations is not None:
        if generations < 1:
            raise SpocInputError("--generations", f"must be at least 1 (got {generations})")
        base = [e.with_evolution(generations=generations) for e in base]
    plan = []
    for k in range(seeds):
        for i, e in enumerate(base):
            seed = e.evolution.seed + k * len(base)
            spoc = e.with_evolution(seed=seed)
            for m in methods:
                exp = spoc if m == "spoc" else baseline_experiment(Template(spoc, spoc.evolution.evaluations), m)
                plan.append({"method": m, "replicate": k, "configuration": e.configuration, "seed": seed,
                             "folder": f"{m}/{e.slug}-s{k}", "experiment": exp})
    return plan


def open_study(campaign_file: Path, out: Path, seeds: int, methods: tuple[str, ...], generations: int | None = None,
               resume: bool = False) -> list[EvolutionRun]:
    out = Path(out)
    plan = study_plan(campaign_file, seeds, methods, generations)
    manifest = out / STUDY_FILE
    if manifest.exists() and resume:
        stored = json.loads(manifest.read_text())
        if [x["folder"] for x in stored["runs"]] != [p["folder"] for p in plan]:
            raise SpocInputError("--resume", f"{out} holds another study; resume it with the same file and options")
    else:
        _check_out(out, False)
    out.mkdir(exist_ok=True)
    write_json_atomic(manifest, {
        "schema": STUDY_SCHEMA, "version": spoc_fleet.__version__, "campaign": str(campaign_file),
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "seeds": seeds, "methods": list(methods),
        "generations": generations, "runs": [{k: v for k, v in p.items() if k != "experiment"} for p in plan]})
    runs = []
    for p in plan:
        folder = out / p["folder"]
        folder.parent.mkdir(exist_ok=True)
        runs.append(EvolutionRun.start(folder, p["experiment"], resume=resume and (folder / ARCHIVE_FILE).exists()))
    return runs


def study_runs(folder: Path) -> list[dict]:
    """The manifest rows of a study folder, each with its run folder."""
    data = json.loads((Path(folder) / STUDY_FILE).read_text())
    if data.get("schema") != STUDY_SCHEMA:
        raise SpocInputError("study", f"{folder / STUDY_FILE}: schema must be {STUDY_SCHEMA!r}")
    return [dict(r, path=Path(folder) / r["folder"]) for r in data["runs"]]


def is_study(folder: Path) -> bool:
    return (Path(folder) / STUDY_FILE).exists()


# ---- what report and compare read of a run -----------------------------------------------
def hypervolume_curve(archive: Archive, upto: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(evaluations so far, hypervolume) after each closed generation (up to generation `upto`): the hypervolume
    each generation stored (`generations.hypervolume`, the archive's front against the experiment's reference
    point) over the budget spent, so methods that spend it differently line up."""
    last = archive.closed_generations() - 1 if upto is None else upto
    rows = archive.con.execute(
        "SELECT g.generation, g.hypervolume, (SELECT COUNT(*) FROM evaluations e WHERE e.generation <= g.generation) "
        "FROM generations g WHERE g.generation <= ? ORDER BY g.generation", (last,)).fetchall()
    arr = np.array([(r[2], r[1]) for r in rows], float).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


def front_at(archive: Archive, generation: int, objectives: tuple[str, ...] = ("aggregation", "motion")) -> list[dict]:
    """The non-dominated set on `objectives` (the run's hypervolume objectives) when `generation` closed: every
    individual evaluated so far with the running mean of its evaluations up to then (what `fit_*` held at that
    moment, and what that generation's stored hypervolume measured)."""
    from .selection import GOALS, front_ranks

    rows = archive.con.execute(
        "SELECT individual_id, COUNT(*), AVG(aggregation), AVG(motion), AVG(success) FROM evaluations "
        "WHERE generation <= ? GROUP BY individual_id ORDER BY individual_id", (generation,)).fetchall()
    if not rows:
        return []
    col = {"aggregation": 2, "motion": 3, "success": 4}
    vals = np.array([[r[col[o]] for o in objectives] for r in rows], float)
    rank = front_ranks(vals, [GOALS[o] for o in objectives], max_needed=1)
    return [{"id": r[0], "age": r[1], "aggregation": r[2], "motion": r[3], "success": r[4],
             "genome": archive.genome_json(r[0])} for r, k in zip(rows, rank) if k == 0]


def configurations(results: list[dict]) -> list[str]:
    """The configurations (`ARIII 7 10`) of run results in the thesis's order: AR function, swarm size, init range,
    from the rows' own fields (a label is for people, never parsed back)."""
    key = {r["configuration"]: (AR[r["ar_function"]].id, r["swarm_size"], r["init_range"]) for r in results}
    return sorted(key, key=key.__getitem__)


def run_result(folder: Path, label: str | None = None, upto: int | None = None) -> dict:
    """One run's method, configuration, hypervolume curve and front (with genomes) after generation `upto`
    (default: its last closed generation)."""
    a = Archive.open(Path(folder) / ARCHIVE_FILE, readonly=True)
    try:
        meta = a.meta()
        exp = Experiment.model_validate(meta["experiment"])
        last = a.closed_generations() - 1 if upto is None else upto
        evals, hv = hypervolume_curve(a, last)
        return {"label": label or exp.label, "method": exp.evolution.algorithm, "configuration": exp.configuration,
                "ar_function": exp.evolution.ar_function, "swarm_size": exp.evolution.swarm_size,
                "init_range": exp.evolution.init_range, "seed": exp.evolution.seed, "folder": str(folder),
                "generations": last + 1, "evaluations": evals, "hypervolume": hv,
                "front": front_at(a, last, exp.evolution.hypervolume_objectives),
                "mission_toml": meta["mission"], "mission": a.mission(), "backend": exp.backend,
                "hypervolume_ref": tuple(exp.evolution.hypervolume_ref),
                "hypervolume_objectives": list(exp.evolution.hypervolume_objectives),
                "hypervolume_point": exp.evolution.hypervolume_point}
    finally:
        a.close()


def common_generation(folders) -> int:
    """The last generation every run has closed: cutting all runs there gives every method the same budget,
    also for a study stopped early (lockstep keeps its runs within one generation of each other)."""
    closed = []
    for f in folders:
        a = Archive.open(Path(f) / ARCHIVE_FILE, readonly=True)
        closed.append(a.closed_generations())
        a.close()
    if not closed or min(closed) < 1:
        raise SpocInputError("study", "a run has no closed generation yet; nothing to compare")
    return min(closed) - 1


def study_results(folder: Path) -> list[dict]:
    """Every run of a study, cut at the generation all of them have closed (equal budgets)."""
    rows = study_runs(folder)
    upto = common_generation([r["path"] for r in rows])
    return [dict(run_result(r["path"], upto=upto), replicate=r["replicate"]) for r in rows]


def paired_results(spoc_folder: Path, baseline_folders: list[Path]) -> list[dict]:
    """A SPOC run or campaign folder and baseline folders made `--like` it, as run results (one seed each)."""
    out = []
    for i, folder in enumerate([spoc_folder, *baseline_folders]):
        for label, f in experiment_folders(folder):
            out.append(dict(run_result(f, label), replicate=0, source=i))
    return out
