"""The typer app of `spoc-fleet` (every command but the argparse ones, see `spoc_fleet.cli.COMMANDS`)."""

from __future__ import annotations

import importlib
from difflib import get_close_matches

import typer
from typer.core import TyperGroup

from ..core.cli import new_app
from . import COMMANDS


def load_command(name: str):
    """The click command `name`, importing only the module that defines it."""
    module, how, _ = COMMANDS[name]
    mod = importlib.import_module(f"spoc_fleet.cli.{module}")
    holder = typer.Typer(rich_markup_mode=None, add_completion=False)  # plain help: rich's help renderer
    if how == "argparse":  # its own parser: this command hands every argument (--help too) over to it
        def forward(ctx: typer.Context) -> None:
            mod.main(list(ctx.args))

        holder.command(name, help=mod.parser().description, add_help_option=False,
                       context_settings={"ignore_unknown_options": True, "allow_extra_args": True})(forward)
    elif how == "app":                                                 # alone costs more than typer's import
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

