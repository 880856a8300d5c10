"""`spoc-fleet genome new|show`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.table import Table

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import check_writable, write_text_atomic
from spoc_fleet.core.behaviour import AR, AR_FUNCTIONS, parse_ar_function
from spoc_fleet.core.genome import load_genome, random_genome, reference_genome
from spoc_fleet.core.mission import load_mission

from ..core.cli import console, guarded

app = typer.Typer(help="Make and inspect genome files (spoc.genome/2).", no_args_is_help=True)


def _ar(value: str) -> str:
    return parse_ar_function(value, "--ar").name


@app.command("new")
@guarded
def new(
    output: Path = typer.Option(..., "-o", "--output", help="genome file to write (JSON)"),
    reference: bool = typer.Option(False, "--reference", help="the thesis's reference individual (section 6.4)"),
    random: bool = typer.Option(False, "--random", help="a random initial individual (section 4.3)"),
    ar: str = typer.Option("III", "--ar", help=f"AR function: {', '.join(AR_FUNCTIONS)}"),
    seed: int = typer.Option(0, "--seed", help="seed for --random"),
    init_range: float = typer.Option(10.0, "--init-range", help="AR genes drawn from [0, init-range] for --random"),
    mission: Optional[Path] = typer.Option(None, "--mission", help="mission file (sensor catalogue); default thesis"),
):
    """Write a reference or random genome."""
    if reference == random:
        raise SpocInputError("--reference/--random", "give exactly one of them")
    if not init_range > 0:
        raise SpocInputError("--init-range", f"must be > 0 (got {init_range})")
    ar = _ar(ar)
    check_writable(output, "--output")
    m = load_mission(mission)
    if reference:
        g = reference_genome(ar)
    else:
        g = random_genome(np.random.default_rng(seed), m.sensors, ar, init_range)
        g = g.model_copy(update={"meta": {"origin": f"random seed {seed}", "init_range": init_range}})
    write_text_atomic(output, g.to_json(), "--output")
    console.print(f"wrote {output}  (AR {g.ar_function}, {g.n_enabled} sensors, sha256 {g.sha256()[:12]})")


@app.command("show")
@guarded
def show(
    genome: Path = typer.Argument(..., help="genome file"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="write the sensor layout + AR force plot (PNG/SVG/PDF)"),
    mission: Optional[Path] = typer.Option(None, "--mission", help="mission file; default thesis"),
):
    """Print a genome as a table; --plot draws its sensor cones to scale and its AR force curve."""
    m = load_mission(mission)
    g = load_genome(genome, m.sensors)
    if plot is not None:
        check_writable(plot, "--plot")
    mass = g.mass_kg(m.vehicle, m.sensors)
    head = f"AR {g.ar_function}   Pa = {g.pa:.4g}   Pb = {g.pb:.4g}"
    if AR[g.ar_function].has_comfort_distance:
        head += f"   Pc = {g.pc(m.behaviour):.4g} (d = {m.behaviour.comfort_distance_m} m)"
    console.print(head)
    console.print(f"{g.n_enabled} of {len(g.sensors)} sensors enabled   mass {mass * 1000:.0f} g   sha256 {g.sha256()[:16]}")
    t = Table("#", "yaw [deg]", "fov [deg]", "range [m]", "enabled")
    for i, s in enumerate(g.sensors):
        t.add_row(str(i), f"{math.degrees(s.yaw_rad):.1f}", f"{s.fov_deg:.1f}", f"{s.range_m:.2f}",
                  "yes" if s.enabled else "[dim]no (yaw outside [0, 360))[/]")
    console.print(t)
    if plot is not None:
        from spoc_fleet.plots import plot_genome

        plot_genome(g, m, plot)
        console.print(f"wrote {plot}")
