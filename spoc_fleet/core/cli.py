"""What every command line of SPOC fleet shares: bad input -> one message and exit status 2.

typer loads only where a typer app is built (`new_app`, `version_option`): `spoc-fleet agent` runs on argparse
with these same conventions and never imports typer, click or rich (unless it has an error to print)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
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


def warn_insecure(gaps: list[str], insecure: bool, what: str) -> None:
    """Refuse an insecure bus (exit 2 naming what is missing) unless --insecure; then say so on every start."""
    if not gaps:
        return
    if not insecure:
        raise SpocInputError("--fleet" if what != "agent" else "--config",
                             f"the fleet's bus is not secure: missing {'; '.join(gaps)}. Make a secure fleet with "
                             "`spoc-fleet fleet init`, or give --insecure to run anyway")
    from rich.markup import escape

    err_console.print(f"[bold yellow]WARNING: INSECURE {what}:[/] missing {escape('; '.join(gaps))} (--insecure)",
                      highlight=False, soft_wrap=True)


def run_async(coro, first_signal=None):
    """Run a coroutine; SIGTERM/SIGINT cancel it (the finally blocks tear down what it started), exit 130.

    With `first_signal`, the first signal calls it instead and, if it returns True (the agent lands
    first), the coroutine goes on; a second signal cancels it.
    """
    import asyncio
    import signal

    async def main():
        task = asyncio.ensure_future(coro)
        loop = asyncio.get_running_loop()
        seen, cancelled = [], []

        def on_signal():
            seen.append(1)
            if not (first_signal is not None and len(seen) == 1 and first_signal()):
                cancelled.append(1)
                task.cancel()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal)
        try:
            return await task
        except (asyncio.CancelledError, Exception):
            # a coroutine that turned the cancel into another error (a flight that reports "did not get ready")
            # was still stopped by the signal: exit 130, or a caller would go on (the next run of an evaluation)
            if not cancelled and not isinstance(sys.exc_info()[1], asyncio.CancelledError):
                raise
            err_console.print("interrupted: stopped every process this run started")
            raise SystemExit(EXIT_INTERRUPTED) from None

    return asyncio.run(main())


def run_app(app: "typer.Typer", argv: list[str] | None = None) -> None:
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


# Exit status of every spoc-fleet / spoc-export command (shown in both --help epilogs and the README).
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_PREFLIGHT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES_HELP = (
    "Exit status: 0 done; 1 the work ran and failed (a check or verification that fails, a fleet that did not "
    "get ready); 2 bad input (a file, an argument or a missing extra: one line names it, nothing is written); "
    "3 preflight refused (a copter's parameters or state); 130 interrupted (Ctrl-C; copters in the air land first)."
)


def choice(*allowed: str):
    """The type of an option with a fixed set of values (`Literal[...]`, which typer turns into a choice):
    `--help` lists them, anything else is a usage error (exit 2) naming the option and the allowed values.
    Use it as a module-level alias, e.g. `Flavour = choice(*FLAVOURS)`, then `flavour: Flavour = typer.Option(...)`."""
    from typing import Literal

    return Literal.__getitem__(tuple(allowed))


def version_option(prog: str):
    """`--version`: print `prog` and the package version and exit (eager: before any other check)."""

    def show(value: bool) -> None:
        if value:
            import typer

            from . import __version__

            print(f"{prog} {__version__}")
            raise typer.Exit()

    import typer

    return typer.Option(False, "--version", callback=show, is_eager=True, help="print the version and exit")


def new_app(prog: str, help: str, **kw) -> "typer.Typer":
    """A top-level CLI (spoc-fleet, spoc-export) with the project's conventions: help when run bare, plain help
    text (rich's help renderer costs more than typer's import), no completion or pretty tracebacks, the exit codes
    as the epilog, and `--version`."""
    import typer

    app = typer.Typer(name=prog, help=help, no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                      rich_markup_mode=None, epilog=EXIT_CODES_HELP, **kw)

    def root(version: bool = version_option(prog)) -> None:
        pass

    root.__doc__ = help
    app.callback()(root)
    return app


def check_workers(workers: int) -> int:
    """`--workers`: a process count, 0 = one per core (the one check every parallel command makes)."""
    if workers < 0:
        raise SpocInputError("--workers", f"must be >= 0 (got {workers})")
    return workers


__all__ = ["console", "err_console", "fail", "run_app", "guarded", "fail_missing_extra", "choice",
           "version_option", "warn_insecure", "run_async", "EXIT_CODES_HELP", "sys"]
