"""What every command line of SPOC fleet shares: bad input -> one message and exit status 2."""

from __future__ import annotations

import sys
from typing import Callable

import typer
from rich.console import Console

from spoc_fleet.core.errors import SpocInputError

console = Console()
err_console = Console(stderr=True)


def fail(exc: SpocInputError) -> None:
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise SystemExit(2)


def run_app(app: typer.Typer, argv: list[str] | None = None) -> None:
    """Run a typer app so that SpocInputError becomes exit 2 with its message, not a traceback."""
    try:
        app(args=argv, standalone_mode=True)
    except SpocInputError as exc:
        fail(exc)


def guarded(fn: Callable) -> Callable:
    """Decorator for command bodies: turn SpocInputError into exit 2 (typer swallows exceptions otherwise)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SpocInputError as exc:
            fail(exc)

    return wrapper


def option_choice(value: str, field: str, allowed: tuple[str, ...]) -> str:
    """Validate a string option against a fixed set, with the CLI's usual error."""
    if value not in allowed:
        raise SpocInputError(field, f"must be one of {', '.join(allowed)} (got {value!r})")
    return value


__all__ = ["console", "err_console", "fail", "run_app", "guarded", "option_choice", "sys"]
