"""`spoc-fleet evolve | campaign | explore | compare | report`: the EA and what is done with its archives."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from spoc_fleet.errors import SpocInputError

from .common import console, guarded

SCHEDULER_HELP = "Dask scheduler (tcp://HOST:8786); default: a local process pool"


def _progress() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console, transient=False)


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
    return (f"gen {stats.generation + 1} ({stats.phase})  {rate.per_s:.0f} eval/s  archive {stats.archive_size}  "
            f"front {stats.front_size}  best agg {b['aggregation']:.3g}  motion {b['motion']:.3f}{coh}  "
            f"age {stats.max_age}")


def front_table(title: str, front: list[dict], limit: int = 30) -> Table:
    t = Table(title=title)
    for col, just in (("id", "right"), ("aggregation ↓", "right"), ("motion ↑", "right"), ("cohesion [m] ↓", "right"),
                      ("age", "right"), ("genome file", "left")):
        t.add_column(col, justify=just)
    for d in front[:limit]:
        t.add_row(str(d["id"]), f"{d['aggregation']:.3f}", f"{d['motion']:.4f}", f"{d['cohesion']:.2f}",
                  str(d["age"]), Path(d.get("file", "")).name)
    if len(front) > limit:
        t.caption = f"... and {len(front) - limit} more (summary.json)"
    return t


def _experiment_from_options(experiment: Optional[Path], **opts):
    from spoc_fleet.evolution.experiment import Experiment, load_experiment

    base = load_experiment(experiment) if experiment else Experiment()
    changes = {k: v for k, v in opts.items() if v is not None and k not in ("mission", "backend")}
    top = {}
    if opts.get("mission") is not None:
        if not Path(opts["mission"]).exists():
            raise SpocInputError("--mission", f"file {opts['mission']} does not exist")
        top["mission"] = str(Path(opts["mission"]).resolve())
    if opts.get("backend") is not None:
        from spoc_fleet.evaluation import BACKENDS

        if opts["backend"] not in BACKENDS:
            raise SpocInputError("--backend", f"must be one of {', '.join(BACKENDS)} (got {opts['backend']!r})")
        top["backend"] = opts["backend"]
    try:
        e = base.with_evolution(**changes) if changes else base
    except Exception as exc:  # pydantic ValidationError
        from pydantic import ValidationError

        from spoc_fleet.errors import from_pydantic

        if isinstance(exc, ValidationError):
            raise from_pydantic(exc, "command line", prefix="--") from None
        raise
    return e.model_copy(update=top) if top else e


def register(app: typer.Typer) -> None:
    @app.command("evolve")
    @guarded
    def evolve_cmd(
        out: Path = typer.Option(..., "--out", "-o", help="run folder (holds archive.sqlite, front/, summary.json)"),
        experiment: Optional[Path] = typer.Option(None, "--experiment", "-e", help="experiment file (spoc.experiment/1)"),
        ar: Optional[str] = typer.Option(None, "--ar", help="AR function: I, II or III"),
        swarm: Optional[int] = typer.Option(None, "--swarm", help="swarm size"),
        init_range: Optional[float] = typer.Option(None, "--init-range", help="AR genes start in [0, this]"),
        generations: Optional[int] = typer.Option(None, "--generations", "-g", help="generations (thesis: 150)"),
        population: Optional[int] = typer.Option(None, "--population", "-n", help="population N (thesis: 10)"),
        seed: Optional[int] = typer.Option(None, "--seed", help="seed of the run"),
        cohesion: Optional[bool] = typer.Option(None, "--cohesion/--no-cohesion",
                                                help="add the cohesion objective (beyond the thesis)"),
        selection: Optional[str] = typer.Option(None, "--selection", help="nsga2 (thesis) or mann-whitney"),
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

        given = dict(ar_function=ar, swarm_size=swarm, init_range=init_range, generations=generations,
                     population=population, seed=seed, cohesion_objective=cohesion, selection=selection)
        if workers < 0:
            raise SpocInputError("--workers", f"must be >= 0 (got {workers})")
        if out.exists() and not out.is_dir():
            raise SpocInputError("--out", f"{out} is a file; give a folder")
        if resume and archive_path(out).exists() and experiment is None and all(
                v is None for v in given.values()) and mission is None and backend is None:
            exp = None
        else:
            exp = _experiment_from_options(experiment, mission=mission, backend=backend, **given)
        if not resume and archive_path(out).exists():
            raise SpocInputError("--out", f"{out} already holds an archive; add --resume to continue it")
        run = EvolutionRun.start(out, exp, resume=resume)
        e = run.evo
        rate = _Rate()
        with Evaluator(workers=workers, scheduler=scheduler) as ev:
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
        console.print(f"archive: {run.archive.path}\ngenomes (spoc.genome/1): {folder}/\nsummary: {out / 'summary.json'}")
        run.archive.close()
