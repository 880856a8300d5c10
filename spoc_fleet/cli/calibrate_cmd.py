"""`spoc-fleet calibrate`: fit the batch simulator's [simulator] settings to the JSBSim FINken; the reality gap."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.table import Table

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import check_writable, write_json_atomic, write_text_atomic
from spoc_fleet.core.mission import apply_settings, default_mission_path, load_mission

from ..core.cli import check_workers, console, guarded

GAP_SCHEMA = "spoc.reality-gap/1"
MAX_GAP_GENOMES = 1000


@guarded
def calibrate_cmd(
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    settings: list[str] = typer.Option([], "--set", metavar="KEY=VALUE",
                                       help="change one mission field, e.g. scenario.swarm_size=3 (repeatable; "
                                            "VALUE is a TOML scalar, validated like the file)"),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="write the calibrated mission (TOML)"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="step responses before/after the fit (PNG/SVG/PDF)"),
    reality_gap: int = typer.Option(0, "--reality-gap", help="also evaluate N random genomes on both backends "
                                    "and print the Spearman rank correlation per objective (0 = no)"),
    repeats: int = typer.Option(20, "--repeats", "-n", help="reality gap: runs per genome and backend (fewer make "
                                 "the per-genome means too noisy to rank: see the printed ceiling)"),
    seed: int = typer.Option(0, "--seed", help="reality gap: seed of the genomes and of the repeats"),
    sitl: bool = typer.Option(False, "--sitl", help="reality gap: also fly every run through the whole fleet "
                              "stack (evaluate --backend sitl: world, agent processes, coordinator; slow)"),
    workers: int = typer.Option(0, "--workers", help="reality gap: processes (0 = one per core)"),
    figure: Optional[Path] = typer.Option(None, "--figure", help="reality gap: scatter batch vs JSBSim per "
                                          "objective, e.g. docs/figures/reality-gap.png"),
    gap_json: Optional[Path] = typer.Option(None, "--gap-json", help="reality gap: per-genome means and "
                                            "correlations as JSON (spoc.reality-gap/1)"),
    arducopter: Optional[Path] = typer.Option(None, "--arducopter", help="reality gap: also fly every run on "
                                              "this real ArduCopter SITL binary (evaluate --backend ardupilot: "
                                              "the top level; minutes per run)"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="--arducopter: the binary's parameter metadata "
                                        "(apm.pdef.xml[.gz]); default the one beside the binary"),
):
    """Fit latency, lag, acceleration/speed limits and drag to JSBSim step responses; print the fit error."""
    if reality_gap < 0 or reality_gap == 1 or reality_gap > MAX_GAP_GENOMES:
        raise SpocInputError("--reality-gap", f"must be 0 (off) or 2 to {MAX_GAP_GENOMES} genomes "
                                              f"(got {reality_gap})")
    if repeats < 1:
        raise SpocInputError("--repeats", f"must be at least 1 (got {repeats})")
    check_workers(workers)
    if not reality_gap and sitl:
        raise SpocInputError("--sitl", "only with --reality-gap N")
    if not reality_gap and (figure is not None or gap_json is not None):
        raise SpocInputError("--figure/--gap-json", "only with --reality-gap N")
    if not reality_gap and arducopter is not None:
        raise SpocInputError("--arducopter", "only with --reality-gap N")
    if pdef is not None and arducopter is None:
        raise SpocInputError("--pdef", "only with --arducopter PATH")
    for p, name in ((output, "--output"), (plot, "--plot"), (figure, "--figure"), (gap_json, "--gap-json")):
        if p is not None:
            check_writable(p, name)
    m = apply_settings(load_mission(mission), settings)
    from spoc_fleet.calibration import calibrate, calibrated_mission, plot_fit
    from sim_bridge.jsbsim_backend import validate

    validate([], m, 1)
    firmware = None
    if arducopter is not None:  # the binary, its facts or metadata, the mission's swarm: before anything starts
        from spoc_fleet.core.backend import backend

        firmware = {k: v for k, v in (("arducopter", arducopter), ("pdef", pdef)) if v is not None}
        backend("ardupilot", firmware).validate([], m, m.scenario.swarm_size)
    src = str(mission) if mission is not None else f"{default_mission_path().stem} (shipped)"
    with console.status("flying the JSBSim FINken through the step program and fitting", spinner="dots"):
        fit = calibrate(m)
    cal = calibrated_mission(m, fit, spoc_fleet.__version__)

    t = Table(title=f"batch simulator [simulator] fitted to JSBSim ({src})")
    t.add_column("setting")
    t.add_column("mission", justify="right")
    t.add_column("calibrated", justify="right")
    for k in fit.before:
        t.add_row(k, f"{fit.before[k]:g}", f"{fit.after[k]:g}")
    console.print(t)
    console.print(f"fit error (RMS velocity over the step program): before {fit.rms_before_mps:.4f} m/s, "
                  f"after {fit.rms_after_mps:.4f} m/s")
    if output is not None:
        header = (f"# Written by spoc-fleet {spoc_fleet.__version__} calibrate from {src}.\n"
                  f"# [simulator] latency/lag/limits/drag fitted to the JSBSim FINken's acceleration-setpoint\n"
                  f"# steps: RMS velocity error {fit.rms_before_mps:.4f} -> {fit.rms_after_mps:.4f} m/s.\n")
        write_text_atomic(output, header + cal.to_toml(), "--output")
        console.print(f"wrote {output}")
    if plot is not None:
        plot_fit(fit, plot, f"batch simulator fitted to JSBSim acceleration-setpoint steps ({m.name})")
        console.print(f"wrote {plot}")
    if reality_gap:
        _gap(m, cal, src, reality_gap, repeats, seed, workers or os.cpu_count() or 1, figure, gap_json, sitl,
             firmware, settings)


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_cmd)


def _gap(m, cal, src, n, repeats, seed, workers, figure, gap_json, sitl=False, firmware=None, settings=()) -> None:
    import time

    from spoc_fleet.calibration import FIT_FIELDS, LEVEL_NAMES, OBJECTIVES, gap_genomes, plot_gap, reality_gap

    genomes = gap_genomes(n, m, seed, wired=sitl or bool(firmware))  # flown with the stock FINken file on the board
    t0 = time.monotonic()

    def said(label, done, total, line):
        console.print(f"  {label}: {line}", highlight=False)

    with console.status(f"reality gap: {n} genomes x {repeats} repeats on the jsbsim" + (", sitl" if sitl else "")
                        + (", ardupilot (real firmware: minutes per run)" if firmware else "")
                        + " and batch backends", spinner="dots"):
        from .evaluate_cmd import flight_exits

        with flight_exits():
            gap = reality_gap(genomes, m, {"before": m, "after": cal}, repeats, seed, workers, sitl, firmware, said)
    wall_s = time.monotonic() - t0
    t = Table(title=f"reality gap: Spearman rank correlation batch vs JSBSim ({n} random genomes, {repeats} repeats, "
                    f"seed {seed})")
    t.add_column("objective")
    t.add_column("mission values", justify="right")
    t.add_column("calibrated", justify="right")
    t.add_column("target", justify="right")
    t.add_column("ceiling: batch vs batch, other seed", justify="right")
    for o in OBJECTIVES:
        t.add_row(o, f"{gap.spearman['before'][o]:.3f}", f"{gap.spearman['after'][o]:.3f}", ">= 0.8",
                  f"{gap.ceiling[o]:.3f}")
    console.print(t)
    for o in OBJECTIVES:
        print(f"spearman_{o}_before={gap.spearman['before'][o]:.3f} spearman_{o}_after={gap.spearman['after'][o]:.3f} "
              f"spearman_{o}_ceiling={gap.ceiling[o]:.3f}")
    for o, v in gap.sitl.items():  # batch vs JSBSim above; the fleet stack against JSBSim here
        print(f"sitl_{o}_spearman={v['spearman']:.3f} sitl_{o}_max_rel_diff={v['max_rel_diff']:.2e}")
    if gap.levels:
        t = Table(title=f"reality gap, level by level: Spearman per objective ({n} genomes, {repeats} repeats)")
        t.add_column("levels")
        for o in OBJECTIVES:
            t.add_column(o, justify="right")
        for pair, rho in gap.levels.items():
            a, b = pair.split("~")
            t.add_row(f"{LEVEL_NAMES[a]} vs {LEVEL_NAMES[b]}", *(f"{rho[o]:.3f}" for o in OBJECTIVES))
        console.print(t)
        for pair, rho in gap.levels.items():
            a, b = pair.split("~")
            print(" ".join(f"level_{a}_{b}_{o}_spearman={rho[o]:.3f}" for o in OBJECTIVES))
    for sha, why in gap.refused.items():
        console.print(f"not on the real firmware: genome {sha[:12]}: {why}", highlight=False)
    cr = {k: float(np.nanmean(v)) for k, v in gap.collision_rate.items()}
    console.print("collision rate: " + ", ".join(f"{k} {v:.2f}" for k, v in cr.items()))
    console.print("wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in gap.wall_s.items())
                  + f"; reality gap in all {wall_s:.0f} s")
    sets = "".join(f" --set {x}" for x in settings)
    footer = (f"spoc-fleet {spoc_fleet.__version__} calibrate --reality-gap {n} --repeats {repeats} --seed {seed}"
              f"{sets}{' --sitl' if sitl else ''}{' --arducopter' if firmware else ''}; "
              f"mission {src} ({m.scenario.swarm_size} copters, {m.scenario.swarm_phase_s:g} s); "
              f"collision rate " + ", ".join(f"{k} {v:.2f}" for k, v in cr.items()))
    if figure is not None:
        plot_gap(gap, figure, footer)
        console.print(f"wrote {figure}")
    if gap_json is not None:
        write_json_atomic(gap_json, {
            "schema": GAP_SCHEMA,
            "version": spoc_fleet.__version__,
            "mission": src,
            "seed": seed,
            "repeats": repeats,
            "swarm_size": m.scenario.swarm_size,
            "swarm_phase_s": m.scenario.swarm_phase_s,
            "calibrated_simulator": {k: getattr(cal.simulator, k) for k in FIT_FIELDS},
            "spearman": gap.spearman,
            "spearman_ceiling": gap.ceiling,
            "sitl_vs_jsbsim": gap.sitl,
            "levels": {k: {o: _num(v) for o, v in rho.items()} for k, rho in gap.levels.items()},
            "firmware": _firmware_json(firmware),
            "set": list(settings),
            "wall_s": {**gap.wall_s, "reality_gap": round(wall_s, 1)},
            "collision_rate": {k: [_num(x) for x in v] for k, v in gap.collision_rate.items()},
            "refused_by_firmware": gap.refused,
            "genomes": [{"sha256": g.sha256(), "ar_function": g.ar_function,
                         **{f"{b}_{o}": _num(gap.means[b][o][i]) for b in gap.means for o in OBJECTIVES}}
                        for i, g in enumerate(gap.genomes)],
        }, "--gap-json")
        console.print(f"wrote {gap_json}")



def _num(x) -> float | None:
    """A number for the JSON file: None where a level has none (a genome the firmware refused)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _firmware_json(firmware: dict | None) -> dict | None:
    """The real firmware of the top level: the paths given and the version its banner names."""
    if not firmware:
        return None
    from spoc_fleet.fly.arducopter import check_arducopter

    b = check_arducopter(firmware["arducopter"])
    return {**{k: str(v) for k, v in firmware.items()}, "version": b.version, "git_hash": b.git_hash}
