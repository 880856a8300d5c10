"""`spoc-fleet sim`: run the world standalone, for MAVSDK clients, a ground station or MAVProxy to connect to."""

from __future__ import annotations

import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import typer

from spoc_fleet.core.choices import WORLD_BACKENDS, check_choice
from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE
from spoc_fleet.core.constants import MAX_MAVLINK_COPTERS, check_swarm
from spoc_fleet.core.firmware import AUTOPILOTS, FIRMWARES
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import load_genome
from spoc_fleet.core.messages import check_fleet_name
from spoc_fleet.core.mission import load_mission

from ..core.cli import choice, guarded

Autopilot, Firmware = choice(*AUTOPILOTS), choice(*FIRMWARES)  # sim_bridge.mavlink.IDENTITIES

app = typer.Typer(invoke_without_command=True, add_completion=False, pretty_exceptions_enable=False,
                  help="Run the JSBSim world with one MAVLink vehicle per copter and ranges on Zenoh.")


@app.callback()
@guarded
def sim(
    ctx: typer.Context,
    copters: Optional[int] = typer.Option(None, "--copters", "-n", help="copters in the world (default 7; "
                                          "ardupilot-json: 1)"),
    genome: Optional[Path] = typer.Option(None, "--genome", "-g", help="genome file (spoc.genome/2; /1 read as damping 0)"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    autopilot: Autopilot = typer.Option("ardupilot", "--autopilot", help="vehicle identity"),
    firmware: Firmware = typer.Option(DEFAULT_FIRMWARE, "--firmware", help="ArduPilot identity: serve the stock "
                                      "FINken file of this firmware (as spoc-export params --flavour ardupilot)"),
    base_port: int = typer.Option(14540, "--base-port", help="copter i sends MAVLink to UDP base-port + i"),
    sysids: str = typer.Option("", "--sysids", help="MAVLink system id of each copter, comma-separated, e.g. 3,5,7 "
                               "(a real fleet's copter ids); default copter i is system i + 1"),
    speed: float = typer.Option(1.0, "--speed", help="sim time per wall time (0 = as fast as possible)"),
    fleet: str = typer.Option("sim", "--fleet", help="fleet name in the Zenoh keys spoc/<fleet>/copter/<id>/..."),
    zenoh_listen: list[str] = typer.Option([], "--zenoh-listen", help="Zenoh endpoint to listen on, "
                                           "e.g. tcp/127.0.0.1:7447 (repeatable)"),
    zenoh_connect: list[str] = typer.Option([], "--zenoh-connect", help="Zenoh endpoint to connect to (repeatable)"),
    no_zenoh: bool = typer.Option(False, "--no-zenoh", help="MAVLink only, no ranges or poses on Zenoh"),
    seed: int = typer.Option(0, "--seed", help="seed of the gusts and the sonar noise"),
    duration: float = typer.Option(0.0, "--duration", help="stop after this much sim time in s (0 = until a "
                                   "signal)"),
    param_override: list[str] = typer.Option([], "--param-override", help="give copter ID's flight controller "
                                             "another parameter value, ID:NAME=VALUE (to test preflight checks)"),
    lockstep: bool = typer.Option(False, "--lockstep", help="stand at every control tick until every agent and the "
                                  "coordinator answered it over Zenoh (fly --sim does this)"),
    lockstep_grace: float = typer.Option(10.0, "--lockstep-grace", help="wall seconds a lockstep participant may "
                                         "take to answer a tick before it is left out (a fault)"),
    lockstep_no_coordinator: bool = typer.Option(False, "--lockstep-no-coordinator", help="lockstep with the "
                                                 "agents only"),
    backend: str = typer.Option("mavlink", "--backend", help="mavlink (the world above) or ardupilot-json (FINken "
                                "physics for a real `arducopter --model JSON`)"),
    instance: int = typer.Option(0, "--instance", help="ardupilot-json: ArduPilot instance of copter 0, UDP 9002 + "
                                 "10 x I (copter k pairs with -I<I+k>)"),
    json_free_ports: bool = typer.Option(False, "--json-free-ports", help="ardupilot-json: bind free UDP ports and "
                                         "print them (each firmware's --sim-port-out; fly --sim --arducopter)"),
    json_trace: Path = typer.Option(None, "--json-trace", help="ardupilot-json: write every copter's state at 10 Hz "
                                    "from the first frame on (boot included) to this CSV, to compare two runs"),
    json_relay: str = typer.Option("", "--json-relay", help="ardupilot-json with --lockstep: relay each agent's "
                                   "MAVLink to its firmware's TCP port (comma-separated, one per copter; the world "
                                   "prints the port each agent connects to) and deliver it only while the clock "
                                   "stands (fly --sim --arducopter)"),
):
    """Run the world until SIGINT/SIGTERM; prints one line per copter with the URL a MAVSDK client uses."""
    if ctx.invoked_subcommand is not None:
        return
    world = WorldOptions(check_choice(backend, "--backend", WORLD_BACKENDS), copters, genome, mission, autopilot,
                         firmware, seed, speed, duration, tuple(param_override), base_port, sysids, instance,
                         json_free_ports, json_trace, json_relay)
    bus = BusOptions(fleet, tuple(zenoh_listen), tuple(zenoh_connect), not no_zenoh, lockstep, lockstep_grace,
                     not lockstep_no_coordinator)
    (run_json_world if world.backend == "ardupilot-json" else run_mavlink_world)(world, bus)


@dataclass(frozen=True)
class WorldOptions:
    """What world `sim` runs: the backend, its copters and what they carry, the vehicles' identity, seed and clock."""

    backend: str  # WORLD_BACKENDS
    copters: int | None  # None: 7 (mavlink), 1 (ardupilot-json)
    genome: Path | None
    mission: Path | None
    autopilot: str
    firmware: str
    seed: int
    speed: float
    duration_s: float  # sim time; 0 = until a signal
    param_overrides: tuple[str, ...]  # ID:NAME=VALUE
    base_port: int  # mavlink
    sysids: str  # mavlink: "3,5,7" or ""
    instance: int  # ardupilot-json
    json_free_ports: bool  # ardupilot-json
    json_trace: Path | None = None  # ardupilot-json: every copter's state at 10 Hz to this CSV
    json_relay: str = ""  # ardupilot-json: "P0,P1,...": each firmware's SERIAL2 TCP port, relayed at the ticks


@dataclass(frozen=True)
class BusOptions:
    """Where the world publishes ranges and poses (Zenoh) and whom it keeps lockstep with."""

    fleet: str
    zenoh_listen: tuple[str, ...]
    zenoh_connect: tuple[str, ...]
    zenoh: bool
    lockstep: bool
    lockstep_grace_s: float
    lockstep_coordinator: bool


def _check_speed(speed: float) -> None:
    if not (speed >= 0 and speed <= 1000):
        raise SpocInputError("--speed", f"must lie in [0, 1000] (got {speed})")


def run_json_world(world: WorldOptions, bus: BusOptions) -> None:
    """`--backend ardupilot-json`: real firmwares on one JSBSim world (sim_bridge.json_world)."""
    from sim_bridge.json_world import json_world_command

    copters = 1 if world.copters is None else world.copters
    check_swarm("--copters", copters, MAX_MAVLINK_COPTERS, "(one firmware each)")
    _check_speed(world.speed)
    relay_ports = None
    if world.json_relay:
        try:
            relay_ports = [int(x) for x in world.json_relay.split(",")]
        except ValueError:
            raise SpocInputError("--json-relay", f"must be comma-separated TCP ports (got {world.json_relay!r})") \
                from None
        if not bus.lockstep:
            raise SpocInputError("--json-relay", "needs --lockstep (it delivers at the lockstep ticks)")
    json_world_command(world.genome, world.mission, copters, world.instance, world.json_free_ports, world.seed,
                       world.speed, bus.fleet, list(bus.zenoh_connect), list(bus.zenoh_listen), bus.zenoh,
                       bus.lockstep, bus.lockstep_grace_s, bus.lockstep_coordinator, world.duration_s, world.firmware,
                       world.json_trace, relay_ports)


def world_setup(world: WorldOptions, bus: BusOptions):
    """The checked options as the runtime's (SimConfig, genome, mission); bad input is a SpocInputError naming the
    option, in the order the options are checked: the numbers, then the files, then the overrides."""
    from sim_bridge.runtime import SimConfig

    copters = 7 if world.copters is None else world.copters
    if world.genome is None:
        raise SpocInputError("--genome", "missing; give the genome file the copters carry")
    check_swarm("--copters", copters, MAX_MAVLINK_COPTERS, "(one MAVLink system id each)")
    if not 1024 <= world.base_port <= 65535 - copters + 1:
        raise SpocInputError("--base-port", f"must lie in [1024, {65535 - copters + 1}] for {copters} copters "
                                            f"(got {world.base_port})")
    _check_speed(world.speed)
    if not world.duration_s >= 0:
        raise SpocInputError("--duration", f"must be >= 0 (got {world.duration_s})")
    check_fleet_name(bus.fleet)
    if not 0 < bus.lockstep_grace_s <= 3600:
        raise SpocInputError("--lockstep-grace", f"must lie in (0, 3600] s (got {bus.lockstep_grace_s})")
    if bus.lockstep and not bus.zenoh:
        raise SpocInputError("--lockstep", "needs Zenoh: cannot be combined with --no-zenoh")
    if not bus.zenoh and (bus.zenoh_listen or bus.zenoh_connect):
        raise SpocInputError("--no-zenoh", "cannot be combined with --zenoh-listen / --zenoh-connect")
    ids = parse_sysids(world.sysids, copters)
    m = load_mission(world.mission)
    g = load_genome(world.genome, m.sensors)
    return SimConfig(n_copters=copters, param_overrides=parse_param_overrides(world.param_overrides, copters),
                     autopilot=world.autopilot, base_port=world.base_port, speed=world.speed, fleet=bus.fleet,
                     zenoh_listen=bus.zenoh_listen, zenoh_connect=bus.zenoh_connect, zenoh=bus.zenoh,
                     seed=world.seed, lockstep=bus.lockstep, lockstep_grace_s=bus.lockstep_grace_s,
                     lockstep_coordinator=bus.lockstep_coordinator, firmware=world.firmware, sysids=ids), g, m


def parse_param_overrides(texts, copters: int) -> tuple[tuple[int, str, float], ...]:
    """`--param-override ID:NAME=VALUE` (repeatable) as (copter, name, value)."""
    overrides = []
    for o in texts:
        try:
            cid, rest = o.split(":", 1)
            name, value = rest.split("=", 1)
            overrides.append((int(cid), name.strip(), float(value)))
        except ValueError:
            raise SpocInputError("--param-override", f"must look like 2:GUID_TIMEOUT=3 (got {o!r})") from None
        if not 0 <= overrides[-1][0] < copters:
            raise SpocInputError("--param-override", f"copter {overrides[-1][0]} is not in 0..{copters - 1}")
    return tuple(overrides)


def run_mavlink_world(world: WorldOptions, bus: BusOptions) -> None:
    """The world of simulated MAVLink vehicles until SIGINT/SIGTERM or `duration_s`; its statistics on stderr."""
    from sim_bridge.runtime import SimRuntime

    cfg, g, m = world_setup(world, bus)
    rt = SimRuntime(g, m, cfg)
    stopping = []

    def on_signal(signum, _frame):
        stopping.append(signum)
        rt._stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with rt:
            for i, url in enumerate(rt.urls()):
                print(f"copter {i}: {url}")
            if rt.session is not None:
                where = ", ".join(list(bus.zenoh_listen) + list(bus.zenoh_connect)) or "peer, no endpoints"
                print(f"zenoh: spoc/{bus.fleet}/copter/<id>/ranges and /pose ({where})")
            sys.stdout.flush()
            rt.run(world.duration_s if world.duration_s > 0 else None)
            stats = rt.stats()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(f"stopped at sim time {stats['sim_time_s']:.2f} s: " + json.dumps(
        {k: v for k, v in stats.items() if k != "sim_time_s"}, sort_keys=True), file=sys.stderr)


from . import sim_stepresponse_cmd  # noqa: E402  (spoc-fleet sim stepresponse)

sim_stepresponse_cmd.register(app)


def parse_sysids(text: str, copters: int) -> tuple[int, ...]:
    """`--sysids 3,5,7`: one distinct MAVLink system id in 1..255 per copter ("" = the sim's rule)."""
    if not text.strip():
        return ()
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise SpocInputError("--sysids", f"must be comma-separated integers like 3,5,7 (got {text!r})") from None
    if len(ids) != copters or len(set(ids)) != len(ids) or not all(1 <= i <= 255 for i in ids):
        raise SpocInputError("--sysids", f"must give {copters} distinct MAVLink system ids in 1..255, one per copter "
                                         f"(got {text!r})")
    return ids
