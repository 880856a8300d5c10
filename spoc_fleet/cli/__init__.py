"""`spoc-fleet`: the command line. Each concern has its own module; this file only assembles them.

The modules load lazily: `spoc-fleet --help` imports typer and this file, `spoc-fleet genome ...` only the
genome commands, `spoc-fleet agent` only the fly commands (no simulator, no evolution, no plots), so a
companion computer with the base install starts the agent fast and small. A command whose optional
extra is missing says which one to install (`spoc_fleet.core.extras`, in `run_app`).
"""

from __future__ import annotations

import importlib
from difflib import get_close_matches

import typer
from typer.core import TyperGroup

from ..core.cli import new_app, run_app

# name -> (module in spoc_fleet.cli, how it adds itself, the one-line help `spoc-fleet --help` shows).
# "app": the module's own typer app is the group; "register": module.register(app) adds the command.
# tests/test_cli_startup.py checks each line against the loaded command's own help.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "genome": ("genome_cmd", "app", "Make and inspect genome files (spoc.genome/1)."),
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
    "agent": ("fly_cmd", "register", "The companion-computer app: fly one copter of the swarm under the coordinator."),
    "fleet": ("fleet_cmd", "app", "Make a secure fleet (init), check a fleet file, render the ground router's "
                                  "Zenoh config (TLS + auth + ACL)."),
    "router": ("fleet_cmd", "register", "Run the fleet's ground router (Zenoh router mode, TLS + auth + ACL) until "
                                        "Ctrl-C / SIGTERM."),
    "rehearse": ("rehearse_cmd", "register", "Fly a real fleet's whole stack on this machine: its router, a simulated "
                                             "world over serial links, one agent per copter from its own bundle (as "
                                             "its systemd unit starts it) and the coordinator, all over mutual TLS "
                                             "with authentication and the ACL."),
}


def load_command(name: str):
    """The click command `name`, importing only the module that defines it."""
    module, how, _ = COMMANDS[name]
    mod = importlib.import_module(f"{__name__}.{module}")
    holder = typer.Typer(rich_markup_mode=None, add_completion=False)  # plain help: rich's help renderer
    if how == "app":                                                   # alone costs more than typer's import
        mod.app.rich_markup_mode = None
        holder.add_typer(mod.app, name=name)
    else:
        mod.register(holder)
    group = typer.main.get_command(holder)
    return group.commands[name] if hasattr(group, "commands") else group


class LazyGroup(TyperGroup):
    """The top-level group: lists COMMANDS without importing them; loads a command when it is run."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name: str):
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            self.commands[cmd_name] = load_command(cmd_name)
        return self.commands.get(cmd_name)

    def format_commands(self, ctx, formatter) -> None:
        limit = formatter.width - 6 - max(map(len, COMMANDS))
        rows = [(name, typer.core._click.utils.make_default_short_help(text, limit))
                for name, (_, _, text) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def resolve_command(self, ctx, args):
        try:
            return self._click_resolve_command(ctx, args)
        except typer.core._click.exceptions.UsageError as e:
            matches = get_close_matches(args[0], list(COMMANDS)) if args else []
            if matches:
                e.message = f"{e.message.rstrip('.')}. Did you mean {', '.join(map(repr, matches))}?"
            raise


app = new_app("spoc-fleet", "Evolve, simulate, fly and evaluate SPOC quadcopter swarms.", cls=LazyGroup)


def main(argv: list[str] | None = None) -> None:
    run_app(app, argv)
