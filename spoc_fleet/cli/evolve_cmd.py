"""`spoc-fleet evolve | campaign | explore | compare | report`: the EA and what is done with its archives."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from spoc_fleet.core.behaviour import AR_FUNCTIONS
from spoc_fleet.core.errors import SpocInputError

from ..core.choices import ALGORITHM, ALGORITHMS, BASELINES, SEED_SCHEMES, SELECTIONS, check_choice
from ..core.cli import check_workers, console, guarded

SCHEDULER_HELP = "Dask scheduler (tcp://HOST:8786); default: a local process pool"


def resumable(fn):
    """Ctrl-C ends a long run with one line, not a traceback: everything committed is kept for --resume."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except KeyboardInterrupt:
            console.print("\n[yellow]interrupted[/]: every finished evaluation is in the archive; "
                          "run the same command with --resume to continue")
            raise SystemExit(130) from None

    return wrapper


class _StatsProgress(Progress):
    """A progress bar with the latest generation's statistics on the line below it (they do not fit beside it)."""

    def get_renderables(self):
        yield self.make_tasks_table(self.tasks)
        info = self.tasks[0].fields.get("info") if self.tasks else ""
        if info:
            yield Text(info, style="dim")


def _progress() -> Progress:
    return _StatsProgress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("generations"), TimeElapsedColumn(), console=console, transient=False)


class _Rate:
    """Evaluations per second over the whole session."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.n = 0

    def add(self, n: int) -> None:
        self.n += n

    @property
    def per_s(self) -> float:
        return self.n / max(time.perf_counter() - self.t0, 1e-9)


def _info(stats, rate: _Rate) -> str:
    b = stats.best
    coh = f" coh {b['cohesion']:.2f} m" if "cohesion" in b else ""
    ok = f" success {b['success']:.0%}" if "success" in b else ""
    return (f"gen {stats.generation + 1} ({stats.phase})  {rate.per_s:.0f} eval/s  archive {stats.archive_size}  "
            f"front {stats.front_size}  best agg {b['aggregation']:.3g}  motion {b['motion']:.3f}{coh}{ok}  "
            f"age {stats.max_age}")


def front_table(title: str, front: list[dict], limit: int = 30) -> Table:
    t = Table(title=title)
    for col, just in (("id", "right"), ("aggregation ↓", "right"), ("motion ↑", "right"), ("cohesion [m] ↓", "right"),
                      ("success ↑", "right"), ("age", "right"), ("genome file", "left")):
        t.add_column(col, justify=just)
    for d in front[:limit]:
        ok = "" if d.get("success") is None else f"{d['success']:.0%}"
        t.add_row(str(d["id"]), f"{d['aggregation']:.3f}", f"{d['motion']:.4f}", f"{d['cohesion']:.2f}", ok,
                  str(d["age"]), Path(d.get("file", "")).name)
    if len(front) > limit:
        t.caption = f"... and {len(front) - limit} more (summary.json)"
    return t


# the Evolution field each `evolve` option sets, so that an error names the option the user typed
OPTION_OF = {"ar_function": "--ar", "swarm_size": "--swarm", "init_range": "--init-range",
             "damping_init_range_n_s_per_m": "--damping", "generations": "--generations", "population": "--population",
             "seed": "--seed", "cohesion_objective": "--cohesion", "success_objective": "--success",
             "selection": "--selection", "warm_start_generations": "--warm-start", "restart_generations": "--restart",
             "novel_children": "--novel-children"}


def _experiment_from_options(experiment: Optional[Path], base=None, **opts):
    from spoc_fleet.evolution.experiment import Experiment, load_experiment

    base = load_experiment(experiment) if experiment else (base or Experiment())
    changes = {k: v for k, v in opts.items() if v is not None and k not in ("mission", "backend")}
    top = {}
    if opts.get("mission") is not None:
        if not Path(opts["mission"]).exists():
            raise SpocInputError("--mission", f"file {opts['mission']} does not exist")
        top["mission"] = str(Path(opts["mission"]).resolve())
    if opts.get("backend") is not None:
        from spoc_fleet.evaluation import BACKENDS

        top["backend"] = check_choice(opts["backend"], "--backend", BACKENDS)
    try:
        e = base.with_evolution(**changes) if changes else base
    except Exception as exc:  # pydantic ValidationError
        from pydantic import ValidationError

        from spoc_fleet.core.errors import from_pydantic

        if isinstance(exc, ValidationError):
            err = from_pydantic(exc, "command line")
            raise SpocInputError(OPTION_OF.get(err.field, "options" if err.field == "(file)" else f"--{err.field}"),
                                 err.problem, err.source) from None
        raise
    return e.model_copy(update=top) if top else e


def register(app: typer.Typer) -> None:
    """evolve, campaign, compare, explore, report and the baseline group: module-level command functions."""
    app.command("evolve")(evolve_cmd)
    app.command("campaign")(campaign_cmd)
    app.command("compare")(compare_cmd)
    app.command("explore")(explore_cmd)
    app.command("report")(report_cmd)
    register_baseline(app)


@guarded
@resumable
def evolve_cmd(
    out: Path = typer.Option(..., "--out", "-o", help="run folder (holds archive.sqlite, front/, summary.json)"),
    experiment: Optional[Path] = typer.Option(None, "--experiment", "-e", help="experiment file (spoc.experiment/1)"),
    ar: Optional[str] = typer.Option(None, "--ar", help=f"AR function: {', '.join(AR_FUNCTIONS)}"),
    swarm: Optional[int] = typer.Option(None, "--swarm", help="swarm size"),
    init_range: Optional[float] = typer.Option(None, "--init-range", help="AR genes start in [0, this]"),
    damping: Optional[float] = typer.Option(None, "--damping", help="evolve the damping gene (beyond the thesis), "
                                            "started uniform in [0, this] N s/m; 0 = none (thesis)"),
    generations: Optional[int] = typer.Option(None, "--generations", "-g", help="generations (thesis: 150)"),
    population: Optional[int] = typer.Option(None, "--population", "-n", help="population N (thesis: 10)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="seed of the run"),
    cohesion: Optional[bool] = typer.Option(None, "--cohesion/--no-cohesion",
                                            help="add the cohesion objective (beyond the thesis)"),
    success: Optional[bool] = typer.Option(None, "--success/--no-success",
                                           help="add the success-rate objective: the share of an individual's "
                                                "evaluations that were cohesive flight (beyond the thesis)"),
    selection: Optional[str] = typer.Option(None, "--selection", help=f"{SELECTIONS[0]} (thesis), {SELECTIONS[1]} "
                                            f"or {SELECTIONS[2]} (the flight score first; beyond the thesis)"),
    warm_start: Optional[int] = typer.Option(None, "--warm-start", help="the first K generations are random "
                                             "genomes, then the EA selects from all of them (beyond the thesis)"),
    restart: Optional[int] = typer.Option(None, "--restart", help="draw random generations again when K bred "
                                          "generations flew no cohesive run (beyond the thesis)"),
    novel: Optional[bool] = typer.Option(None, "--novel-children/--no-novel-children",
                                         help="mutate a child equal to an archive member until it is new "
                                              "(beyond the thesis)"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    backend: Optional[str] = typer.Option(None, "--backend", help="simulator backend"),
    resume: bool = typer.Option(False, "--resume", help="continue the run stored in --out"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
):
    """Run SPOC's EA (thesis Algorithm 2) into a resumable SQLite archive."""
    from spoc_fleet.evolution.archive import archive_path
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.ea import EvolutionRun, run_lockstep

    given = dict(ar_function=ar, swarm_size=swarm, init_range=init_range, damping_init_range_n_s_per_m=damping,
                 generations=generations,
                 population=population, seed=seed, cohesion_objective=cohesion, success_objective=success,
                 selection=selection, warm_start_generations=warm_start, novel_children=novel,
                 restart_generations=restart)
    check_workers(workers)
    if out.exists() and not out.is_dir():
        raise SpocInputError("--out", f"{out} is a file; give a folder")
    base = None
    if resume and archive_path(out).exists() and experiment is None:
        from spoc_fleet.evolution.archive import Archive
        from spoc_fleet.evolution.experiment import Experiment

        stored = Archive.open(archive_path(out), readonly=True)
        base = Experiment.model_validate(stored.meta()["experiment"])  # options change the stored settings
        stored.close()
    exp = _experiment_from_options(experiment, base, mission=mission, backend=backend, **given)
    if not resume and archive_path(out).exists():
        raise SpocInputError("--out", f"{out} already holds an archive; add --resume to continue it")
    with Evaluator(workers=workers, scheduler=scheduler) as ev:  # a bad --scheduler fails before any file
        run = EvolutionRun.start(out, exp, resume=resume)
        e = run.evo
        rate = _Rate()
        console.print(f"[bold]{run.experiment.label}[/]: N={e.population}, M={e.parents}, P_M={e.mutation_rate}, "
                      f"p={e.mutation_scale}, C={e.cycle}, seed {e.seed}, objectives "
                      f"{', '.join(e.objectives)} + age, selection {e.selection}; evaluating on {ev.where}")
        if run.generation:
            console.print(f"resuming at generation {run.generation + 1} of {e.generations}")
        with _progress() as prog:
            task = prog.add_task("evolve", total=e.generations, completed=run.generation, info="")
            run_lockstep([run], ev, on_chunk=rate.add,
                         on_generation=lambda r, s: prog.update(task, completed=s.generation + 1,
                                                                info=_info(s, rate)))
    folder, front = run.write_front()
    c = run.archive.counts()
    console.print(front_table(f"non-dominated set of {run.experiment.label} after {run.generation} generations "
                              f"({c['evaluated']} individuals, {c['evaluations']} evaluations)", front))
    console.print(f"archive: {run.archive.path}\ngenomes (spoc.genome/2): {folder}/\nsummary: {out / 'summary.json'}")
    run.archive.close()

@guarded
@resumable
def campaign_cmd(
    file: Path = typer.Argument(..., help="campaign file (spoc.campaign/1), e.g. missions/experiments/thesis-main.toml"),
    out: Path = typer.Option(..., "--out", "-o", help="campaign folder: one archive per experiment"),
    resume: bool = typer.Option(False, "--resume", help="continue the campaign stored in --out"),
    generations: Optional[int] = typer.Option(None, "--generations", "-g", help="override every experiment's"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    per_experiment: bool = typer.Option(False, "--per-experiment",
                                        help="with --scheduler: one Dask task per whole experiment (workers "
                                             "need --out on a shared filesystem)"),
):
    """Run a campaign (thesis 6.3: 18 experiments) in lockstep, resumable as a whole."""
    from spoc_fleet.evolution.campaign import open_campaign, run_campaign, run_campaign_per_experiment
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.experiment import load_campaign

    if generations is not None and generations < 1:
        raise SpocInputError("--generations", f"must be at least 1 (got {generations})")
    check_workers(workers)
    camp = load_campaign(file)
    t0 = time.perf_counter()
    if per_experiment:
        if not scheduler:
            raise SpocInputError("--per-experiment", "needs --scheduler tcp://HOST:8786")
        with Evaluator(scheduler=scheduler) as ev:
            console.print(f"[bold]{camp.name}[/]: one task per experiment on {ev.where}")
            rows = run_campaign_per_experiment(
                camp, out, ev._client, resume, generations,
                on_done=lambda row: console.print(f"done: {row['label']} ({row['generations']} generations)"))
        console.print(_campaign_table(camp, rows, t0))
        return
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        runs = open_campaign(camp, out, resume, generations)
        total = sum(r.evo.generations for r in runs)
        done = sum(min(r.generation, r.evo.generations) for r in runs)
        console.print(f"[bold]{camp.name}[/]: {len(runs)} experiments, {total} generations in all, "
                      f"evaluating on {ev.where}" + (f"; resuming with {done} done" if done else ""))
        rate = _Rate()
        with _progress() as prog:
            task = prog.add_task("campaign", total=total, completed=done, info="")

            def step(r, s):
                prog.advance(task)
                prog.update(task, info=f"{r.experiment.label}: {_info(s, rate)}")

            rows = run_campaign(runs, ev, on_generation=step, on_chunk=rate.add)
    console.print(_campaign_table(camp, rows, t0))
    console.print(f"campaign folder: {out}  (one archive.sqlite and front/ per experiment)")
    for r in runs:
        r.archive.close()

@guarded
def compare_cmd(
    folder: Path = typer.Argument(..., help="campaign folder (or one evolve run folder)"),
    repeats: int = typer.Option(31, "--repeats", "-n", help="evaluations per individual (thesis: 31)"),
    seed: int = typer.Option(0, "--seed", help="seed of the repeats"),
    seeds: str = typer.Option("independent", "--seeds", help="seed scheme: independent (own seeds per "
                              "individual; Mann-Whitney U, as the thesis) or common (the same seeds; paired "
                              "Wilcoxon signed-rank test)"),
    alpha: float = typer.Option(0.05, "--alpha", help="significance level of the one-sided tests"),
    cohesion: bool = typer.Option(False, "--cohesion", help="also compare the cohesion objective"),
    validate: int = typer.Option(31, "--validate", help="study / --baseline: runs that measure each run's best "
                                 "front member's success rate, on seeds the re-evaluation that picked it did not "
                                 "use (0 = report the picking rate itself, biased upwards)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="JSON result (default FOLDER/compare.json)"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
    baseline: Optional[list[Path]] = typer.Option(None, "--baseline", help="a baseline folder made --like "
                                                  "FOLDER (repeatable): compare hypervolumes instead of RQ4"),
):
    """Thesis 6.4 / RQ4 (Pareto-optimal evolved individuals vs the references, Mann-Whitney); on a `baseline
    study` folder or with --baseline: SPOC's final hypervolume against each baseline's."""
    from spoc_fleet.evolution.baselines import is_study

    if folder.is_dir() and (baseline or is_study(folder)):
        return compare_methods_cmd(folder, baseline or [], repeats if repeats != 31 else 10, seed, alpha, out,
                                   workers, scheduler, validate)
    from spoc_fleet.evolution.compare import compare
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.core.fileio import check_writable, write_json_atomic

    check_choice(seeds, "--seeds", SEED_SCHEMES)
    if repeats < 5:  # with 4 pairs the smallest one-sided Wilcoxon p is 1/2^4 = 0.0625
        raise SpocInputError("--repeats", f"must be at least 5 for the significance tests (got {repeats})")
    if not 0 < alpha < 1:
        raise SpocInputError("--alpha", f"must lie in (0, 1) (got {alpha})")
    if not folder.is_dir():
        raise SpocInputError("FOLDER", f"{folder} is not a folder")
    out = out or folder / "compare.json"
    check_writable(out, "--out")
    objs = ("aggregation", "motion", "cohesion") if cohesion else ("aggregation", "motion")
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        with console.status(f"evaluating the Pareto-optimal individuals and the references {repeats} times "
                            f"on {ev.where}"):
            res = compare(folder, ev, repeats, seed, alpha, objs, seeds)
    write_json_atomic(out, res)
    console.print(compare_table(res))
    n = res["candidates"]
    console.print(f"{res['dominating_all_references']['all']} of {n} Pareto-optimal evolved individuals "
                  f"(from {res['archive_size']} evaluated) dominate all {res['references']} references "
                  f"(significantly better in every objective, p < {alpha}); "
                  f"{res['dominating_all_references']['pareto']} of {n} with Pareto-style dominance.\nwrote {out}")


def _campaign_table(camp, rows, t0) -> Table:
    t = Table(title=f"{camp.name}: {len(rows)} experiments ({time.perf_counter() - t0:.0f} s this session)")
    for col in ("experiment", "gens", "evals", "individuals", "front", "best agg ↓", "best motion ↑"):
        t.add_column(col, justify="left" if col == "experiment" else "right", no_wrap=col == "experiment")
    for row in rows:
        t.add_row(row["label"], str(row["generations"]), str(row["evaluations"]), str(row["individuals"]),
                  str(row["front"]), f"{row['best_aggregation']:.3f}", f"{row['best_motion']:.4f}")
    return t


def compare_table(res: dict, limit: int = 40) -> Table:
    t = Table(title=f"RQ4: {res['repeats']} runs each ({res.get('seed_scheme', 'common')} seeds), "
                    f"one-sided {res.get('test_id', 'mann-whitney-u')}, p < {res['alpha']}")
    for col in ("individual", "agg ↓", "motion ↑", "coh [m]", "collided", "success ↑", "beats own ref", "beats all refs",
                "refs beaten"):
        t.add_column(col, justify="left" if col == "individual" else "right")
    refs = [e for e in res["entries"] if e["kind"] == "reference"]
    for e in [x for x in res["entries"] if x["kind"] == "evolved"][:limit] + refs:
        m = e["mean"]
        name = f"{e['experiment']} #{e['id']}" if e["kind"] == "evolved" else e["label"]
        if e["kind"] == "evolved":
            extra = ("yes" if e["dominates_own_reference_all"] else "no",
                     "[green]yes[/]" if e["dominates_all_references_all"] else "no",
                     f"{len(e['dominates_all'])}/{len(refs)}")
        else:
            extra = ("", "", "")
        t.add_row(name, f"{m['aggregation']:.3f}", f"{m['motion']:.4f}", f"{m['cohesion']:.2f}",
                  f"{m['collided']:.2f}", f"{m['success']:.2f}" if "success" in m else "", *extra)
    return t


@guarded
@resumable
def explore_cmd(
    file: Optional[Path] = typer.Argument(None, help="exploration file (spoc.explore/1); default the shipped "
                                          "missions/experiments/thesis-explore.toml (table A.1)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="folder: one archive per parameter set"),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the schedule only"),
    resume: bool = typer.Option(False, "--resume", help="continue the exploration stored in --out"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
):
    """Thesis 6.2: successive-halving hyper-parameter exploration over the table A.1 grid."""
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.experiment import EXPLORE_SCHEMA, load_campaign
    from spoc_fleet.evolution.explore import explore, parameter_sets, schedule

    from spoc_fleet.core.mission import default_mission_path

    file = file or default_mission_path().parent / "experiments" / "thesis-explore.toml"
    camp = load_campaign(file, schema=EXPLORE_SCHEMA)
    sets = parameter_sets(camp)
    plan = schedule(len(sets), 2 * camp.evolution.cycle, camp.keep_fraction)
    t = Table(title=f"{camp.name}: {len(sets)} parameter sets, successive halving")
    for col in ("round", "sets", "generations per set", "generations this round", "generations so far"):
        t.add_column(col, justify="right")
    so_far = 0
    for rd in plan:
        so_far += rd.total
        t.add_row(str(rd.number), str(rd.sets), str(rd.generations), str(rd.total), str(so_far))
    t.caption = f"then 1 set is left: the winner. Without halving: {len(sets)} x " \
                f"{plan[-1].until_generation} = {len(sets) * plan[-1].until_generation} generations"
    console.print(t)
    console.print(f"total_generations={so_far}")
    if dry_run:
        return
    if out is None:
        raise SpocInputError("--out", "needed for a real run (or use --dry-run)")
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        console.print(f"evaluating on {ev.where}")
        with _progress() as prog:
            task = prog.add_task("explore", total=so_far, info="")

            def round_done(entry):
                kept = [s for s in entry["sets"] if s["kept"]]
                prog.console.print(f"round {entry['round']} (generations {entry['generations']}): "
                                   f"{len(kept)} of {len(entry['sets'])} sets survive: "
                                   + ", ".join(f"{s['set']} (N={s['population']} M={s['parents']} "
                                               f"P_M={s['mutation_rate']} p={s['mutation_scale']})" for s in kept))

            res = explore(camp, out, ev, resume, on_round=round_done,
                          on_generation=lambda r, s: prog.advance(task))
    w = res["winner"]
    console.print(f"[bold]winner: {w['set']}[/]: population {w['population']}, M = {w['parents']} "
                  f"(R = {w['reevaluation_rate']}), P_M = {w['mutation_rate']}, p = {w['mutation_scale']}\n"
                  f"wrote {out / 'explore.json'}")


@guarded
def report_cmd(
    folder: Path = typer.Argument(..., help="campaign folder or one evolve run folder"),
    repeats: int = typer.Option(6, "--repeats", help="flight-path runs per chosen individual"),
    seed: int = typer.Option(0, "--seed", help="seed of those runs"),
    baseline: Optional[list[Path]] = typer.Option(None, "--baseline", help="a baseline folder made --like "
                                                  "FOLDER (repeatable): SPOC beside its baselines"),
):
    """Figures (PNG) and an HTML page: thesis figs. 6.3-6.6 and 6.10-6.15, hypervolume per generation; on a
    `baseline study` folder or with --baseline: hypervolume over evaluations and final fronts per method."""
    from spoc_fleet.evolution.report import report

    if not folder.is_dir():
        raise SpocInputError("FOLDER", f"{folder} is not a folder")
    for b in baseline or []:
        if not b.is_dir():
            raise SpocInputError("--baseline", f"{b} is not a folder")
    if repeats < 1:
        raise SpocInputError("--repeats", f"must be at least 1 (got {repeats})")
    with console.status("drawing figures"):
        out = report(folder, repeats=repeats, seed=seed, baselines=baseline)
    console.print(f"wrote {out / 'index.html'} and {len(list(out.glob('*.png')))} PNG figures in {out}/")


def register_baseline(app: typer.Typer) -> None:
    """`baseline random | nsga2 | study`: SPOC's competitors at its evaluation budget (docs/evolution.md); one
    command per baseline row (core.choices.ALGORITHM), each `baseline_cmd`, which reads its method from its name."""
    group = typer.Typer(help="Baselines at SPOC's evaluation budget: random search, plain NSGA-II, a seed study.",
                        no_args_is_help=True)
    app.add_typer(group, name="baseline")
    for name in BASELINES:
        group.command(name, help=ALGORITHM[name].summary)(baseline_cmd)
    group.command("study")(study_cmd)


def run_baseline(method, like, out, budget, seed, resume, workers, scheduler):
    from spoc_fleet.evolution import baselines
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.ea import run_lockstep

    check_workers(workers)
    if budget is not None and budget < 1:
        raise SpocInputError("--budget", f"must be at least 1 evaluation (got {budget})")
    templates = baselines.like(like)
    for t in templates:  # every budget checked before the first file
        baselines.baseline_experiment(t, method, budget, seed)
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        runs = baselines.open_baseline(templates, method, out, budget, seed, resume)
        total = sum(r.evo.generations for r in runs)
        evals = sum(r.evo.evaluations for r in runs)
        console.print(f"[bold]{method}[/] like {like}: {len(runs)} experiment(s), {evals} evaluations "
                      f"(the SPOC budget, re-evaluations included), evaluating on {ev.where}")
        rate = _Rate()
        with _progress() as prog:
            task = prog.add_task(method, total=total, completed=sum(r.generation for r in runs), info="")

            def step(r, s):
                prog.advance(task)
                prog.update(task, info=f"{r.experiment.label}: {_info(s, rate)}")

            run_lockstep(runs, ev, on_generation=step, on_chunk=rate.add)
    for r in runs:
        _, front = r.write_front()
        c = r.archive.counts()
        console.print(f"{r.experiment.label}: {c['evaluations']} evaluations, {c['evaluated']} individuals, "
                      f"front {len(front)}, {r.out_dir / 'archive.sqlite'}")
        r.archive.close()


LIKE_HELP = "a SPOC evolve run folder, a campaign folder, or an experiment/campaign file to copy"


@guarded
@resumable
def baseline_cmd(
    ctx: typer.Context,
    like: Path = typer.Option(..., "--like", help=LIKE_HELP),
    out: Path = typer.Option(..., "--out", "-o", help="new folder: one archive (spoc.archive/3) per experiment"),
    budget: Optional[int] = typer.Option(None, "--budget", help="evaluations (default: exactly the SPOC run's)"),
    seed: Optional[int] = typer.Option(None, "--seed", help="seed (default: the SPOC run's)"),
    resume: bool = typer.Option(False, "--resume", help="continue the baseline stored in --out"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
):
    run_baseline(ctx.info_name, like, out, budget, seed, resume, workers, scheduler)


@guarded
@resumable
def study_cmd(
    file: Path = typer.Argument(..., help="campaign file, e.g. missions/experiments/thesis-main.toml"),
    out: Path = typer.Option(..., "--out", "-o", help="new study folder (study.json, one archive per run)"),
    seeds: int = typer.Option(10, "--seeds", help="independent runs per method and experiment"),
    methods: str = typer.Option(",".join(ALGORITHMS), "--methods", help="comma-separated: spoc and baselines"),
    generations: Optional[int] = typer.Option(None, "--generations", "-g", help="override every experiment's"),
    resume: bool = typer.Option(False, "--resume", help="continue the study stored in --out"),
    workers: int = typer.Option(0, "--workers", help="local processes (0 = one per core)"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=SCHEDULER_HELP),
):
    """SPOC and its baselines, --seeds independent runs each, every experiment, in lockstep at equal budget."""
    from spoc_fleet.evolution.baselines import open_study
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.ea import run_lockstep

    check_workers(workers)
    names = tuple(m.strip() for m in methods.split(",") if m.strip())
    t0 = time.perf_counter()
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        runs = open_study(file, out, seeds, names, generations, resume)
        total = sum(r.evo.generations for r in runs)
        console.print(f"study of {file}: {len(runs)} runs ({', '.join(names)} x {seeds} seeds), "
                      f"{sum(r.evo.evaluations for r in runs)} evaluations, evaluating on {ev.where}")
        rate = _Rate()
        with _progress() as prog:
            task = prog.add_task("study", total=total, completed=sum(r.generation for r in runs), info="")

            def step(r, s):
                prog.advance(task)
                prog.update(task, info=f"{rate.per_s:.0f} eval/s")

            run_lockstep(runs, ev, on_generation=step, on_chunk=rate.add)
    for r in runs:
        r.write_front()
        r.archive.close()
    console.print(f"study folder: {out} ({time.perf_counter() - t0:.0f} s this session); next: "
                  f"spoc-fleet compare {out} && spoc-fleet report {out}")


def compare_methods_cmd(folder: Path, baselines: list[Path], repeats: int, seed: int, alpha: float,
                        out: Optional[Path], workers: int, scheduler: Optional[str], validate: int = 31) -> None:
    """`compare STUDY` / `compare RUN --baseline B ...`: final hypervolume per method, tests, JSON."""
    from spoc_fleet.evolution.baselines import is_study, paired_results, study_results
    from spoc_fleet.evolution.compare import compare_methods
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.core.fileio import check_writable, write_json_atomic

    if repeats < 1:
        raise SpocInputError("--repeats", f"must be at least 1 (got {repeats})")
    if not 0 < alpha < 1:
        raise SpocInputError("--alpha", f"must lie in (0, 1) (got {alpha})")
    if validate < 0:
        raise SpocInputError("--validate", f"must be 0 or more runs (got {validate})")
    for b in baselines:
        if not b.is_dir():
            raise SpocInputError("--baseline", f"{b} is not a folder")
    out = out or folder / "compare-methods.json"
    check_writable(out, "--out")
    results = study_results(folder) if is_study(folder) else paired_results(folder, baselines)
    with Evaluator(workers=workers, scheduler=scheduler) as ev:
        with console.status(f"re-evaluating {sum(len(r['front']) for r in results)} front members of "
                            f"{len(results)} runs {repeats} times on {ev.where}"):
            res = compare_methods(results, ev, repeats, seed, alpha, str(folder), validate)
    write_json_atomic(out, res)
    console.print(methods_table(res))
    spent = {m: sorted({n for e in res["experiments"] for n in e["methods"][m]["evaluations"]}) for m in res["methods"]}
    console.print(f"budget: generations {res['generations']}, evaluations per run "
                  + ", ".join(f"{m} {v}" for m, v in spent.items()))
    for ar, per in res["by_ar_function"].items():
        for b, d in per.items():
            console.print(f"AR{ar}: SPOC vs {b}: better in {d['spoc_better']}, worse in {d['spoc_worse']} of "
                          f"{d['experiments']} experiments (p < {alpha}); median hypervolume ratio "
                          f"{d['median_ratio']:.3f}; Wilcoxon over the experiments' medians p = {d['p_wilcoxon']:.3g}")
    console.print(f"wrote {out}")


def methods_table(res: dict) -> Table:
    ref = tuple(res["hypervolume_ref"])
    runs = max((d["runs"] for e in res["experiments"] for d in e["methods"].values()), default=0)
    t = Table(title=f"Final hypervolume on {', '.join(res['objectives'])}, median of {runs} runs per method (front "
                    f"re-evaluated {res['repeats']}x, ref {ref}{', 0' if 'success' in res['objectives'] else ''}) · median best success rate (cohesive flight, the best member's rate on "
                    f"{res.get('validation_runs') or res['repeats']} runs of its own); p: one-sided Mann-Whitney U, SPOC "
                    f"greater, on hypervolume · on best success rate (Holm); A12: P(SPOC > baseline)")
    t.add_column("experiment", justify="left", no_wrap=True)
    for m in res["methods"]:
        t.add_column(m, justify="right")
        if m != "spoc":  # the header stays whole (cells wrap instead) however narrow the terminal
            t.add_column(f"p vs {m}", justify="right", min_width=len(f"p vs {m}"))
            t.add_column("A12", justify="right")
    for e in res["experiments"]:
        cells = [e["configuration"]]
        for m in res["methods"]:
            d = e["methods"][m]
            ok = d.get("best_success_rate_median", float("nan"))
            cells.append(f"{d['median']:.0f}" + (f" · {100 * ok:.0f} %" if ok == ok else ""))
            if m != "spoc":
                tst, sts = e["tests"][m], e.get("success_tests", {}).get(m)
                cells += [f"{tst['p']:.3g}" + (f" · {sts['p_holm']:.3g}" if sts else ""), f"{tst['a12']:.2f}"]
        t.add_row(*cells)
    return t
