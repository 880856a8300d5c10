"""What every command line of SPOC fleet shares: bad input -> one message and exit status 2."""

from __future__ import annotations

import sys
from typing import Callable

import typer

from spoc_fleet.core.errors import SpocInputError


class _LazyConsole:
    """A rich Console made on first use: importing the CLI (and running the agent, which prints nothing) never
    loads rich, which costs start-up time and ~3 MB of a companion's memory."""

    def __init__(self, **kwargs):
        self._kwargs, self._console = kwargs, None

    def real(self):
        if self._console is None:
            from rich.console import Console

            self._console = Console(**self._kwargs)
        return self._console

    def __getattr__(self, name: str):
        return getattr(self.real(), name)

    def __enter__(self):  # rich's Live/Progress use the console as a context manager
        return self.real().__enter__()

    def __exit__(self, *exc):
        return self.real().__exit__(*exc)


console = _LazyConsole()
err_console = _LazyConsole(stderr=True)


def fail(exc: SpocInputError) -> None:
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise SystemExit(2)


def fail_missing_extra(exc: ImportError) -> None:
    """A module of an optional extra is not installed: say which extra, exit 2. Anything else re-raises."""
    from spoc_fleet.core.extras import missing_extra_message

    msg = missing_extra_message(exc)
    if msg is None:
        raise exc
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True)
    raise SystemExit(2)


def run_app(app: typer.Typer, argv: list[str] | None = None) -> None:
    """Run a typer app so that SpocInputError becomes exit 2 with its message, not a traceback, and so does
    a command whose optional extra is not installed (every CLI entry point runs through here)."""
    try:
        app(args=argv, standalone_mode=True)
    except SpocInputError as exc:
        fail(exc)
    except ImportError as exc:
        fail_missing_extra(exc)


def guarded(fn: Callable) -> Callable:
    """Decorator for command bodies: turn SpocInputError into exit 2 (typer swallows exceptions otherwise)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SpocInputError as exc:
            fail(exc)
        except ImportError as exc:
            fail_missing_extra(exc)

    return wrapper


def option_choice(value: str, field: str, allowed: tuple[str, ...]) -> str:
    """Validate a string option against a fixed set, with the CLI's usual error."""
    if value not in allowed:
        raise SpocInputError(field, f"must be one of {', '.join(allowed)} (got {value!r})")
    return value


__all__ = ["console", "err_console", "fail", "run_app", "guarded", "option_choice", "fail_missing_extra", "sys"]
