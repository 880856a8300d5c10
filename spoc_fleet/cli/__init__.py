"""`spoc-fleet`: the command line. Each concern has its own module; this file only assembles them.

The modules load lazily: `spoc-fleet --help` imports typer and the table below, `spoc-fleet genome ...` only the
genome commands, and `spoc-fleet agent` neither typer nor any other command (`agent_cmd`, on argparse: no
simulator, evolution, plots, numpy, typer, click or rich), so a companion computer with the base install starts
the agent fast and small. The typer app is `typer_app`. A command whose optional extra is missing says which
one to install (`spoc_fleet.core.extras`, in `run_app`).
"""

from __future__ import annotations

import importlib
import sys

# name -> (module in spoc_fleet.cli, how it adds itself, the one-line help `spoc-fleet --help` shows).
# "app": the module's own typer app is the group; "register": module.register(app) adds the command;
# "argparse": the module's main(argv) is the command, run without typer (the agent, which a companion runs).
# tests/test_cli_startup.py checks each line against the loaded command's own help.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "genome": ("genome_cmd", "app", "Make and inspect genome files (spoc.genome/2)."),
    "evaluate": ("evaluate_cmd", "register", "Evaluate a genome: objective means +- sd over repeats, flight paths, "
                                             "trajectory CSV."),
    "evolve": ("evolve_cmd", "register", "Run SPOC's EA (thesis Algorithm 2) into a resumable SQLite archive."),
    "campaign": ("evolve_cmd", "register", "Run a campaign (thesis 6.3: 18 experiments) in lockstep, resumable as a "
                                           "whole."),
    "compare": ("evolve_cmd", "register", "Thesis 6.4 / RQ4 (Pareto-optimal evolved individuals vs the references, "
                                          "Mann-Whitney); on a `baseline study` folder or with --baseline: SPOC's "
                                          "final hypervolume against each baseline's."),
    "explore": ("evolve_cmd", "register", "Thesis 6.2: successive-halving hyper-parameter exploration over the table "
                                          "A.1 grid."),
    "report": ("evolve_cmd", "register", "Figures (PNG) and an HTML page: thesis figs. 6.3-6.6 and 6.10-6.15, "
                                         "hypervolume per generation; on a `baseline study` folder or with "
                                         "--baseline: hypervolume over evaluations and final fronts per method."),
    "baseline": ("evolve_cmd", "register", "Baselines at SPOC's evaluation budget: random search, plain NSGA-II, "
                                           "a seed study."),
    "sim": ("sim_cmd", "app", "Run the JSBSim world with one MAVLink vehicle per copter and ranges on Zenoh."),
    "calibrate": ("calibrate_cmd", "register", "Fit latency, lag, acceleration/speed limits and drag to JSBSim step "
                                               "responses; print the fit error."),
    "fly": ("fly_cmd", "register", "Fly the swarm: preflight, take-off, synchronised start, swarm phase, land-all, "
                                   "run folder."),
    "agent": ("agent_cmd", "argparse", "The companion-computer app: fly one copter of the swarm under the coordinator."),
    "fleet": ("fleet_cmd", "app", "Make a secure fleet (init), check a fleet file, render the ground router's "
                                  "Zenoh config (TLS + auth + ACL)."),
    "router": ("fleet_cmd", "register", "Run the fleet's ground router (Zenoh router mode, TLS + auth + ACL) until "
                                        "Ctrl-C / SIGTERM."),
    "rehearse": ("rehearse_cmd", "register", "Fly a real fleet's whole stack on this machine: its router, a simulated "
                                             "world over serial links, one agent per copter from its own bundle (as "
                                             "its systemd unit starts it) and the coordinator, all over mutual TLS "
                                             "with authentication and the ACL."),
}



def main(argv: list[str] | None = None) -> None:
    """The `spoc-fleet` console script: `agent` goes straight to its argparse command, the rest to the typer app."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args and args[0] in COMMANDS and COMMANDS[args[0]][1] == "argparse":
        importlib.import_module(f"{__name__}.{COMMANDS[args[0]][0]}").main(args[1:])
        return
    from ..core.cli import run_app
    from .typer_app import app

    run_app(app, argv)


def __getattr__(name: str):
    """`app`, `load_command`, `LazyGroup`: the typer side, loaded on first use."""
    if name in ("app", "load_command", "LazyGroup"):
        from . import typer_app

        return getattr(typer_app, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
