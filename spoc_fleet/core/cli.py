"""What every command line of SPOC fleet shares: bad input -> one message and exit status 2."""

from __future__ import annotations

import sys
from typing import Callable

import typer

from spoc_fleet.core.errors import SpocInputError


def __getattr__(name: str):
    """`console` and `err_console` (rich) are made on first use, so `spoc-fleet --help` never imports rich."""
    if name in ("console", "err_console"):
        from rich.console import Console

        globals().setdefault("console", Console())
        globals().setdefault("err_console", Console(stderr=True))
        return globals()[name]
    raise AttributeError(name)


def _stderr():
    return globals().get("err_console") or __getattr__("err_console")


def fail(exc: SpocInputError) -> None:
    from rich.markup import escape

    _stderr().print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise SystemExit(2)


def fail_missing_extra(exc: ImportError) -> None:
    """A module of an optional extra is not installed: say which extra, exit 2. Anything else re-raises."""
    from spoc_fleet.core.extras import missing_extra_message

    msg = missing_extra_message(exc)
    if msg is None:
        raise exc
    from rich.markup import escape

    _stderr().print(f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True)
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
