"""`spoc-fleet evaluate`: objectives of a genome over repeated runs of the mission."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.evaluation import BACKENDS, evaluate
from spoc_fleet.core.fileio import check_writable
from spoc_fleet.recording import write_trajectory_csv
from spoc_fleet.core.genome import load_genome
from spoc_fleet.core.mission import apply_settings, default_mission_path, load_mission

from ..core.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_PREFLIGHT, check_workers, choice, console, err_console, guarded

Backend = choice(*BACKENDS)


@guarded
def evaluate_cmd(
    genome: Path = typer.Argument(..., help="genome file (spoc.genome/2; /1 read as damping 0)"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    settings: list[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                       help="change one mission field, e.g. simulator.latency_s=0 (repeatable; "
                                            "VALUE is a TOML scalar, validated like the file)"),
    repeats: int = typer.Option(10, "--repeats", "-n", help="runs of the scenario"),
    seed: int = typer.Option(0, "--seed", help="seed of the repeats"),
    backend: Backend = typer.Option("batch", "--backend", help="simulator"),
    swarm: Optional[int] = typer.Option(None, "--swarm", help="override the mission's swarm size"),
    workers: int = typer.Option(0, "--workers", help="processes (0 = one per core)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object instead of a table"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="flight paths of the first repeats (PNG/SVG/PDF)"),
    trajectory_out: Optional[Path] = typer.Option(None, "--trajectory-out", help="CSV of the first repeat"),
    rerun: Optional[Path] = typer.Option(None, "--rerun", help="rerun recording (.rrd) of the first repeat"),
    arducopter: Optional[Path] = typer.Option(None, "--arducopter", help="--backend ardupilot: the ArduCopter "
                                              "SITL binary each run flies (one per copter, `--model JSON`)"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="--backend ardupilot: the binary's parameter "
                                        "metadata (apm.pdef.xml[.gz]); default the one beside the binary; needed "
                                        "for a build that is not a release the project has facts for"),
):
    """Evaluate a genome: objective means +- sd over repeats, flight paths, trajectory CSV."""
    if repeats < 1:
        raise SpocInputError("--repeats", f"must be at least 1 (got {repeats})")
    check_workers(workers)
    for p, name in ((plot, "--plot"), (trajectory_out, "--trajectory-out"), (rerun, "--rerun")):
        if p is not None:
            check_writable(p, name)
    m = apply_settings(load_mission(mission), settings)
    if swarm is not None:
        if swarm < 1:
            raise SpocInputError("--swarm", f"must be at least 1 (got {swarm})")
        m = m.with_changes(scenario={"swarm_size": swarm})
    g = load_genome(genome, m.sensors)
    keep = plot is not None or trajectory_out is not None or rerun is not None
    options = backend_options(backend, arducopter, pdef)
    with console.status(f"evaluating {repeats} runs on the {backend} backend"
                        + (" (real firmware: minutes per run)" if backend == "ardupilot" else ""),
                        spinner="dots") if not as_json else _null():
        with flight_exits():
            (rs,) = evaluate([g], m, repeats, seed, backend, workers or os.cpu_count(), keep_trajectories=keep,
                             backend_options=options, progress=run_progress(err_console if as_json else console))
    summ = rs.summary()
    if as_json:
        out = {
            "schema": "spoc.evaluation/1",
            "genome": str(genome),
            "genome_sha256": g.sha256(),
            "mission": str(mission or default_mission_path()),
            "set": list(settings),
            "backend": backend,
            "seed": seed,
            "repeats": repeats,
            "swarm_size": m.scenario.swarm_size,
            "version": spoc_fleet.__version__,
            "aggregation": summ["aggregation"]["mean"],
            "aggregation_sd": summ["aggregation"]["sd"],
            "motion": summ["motion"]["mean"],
            "motion_sd": summ["motion"]["sd"],
            "cohesion": summ["cohesion"]["mean"],
            "collision_rate": summ["collision_rate"],
            "success_rate": summ["success_rate"],
            "cohesive_radius_m": m.cohesive_radius_m,
            "runs": {
                "seed": rs.seeds,
                "aggregation": rs.aggregation.tolist(),
                "motion": rs.motion.tolist(),
                "cohesion": rs.cohesion.tolist(),
                "collided": rs.collided.tolist(),
                "success": rs.success.tolist(),
            },
        }
        print(json.dumps(out))
    else:
        t = Table(title=f"{genome}  ({m.scenario.swarm_size} copters, {repeats} runs, {backend} backend, seed {seed})")
        t.add_column("objective")
        t.add_column("mean ± sd", justify="right")
        t.add_column("goal")
        t.add_row("aggregation quality", f"{summ['aggregation']['mean']:.3f} ± {summ['aggregation']['sd']:.3f}",
                  "minimise")
        t.add_row("motion quality", f"{summ['motion']['mean']:.3f} ± {summ['motion']['sd']:.3f}", "maximise")
        t.add_row("cohesion [m]", f"{summ['cohesion']['mean']:.3f} ± {summ['cohesion']['sd']:.3f}", "minimise")
        t.add_row("collision rate", f"{summ['collision_rate']:.2f}", "")
        t.add_row(f"success rate (cohesive flight, {m.cohesive_radius_m:g} m)", f"{summ['success_rate']:.2f}",
                  "maximise")
        console.print(t)
    if trajectory_out is not None:
        write_trajectory_csv(trajectory_out, rs.times_s, rs.positions_ned[0])
        if not as_json:
            console.print(f"wrote {trajectory_out}")
    if rerun is not None:
        from spoc_fleet.recording import write_rerun

        write_rerun(rerun, rs.times_s, rs.positions_ned[0], g, m)
        if not as_json:
            console.print(f"wrote {rerun}  (open with: rerun {rerun})")
    if plot is not None:
        from spoc_fleet.plots import plot_paths

        n = min(6, repeats)
        titles = [f"repeat {i}: agg {rs.aggregation[i]:.2f}, motion {rs.motion[i]:.2f}"
                  + (" (collision)" if rs.collided[i] else "") for i in range(n)]
        plot_paths([rs.positions_ned[i] for i in range(n)], plot, titles,
                   suptitle=f"{genome.name}: AR {g.ar_function}, {m.scenario.swarm_size} copters")
        if not as_json:
            console.print(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate_cmd)


def backend_options(backend: str, arducopter: Optional[Path], pdef: Optional[Path]) -> dict:
    """`--arducopter`/`--pdef` as the backend's options; a backend that takes none refuses them (exit 2). The
    binary itself is checked by the backend's validate, before any run starts."""
    from spoc_fleet.core.backend import backend as get_backend

    if pdef is not None and arducopter is None:
        raise SpocInputError("--pdef", "only with --arducopter PATH")
    options = {k: v for k, v in (("arducopter", arducopter), ("pdef", pdef)) if v is not None}
    get_backend(backend, options)
    return options


@contextmanager
def flight_exits():
    """How a per-run backend's flights end the command, as `fly` ends: Ctrl-C between two runs exit 130 (inside a
    run its flight lands and stops what it started, then exits 130 itself); a copter's refused preflight exit 3,
    a fleet that did not get ready exit 1, each one line."""
    import sys

    try:
        yield
    except KeyboardInterrupt:
        err_console.print("interrupted: stopped every process this run started")
        raise SystemExit(EXIT_INTERRUPTED) from None
    except RuntimeError as exc:
        coord = sys.modules.get("spoc_fleet.fly.coordinator")  # loaded when a flight ran: its exceptions exist
        if coord is not None and isinstance(exc, coord.PreflightRefused):
            err_console.print(f"[bold red]{exc}[/]", highlight=False)
            raise SystemExit(EXIT_PREFLIGHT) from None
        if coord is not None and isinstance(exc, coord.FleetNotReady):
            err_console.print(f"[bold red]the fleet did not get ready:[/] {exc}", highlight=False)
            raise SystemExit(EXIT_FAILED) from None
        raise


def run_progress(out):
    """A per-run backend's line after each run (`core.backend.Progress`), indented under the status."""
    return lambda done, total, line: out.print(f"  {line}", highlight=False)


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
