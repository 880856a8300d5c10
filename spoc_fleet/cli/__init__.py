"""`spoc-fleet`: the command line. Each concern has its own module; this file only assembles them."""

from __future__ import annotations

import typer

from ..core.cli import run_app

app = typer.Typer(
    name="spoc-fleet",
    help="Evolve, simulate, fly and evaluate SPOC quadcopter swarms.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

from . import evaluate_cmd, genome_cmd  # noqa: E402  (modules register their commands on `app`)

app.add_typer(genome_cmd.app, name="genome")
evaluate_cmd.register(app)
from . import evolve_cmd; evolve_cmd.register(app)  # noqa: E402,E702  (evolve, campaign, explore, compare, report)

from . import sim_cmd; app.add_typer(sim_cmd.app, name="sim")  # noqa: E402,E702  (the standalone world)
from . import calibrate_cmd; calibrate_cmd.register(app)  # noqa: E402,E702  (calibrate, reality gap)
from . import fly_cmd; fly_cmd.register(app)  # noqa: E402,E702  (fly and agent)
from . import fleet_cmd; app.add_typer(fleet_cmd.app, name="fleet")  # noqa: E402,E702  (fleet init, check, router-config)
fleet_cmd.register(app)  # spoc-fleet router


def main(argv: list[str] | None = None) -> None:
    run_app(app, argv)
