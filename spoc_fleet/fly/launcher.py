"""`spoc-fleet fly --sim`: start the world, one agent process per copter and the coordinator; fly; tear down.

Children run in their own sessions (a Ctrl-C reaches only us, and we stop them in order) and die
with us even on SIGKILL (PR_SET_PDEATHSIG). The coordinator's session is a Zenoh router on a free
loopback port (a ground station's role); the world and the agents connect to it. Faults can be
injected for tests and experiments.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from spoc_fleet.core.choices import FAULT, FAULTS
from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE, sim_copter_sysid
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission
from spoc_fleet.lifecycle import preexec_batch_die_with_parent, preexec_die_with_parent

from ..core.bus import open_router
from .coordinator import Coordinator, FleetNotReady

log = logging.getLogger("spoc_fleet.fly")
FAULT_RE = re.compile(rf"^({'|'.join(map(re.escape, FAULTS))}):(\d+)@([0-9.]+)$")  # the kinds: core.choices.FAULT
AGENT_EXIT_GRACE_S = 60.0  # wall: for a landed agent to close its links and exit (an emulated CPU is slow)
GARBAGE = (b"", b"\x00\xff\xfe", b"{not json", b"[1, 2, 3]", b'{"schema": "spoc.ranges/9"}',
           b'{"schema": "spoc.ranges/1", "copter_id": -4}', b'{"schema": "spoc.command/1", "command": "selfdestruct"}')


@dataclass(frozen=True)
class Fault:
    """Something that goes wrong on purpose, `at_s` mission seconds after the start of the swarm phase."""

    kind: str  # core.choices.FAULTS (what each does: its row)
    copter_id: int
    at_s: float


def parse_fault(text: str, n_copters: int, ids: list[int] | None = None) -> Fault:
    """`ids`: the fleet's copter ids (rehearsal), else copters 0..n_copters-1."""
    m = FAULT_RE.match(text)
    if not m:
        real = ", ".join(n for n, k in FAULT.items() if k.needs_firmware)
        raise SpocInputError("--fault", f"must look like KIND:ID@T, e.g. kill-agent:2@10, KIND one of "
                                        f"{', '.join(FAULTS)} ({real} with --arducopter) (got {text!r})")
    f = Fault(m.group(1), int(m.group(2)), float(m.group(3)))
    if ids is not None:
        if f.copter_id not in ids:
            raise SpocInputError("--fault", f"copter {f.copter_id} is not in the fleet (ids: {ids})")
    elif not 0 <= f.copter_id < n_copters:
        raise SpocInputError("--fault", f"copter {f.copter_id} is not in 0..{n_copters - 1}")
    return f


@dataclass
class SimFlight:
    genome: Genome
    genome_path: Path
    mission: Mission
    mission_path: Path | None
    copters: int = 7
    duration_s: float | None = None
    speed: float = 1.0
    seed: int = 0
    autopilot: str = "ardupilot"
    faults: list[Fault] = field(default_factory=list)
    param_overrides: list[str] = field(default_factory=list)  # "copter:NAME=VALUE" on the sim vehicles
    fleet: str = "sim"
    ranges_source: str = "zenoh"  # or "mavlink": the agents read the vehicles' DISTANCE_SENSOR messages
    # how an agent process starts (default: this interpreter, `-m spoc_fleet`); e.g. another venv's
    # `spoc-fleet` to fly agents from a companion (base-only) install against this machine's world
    agent_command: tuple[str, ...] = ()
    lockstep: bool = True  # sim time is the only clock: the world waits at every tick for every answer
    lockstep_grace_s: float = 10.0  # wall seconds an agent may take for one tick before it is a fault
    firmware: str = DEFAULT_FIRMWARE  # ArduPilot identity: the exported file the vehicles serve and preflight checks


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_base(n: int) -> int:
    """A base port with n free UDP ports above it (the copters' MAVLink client ports)."""
    import random

    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        base = rnd.randrange(20000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("0.0.0.0", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port range on this machine")


class Children:
    """The processes of a flight; stop() ends them all, politely then firmly."""

    def __init__(self, log_dir: Path | None = None):
        self.procs: dict[str, subprocess.Popen] = {}
        self.log_dir = log_dir
        self._logs = []

    def start(self, name: str, argv: list[str], cwd: Path | None = None, batch: bool = False,
              nice: int = 0) -> subprocess.Popen:
        err = subprocess.PIPE if self.log_dir is None else open(self.log_dir / f"{name}.log", "wb")
        if err is not subprocess.PIPE:
            self._logs.append(err)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, cwd=cwd,
                             start_new_session=True, env=env,
                             preexec_fn=functools.partial(preexec_batch_die_with_parent, nice) if batch
                             else preexec_die_with_parent)
        self.procs[name] = p
        return p

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def kill(self, name: str) -> None:
        p = self.procs.get(name)
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGKILL)

    def stop(self, grace_s: float = 5.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for f in self._logs:
            f.close()
        for p in self.procs.values():
            for s in (p.stdout, p.stderr):
                if s is not None:
                    s.close()


def _spoc(*args) -> list[str]:
    return [sys.executable, "-m", "spoc_fleet", *map(str, args)]


async def _wait_world(proc: subprocess.Popen, n: int, timeout_s: float, prefix: str = "copter ") -> list[str]:
    """Read the world's stdout until it printed its n copter URLs (lines `<prefix><i>: <url>`)."""
    loop = asyncio.get_running_loop()
    urls: list[str] = []
    end = time.monotonic() + timeout_s
    while len(urls) < n:
        left = end - time.monotonic()
        if left <= 0 or proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace")[-2000:] if proc.stderr and proc.poll() is not None else ""
            raise RuntimeError(f"the sim world did not start ({len(urls)} of {n} copters up): {err}")
        line = await asyncio.wait_for(loop.run_in_executor(None, proc.stdout.readline), left)
        text = line.decode(errors="replace").strip()
        if text.startswith(prefix):
            urls.append(text.split(": ", 1)[1])
    return urls


async def agents_up(coord: Coordinator, kids: Children, progress=print) -> float:
    """Wait until every agent process has said it is there (its first status message reached the coordinator),
    however long its start-up takes (imports, a slow or emulated CPU): start-up is never inside a timeout; the
    coordinator's budgets start after it (`Coordinator.fly(until_up=...)`). It ends with FleetNotReady only when
    an agent process exits first. Returns the wall seconds it took."""
    t0 = time.monotonic()
    while not all(t.status is not None for t in coord.tracks.values()):
        dead = {n: c for n, c in kids.exited().items() if n.startswith("agent-")}
        if dead:
            raise FleetNotReady(", ".join(f"{n} exited with status {c} before it came up"
                                          for n, c in sorted(dead.items())))
        await asyncio.sleep(0.1)
    progress(f"agents up after {time.monotonic() - t0:.1f} s (first status of each)")
    return time.monotonic() - t0


def flown_firmware(cfg) -> str:
    """The firmware the simulated copters of `cfg` (its autopilot and firmware) serve: the identity's rule."""
    from sim_bridge.mavlink.identity import IDENTITIES

    return IDENTITIES[cfg.autopilot].flown_firmware(cfg.firmware)


def expected_sim_params(cfg: SimFlight, sysids: dict[int, int] | None = None):
    """What preflight expects of each simulated copter: the whole exported file for its system id.

    `sysids`: coordinator copter id -> MAVLink system id (a rehearsal: the fleet's ids); default the sim's rule,
    copter i is `sim_copter_sysid(i)`."""
    from genome_export.params import genome_parameters

    if flown_firmware(cfg) == "spoc-fork":
        return genome_parameters(cfg.genome, cfg.mission, "spoc-fork")
    if sysids is None:
        sysids = {i: sim_copter_sysid(i) for i in range(cfg.copters)}
    return {cid: genome_parameters(cfg.genome, cfg.mission, "ardupilot", cfg.firmware, sysid=sysid)
            for cid, sysid in sysids.items()}


async def fly_sim(cfg: SimFlight, progress=print, log_dir: Path | None = None, on_pose=None):
    """Fly the scenario in simulation; returns the coordinator's FlightRecord."""

    n = cfg.copters
    port = free_tcp_port()
    base = free_udp_base(n)
    hub = f"tcp/127.0.0.1:{port}"
    kids = Children(log_dir)
    session = None
    try:
        session = open_router([hub])  # the coordinator's session is the fleet's router
        world_args = ["sim", "--copters", n, "--genome", cfg.genome_path, "--base-port", base, "--speed", cfg.speed,
                      "--fleet", cfg.fleet, "--zenoh-connect", hub, "--seed", cfg.seed, "--autopilot", cfg.autopilot,
                      "--firmware", cfg.firmware]
        if cfg.mission_path is not None:
            world_args += ["--mission", cfg.mission_path]
        if cfg.lockstep:
            world_args += ["--lockstep", "--lockstep-grace", cfg.lockstep_grace_s]
        for o in cfg.param_overrides:
            world_args += ["--param-override", o]
        world = kids.start("world", _spoc(*world_args))
        progress(f"world: {n} JSBSim FINkens, MAVLink from UDP {base}, Zenoh hub {hub}, speed {cfg.speed:g}"
                 + (" (lockstep)" if cfg.lockstep else ""))
        await _wait_world(world, n, 120.0)
        for i in range(n):
            args = ["agent", "--connection", f"udpin://0.0.0.0:{base + i}", "--copter-id", i,
                    "--sysid", sim_copter_sysid(i), "--genome",
                    cfg.genome_path, "--fleet", cfg.fleet, "--zenoh-connect", hub,
                    "--speed", 1 if cfg.lockstep else cfg.speed,  # lockstep: the world's ticks are the clock
                    "--ranges", cfg.ranges_source] + (["--lockstep"] if cfg.lockstep else []) + ["--test-faults"] \
                + ["--firmware", flown_firmware(cfg)]
            if cfg.mission_path is not None:
                args += ["--mission", cfg.mission_path]
            argv = [*cfg.agent_command, *map(str, args)] if cfg.agent_command else _spoc(*args)
            kids.start(f"agent-{i}", argv)
        progress(f"agents: {n} processes (MAVSDK offboard acceleration)")
        coord = Coordinator(session, cfg.fleet, list(range(n)), cfg.genome, cfg.mission, speed=cfg.speed,
                            duration_s=cfg.duration_s, leader_id=0,
                            expected_params=expected_sim_params(cfg),
                            progress=progress, on_pose=on_pose, lockstep=cfg.lockstep)
        faults = FaultInjector(kids, cfg)
        if cfg.lockstep:
            coord.on_tick = faults.due  # at sim-time instants, from the coordinator's tick
        watcher = asyncio.create_task(_watch(kids, coord, cfg, None if cfg.lockstep else faults))
        try:
            record = await coord.fly(until_up=lambda: agents_up(coord, kids, progress))
        finally:
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)
        return record
    finally:
        if session is not None:
            session.close()
        kids.stop()


class FaultInjector:
    """The `--fault`s, each `at_s` mission seconds after the start command (sim time in lockstep)."""

    def __init__(self, kids: Children, cfg: SimFlight):
        self.kids, self.cfg = kids, cfg
        self.pending = sorted(cfg.faults, key=lambda f: f.at_s)
        self.start_s = None

    def due(self, coord: Coordinator) -> None:
        if self.start_s is None and "start" in coord.commands_sent:
            self.start_s = coord.now_s()
        while self.pending and self.start_s is not None and coord.now_s() - self.start_s >= self.pending[0].at_s:
            self._inject(coord, self.pending.pop(0))

    def _inject(self, coord: Coordinator, f: Fault) -> None:
        kids, cfg = self.kids, self.cfg
        coord.log_event("fault", f"{f.kind} copter {f.copter_id} at {f.at_s:g} s", "warning")
        if f.kind == "kill-agent":
            kids.kill(f"agent-{f.copter_id}")
        elif f.kind in ("kill-firmware", "freeze-firmware"):  # fly --sim --arducopter: its ArduCopter SITL process
            proc = kids.procs.get(f"firmware-{f.copter_id}")
            if proc is None:
                coord.log_event("fault", f"{f.kind} needs --arducopter (real firmware processes)", "warning")
            elif f.kind == "kill-firmware":
                kids.kill(f"firmware-{f.copter_id}")
            elif proc.poll() is None:
                proc.send_signal(signal.SIGSTOP)  # hangs until the end (ArduCopterSitl.stop kills it)
        elif f.kind == "freeze-agent":
            proc = kids.procs.get(f"agent-{f.copter_id}")
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGUSR1)  # the agent's handler blocks its event loop
        elif f.kind == "garbage":
            from spoc_fleet.core.messages import command_key, heartbeat_key, ranges_key, status_key

            keys = [ranges_key(cfg.fleet, f.copter_id), status_key(cfg.fleet, f.copter_id),
                    command_key(cfg.fleet), heartbeat_key(cfg.fleet), f"spoc/{cfg.fleet}/copter/x/ranges"]
            for key in keys:
                for payload in GARBAGE:
                    coord.session.put(key, payload)
        elif f.kind == "mute-ranges":
            from spoc_fleet.core.messages import SimControlMessage, sim_control_key

            coord.pub.put(sim_control_key(cfg.fleet), SimControlMessage(
                time_s=coord.now_s(), source=coord.run_id, mute_ranges=(f.copter_id,)))


async def _watch(kids: Children, coord: Coordinator, cfg: SimFlight, faults: FaultInjector | None) -> None:
    """Report children that exit; without lockstep also inject the faults (wall-clock mission time)."""
    reported: set[str] = set()
    while True:
        for name, code in kids.exited().items():
            if name not in reported:
                reported.add(name)
                level = "info" if code == 0 else "error"
                coord.log_event(name, f"process exited with status {code}", level)
        if faults is not None:
            faults.due(coord)
        await asyncio.sleep(0.1)


# ---- the dress rehearsal of a real fleet ------------------------------------------------------------------------
@dataclass
class Rehearsal:
    """`spoc-fleet rehearse`: a real (secure) fleet file flown on this machine, every part as deployed."""

    fleet_path: Path
    genome: Genome
    genome_path: Path
    mission: Mission
    mission_path: Path
    duration_s: float | None = None
    seed: int = 0
    autopilot: str = "ardupilot"
    faults: list[Fault] = field(default_factory=list)  # copter ids are the fleet's
    param_overrides: list[str] = field(default_factory=list)  # "ID:NAME=VALUE", ID the fleet's copter id
    firmware: str = DEFAULT_FIRMWARE  # what the simulated flight controllers run and the bundles are made for
    on_router: object = None  # called with the router endpoint once it accepts connections (tests: intruders)
    link: str = "serial"  # each copter's MAVLink link: a pty serial line (as on a FINken) or "udp" (the world's port)
    # the argv prefix each agent's unit ExecStart runs under, as is (its own spoc-fleet binary); default: this
    # interpreter for the unit's binary. E.g. .ci/arm64_root.py's runner: the agent in an emulated arm64 root
    agent_wrapper: tuple[str, ...] = ()
    # real ArduCopter SITL instances (started by the caller, they outlive the mission) in place of the JSBSim world
    sitl: object = None  # spoc_fleet.fly.sitl_fleet.SitlFleet
    reboot_names: frozenset[str] = frozenset()  # parameters the firmware applies at boot only (its apm.pdef.xml)
    pdef: object = None  # spoc_fleet.core.pdef.Pdef: the bundles' stock files for exactly that firmware


def bundle_parameters(bundle_dir: Path):
    """The stock parameters a bundle carries (its QGC file names every MAV_PARAM_TYPE), as preflight compares them."""
    from genome_export.bundle import FILES
    from genome_export.params import parse_param_text
    from spoc_fleet.core.fc_params import FcParam

    path = Path(bundle_dir) / FILES["stock_qgc"]
    return [FcParam(name, value, mav_type) for name, (value, mav_type) in
            parse_param_text(path.read_text(encoding="utf-8"), str(path)).items()]


def systemd_argv(unit_text: str) -> tuple[list[str], Path]:
    """ExecStart and WorkingDirectory of a bundle's systemd unit (the way systemd would start the agent)."""
    import shlex

    exec_start = cwd = None
    for line in unit_text.splitlines():
        if line.startswith("ExecStart="):
            exec_start = shlex.split(line.removeprefix("ExecStart="))
        elif line.startswith("WorkingDirectory="):
            cwd = Path(line.removeprefix("WorkingDirectory="))
    if not exec_start or cwd is None:
        raise RuntimeError("the bundle's unit has no ExecStart or WorkingDirectory")
    return exec_start, cwd


async def _router_ready(proc: subprocess.Popen, timeout_s: float) -> str:
    loop = asyncio.get_running_loop()
    line = await asyncio.wait_for(loop.run_in_executor(None, proc.stdout.readline), timeout_s)
    text = line.decode(errors="replace").strip()
    if not text.startswith("router listening on"):
        err = proc.stderr.read().decode(errors="replace")[-2000:] if proc.stderr else ""
        raise RuntimeError(f"the fleet's router did not start: {text} {err}")
    return text


async def rehearse(cfg: Rehearsal, progress=print, log_dir: Path | None = None, work_dir: Path | None = None,
                   on_pose=None):
    """The router (`spoc-fleet router`), the world (JSBSim copters) behind one pty serial link per copter, one
    agent per copter started from its own bundle exactly as its systemd unit would, and the coordinator with
    the fleet's [coordinator] credentials: mutual TLS, user/password and the ACL on every link. Wall time
    (the agents run as on hardware, speed 1). Returns the coordinator's FlightRecord."""
    import tempfile

    from genome_export.bundle import DEFAULT_SPOC_FLEET_BIN, FILES, write_bundle
    from spoc_fleet.core.fleet import load_fleet, read_secret

    from spoc_fleet.core.bus import open_bus
    from .serial_link import PtyRelay

    fleet = load_fleet(cfg.fleet_path)
    base_dir = cfg.fleet_path.resolve().parent
    ids = [c.id for c in fleet.copter]
    n = len(ids)
    work = Path(work_dir or tempfile.mkdtemp(prefix="spoc-rehearse-"))
    port = free_tcp_port()
    ep = f"tls/127.0.0.1:{port}"
    kids = Children(log_dir)
    relays: list[PtyRelay] = []
    session = None
    sitl = cfg.sitl
    try:
        router = kids.start("router", _spoc("router", "--fleet", cfg.fleet_path, "--listen", ep))
        progress(await _router_ready(router, 60.0))
        if sitl is None:
            udp = free_udp_base(n)
            world_args = ["sim", "--copters", n, "--genome", cfg.genome_path, "--base-port", udp, "--speed", 1,
                          "--no-zenoh", "--seed", cfg.seed, "--autopilot", cfg.autopilot, "--mission",
                          cfg.mission_path, "--firmware", cfg.firmware,
                          "--sysids", ",".join(map(str, ids))]  # each copter its fleet id
            for o in cfg.param_overrides:  # fleet copter id -> the world's index
                cid, rest = o.split(":", 1)
                world_args += ["--param-override", f"{ids.index(int(cid))}:{rest}"]
            world = kids.start("world", _spoc(*world_args))
            await _wait_world(world, n, 120.0)
            if cfg.link == "udp":
                links = [f"udpin://0.0.0.0:{udp + j}" for j in range(n)]
                progress(f"world: {n} JSBSim FINkens, MAVLink on UDP {udp}..{udp + n - 1}")
            else:
                relays = [PtyRelay(udp + j) for j in range(n)]
                links = [r.connection for r in relays]
                progress(f"world: {n} JSBSim FINkens, each on a serial link "
                         f"({', '.join(r.slave_path for r in relays)})")
            from spoc_fleet.core.episode import formation

            homes = formation(n, cfg.mission)[:, :2]  # where the world put each copter: its take-off place
        else:  # each SITL stands at its place in the fleet's frame; the agent opens its TELEM2 (SERIAL2)
            homes = [sitl.copters[cid].home_ne_m for cid in ids]
            links = [sitl.url(cid) for cid in ids]
        # the fleet as deployed, but its router on loopback and each copter on its link
        local = fleet.model_copy(update={
            "zenoh": fleet.zenoh.model_copy(update={"connect": [ep]}),
            "copter": tuple(c.model_copy(update={"connection": link, "home_ne_m": tuple(map(float, h))})
                            for c, link, h in zip(fleet.copter, links, homes))})
        for cid in ids:
            write_bundle(cfg.genome, cfg.mission, local, cid, work / f"bundle-{cid}", source=str(cfg.genome_path),
                         date="rehearsal", install_dir=str((work / f"bundle-{cid}").resolve()),
                         spoc_fleet_bin=DEFAULT_SPOC_FLEET_BIN, fleet_base=base_dir, firmware=flown_firmware(cfg),
                         pdef=cfg.pdef, sitl=sitl is not None)  # SITL simulates only two of the I2C sonars
        if sitl is not None:  # the user's step before flying: each flight controller gets its bundle's file
            await _load_sitls(sitl, ids, work, cfg.reboot_names, progress)
        for cid in ids:
            bdir = work / f"bundle-{cid}"
            argv, cwd = systemd_argv((bdir / FILES["unit"]).read_text())
            kids.start(f"agent-{cid}", [*cfg.agent_wrapper, *argv] if cfg.agent_wrapper
                       else [*_spoc(), *argv[1:]], cwd=cwd)  # default: this interpreter for the unit's binary
        progress(f"agents: {n} processes, each `spoc-fleet agent --config <its bundle>/agent.toml` (TLS, auth)")
        if cfg.on_router is not None:
            cfg.on_router(ep)
        zs, pw_file = local.coordinator_zenoh()
        session = open_bus(zs, password=read_secret(base_dir / pw_file, "coordinator.password_file")
                           if pw_file else None, base=base_dir)
        flight = SimFlight(genome=cfg.genome, genome_path=cfg.genome_path, mission=cfg.mission,
                           mission_path=cfg.mission_path, copters=n, faults=cfg.faults, fleet=fleet.name, lockstep=False,
                           autopilot=cfg.autopilot, firmware=cfg.firmware)
        if sitl is None:
            expected = expected_sim_params(flight, {cid: cid for cid in ids})  # a fleet's copter id is its system id
        else:  # preflight: every copter holds exactly the file its user loaded
            expected = {cid: bundle_parameters(work / f"bundle-{cid}") for cid in ids}
        coord = Coordinator(session, fleet.name, ids, cfg.genome, cfg.mission, speed=1.0, duration_s=cfg.duration_s,
                            leader_id=ids[0], expected_params=expected, progress=progress, on_pose=on_pose)
        watcher = asyncio.create_task(_watch(kids, coord, flight, FaultInjector(kids, flight)))  # wall-clock faults
        try:
            record = await coord.fly(ready_timeout_s=cfg.mission.safety.coordinator_ready_rehearsal_s,
                                     until_up=lambda: agents_up(coord, kids, progress))
        finally:
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)
        if relays:
            record.serial_bytes = {cid: r.bytes for cid, r in zip(ids, relays)}
        # a landed agent ends by itself, exit 0 (as systemd would see it); None: still running, stopped below
        end = time.monotonic() + AGENT_EXIT_GRACE_S
        while time.monotonic() < end and any(kids.procs[f"agent-{cid}"].poll() is None for cid in ids):
            await asyncio.sleep(0.1)
        record.agent_exit = {cid: kids.procs[f"agent-{cid}"].poll() for cid in ids}
        return record
    finally:
        if session is not None:
            session.close()
        kids.stop()
        for r in relays:
            r.close()
        if work_dir is None:
            import shutil

            shutil.rmtree(work, ignore_errors=True)


async def _load_sitls(sitl, ids, work: Path, reboot_names, progress) -> None:
    """Each SITL copter gets its bundle's stock file as a ground station loads it, then every one must be ready to
    arm. The MAVLink work runs in a thread; on Ctrl-C the instances stop, so that thread fails at once."""
    from genome_export.bundle import FILES
    from spoc_fleet.core.param_load import ParamLoadError

    from .coordinator import FirmwareMismatch, FirmwareReport, FleetNotReady, PreflightRefused

    loop = asyncio.get_running_loop()
    cid = None
    try:
        for cid in ids:
            await loop.run_in_executor(None, lambda cid=cid: sitl.load(
                cid, work / f"bundle-{cid}" / FILES["stock_params"], reboot_names, progress))
        await loop.run_in_executor(None, lambda: sitl.wait_ready(progress=progress))
    except asyncio.CancelledError:
        sitl.stop()
        raise
    except ParamLoadError as exc:  # the flight controller did not take its file: preflight's verdict (exit 3)
        text = f"preflight refused: copter {cid}'s flight controller did not take its bundle's " \
               f"{FILES['stock_params']}: {exc}"
        missing = {f.name: () for f in exc.report.failures if f.missing}
        if missing:  # names the firmware does not have: the bundle was made for another firmware
            raise FirmwareMismatch(text, (text,), (FirmwareReport(cid, "", missing),)) from None
        raise PreflightRefused(text) from None
    except (RuntimeError, TimeoutError, OSError) as exc:  # a firmware that died or never got ready (exit 1)
        raise FleetNotReady(str(exc)) from None
