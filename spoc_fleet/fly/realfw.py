"""`fly --sim --arducopter PATH`: N real ArduCopter SITL firmwares flying on ONE JSBSim world, in lockstep.

The world (`spoc-fleet sim --backend ardupilot-json`, `sim_bridge.json_world`) holds every FINken and binds one
free UDP port per copter; each firmware (`spoc_fleet.fly.arducopter.ArduCopterSitl`, `--model JSON`, its own
working directory and free TCP ports) sends its servo outputs there (`--sim-port-out`). Each copter's agent
flies its firmware over MAVSDK on SERIAL2 (TELEM2, the companion port), the coordinator runs the mission as in
`fly --sim`. Until every agent is ready the world runs free (the firmware handles MAVLink only while its clock
runs: EKF, arming, take-off); from then on it stands at every control tick until every agent and the
coordinator answered (docs/fly.md, "Real firmware in the loop"). Each copter's file is loaded first on the bench (a
JSON world of this process, the load's reboot there), so the flight's firmwares boot from their eeprom at the flight
world's first frame: the same boot in every run.

Each firmware carries the genome's stock FINken file for its release (`genome_export.params`, the facts of
`copter-<major.minor>`), with what SITL needs as a user's SITL setup has it: ArduPilot's own SITL defaults
(copter.parm beside the binary, as ArduPilot's autotest loads them), rangefinders of TYPE 100 (SITL: the
readings come in the JSON reply as rng_1..rng_6). The export itself says quad-X (FRAME_CLASS 1, FRAME_TYPE 1), over
copter.parm's FRAME_TYPE 0 (plus). Names the binary does not have (its apm.pdef.xml) are left out and named.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.messages import SimControlMessage, sim_control_key
from spoc_fleet.core.fc_params import FIRMWARES as STOCK_FIRMWARES, FcParam, sim_copter_sysid

from .arducopter import ArduCopterBinary, ArduCopterSitl, SitlPorts, check_arducopter

log = logging.getLogger("spoc_fleet.fly.realfw")

RNGFND_TYPE_SITL = 100  # AP_RangeFinder_SITL: reads the simulator's rangefinder (the JSON reply's rng_N)
JSON_RANGEFINDERS = 6  # SIM_JSON.cpp's keytable has rng_1..rng_6; other instances would report "No Data" (TYPE 0)
SITL_DEFAULTS = "copter.parm"  # ArduPilot's Tools/autotest/default_params/copter.parm, beside the binary
PDEF_NAME = "apm.pdef.xml.gz"
WORLD_TRACE = "world-trace.csv"  # every copter's state at 10 Hz, boot included (kept in the run folder with --logs)
AGENT_NICE = 5  # the agents' work between two stands waits for nobody; the world's and the firmwares' does
FIRMWARE_SPEEDUP = 100.0  # the world paces; the firmware must never sleep on its own (SIM_JSON time_advance)


@dataclass(frozen=True)
class RealFirmware:
    """The binary, the facts its FINken file is built from, the names it has, what was decided and why."""

    binary: ArduCopterBinary
    facts: str  # "copter-4.7"
    names: frozenset[str] | None  # the binary's parameter names (its apm.pdef.xml), None when not known
    pdef: Path | None
    sitl_defaults: Path | None
    notes: tuple[str, ...] = ()
    reboot_names: frozenset[str] = frozenset()  # RebootRequired in its metadata: the load reboots for these


def pdef_names(path: Path, option: str = "--pdef") -> frozenset[str]:
    """Every parameter name of an ArduPilot apm.pdef.xml[.gz] (`spoc_fleet.core.pdef`, the one reader)."""
    from spoc_fleet.core.pdef import load_pdef

    return frozenset(load_pdef(path, option=option).params)


def resolve_firmware(path, pdef: Path | None = None) -> RealFirmware:
    """Check everything before anything starts: the binary, its release's facts, its metadata (--pdef, or the
    apm.pdef.xml.gz beside it). A binary with no facts file and no metadata is refused (SpocInputError)."""
    binary = check_arducopter(path)
    major_minor = ".".join(binary.release.split(".")[:2])
    facts = f"copter-{major_minor}"
    notes = []
    if pdef is None and (binary.path.parent / PDEF_NAME).exists():
        pdef = binary.path.parent / PDEF_NAME
        notes.append(f"parameter metadata: {pdef} (beside the binary)")
    if facts not in STOCK_FIRMWARES:
        known = ", ".join(STOCK_FIRMWARES)
        nearest = min(STOCK_FIRMWARES, key=lambda f: abs(float(f.split("-")[1]) - float(major_minor)))
        if pdef is None:
            raise SpocInputError("--arducopter", f"ArduCopter {binary.version} has no facts file here ({known}); give "
                                                 f"its parameter metadata with --pdef (apm.pdef.xml from "
                                                 f"Tools/autotest/param_metadata/param_parse.py)")
        notes.append(f"ArduCopter {binary.version}: no facts file, the FINken file of {nearest} is used with the "
                     f"names its metadata has")
        facts = nearest
    meta = None
    if pdef is not None:
        from spoc_fleet.core.pdef import load_pdef

        meta = load_pdef(Path(pdef))
    names = frozenset(meta.params) if meta is not None else None
    if not binary.is_release:
        if names is None:
            raise SpocInputError("--arducopter", f"ArduCopter {binary.version} is a development build: its parameters "
                                                 f"may differ from {facts}'s; give its metadata with --pdef "
                                                 f"(apm.pdef.xml from param_parse.py on its source)")
        notes.append(f"ArduCopter {binary.version} is a development build: the {facts} FINken file, limited to the "
                     f"names its metadata has")
    defaults = binary.path.parent / SITL_DEFAULTS
    return RealFirmware(binary, facts, names, Path(pdef) if pdef else None, defaults if defaults.exists() else None,
                        tuple(notes), meta.reboot_required() if meta is not None else frozenset())


def finken_params(genome, mission, fw: RealFirmware, sysid: int) -> tuple[list[FcParam], list[str], list[str]]:
    """The copter's stock FINken file as this SITL firmware holds it, the names left out (not in the binary) and
    the rangefinder instances SITL cannot serve (set to TYPE 0)."""
    from genome_export.params import build_parameters

    pset = build_parameters(genome, mission, "ardupilot", fw.facts, sysid=sysid)
    out, dropped, unserved = [], [], []
    for p in pset.params:
        m = re.fullmatch(r"RNGFND([1-9A])_TYPE", p.name)
        if m and p.value != 0:  # SITL's rangefinder reads rng_N of the JSON reply, which has rng_1..rng_6 only
            served = int(m.group(1), 16) <= JSON_RANGEFINDERS
            p = replace(p, value=float(RNGFND_TYPE_SITL if served else 0))
            if not served:
                unserved.append(f"RNGFND{m.group(1)}")
        g = re.fullmatch(r"RNGFND([1-9A])_(?!TYPE)\w+", p.name)
        if g and int(g.group(1), 16) > JSON_RANGEFINDERS:
            continue  # with TYPE 0 the firmware hides the instance's other parameters
        if fw.names is not None and p.name not in fw.names:
            dropped.append(p.name)
            continue
        out.append(p)
    # the ids last, as the exported file has them (a GCS loading the file keeps talking to the id it knew)
    out.sort(key=lambda p: p.name in ("MAV_SYSID", "SYSID_THISMAV", "MAV_GCS_SYSID", "SYSID_MYGCS"))
    return out, dropped, unserved


def arducopter_mission(m):
    """Real firmware boots as a real flight controller does: its EKF takes tens of seconds of sim time to use GPS
    (about 40 s here), more wall time on a loaded machine; the agents wait for health as long as a real fleet's
    coordinator waits for readiness (safety.coordinator_ready_fleet_s), not the simulated vehicle's 60 s."""
    sf = m.safety
    return m.with_changes(safety={"agent_health_timeout_s": max(sf.agent_health_timeout_s, sf.coordinator_ready_fleet_s)})


def param_file_text(params: list[FcParam]) -> str:
    from genome_export.params import format_value

    return "".join(f"{p.name},{format_value(p)}\n" for p in params)


def home_of_site() -> tuple[float, float, float, float]:
    """The JSBSim site (docs/simulation-jsbsim.md: Magdeburg) as SITL's --home lat,lng,alt,heading."""
    from sim_bridge.jsbsim.params import load_params

    site = load_params().site
    return (site.latitude_deg, site.longitude_deg, 50.0, 0.0)


def _load(sitl: ArduCopterSitl, path: Path, fw: RealFirmware):
    from spoc_fleet.core.param_load import load_param_file

    return load_param_file(sitl.pymavlink_url(0), path, reboot_names=fw.reboot_names, connect_timeout_s=120.0)


def _firmware(fw: RealFirmware, wd: Path, sim_port: int, wipe: bool, ports: SitlPorts | None = None) -> ArduCopterSitl:
    """One copter's SITL process (not started) on the JSON world's UDP port `sim_port`, free TCP ports (or `ports`)."""
    return ArduCopterSitl(fw.binary, wd, model="JSON:127.0.0.1",
                          defaults=[fw.sitl_defaults] if fw.sitl_defaults is not None else [],
                          speedup=FIRMWARE_SPEEDUP, home=home_of_site(), wipe=wipe, batch=True,
                          ports=replace(ports or SitlPorts.free(), sim_out=sim_port))


async def _load_on_the_bench(cfg, fw: RealFirmware, work_dir: Path, files: dict, kids, progress) -> tuple[list, list]:
    """Every copter's file loaded into a fresh firmware (wiped: a copter from the bench, system id 1, SITL's
    defaults) on a JSON world of this process, rebooted where the file needs it, then the firmwares stopped: their
    working folders keep the parameters (eeprom.bin). Returns the loads' reports and each firmware's
    AUTOPILOT_VERSION, read here on SERIAL0 so that nothing holds SERIAL0 in the flight (`autopilot_version`)."""
    import threading

    from sim_bridge.json_world import JsonWorld, JsonWorldRuntime

    n = cfg.copters
    quiet = logging.getLogger("sim_bridge.json_world")  # the load's reboot is expected here: not a warning to show
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    world = JsonWorld(cfg.genome, cfg.mission.with_changes(scenario={"swarm_size": n}), n, seed=cfg.seed, speed=0.0)
    rt = JsonWorldRuntime(world)
    th = threading.Thread(target=rt.run, name="bench-world", daemon=True)
    th.start()
    bench: list[ArduCopterSitl] = []
    loop = asyncio.get_running_loop()
    try:
        for i in range(n):
            wd = work_dir / f"firmware-{i}"
            wd.mkdir(parents=True, exist_ok=True)
            (wd / "finken.param").write_text(param_file_text(files[i]))
            sitl = _firmware(fw, wd, world.ports[i], wipe=True)
            bench.append(sitl.launch())
            kids.procs[f"bench-firmware-{i}"] = sitl.proc
        for s in bench:
            await loop.run_in_executor(None, s.wait_ports, 120.0)
        reports = await asyncio.gather(*(loop.run_in_executor(None, _load, s, work_dir / f"firmware-{i}" /
                                                              "finken.param", fw) for i, s in enumerate(bench)))
        for i, s in enumerate(bench):  # the reboot's process has opened its ports: the file is in its eeprom
            await loop.run_in_executor(None, s.wait_ports, 120.0)
            s.sysid = sim_copter_sysid(i)  # the file's MAV_SYSID, which it answers as now
        versions = await asyncio.gather(*(loop.run_in_executor(None, autopilot_version, s) for s in bench))
        return reports, versions
    finally:
        rt.stop()  # the world first: a firmware stopped under a running world is reported gone (an error line)
        await loop.run_in_executor(None, th.join, 10.0)
        for i, s in enumerate(bench):
            s.stop()
            kids.procs.pop(f"bench-firmware-{i}", None)
        rt.close()
        quiet.setLevel(level)


@dataclass
class FirmwareDeath:
    """A firmware that stopped mid-flight: its process exited (`status`), or it hangs (`how` "silent": the world had
    no physics frame from it for json_world.DEAD_AFTER_S of wall time)."""

    copter_id: int
    wall_s: float | None
    status: int | None
    sim_time_s: float | None
    how: str = "exited"


async def fly_sim_arducopter(cfg, fw: RealFirmware, work_dir: Path, progress=print, log_dir: Path | None = None,
                             on_pose=None):
    """Fly `cfg` (a launcher.SimFlight) with real firmware; returns the coordinator's FlightRecord with
    `firmware` (per copter: AUTOPILOT_VERSION, the parameter file, deaths) attached."""
    from spoc_fleet.core.bus import open_router

    from .coordinator import Coordinator
    from .launcher import Children, FaultInjector, _spoc, _wait_world, _watch, free_tcp_port

    n = cfg.copters
    files = {}
    dropped: list[str] = []
    unserved: list[str] = []
    for i in range(n):
        params, dropped, unserved = finken_params(cfg.genome, cfg.mission, fw, sim_copter_sysid(i))
        files[i] = params
    port = free_tcp_port()
    hub = f"tcp/127.0.0.1:{port}"
    kids = Children(log_dir)
    sitls: list[ArduCopterSitl] = []
    session = None
    deaths: list[FirmwareDeath] = []
    try:
        session = open_router([hub])
        # 1. the bench: each copter's FINken file loaded as a user loads it, on a world of this process that only
        # serves the load (over MAVLink in file order on SERIAL0, then a reboot for the names its metadata marks
        # RebootRequired); the firmwares then stop with the file in their eeprom.bin
        reports, versions = await _load_on_the_bench(cfg, fw, work_dir, files, kids, progress)
        progress(f"loaded each copter's FINken file over MAVLink ({len(files[0])} parameters"
                 + (f", rebooted for {', '.join(reports[0].reboot_required[:3])}..." if reports[0].reboot_required
                    else "") + f", {max(r.seconds for r in reports):.1f} s)")
        # 2. the flight: the world from sim time 0 and each firmware booting from that eeprom at its first frame, so
        # the boot is the same in every run (the load's wall-timed PARAM_SETs and reboot stay on the bench); each
        # agent's MAVLink goes through the world's relay to its firmware's SERIAL2, delivered while the clock stands
        fw_ports = [SitlPorts.free() for _ in range(n)]
        world_args = ["sim", "--backend", "ardupilot-json", "--json-free-ports", "--copters", n, "--genome",
                      cfg.genome_path, "--speed", cfg.speed, "--fleet", cfg.fleet, "--zenoh-connect", hub,
                      "--seed", cfg.seed, "--firmware", fw.facts, "--lockstep", "--lockstep-grace",
                      cfg.lockstep_grace_s, "--json-trace", work_dir / WORLD_TRACE,
                      "--json-relay", ",".join(str(p.serial2) for p in fw_ports)]
        if cfg.mission_path is not None:
            world_args += ["--mission", cfg.mission_path]
        world = kids.start("world", _spoc(*world_args))
        ports = [int(u.rsplit(":", 1)[1]) for u in await _wait_world(world, n, 120.0)]  # "json udp 127.0.0.1:P"
        relays = [u.split()[1] for u in await _wait_world(world, n, 120.0, "relay ")]  # "tcp 127.0.0.1:R (...)"
        for i in range(n):
            sitls.append(_firmware(fw, work_dir / f"firmware-{i}", ports[i], wipe=False, ports=fw_ports[i]).launch())
            sitls[-1].sysid = sim_copter_sysid(i)  # its eeprom says so (MAV_SYSID); not on its command line
            kids.procs[f"firmware-{i}"] = sitls[-1].proc  # faults (kill-firmware) and the exit watcher see it
        progress(f"world: {n} JSBSim FINkens for {n} ArduCopter {fw.binary.version} SITL (JSON), Zenoh hub {hub}, "
                 f"speed {cfg.speed:g} (lockstep once the copters are ready)")
        loop = asyncio.get_running_loop()
        for s in sitls:
            await loop.run_in_executor(None, s.wait_ports, 120.0)
        for i, s in enumerate(sitls):
            args = ["agent", "--connection", f"tcpout://{relays[i]}", "--copter-id", i, "--sysid",
                    sim_copter_sysid(i), "--genome", cfg.genome_path, "--fleet", cfg.fleet, "--zenoh-connect", hub,
                    "--speed", 1, "--ranges", cfg.ranges_source, "--lockstep", "--lockstep-join", "preflight",
                    "--test-faults",
                    "--firmware", fw.facts]
            if cfg.mission_path is not None:
                args += ["--mission", cfg.mission_path]
            if log_dir is not None:
                args.append("--verbose")
            kids.start(f"agent-{i}", _spoc(*args), batch=True, nice=AGENT_NICE)  # it and its mavsdk_server never
            #                                                                   preempt the world or a firmware
        progress(f"agents: {n} processes (MAVSDK on each firmware's SERIAL2)")
        coord = Coordinator(session, cfg.fleet, list(range(n)), cfg.genome, cfg.mission, speed=cfg.speed,
                            duration_s=cfg.duration_s, leader_id=0, expected_params=files, progress=progress,
                            on_pose=on_pose, lockstep=True)
        faults = FaultInjector(kids, cfg)
        coord.on_tick = faults.due
        watcher = asyncio.create_task(_watch(kids, coord, cfg, None))
        fw_watch = asyncio.create_task(_watch_firmware(sitls, coord, deaths))
        try:
            record = await coord.fly(ready_timeout_s=cfg.mission.safety.coordinator_ready_fleet_s)
        finally:
            for t in (watcher, fw_watch):
                t.cancel()
            await asyncio.gather(watcher, fw_watch, return_exceptions=True)
        for i, t_s in coord.firmware_silent.items():  # alive but silent (hung): stopped as surely as one that exited
            if i not in {d.copter_id for d in deaths}:
                deaths.append(FirmwareDeath(i, None, None, t_s, "silent"))
        record.firmware = {"binary": str(fw.binary.path), "version": fw.binary.version, "git_hash": fw.binary.git_hash,
                           "facts": fw.facts, "pdef": str(fw.pdef) if fw.pdef else None, "notes": list(fw.notes),
                           "left_out": dropped, "rangefinders_off": unserved, "deaths": [d.__dict__ for d in deaths],
                           "autopilot_version": dict(enumerate(versions))}
        return record
    finally:
        _land_agents(kids)  # Ctrl-C in the air: the agents land on SIGTERM while firmware, world and bus still run
        if session is not None:
            session.close()
        for s in sitls:
            s.stop()
        kids.stop()


AGENT_LAND_GRACE_S = 90.0  # wall: for an agent told to stop in the air to land its copter and exit


def _land_agents(kids) -> None:
    """SIGTERM to the agents still running (an agent in the air lands first, then exits) and wait for them."""
    import signal

    agents = [p for name, p in kids.procs.items() if name.startswith("agent-") and p.poll() is None]
    for p in agents:
        try:
            p.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass
    end = time.monotonic() + AGENT_LAND_GRACE_S
    for p in agents:
        try:
            p.wait(max(0.0, end - time.monotonic()))
        except Exception:  # still running: Children.stop() kills it
            pass


async def _watch_firmware(sitls, coord, deaths: list) -> None:
    """A firmware process that exits mid-flight: an error event naming the copter and the sim time."""
    seen = set()
    t0 = time.monotonic()
    while True:
        for i, s in enumerate(sitls):
            if i not in seen and s.proc is not None and s.proc.poll() is not None:
                seen.add(i)
                now = coord.now_s()
                deaths.append(FirmwareDeath(i, round(time.monotonic() - t0, 2), s.proc.returncode, now))
                coord.pub.put(sim_control_key(coord.fleet), SimControlMessage(  # the world stops waiting for it
                    time_s=max(now, 0.0), source=coord.run_id, firmware_gone=(i,)))
                coord.log_event(f"firmware-{i}", f"ArduCopter SITL of copter {i} exited with status "
                                                 f"{s.proc.returncode} at sim time {now:.2f} s: {s.tail(3)}", "error")
        await asyncio.sleep(0.2)


VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}  # FIRMWARE_VERSION_TYPE


def autopilot_version(sitl: ArduCopterSitl, timeout_s: float = 60.0) -> dict:
    """AUTOPILOT_VERSION as the firmware reports it on SERIAL0 (MAV_CMD_REQUEST_MESSAGE 148, asked every second
    until it answers): {"version": "4.7.0", "type": "dev", "git": "90700977"} or {"error": ...}. On the bench only:
    at --speedup > 1 SITL's main loop waits while SERIAL0's kernel send queue holds 1024 bytes or more (ArduPilot
    libraries/AP_HAL_SITL/SITL_State.cpp, wait_clock), so a client on SERIAL0 that stops reading in the flight would
    stop that firmware's clock; the flight's processes run the same binary (the agents report what they read)."""
    from pymavlink import mavutil

    try:
        m = mavutil.mavlink_connection(sitl.pymavlink_url(0), source_system=254, source_component=190)
    except OSError as exc:
        return {"error": str(exc)}
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m.mav.command_long_send(1 if sitl.sysid is None else sitl.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
            msg = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=1.0)
            if msg is not None:
                v = msg.flight_sw_version
                git = bytes(msg.flight_custom_version).rstrip(b"\0").decode(errors="replace")
                return {"version": f"{v >> 24 & 255}.{v >> 16 & 255}.{v >> 8 & 255}",
                        "type": VERSION_TYPES.get(v & 255, str(v & 255)), "git": git}
        return {"error": f"no AUTOPILOT_VERSION within {timeout_s:g} s"}
    finally:
        m.close()
