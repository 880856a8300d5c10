"""`spoc-fleet agent` (one per copter): the companion-computer app, on argparse.

The one command a FINken's Raspberry Pi runs, so it starts without typer, click or rich (`spoc_fleet.cli.main`
dispatches `agent` here before the typer app loads; 2.7 MB of the agent's memory and ~0.1 s of its start-up).
The conventions are the CLI's own: bad input is one line naming the option and exit 2 (argparse's usage
errors, `SpocInputError` through `core.cli.guarded`), the exit codes are the epilog of `--help`.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from spoc_fleet.core.choices import RANGES_SOURCES, check_choice
from spoc_fleet.core.cli import EXIT_CODES_HELP, guarded, run_async, warn_insecure
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.firmware import FIRMWARES

HELP = "The companion-computer app: fly one copter of the swarm under the coordinator."


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spoc-fleet agent", description=HELP, epilog=EXIT_CODES_HELP,
                                usage="%(prog)s (--config PATH | --connection URL --copter-id ID --genome PATH) "
                                      "[options]; --help lists them")
    a = p.add_argument
    a("--config", type=Path, metavar="PATH", help="agent config (spoc.agent/1) from spoc-export bundle")
    a("--connection", metavar="URL", help="MAVLink URL: udpin://0.0.0.0:14540, serial:///dev/ttyAMA0:921600")
    a("--copter-id", type=int, metavar="ID", help="this copter's id in the fleet")
    a("--sysid", type=int, metavar="ID", help="the flight controller's MAVLink system id, 1..255 (the agent speaks as it, "
                                "component 191: the exported SYSID_MYGCS); default the --config's copter id, else "
                                "--copter-id + 1 (fly --sim)")
    a("--genome", "-g", type=Path, metavar="PATH", help="genome file")
    a("--mission", "-m", type=Path, metavar="PATH", help="mission file; default thesis")
    a("--fleet", default="sim", metavar="NAME", help="fleet name (Zenoh keys spoc/<fleet>/...) [default: sim]")
    a("--zenoh-connect", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint, e.g. tcp/HOST:7447 (repeatable)")
    a("--zenoh-listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on (repeatable)")
    a("--ranges", default="", metavar="SOURCE", help="where ranges come from: zenoh (default) or mavlink")
    a("--speed", type=float, default=1.0, metavar="K", help="sim time per wall time of a sped-up simulation (1 real) [default: 1]")
    a("--publish-pose", action="store_true", help="publish this copter's pose (real fleets)")
    a("--firmware", choices=FIRMWARES, help="the flight controller's firmware (its rangefinder instance table); "
                                            "default the --config's, else spoc-fork")
    a("--watchdog", type=float, default=1.0, metavar="S", help="s without a control-loop tick before the agent holds [default: 1]")
    a("--test-faults", action="store_true", help=argparse.SUPPRESS)  # simulation: SIGUSR1 freezes the control loop
    a("--lockstep", action="store_true", help="simulation: sim time from the world's ticks, one answer per tick "
                                              "(fly --sim starts agents so)")
    a("--lockstep-join", choices=("takeoff", "ready", "preflight"), default="takeoff",
      help="lockstep: join the world's ticks at the take-off (a world that stands at t = 0 while the copters are "
           "armed: the simulated vehicle), once ready (real firmware, whose clock must run while it arms and "
           "climbs), or once its parameters are read (real firmware behind the world's relay: arm, take-off and "
           "climb on the ticks, fly --sim --arducopter) [default: takeoff]")
    a("--verbose", "-v", action="store_true", help="log to stderr")
    a("--insecure", action="store_true", help="use a bus without mutual TLS and authentication (refused otherwise, "
                                              "unless every endpoint is loopback)")
    return p


def main(argv: list[str] | None = None) -> None:
    """`spoc-fleet agent ARGS`: parse (usage errors exit 2), then fly; the process exits with the agent's status."""
    args = parser().parse_args(argv)
    raise SystemExit(guarded(run)(args))


def check_speed(speed: float, sim: bool = False) -> float:
    """(0, 20]; a simulated flight also takes 0 (as fast as lockstep allows)."""
    if not (0 <= speed <= 20 if sim else 0 < speed <= 20):
        raise SpocInputError("--speed", f"must lie in {'[0, 20]' if sim else '(0, 20]'} (got {speed})")
    return speed


def run(o: argparse.Namespace) -> int:
    """The agent from parsed options: check them, load the files, fly; returns the exit status."""
    from spoc_fleet.core.fleet import load_agent_config
    from spoc_fleet.core.genome import load_genome
    from spoc_fleet.core.messages import check_fleet_name
    from spoc_fleet.core.mission import load_mission
    from spoc_fleet.fly.agent import Agent, AgentSettings

    logging.basicConfig(level=logging.INFO if o.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    check_speed(o.speed)
    if not (math.isfinite(o.watchdog) and 0.1 <= o.watchdog <= 60.0):
        raise SpocInputError("--watchdog", f"must lie in [0.1, 60] s (got {o.watchdog!r})")
    extra = dict(firmware=o.firmware or "spoc-fork", watchdog_s=o.watchdog, test_faults=o.test_faults)
    if o.sysid is not None and not 1 <= o.sysid <= 255:
        raise SpocInputError("--sysid", f"must be a MAVLink system id in 1..255 (got {o.sysid})")
    if o.config is not None:
        if o.connection or o.copter_id is not None or o.genome or o.lockstep or o.sysid is not None:
            raise SpocInputError("--config", "give either --config (a real copter; its copter id is the system "
                                 "id) or --connection/--copter-id/--genome [--sysid] [--lockstep]")
        from spoc_fleet.core.fleet import read_secret, security_gaps

        cfg = load_agent_config(o.config)
        extra["firmware"] = o.firmware or cfg.firmware
        warn_insecure(security_gaps(cfg.zenoh), o.insecure, "agent")
        m = load_mission(cfg.resolve(o.config, cfg.mission))
        g = load_genome(cfg.resolve(o.config, cfg.genome), m.sensors)
        pw = None
        if cfg.zenoh.auth is not None and cfg.zenoh.auth.password_file:
            pw = read_secret(cfg.resolve(o.config, cfg.zenoh.auth.password_file), "zenoh.auth.password_file")
        settings = AgentSettings(copter_id=cfg.copter_id, connection=cfg.connection, genome=g, mission=m,
                                 fleet=cfg.fleet, zenoh=cfg.zenoh, zenoh_password=pw,
                                 zenoh_base=str(o.config.resolve().parent),
                                 ranges_source=o.ranges or cfg.ranges_source, speed=o.speed,
                                 publish_pose=True, home_ne_m=cfg.home_ne_m, sysid=cfg.copter_id, **extra)
    else:
        if not o.connection or o.copter_id is None or o.genome is None:
            raise SpocInputError("--connection/--copter-id/--genome", "give all three (or --config)")
        from spoc_fleet.core.fleet import _connection

        try:
            _connection(o.connection)
        except ValueError as exc:
            raise SpocInputError("--connection", str(exc)) from None
        if not 0 <= o.copter_id <= 65535:
            raise SpocInputError("--copter-id", f"must lie in [0, 65535] (got {o.copter_id})")
        sysid = o.sysid
        if sysid is None:
            from spoc_fleet.core.fc_params import sim_copter_sysid

            sysid = sim_copter_sysid(o.copter_id)
            if sysid > 255:
                raise SpocInputError("--sysid", f"missing: copter {o.copter_id} has no default system id "
                                                "(copter id + 1 must lie in 1..255); give --sysid")
        check_fleet_name(o.fleet)
        from spoc_fleet.core.bus import check_endpoint, is_loopback

        for e in o.zenoh_connect:
            check_endpoint(e, "--zenoh-connect")
        for e in o.zenoh_listen:
            check_endpoint(e, "--zenoh-listen")
        if not all(is_loopback(e) for e in o.zenoh_connect + o.zenoh_listen):
            warn_insecure(["TLS and authentication (--zenoh-connect/--zenoh-listen endpoints leave this machine; "
                           "use --config with a bundle's agent.toml)"], o.insecure, "agent")
        m = load_mission(o.mission)
        g = load_genome(o.genome, m.sensors)
        settings = AgentSettings(copter_id=o.copter_id, connection=o.connection, genome=g, mission=m, fleet=o.fleet,
                                 zenoh_connect=tuple(o.zenoh_connect), zenoh_listen=tuple(o.zenoh_listen),
                                 ranges_source=o.ranges or "zenoh", speed=o.speed, publish_pose=o.publish_pose,
                                 **extra, lockstep=o.lockstep, sysid=sysid,
                                 lockstep_join_ready=o.lockstep_join == "ready",
                                 ticked_boot=o.lockstep_join == "preflight")
    check_choice(settings.ranges_source, "--ranges", RANGES_SOURCES)
    agent_app = Agent(settings)
    return run_async(agent_app.run(), first_signal=agent_app.request_land)
