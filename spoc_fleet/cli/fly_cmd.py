"""`spoc-fleet fly`: the coordinator, and in simulation everything (`spoc-fleet agent`, one per copter, is
`agent_cmd`)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import typer

from spoc_fleet.core.behaviour import parse_ar_function
from spoc_fleet.core.choices import FAULT, RANGES_SOURCES
from spoc_fleet.core.constants import MAX_JSBSIM_SWARM, check_swarm
from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE
from spoc_fleet.core.firmware import AUTOPILOTS, FIRMWARES
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import default_genome_path, load_genome, reference_genome
from spoc_fleet.core.mission import default_mission_path, load_mission

from ..core.cli import EXIT_PREFLIGHT, choice, console, err_console, guarded, run_async, warn_insecure
from .agent_cmd import check_speed

Autopilot, Firmware, Ranges = choice(*AUTOPILOTS), choice(*FIRMWARES), choice(*RANGES_SOURCES)


def _print_summary(summary: dict, out: Path) -> None:
    from rich.table import Table

    o = summary["objectives"]
    t = Table(title=f"flight: {summary['copters']} copters, {summary['swarm_phase_s']:g} s swarm phase")
    t.add_column("objective")
    t.add_column("value", justify="right")
    t.add_column("goal")
    t.add_row("aggregation quality", f"{o['aggregation']:.3f}", "minimise")
    t.add_row("motion quality", f"{o['motion']:.3f}", "maximise")
    t.add_row("cohesion [m]", f"{o['cohesion']:.3f}", "minimise")
    t.add_row("collision", "yes" + (f" at {o['first_collision_s']:.1f} s" if o["first_collision_s"] is not None
                                    else "") if o["collided"] else "no", "")
    if "success" in o:
        t.add_row(f"cohesive flight ({o['cohesive_radius_m']:g} m)", "yes" if o["success"] else "no", "")
    lat = summary["latency"]
    if lat["p99_ms"] is not None:
        t.add_row("range-to-setpoint latency", f"p50 {lat['p50_ms']:.1f} ms, p99 {lat['p99_ms']:.1f} ms", "")
    console.print(t)
    problems = [e for e in summary["events"] if e["level"] != "info"]
    if problems:
        console.print(f"[yellow]{len(problems)} warning(s)/error(s) during the flight; see summary.json[/]")
    console.print(f"run folder: {out}  (trajectory.csv, summary.json, paths.png, run.rrd)")


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def register(app: typer.Typer) -> None:
    app.command("fly")(fly)


@guarded
def fly(
    sim: bool = typer.Option(False, "--sim", help="fly in simulation: world, agents and coordinator on this machine"),
    fleet_file: Optional[Path] = typer.Option(None, "--fleet", help="fleet file (spoc.fleet/1) of a real fleet"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default thesis"),
    genome: Optional[Path] = typer.Option(None, "--genome", "-g", help="genome file (spoc.genome/2; /1 read as damping 0); default the "
                                          "shipped cohesive genome missions/genomes/cohesive-ARI.json"),
    reference: bool = typer.Option(False, "--reference", help="fly the thesis's reference individual instead "
                                   "of the cohesive default (it collides)"),
    ar: str = typer.Option("III", "--ar", help="AR function of --reference"),
    copters: Optional[int] = typer.Option(None, "--copters", "-n", help="swarm size (default: the mission's)"),
    duration: Optional[float] = typer.Option(None, "--duration", help="swarm phase in s (default: the mission's)"),
    speed: float = typer.Option(1.0, "--speed", help="simulation: pace sim time at k x wall time for watching; "
                                "0 = as fast as lockstep allows (the flight is the same at any speed)"),
    lockstep: bool = typer.Option(True, "--lockstep/--no-lockstep", help="simulation: the world stands at every "
                                  "control tick until every agent and the coordinator answered it (sim time is the "
                                  "only clock); --no-lockstep: wall-clock pacing, for faults about wall time"),
    lockstep_grace: float = typer.Option(10.0, "--lockstep-grace", help="simulation: wall seconds an agent may "
                                         "take to answer one tick before it is left out (a fault; it holds)"),
    seed: int = typer.Option(0, "--seed", help="seed of the simulated world: the same seed flies the same "
                             "flight, and the same run as `evaluate --backend jsbsim --seed S`"),
    autopilot: Autopilot = typer.Option("ardupilot", "--autopilot", help="simulated identity"),
    firmware: Firmware = typer.Option(DEFAULT_FIRMWARE, "--firmware", help="the copters' firmware: preflight "
                                      "compares every parameter of its file"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="run folder to create (default runs/fly-<time>)"),
    fault: list[str] = typer.Option([], "--fault", help="inject a fault (simulation): KIND:ID@T, T in s after the "
                                    "start (repeatable); KIND: " + "; ".join(
                                        f"{k} ({f.summary}{', with --arducopter' if f.needs_firmware else ''})"
                                        for k, f in FAULT.items())),
    param_override: list[str] = typer.Option([], "--param-override", help="simulation: give copter ID's "
                                             "flight controller another value, ID:NAME=VALUE (repeatable)"),
    ranges: Ranges = typer.Option("zenoh", "--ranges", help="simulation: agents read ranges from zenoh (the world's "
                               "publication) or mavlink (the flight controller's DISTANCE_SENSOR)"),
    rerun: bool = typer.Option(False, "--rerun", help="watch the flight live in the rerun viewer (needs a "
                               "display; the run folder's run.rrd is written either way)"),
    logs: bool = typer.Option(False, "--logs", help="keep the world's and agents' logs in the run folder"),
    insecure: bool = typer.Option(False, "--insecure", help="--fleet: fly a fleet whose bus lacks mutual TLS, "
                                  "authentication or the ACL (refused otherwise)"),
    arducopter: Optional[Path] = typer.Option(None, "--arducopter", help="simulation: fly real ArduCopter SITL "
                                              "firmware (this binary, `--model JSON`, one per copter) on the "
                                              "JSBSim world instead of the simulated vehicle"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="--arducopter: the binary's parameter metadata "
                                        "(apm.pdef.xml[.gz]); default the one beside the binary; needed for a "
                                        "build that is not a release the project has facts for"),
):
    """Fly the swarm: preflight, take-off, synchronised start, swarm phase, land-all, run folder."""
    src = FlightSource(sim, fleet_file, mission, genome, reference, ar, duration, firmware, insecure)
    world = SimOptions(copters, speed, lockstep, lockstep_grace, seed, autopilot, ranges, tuple(fault),
                       tuple(param_override), arducopter, pdef)
    real_fw = check_flight(src, world)
    m = load_mission(mission)
    if fleet_file is not None:
        return _fly_fleet(src, out, m)
    fly_simulation(src, world, FlightOutput(out, rerun, logs), m, real_fw)


@dataclass(frozen=True)
class FlightSource:
    """What flies: in simulation or a real fleet, the mission, the genome (or the reference of an AR function),
    the swarm phase, the copters' firmware."""

    sim: bool
    fleet_file: Path | None
    mission: Path | None
    genome: Path | None
    reference: bool
    ar: str
    duration_s: float | None  # None: the mission's swarm phase
    firmware: str
    insecure: bool = False  # a real fleet whose bus lacks TLS, auth or the ACL


@dataclass(frozen=True)
class SimOptions:
    """How the simulated world flies: its copters, clock, seed, vehicle identity, ranges, faults, real firmware."""

    copters: int | None  # None: the mission's swarm size
    speed: float
    lockstep: bool
    lockstep_grace_s: float
    seed: int
    autopilot: str
    ranges: str  # RANGES_SOURCES
    faults: tuple[str, ...]  # KIND:ID@T
    param_overrides: tuple[str, ...]  # ID:NAME=VALUE
    arducopter: Path | None  # real ArduCopter SITL instead of the simulated vehicle
    pdef: Path | None


@dataclass(frozen=True)
class FlightOutput:
    """Where a flight goes: the run folder, the live viewer, the processes' logs."""

    out: Path | None  # None: runs/<prefix>-<time>
    rerun: bool = False
    logs: bool = False


def check_flight(src: FlightSource, world: SimOptions):
    """Every option checked before anything starts; the real firmware resolved (`realfw.RealFirmware`) or None."""
    if src.sim == (src.fleet_file is not None):
        raise SpocInputError("--sim/--fleet", "give --sim to fly in simulation or --fleet FILE for a real fleet")
    if src.genome is not None and src.reference:
        raise SpocInputError("--genome/--reference", "give one of them")
    parse_ar_function(src.ar, "--ar")
    check_speed(world.speed, src.sim and world.lockstep)
    if not 0 < world.lockstep_grace_s <= 600:
        raise SpocInputError("--lockstep-grace", f"must lie in (0, 600] s (got {world.lockstep_grace_s})")
    if src.duration_s is not None and not src.duration_s > 0:
        raise SpocInputError("--duration", f"must be > 0 (got {src.duration_s})")
    if world.arducopter is None and world.pdef is None:
        return None
    from spoc_fleet.fly.realfw import resolve_firmware

    if not src.sim or world.arducopter is None:
        raise SpocInputError("--arducopter", "give --sim --arducopter PATH (and --pdef only with it)")
    if world.autopilot != "ardupilot" or not world.lockstep:
        raise SpocInputError("--arducopter", "flies ArduCopter in lockstep: no --autopilot px4, no --no-lockstep")
    if world.param_overrides:
        raise SpocInputError("--param-override", "is for the simulated vehicle; with --arducopter the "
                                                 "firmware holds its own parameters")
    return resolve_firmware(world.arducopter, world.pdef)  # checked before anything starts


def fly_simulation(src: FlightSource, world: SimOptions, output: FlightOutput, m, real_fw=None) -> None:
    """`fly --sim`: the world, one agent per copter and the coordinator on this machine, then the run folder."""
    from spoc_fleet.core.extras import require
    from spoc_fleet.fly.launcher import SimFlight, fly_sim, parse_fault

    require("jsbsim", "numba", "matplotlib", "rerun")  # the world, its controller, paths.png, run.rrd
    n = m.scenario.swarm_size if world.copters is None else world.copters
    check_swarm("--copters", n, MAX_JSBSIM_SWARM, "for a simulated flight")
    faults = [parse_fault(f, n) for f in world.faults]
    for f in faults if real_fw is None else ():
        if FAULT[f.kind].needs_firmware:
            raise SpocInputError("--fault", f"{f.kind} needs --arducopter (a real firmware process to act on)")
    for o in world.param_overrides:
        if ":" not in o or "=" not in o:
            raise SpocInputError("--param-override", f"must look like 2:GUID_TIMEOUT=3 (got {o!r})")
    duration = src.duration_s
    if duration and duration * m.scenario.record_rate_hz + 1 < m.scenario.objective_window:
        raise SpocInputError("--duration", f"must cover the {m.scenario.objective_window}-sample objective window "
                             f"({(m.scenario.objective_window - 1) / m.scenario.record_rate_hz:g} s at least)")
    m = m.with_changes(scenario={"swarm_size": n})
    if real_fw is not None:
        from spoc_fleet.fly.realfw import arducopter_mission

        m = arducopter_mission(m)

    def run(g, gpath, mpath, log_dir, on_pose):
        from spoc_fleet.evaluation import run_seed

        cfg = SimFlight(genome=g, genome_path=gpath, mission=m, mission_path=mpath, copters=n,
                        duration_s=duration or None, speed=world.speed, seed=run_seed(world.seed, 0),
                        autopilot=world.autopilot, faults=faults, param_overrides=list(world.param_overrides),
                        ranges_source=world.ranges, lockstep=world.lockstep, lockstep_grace_s=world.lockstep_grace_s,
                        firmware=src.firmware)
        console.print(f"flying {n} copters in simulation: AR {g.ar_function}, genome {g.sha256()[:12]}, "
                      f"speed {world.speed:g}" + (f", ArduCopter {real_fw.binary.version} SITL" if real_fw else ""))
        if real_fw is not None:
            from spoc_fleet.fly.realfw import fly_sim_arducopter

            for note in real_fw.notes:
                console.print(f"  note: {note}", highlight=False)
            work = log_dir if log_dir is not None else mpath.parent  # each firmware's folder (eeprom, logs)
            return fly_sim_arducopter(cfg, real_fw, work, progress=_progress, log_dir=log_dir, on_pose=on_pose)
        return fly_sim(cfg, progress=_progress, log_dir=log_dir, on_pose=on_pose)

    summary = flight_run_folder(src, output, "fly", m, n, run,
                                lambda record: {"speed": world.speed, "seed": world.seed, "lockstep": world.lockstep,
                                                "clock": record.clock, "autopilot": world.autopilot, "sim": True,
                                                "faults": [f.__dict__ for f in faults],
                                                **({"firmware": record.firmware} if real_fw else {})})
    if real_fw is not None and summary["firmware"]["deaths"]:
        err_console.print("[bold red]firmware died mid-flight:[/] " + ", ".join(
            f"copter {d['copter_id']} ("
            + ("hangs: silent" if d.get("how") == "silent" else f"status {d['status']}")
            + f", sim time {d['sim_time_s']:.1f} s)" for d in summary["firmware"]["deaths"]), highlight=False)
        raise SystemExit(1)


def _progress(text: str) -> None:
    console.print(f"  {text}", highlight=False)


def flight_run_folder(src: FlightSource, output: FlightOutput, prefix: str, m, n: int, run, extra) -> dict:
    """What `fly --sim` and `rehearse` share: the genome (`src.genome`, else with `src.reference` the reference of
    AR function `src.ar`, else the shipped cohesive default) and effective mission in a temporary folder, the
    flight (`run(genome, genome_path, mission_path, log_dir, on_pose)` -> coroutine of a FlightRecord), the
    live viewer, then the run folder (built beside `out` and renamed into place) and the summary table.
    `extra`: summary fields, a dict or a function of the FlightRecord."""
    from spoc_fleet.fly.run_folder import check_out_dir, write_run_folder

    genome, ar, mission, logs, rerun = src.genome, src.ar if src.reference else None, src.mission, output.logs, \
        output.rerun
    out = output.out or Path("runs") / f"{prefix}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    if out.parent and not out.parent.exists() and out.parent == Path("runs"):
        out.parent.mkdir()
    check_out_dir(out)
    tmp = Path(tempfile.mkdtemp(prefix=f"spoc-{prefix}-"))
    try:
        if genome is None and ar is not None:
            g = reference_genome(ar.upper().removeprefix("AR"))
            gpath = tmp / f"reference-AR{g.ar_function}.json"
            gpath.write_text(g.to_json())
        else:
            gpath = (genome or default_genome_path()).resolve()
            try:
                g = load_genome(gpath, m.sensors)
            except SpocInputError as e:
                if genome is not None:
                    raise
                raise SpocInputError(e.field, f"{e.problem} (the default genome {gpath.name} does not fit this "
                                              "mission: give --genome or --reference)", e.source) from None
        mpath = tmp / "mission.toml"  # the effective mission (swarm size) for every process
        mpath.write_text(m.to_toml())
        log_dir = tmp / "logs" if logs else None
        if log_dir:
            log_dir.mkdir()
        live = None
        if rerun:
            if _has_display():
                from spoc_fleet.recording import LiveRecording

                live = LiveRecording(n, spawn=True)
            else:
                console.print(f"--rerun: no display here; open the recording later with `rerun {out / 'run.rrd'}`")
        t0 = time.monotonic()
        try:
            record = _guard_flight(lambda: run_async(run(g, gpath, mpath, log_dir, live.pose if live else None)))
        except SystemExit:
            if log_dir:  # a flight that failed: no run folder, but its logs say why
                shutil.copytree(log_dir, out / "logs")
                err_console.print(f"the flight's logs: {out / 'logs'}", highlight=False)
            raise
        finally:
            if live is not None:
                live.close()
        summary = write_run_folder(out, record, g, m, genome_path=str(genome or (f"reference AR{ar}" if ar else gpath)),
                                   mission_path=str(mission or default_mission_path()),
                                   extra={**(extra(record) if callable(extra) else extra),
                                          "wall_s": round(time.monotonic() - t0, 2)})
        if log_dir:
            shutil.copytree(log_dir, out / "logs")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _print_summary(summary, out)
    return summary


def _fly_fleet(src: FlightSource, out: Optional[Path], m) -> None:
    """The real coordinator: connect to the fleet's Zenoh, preflight every copter, fly, write the folder."""
    from genome_export.params import genome_parameters
    from spoc_fleet.core.fleet import load_fleet
    from spoc_fleet.core.bus import open_bus
    from spoc_fleet.fly.coordinator import Coordinator
    from spoc_fleet.fly.run_folder import check_out_dir, write_run_folder

    from spoc_fleet.core.fleet import fleet_security_gaps, read_secret

    fleet_file, mission_path, genome_path, firmware = src.fleet_file, src.mission, src.genome, src.firmware
    duration, insecure = src.duration_s or 0.0, src.insecure
    fl = load_fleet(fleet_file)
    warn_insecure(fleet_security_gaps(fl), insecure, "fleet")
    base = fleet_file.resolve().parent
    if fl.mission and mission_path is None:
        m = load_mission(base / fl.mission)
    gp = genome_path or (base / fl.genome if fl.genome else None)
    if gp is None:
        raise SpocInputError("--genome", "the fleet file names no genome; give --genome")
    g = load_genome(gp, m.sensors)
    ids = [c.id for c in fl.copter]
    m = m.with_changes(scenario={"swarm_size": len(ids)})
    from spoc_fleet.core.fleet import check_homes

    check_homes(ids, [c.home_ne_m for c in fl.copter], m)  # else a collision on the record at 0 s
    out = out or Path("runs") / f"flight-{datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')}"
    if out.parent == Path("runs") and not out.parent.exists():
        out.parent.mkdir()
    check_out_dir(out)
    zenoh_settings, pw_file = fl.coordinator_zenoh()
    pw = read_secret(base / pw_file, "coordinator.password_file") if pw_file else None
    session = open_bus(zenoh_settings, password=pw, base=base)
    try:
        coord = Coordinator(session, fl.name, ids, g, m, speed=1.0, duration_s=duration or None, leader_id=ids[0],
                            expected_params=(genome_parameters(g, m, "spoc-fork") if firmware == "spoc-fork" else
                                             {c.id: genome_parameters(g, m, "ardupilot", firmware, sysid=c.id,
                                                                      fc=fl.flight_controller) for c in fl.copter}),
                            progress=lambda s: console.print(f"  {s}", highlight=False))
        record = _guard_flight(lambda: run_async(coord.fly(ready_timeout_s=m.safety.coordinator_ready_fleet_s)))
    finally:
        session.close()
    summary = write_run_folder(out, record, g, m, genome_path=str(gp), mission_path=str(mission_path or fl.mission
                                                                                      or default_mission_path()),
                               extra={"fleet": fl.name, "sim": False})
    _print_summary(summary, out)


def _guard_flight(run):
    """A refused preflight is exit 3, a fleet that never got ready exit 1; both say why."""
    from spoc_fleet.fly.coordinator import FirmwareMismatch, FleetNotReady, PreflightRefused

    try:
        return run()
    except PreflightRefused as exc:
        err_console.print(f"[bold red]{exc}[/]", highlight=False)
        for r in exc.reports if isinstance(exc, FirmwareMismatch) else ():
            err_console.print(f"copter {r.copter_id}: its flight controller runs "
                              f"{r.firmware or 'a firmware that sent no AUTOPILOT_VERSION'}, not the one its file was "
                              "made for: export the file for that firmware (--pdef its apm.pdef.xml)", highlight=False)
        raise SystemExit(EXIT_PREFLIGHT) from None
    except FleetNotReady as exc:
        err_console.print(f"[bold red]the fleet did not get ready:[/] {exc}", highlight=False)
        raise SystemExit(1) from None
