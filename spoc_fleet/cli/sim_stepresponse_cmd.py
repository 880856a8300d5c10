"""`spoc-fleet sim stepresponse`: the flight controller's step responses on the JSBSim FINken."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape
from rich.table import Table

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import atomic_path, check_writable
from spoc_fleet.core.genome import load_genome, reference_genome
from spoc_fleet.core.mission import load_mission

from ..core.cli import console, guarded

PLOT_SUFFIXES = (".png", ".svg", ".pdf")


@guarded
def stepresponse_cmd(
    plot: Optional[Path] = typer.Option(None, "--plot", help="figure of the step responses (PNG/SVG/PDF)"),
    genome: Optional[Path] = typer.Option(None, "--genome", "-g", help="genome (sets the mass); default: the "
                                          "thesis reference (16 sonars)"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    physics_rate: float = typer.Option(200.0, "--physics-rate", help="physics steps per second (>= 200)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object instead of a table"),
):
    """Step the position, velocity, acceleration, attitude (roll), yaw and altitude targets of one hovering copter and
    report rise time (10-90 %), overshoot and settling time (5 % band; 15 % for the acceleration)."""
    from sim_bridge.control.stepresponse import plot as plot_responses
    from sim_bridge.control.stepresponse import run_all

    if plot is not None:
        if plot.suffix.lower() not in PLOT_SUFFIXES:
            raise SpocInputError("--plot", f"must end in one of {', '.join(PLOT_SUFFIXES)} (got {plot.name!r})")
        check_writable(plot, "--plot")
    if not (math.isfinite(physics_rate) and 200.0 <= physics_rate <= 5000.0):
        raise SpocInputError("--physics-rate", f"must lie in [200, 5000] Hz (got {physics_rate})")
    m = load_mission(mission)
    g = load_genome(genome, m.sensors) if genome is not None else reference_genome()
    responses = run_all(g, m, physics_rate)
    if plot is not None:
        with atomic_path(plot, "--plot") as tmp:
            plot_responses(responses, tmp)
    rows = [{"step": r.name, "signal": r.signal, "size": r.step, "rise_s": r.metrics.rise_s,
             "overshoot_pct": r.metrics.overshoot_pct, "settling_s": r.metrics.settling_s,
             "final_error": r.metrics.final_error} for r in responses]
    if as_json:
        print(json.dumps({"schema": "spoc.stepresponse/1", "genome_sha256": g.sha256(), "mission": m.name,
                          "physics_rate_hz": physics_rate, "version": spoc_fleet.__version__,
                          "steps": rows}, allow_nan=True))
        return
    table = Table(title=f"flight controller step responses (JSBSim FINken, {g.mass_kg(m.vehicle, m.sensors):.3f} "
                        f"kg, {physics_rate:g} Hz)")
    for col in ("step", "signal", "size", "rise [s]", "overshoot [%]", "settling [s]", "final error"):
        table.add_column(escape(col), justify="left" if col in ("step", "signal") else "right")
    for r in rows:
        table.add_row(r["step"], escape(r["signal"]), f"{r['size']:g}", f"{r['rise_s']:.2f}",
                      f"{r['overshoot_pct']:.1f}", f"{r['settling_s']:.2f}", f"{r['final_error']:.3f}")
    console.print(table)
    if plot is not None:
        console.print(f"wrote {plot}")


def register(sim_app: typer.Typer) -> None:
    sim_app.command("stepresponse")(stepresponse_cmd)
