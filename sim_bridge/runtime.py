"""The standalone world: lockstep physics, one MAVLink vehicle per copter, ranges and poses on Zenoh.

One thread does everything, in this order each physics step: step the world, sample the ranges when
the sonar update is due (sim time), publish ranges / poses, let every vehicle send what is due. Between
steps it waits on all vehicle sockets (`select`) until the next step's wall deadline, so commands are
handled as they arrive. `speed` k paces sim time at k x wall time; k = 0 runs as fast as possible.
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from spoc_fleet.core.choices import check_choice
from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE, sim_copter_sysid
from spoc_fleet.core.firmware import FIRMWARE
from spoc_fleet.core.rangefinders import check_firmware, rangefinder_instances
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.messages import PoseMessage, check_fleet_name
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.episode import collided_now

from spoc_fleet.core.episode import formation
from .mavlink import IDENTITIES, MavlinkVehicle, ParamTable
from .mavlink.params import genome_params, stock_params
from .ranges import RangeService

log = logging.getLogger("sim_bridge.runtime")

LATE_RESYNC_S = 0.25  # further behind the wall clock than this: stop catching up, slip the clock


@dataclass(frozen=True)
class SimConfig:
    """How the standalone world runs (the `spoc-fleet sim` options)."""

    n_copters: int = 7
    autopilot: str = "ardupilot"
    base_port: int = 14540
    speed: float = 1.0
    fleet: str = "sim"
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh: bool = True
    seed: int = 0
    physics_rate_hz: float = 200.0
    pose_rate_hz: float = 10.0
    target_host: str = "127.0.0.1"
    bind_host: str = "0.0.0.0"
    initial_positions_ned: tuple = field(default=None)  # (C, 3); None: the mission's formation on the ground
    param_overrides: tuple[tuple[int, str, float], ...] = ()  # (copter, name, value): a misconfigured FC, for tests
    lockstep: bool = False  # stand at every control tick until the agents (and the coordinator) answered it
    lockstep_coordinator: bool = True  # the coordinator is a participant too
    lockstep_grace_s: float = 10.0  # wall seconds a participant may take to answer one tick
    firmware: str = DEFAULT_FIRMWARE  # ArduPilot identity: whose stock FINken file the vehicles serve
    sysids: tuple[int, ...] = ()  # MAVLink system id per copter; () = the sim's rule (copter i is i + 1)

    def sysid(self, i: int) -> int:
        """Copter i's MAVLink system id: `sysids` (a rehearsal flies its fleet's ids), else `sim_copter_sysid`."""
        return int(self.sysids[i]) if self.sysids else sim_copter_sysid(i)


def default_world_factory():
    from .world import World

    return World


class SimRuntime:
    """The world with its MAVLink vehicles and Zenoh publisher. Use as a context manager, or call close()."""

    def __init__(self, genome: Genome, mission: Mission, config: SimConfig = SimConfig(), world_factory=None):
        check_choice(config.autopilot, "autopilot", IDENTITIES)
        check_fleet_name(config.fleet)
        self.genome, self.mission, self.config = genome, mission, config
        self.source = uuid.uuid4().hex[:12]
        n = config.n_copters
        init = (np.asarray(config.initial_positions_ned, float) if config.initial_positions_ned is not None
                else _ground_formation(n, mission))
        # one generator per run, drawn as the jsbsim backend draws it: the world's gust seed, then the sonar noise
        rng = np.random.default_rng(int(config.seed))
        world_cls = world_factory or default_world_factory()
        self.world = world_cls(genome, mission, n_copters=n, seed=int(rng.integers(2**63)),
                               physics_rate_hz=config.physics_rate_hz, initial_positions_ned=init)
        self.ranges = RangeService(genome, mission, n, rng, self.source)
        identity = IDENTITIES[config.autopilot]
        sensors = [(i, s.yaw_rad, math.radians(s.fov_deg), s.range_m)
                   for i, s in enumerate(genome.sensors) if s.enabled]
        check_firmware(config.firmware)
        fw = identity.flown_firmware(config.firmware)  # PX4 always serves the fork's file
        stock = FIRMWARE[fw].stock
        fork = None if stock else genome_params(genome, mission)
        # spoc-fork firmware: the firmware's own defaults first, so the exported parameters and the identity's override them
        firmware = [] if stock else identity.firmware_defaults()
        instances = rangefinder_instances(genome, fw)
        alt = mission.scenario.takeoff_altitude_m
        self.vehicles: list[MavlinkVehicle] = []
        self.session = None
        self.bus = None
        self.gate = None
        if config.lockstep:
            _warm_up(world_cls, genome, mission, config.physics_rate_hz)
        try:
            for i, sv in enumerate(self.world.vehicles):
                sysid = config.sysid(i)
                if stock:  # exactly the file `spoc-export params --flavour ardupilot --firmware F --sysid ID` writes
                    entries = stock_params(genome, mission, config.firmware, sysid)
                else:
                    entries = firmware + fork + identity.identity_params(sysid, alt)
                params = ParamTable(entries, identity.param_bytewise)
                for cid, name, value in config.param_overrides:
                    if cid == i:
                        if params.get(name) is None:
                            raise SpocInputError("--param-override", f"copter {i} has no parameter {name!r}")
                        params.entries[params.index[name]].value = float(value)
                self.vehicles.append(MavlinkVehicle(
                    i, sv, identity, params, sysid=sysid, base_port=config.base_port, target_host=config.target_host,
                    bind_host=config.bind_host, home_ned=np.asarray(sv.state().position_ned, float),
                    sensors=sensors, sonar_interval_s=self.ranges.interval_s,
                    min_distance_m=mission.sensors.min_reading_m, takeoff_alt_m=alt, instances=instances,
                    firmware=fw))
            if config.zenoh:
                from spoc_fleet.core.bus import FleetPublisher, open_session

                self.session = open_session(config.zenoh_listen, config.zenoh_connect)
                self.bus = FleetPublisher(self.session, config.fleet, n, self.source)
            self.gate = None
            if config.lockstep:
                if self.session is None:
                    raise SpocInputError("--lockstep", "needs Zenoh (the agents answer the ticks over the bus)")
                from .lockstep import LockstepGate

                self.gate = LockstepGate(self.session, config.fleet, n, self.source, config.lockstep_grace_s,
                                         coordinator=config.lockstep_coordinator)
                for v in self.vehicles:
                    v.lockstep = True
        except BaseException:
            self.close()
            raise
        self.pose_interval_s = 1.0 / config.pose_rate_hz
        self._next_pose_s = 0.0
        self.steps = 0
        self.ticks = 0
        self._collision_s = None  # lockstep: first step since the last tick where the collision rule held
        self.overruns = 0
        self.muted: set[int] = set()  # copters whose ranges are not published (an injected sonar fault)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.error: BaseException | None = None

    # ---- one step ----------------------------------------------------------------------------
    def step_once(self) -> None:
        w = self.world
        w.step(1)
        self.steps += 1
        t = w.time_s
        if self.ranges.due(t):
            readings = self.ranges.sample(t, w.positions_ned(), w.yaws_rad())
            for v in self.vehicles:
                v.ranges_m = readings[v.copter_id]
            if self.bus is not None:
                for ctl in self.bus.take_control():
                    self.muted.update(ctl.mute_ranges)
                    log.warning("sim control: ranges of copters %s muted", sorted(self.muted))
                for i in range(len(self.vehicles)):
                    if i not in self.muted:
                        self.bus.publish_ranges(self.ranges.message(i))
        if self.bus is not None and t + 1e-9 >= self._next_pose_s:
            self._next_pose_s += self.pose_interval_s * max(1, math.floor((t - self._next_pose_s) /
                                                                           self.pose_interval_s) + 1)
            self._publish_poses(t)
        for v in self.vehicles:
            v.update(t)
        self._publish_events(t)

    def _publish_events(self, t: float) -> None:
        """What a flight controller did on its own (the GCS failsafe) goes into the run's event log, on its
        copter's event key, as the agent's own events do."""
        for v in self.vehicles:
            while v.events:
                text, level = v.events.pop(0)
                log.warning("copter %d: %s", v.copter_id, text)
                if self.bus is not None:
                    self.bus.publish_event(v.copter_id, t, text, level)

    def _publish_poses(self, t: float) -> None:
        for v in self.vehicles:
            st = v.vehicle.state()
            self.bus.publish_pose(PoseMessage(
                copter_id=v.copter_id, time_s=t, source=self.source,
                position_ned_m=tuple(float(x) for x in st.position_ned),
                velocity_ned_mps=tuple(float(x) for x in st.velocity_ned),
                attitude_rpy_rad=tuple(float(x) for x in st.attitude_rpy_rad)))

    # ---- lockstep ----------------------------------------------------------------------------
    def _tick(self) -> None:
        """One control tick at the current sim time: ranges, poses, then stand until every live participant answered."""
        w, bus, gate = self.world, self.bus, self.gate
        t = w.time_s
        readings = self.ranges.sample(t, w.positions_ned(), w.yaws_rad())
        for v in self.vehicles:
            v.ranges_m = readings[v.copter_id]
            v.begin_tick()
        for ctl in bus.take_control():
            self.muted.update(ctl.mute_ranges)
            log.warning("sim control: ranges of copters %s muted", sorted(self.muted))
        for i in range(len(self.vehicles)):
            if i not in self.muted:
                bus.publish_ranges(self.ranges.message(i))
        self._publish_poses(t)
        answers = gate.wait(self.ticks, t, self.vehicles, self.muted, self._stop, self._collision_s)
        self._collision_s = None
        for who, a in answers.items():
            if a.setpoint_ned is not None and a.copter_id is not None:
                self.vehicles[a.copter_id].answered(a.setpoint_ned)
        self.ticks += 1

    def run_lockstep(self, duration_s: float | None = None) -> None:
        """Lockstep: physics steps between control ticks; at each tick the clock stands until it is answered.

        `speed` k > 0 paces the steps at k x wall time (never faster; a slow answer makes the run slower,
        not different); 0 runs as fast as the answers come. When every participant has left the clock stops.
        """
        w = self.world
        per_tick = max(1, int(round(w.physics_rate_hz * self.ranges.interval_s)))
        speed = self.config.speed
        end = None if duration_s is None else w.time_s + duration_s
        for v in self.vehicles:
            v.update(w.time_s)
        wall0, sim0 = None, w.time_s
        while not self._stop.is_set():
            if not self.gate.active:  # everyone left: nothing to answer, hold the clock
                self._receive(0.2)
                continue
            if self.steps % per_tick == 0:
                self._tick()
                if wall0 is None:  # pace from the first answered tick (joining takes wall time, not sim time)
                    wall0, sim0 = time.monotonic(), w.time_s
            if end is not None and w.time_s + 1e-9 >= end:
                break
            if speed > 0:
                deadline = wall0 + (w.time_s + w.dt_s - sim0) / speed
                wait = deadline - time.monotonic()
                if wait < -LATE_RESYNC_S:
                    self.overruns += 1
                    wall0 -= wait
                while wait > 0 and not self._stop.is_set():
                    self._receive(wait)
                    wait = deadline - time.monotonic()
            self._receive(0.0)
            w.step(1)
            self.steps += 1
            if self._collision_s is None and collided_now(w.positions_ned(), self.mission):
                self._collision_s = w.time_s
            for v in self.vehicles:
                v.update(w.time_s)
            self._publish_events(w.time_s)

    def _receive(self, timeout_s: float) -> None:
        try:
            ready, _, _ = select.select(self.vehicles, [], [], max(timeout_s, 0.0))
        except (InterruptedError, ValueError, OSError):  # a signal, or sockets closed under us
            return
        for v in ready:
            v.receive()

    # ---- the loop ----------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Run until stop() (or a signal handler calls it), or for `duration_s` of sim time."""
        if self.gate is not None:
            return self.run_lockstep(duration_s)
        speed = self.config.speed
        dt = self.world.dt_s
        end = None if duration_s is None else self.world.time_s + duration_s
        wall0, sim0 = time.monotonic(), self.world.time_s
        while not self._stop.is_set():
            if end is not None and self.world.time_s + 1e-9 >= end:
                break
            if speed > 0:
                deadline = wall0 + (self.world.time_s + dt - sim0) / speed
                wait = deadline - time.monotonic()
                if wait > 0:
                    self._receive(wait)
                    if time.monotonic() < deadline:
                        continue  # a datagram woke us early; wait out the rest
                elif wait < -LATE_RESYNC_S:
                    self.overruns += 1
                    wall0 -= wait  # slip: sim time runs slower than asked rather than bursting
                    self._receive(0.0)
                else:
                    self._receive(0.0)
            else:
                self._receive(0.0)
            self.step_once()

    def start(self, duration_s: float | None = None) -> "SimRuntime":
        """Run the loop on a background thread (tests, in-process fleets); stop() ends and joins it."""
        def target():
            try:
                self.run(duration_s)
            except BaseException as exc:  # surfaced by stop()
                self.error = exc
                log.exception("sim loop failed")

        self._thread = threading.Thread(target=target, name="spoc-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
            self._thread = None
        if self.error is not None:
            err, self.error = self.error, None
            raise err

    def close(self) -> None:
        """Stop the loop, close every socket and the Zenoh session (idempotent)."""
        if getattr(self, "_closed", False):
            return
        try:
            if getattr(self, "_stop", None) is not None:
                self.stop()
        finally:
            self._closed = True
            for v in self.vehicles:
                v.close()
            if self.gate is not None:
                self.gate.close()
            if self.bus is not None:
                self.bus.close()
            if self.session is not None:
                self.session.close()

    def __enter__(self) -> "SimRuntime":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- reporting ---------------------------------------------------------------------------
    def urls(self) -> list[str]:
        return [v.url() for v in self.vehicles]

    def stats(self) -> dict:
        total: Counter[str] = Counter()
        for v in self.vehicles:
            total.update(v.stats)
        out = {"sim_time_s": self.world.time_s, "steps": self.steps, "overruns": self.overruns,
               "mavlink": dict(total)}
        if self.gate is not None:
            out["lockstep"] = {"ticks": self.ticks, "dropped": list(self.gate.dropped),
                               "waited_wall_s": round(self.gate.waited_wall_s, 3)}
        if self.bus is not None:
            out["zenoh_published"] = self.bus.published
            out["zenoh_dropped"] = self.bus.dropped
        return out


def _warm_up(world_cls, genome: Genome, mission: Mission, physics_rate_hz: float) -> None:
    """Compile the physics and sensing kernels before any link exists: a ground station must not see the
    first tick's seconds of compile time as a silent vehicle (MAVSDK drops a link after 3 s)."""
    from .ranges import true_and_noisy_ranges

    w = world_cls(genome, mission, n_copters=2, seed=0, physics_rate_hz=physics_rate_hz)
    w.step(2)
    from spoc_fleet.core.genome import genome_arrays

    s = genome_arrays([genome], mission).range_m.shape[1]
    true_and_noisy_ranges(w.positions_ned(), w.yaws_rad(), genome, mission, np.zeros((2, s)), np.ones((2, s)))


def _ground_formation(n: int, mission: Mission) -> np.ndarray:
    """The thesis formation (leader at the origin, the others on the circle), standing on the ground."""
    pos = formation(n, mission)
    pos[:, 2] = 0.0
    return pos
