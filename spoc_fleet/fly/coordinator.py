"""The fleet coordinator (ground side): preflight, the ready barrier, the synchronised start, the
recording of exactly the swarm phase, land-all, and the run folder.

It talks to the agents only over Zenoh: their status/event messages in, heartbeat and commands
out. Poses come from the world (simulation) or the agents (real fleets) on the copters' pose keys.

In lockstep (`fly --sim`) sim time is its only clock: preflight and the take-off command happen while the
world stands at 0; then it answers every world tick, deciding on that tick's phases (the agents' answers
to the previous tick): the start goes out at the tick where all are ready and takes effect at the next
one; the swarm phase is recorded from that tick for exactly `duration_s` of sim time. A real fleet
(`fly --fleet`) runs on wall time as before.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from spoc_fleet.core.errors import FirmwareMismatch, FirmwareReport, PreflightRefused  # noqa: F401 (re-exported)
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.messages import (MAX_PREFLIGHT_PARAMS, CommandMessage, EventMessage, HeartbeatMessage,
                                 ParamRequestMessage, PoseMessage, RangesMessage, StatusMessage, command_key, copter_key,
                                 copter_participant, heartbeat_key, params_request_key)
from spoc_fleet.core.episode import first_collision
from spoc_fleet.core.mission import Mission

from ..core.bus import Inbox, Publisher

log = logging.getLogger("spoc_fleet.coordinator")

HEARTBEAT_PERIOD_S = 0.1  # wall
PARAM_REQUEST_PERIOD_S = 1.0  # wall: the preflight request is repeated for agents that connect later


STATUS_CATCH_UP_S = 2.0  # wall: after the ticks say landed, for the agents' own last status to arrive (0.25 s period)


class FleetNotReady(RuntimeError):
    """Copters did not reach a phase in time."""


class CopterFailed(FleetNotReady):
    """A copter reported `error` before the swarm phase (its arm refused, its link lost, ...): the whole fleet stops.
    `reason` is the agent's error, which carries the flight controller's own words when it refused."""

    def __init__(self, copter_id: int, phase: str, reason: str):
        self.copter_id, self.phase, self.reason = copter_id, phase, reason
        super().__init__(f"copter {copter_id} failed {phase}: {reason}")


@dataclass
class CopterTrack:
    """What the coordinator knows of one copter."""

    copter_id: int
    status: StatusMessage | None = None
    status_wall_s: float = -math.inf
    poses: list[tuple[float, tuple, tuple]] = field(default_factory=list)  # (sim time, position, rpy)
    ranges: list[tuple[float, tuple, tuple]] = field(default_factory=list)  # (sim time, index, readings)
    lost: bool = False
    answer: StatusMessage | None = None  # its status that answered the preflight request (what preflight compares)


@dataclass
class FlightRecord:
    """The swarm phase as flown: positions sampled at the record rate from the start, events, statuses."""

    times_s: np.ndarray
    positions_ned: np.ndarray  # (T, C, 3)
    yaws_rad: np.ndarray  # (T, C)
    readings_m: np.ndarray | None  # (T, C, S) or None
    detected: np.ndarray | None
    collided: bool
    first_collision_s: float | None
    events: list[dict]
    statuses: dict[int, dict]
    start_sim_s: float
    dropped: dict[str, int]
    clock: dict | None = None  # lockstep: sim and wall seconds from the first tick to the record


class Coordinator:
    def __init__(self, session, fleet: str, copter_ids: list[int], genome: Genome, mission: Mission,
                 speed: float = 1.0, duration_s: float | None = None, leader_id: int | None = None,
                 expected_params=None, progress=None, on_pose=None, lockstep: bool = False, on_tick=None):
        self.session, self.fleet = session, fleet
        self.ids = list(copter_ids)
        self.genome, self.mission = genome, mission
        self.speed = speed
        self.duration_s = duration_s if duration_s is not None else mission.scenario.swarm_phase_s
        self.leader_id = self.ids[0] if leader_id is None else leader_id
        self.expected_params = expected_params
        self.progress = progress or (lambda text: None)
        self.on_pose = on_pose  # e.g. a live rerun stream: on_pose(copter_id, sim time, position)
        self.run_id = uuid.uuid4().hex[:12]
        self.tracks = {i: CopterTrack(i) for i in self.ids}
        self.events: list[dict] = []
        self.commands_sent: list[str] = []  # in order: the phases the coordinator has reached, as data
        self._seq = 0
        self._t0_wall = time.monotonic()
        self.lockstep = lockstep
        self.on_tick = on_tick  # lockstep: called with the coordinator at every tick (fault injection)
        self.clock = None
        self.tick_msg = None
        self._window = None  # lockstep: (start, end) sim time of the swarm phase
        self._first_tick = None  # lockstep: (sim, wall) time of the first tick
        self._swarm_wall = None  # lockstep: wall time of the swarm phase's first and last tick
        self._out_of_lockstep: set[int] = set()  # copters the world dropped (their statuses may still come)
        self.firmware_silent: dict[int, float] = {}  # real firmware: copter -> sim time the world found it silent
        self.world_collision_s = None  # lockstep: the world's first collision in it, from the start
        self._param_request: ParamRequestMessage | None = None

    # ---- bus ---------------------------------------------------------------------------------
    def now_s(self) -> float:
        if self.clock is not None:
            return self.clock.now_s
        return (time.monotonic() - self._t0_wall) * self.speed

    def log_event(self, source: str, text: str, level: str = "info", time_s: float | None = None) -> None:
        """One line of the run folder's event log (and of the coordinator's log)."""
        self.events.append({"time_s": round(self.now_s() if time_s is None else time_s, 3), "source": source,
                            "level": level, "text": text})
        (log.warning if level != "info" else log.info)("%s: %s", source, text)
        if level != "info" or source == "coordinator":
            self.progress(f"{source}: {text}")

    def _on_status(self, msg: StatusMessage) -> None:
        tr = self.tracks.get(msg.copter_id)
        if tr is None:
            return
        if tr.lost:
            tr.lost = False
            self.log_event(f"copter {msg.copter_id}", "status messages are back")
        tr.status, tr.status_wall_s = msg, time.monotonic()
        req = self._param_request
        if (req is not None and msg.phase == "preflight" and msg.params is not None
                and msg.params_request == req.request_id):
            tr.answer = msg

    def _on_event(self, msg: EventMessage) -> None:
        if msg.copter_id in self.tracks:
            self.log_event(f"copter {msg.copter_id}", msg.text, msg.level)

    def _on_pose(self, msg: PoseMessage) -> None:
        tr = self.tracks.get(msg.copter_id)
        if tr is not None:
            tr.poses.append((msg.time_s, msg.position_ned_m, msg.attitude_rpy_rad))
            if self.on_pose is not None:
                try:
                    self.on_pose(msg.copter_id, msg.time_s, msg.position_ned_m)
                except Exception as exc:  # a viewer that went away never stops the flight
                    log.warning("live view: %s", exc)
                    self.on_pose = None

    def _on_ranges(self, msg: RangesMessage) -> None:
        tr = self.tracks.get(msg.copter_id)
        if tr is not None:
            tr.ranges.append((msg.time_s, msg.sensor_index, msg.ranges_m))

    def command(self, command: str, targets=(), **kw) -> None:
        self._seq += 1
        self.pub.put(command_key(self.fleet), CommandMessage(time_s=self.now_s(), source=self.run_id, seq=self._seq,
                                                             command=command, targets=tuple(targets), **kw))
        self.commands_sent.append(command)
        self.log_event("coordinator", f"command {command}" + (f" to {list(targets)}" if targets else " to all"))

    async def _heartbeat(self) -> None:
        seq = 0
        while True:
            seq += 1
            self.pub.put(heartbeat_key(self.fleet), HeartbeatMessage(time_s=self.now_s(), source=self.run_id, seq=seq))
            if self.clock is None:  # in lockstep the world says who is lost (out of lockstep)
                self._check_lost()
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    def _check_lost(self) -> None:
        lost_after_s = self.mission.safety.copter_lost_after_s
        for tr in self.tracks.values():
            if tr.status is not None and not tr.lost and tr.status.phase not in ("landed", "error") and \
                    (time.monotonic() - tr.status_wall_s) * self.speed > lost_after_s:
                tr.lost = True
                self.log_event(f"copter {tr.copter_id}", f"lost: no status for {lost_after_s:g} s", "error")

    # ---- phases ------------------------------------------------------------------------------
    def _check_failed(self, phase: str) -> None:
        """Raise CopterFailed for the first copter whose agent reported `error` (it stopped: the fleet cannot fly)."""
        for i, tr in self.tracks.items():
            if tr.status is not None and tr.status.phase == "error":
                raise CopterFailed(i, phase, tr.status.error or "its agent stopped")

    async def _until(self, ok, timeout_wall_s: float, what: str, describe, phase: str | None = None) -> None:
        """Wait until ok(); FleetNotReady after the timeout; with `phase`, CopterFailed as soon as a copter errs."""
        end = time.monotonic() + timeout_wall_s
        last, last_wall = None, -math.inf
        while not ok():
            if phase is not None:
                self._check_failed(phase)
            now = time.monotonic()
            if now > end:
                raise FleetNotReady(f"{what}: timed out after {timeout_wall_s:.0f} s ({describe()})")
            text = describe()
            if text != last and now - last_wall >= 5.0:  # progress, at most every 5 s
                self.progress(f"{what}: {text}")
                last, last_wall = text, now
            await asyncio.sleep(0.1)

    def _phases(self) -> str:
        return ", ".join(f"{i}:{(t.status.phase if t.status else 'unseen') + (' LOST' if t.lost else '')}"
                         for i, t in self.tracks.items())

    def expected_for(self, copter_id: int):
        """The parameters copter `copter_id` must hold (a list of Param), or None when nothing is compared."""
        e = self.expected_params
        return e.get(copter_id) if isinstance(e, dict) else e

    def requested_params(self) -> tuple[str, ...]:
        """The names preflight reads from every copter: each expected file's names and the heading parameter, in
        order, once. As many as the expected files name, whatever the firmware's own parameter count."""
        from genome_export.params import names_to_compare

        from .firmware import HEADING_PARAM

        names = dict.fromkeys([HEADING_PARAM])
        for i in self.ids:  # with each name's other spellings, so a mismatch can name the one the copter has
            names.update(dict.fromkeys(names_to_compare(self.expected_for(i) or ())))
        if len(names) > MAX_PREFLIGHT_PARAMS:
            raise PreflightRefused(f"preflight refused: the expected parameters name {len(names)} parameters; one "
                                   f"preflight compares at most {MAX_PREFLIGHT_PARAMS} (an exported file has ~150)")
        return tuple(names)

    def _answered(self, tr: CopterTrack) -> bool:
        return tr.answer is not None and tr.status is not None and tr.status.phase == "preflight"

    async def _request_params(self) -> None:
        """Publish the preflight request until every copter has answered it (agents may connect after it went out)."""
        while True:
            self.pub.put(params_request_key(self.fleet), self._param_request)
            await asyncio.sleep(PARAM_REQUEST_PERIOD_S)

    def preflight(self) -> None:
        """Every copter healthy, flying this genome, with its flight controller's parameters as exported."""
        from genome_export.params import compare_parameters, missing_names

        from .firmware import HEADING_PARAM, heading_problem

        problems, mismatched = [], []
        for i, tr in self.tracks.items():
            st = tr.answer
            if st.genome_sha256 != self.genome.sha256():
                problems.append(f"copter {i}: carries genome {st.genome_sha256[:12]}, the fleet flies "
                                f"{self.genome.sha256()[:12]}")
            heading = heading_problem(st.params)
            if heading is not None:  # the firmware would not hold the heading the genome was evolved at
                problems.append(f"copter {i}: {heading}")
            expected = self.expected_for(i)
            if expected is not None:
                for m in compare_parameters(expected, st.params or {}):
                    if heading is None or not m.startswith(HEADING_PARAM + ":"):
                        problems.append(f"copter {i}: {m}")
                missing = missing_names(expected, st.params or {})
                if any(missing.values()):  # another release's spellings: the file is for another firmware
                    mismatched.append(FirmwareReport(i, st.firmware, missing))
        for r in mismatched:
            has = ", ".join(f"{'/'.join(h)} for {n}" for n, h in r.has_instead.items() if h)
            self.log_event("coordinator", f"copter {r.copter_id}: its flight controller "
                           f"({r.firmware or 'sent no AUTOPILOT_VERSION'}) runs another firmware than its file was "
                           f"made for: it has {has}", "error")
        if problems:
            text = "preflight refused:\n  " + "\n  ".join(problems)
            if mismatched:
                raise FirmwareMismatch(text, tuple(problems), tuple(mismatched))
            raise PreflightRefused(text, tuple(problems))
        self.log_event("coordinator", f"preflight passed: {len(self.tracks)} copters healthy, parameters match")

    async def fly(self, ready_timeout_s: float | None = None, until_up=None) -> FlightRecord:
        """The whole mission. Raises PreflightRefused / FleetNotReady (after commanding abort or land).
        `ready_timeout_s`: the take-off budget (default: the mission's safety.coordinator_ready_s).
        `until_up`: awaited once listening, before any budget starts (a launcher waits for its agents' start-up)."""
        if ready_timeout_s is None:
            ready_timeout_s = self.mission.safety.coordinator_ready_s
        loop = asyncio.get_running_loop()
        self.pub = Publisher(self.session)
        self.inbox = Inbox(self.session, self.fleet, loop)
        for kind, handler in (("status", self._on_status), ("event", self._on_event), ("pose", self._on_pose),
                              ("ranges", self._on_ranges)):
            self.inbox.subscribe(copter_key(self.fleet, "*", kind), handler)
        hb = asyncio.create_task(self._heartbeat())
        if self.lockstep:
            from .lockstep import LockstepClock

            # the answer's phase carries the last command's seq: an agent at the next tick waits until it has it
            self.clock = LockstepClock(self.session, self.fleet, "coordinator", loop, command_seq=lambda: self._seq)
        try:
            if until_up is not None:
                await until_up()
            return await self._mission(ready_timeout_s)
        except asyncio.CancelledError:  # Ctrl-C on the ground station: land everyone before going away
            if "takeoff" in self.commands_sent:
                self.command("land")
                time.sleep(0.3)  # let Zenoh deliver it; the loop is being cancelled
            raise
        finally:
            hb.cancel()
            await asyncio.gather(hb, return_exceptions=True)
            if self.clock is not None:
                self.clock.close()
            self.inbox.close()
            self.pub.close()

    async def _mission(self, ready_timeout_s: float) -> FlightRecord:
        tr = self.tracks
        try:
            # its own seq (1): the commands' seq is what lockstep agents wait for
            self._param_request = ParamRequestMessage(time_s=self.now_s(), source=self.run_id, seq=1,
                                                      names=self.requested_params())
            asking = asyncio.create_task(self._request_params())
            try:
                await self._until(lambda: all(map(self._answered, tr.values())), ready_timeout_s,
                                  "waiting for the copters", self._phases, phase="before preflight")
            finally:
                asking.cancel()
                await asyncio.gather(asking, return_exceptions=True)
            self.preflight()
        except (PreflightRefused, FleetNotReady) as exc:
            if isinstance(exc, CopterFailed):
                self.log_event("coordinator", f"{exc}: the fleet stays on the ground", "error")
            self.command("abort")
            await asyncio.sleep(0.5)
            raise
        self.command("takeoff")
        if self.clock is not None:
            return await self._mission_lockstep(ready_timeout_s)
        try:
            await self._until(lambda: all(t.status and t.status.phase == "ready" for t in tr.values()),
                              ready_timeout_s, "take-off", self._phases, phase="before take-off")
        except FleetNotReady as exc:
            if isinstance(exc, CopterFailed):
                self.log_event("coordinator", f"{exc}: landing the fleet", "error")
            self.command("land")
            await asyncio.sleep(0.5)
            raise
        start_sim = max((t.poses[-1][0] for t in tr.values() if t.poses), default=0.0)
        self.command("start", leader_id=self.leader_id)
        self.log_event("coordinator", f"swarm phase starts at sim time {start_sim:.2f} s for {self.duration_s:g} s")
        end_sim = start_sim + self.duration_s
        sf = self.mission.safety
        budget_wall = self.duration_s / self.speed * sf.coordinator_wall_factor + sf.coordinator_wall_slack_s

        def done():
            return all(t.poses and t.poses[-1][0] >= end_sim - 1e-6 for t in tr.values())

        try:
            await self._until(done, budget_wall, "swarm phase", lambda: f"sim time {self._sim_now():.1f} / "
                              f"{end_sim:.1f} s")
        finally:
            self.command("land")
        try:
            await self._until(lambda: all(t.lost or (t.status and t.status.phase in ("landed", "error"))
                                          for t in tr.values()),
                              sf.coordinator_landing_s / self.speed + sf.coordinator_landing_wall_slack_s, "landing",
                              self._phases)
        except FleetNotReady as exc:
            self.log_event("coordinator", str(exc), "warning")
        return self.record(start_sim)

    # ---- lockstep --------------------------------------------------------------------------
    def _phase(self, i: int) -> str:
        return (self.tick_msg.phases if self.tick_msg else {}).get(copter_participant(i), "")

    async def _tick(self):
        """Answer the tick, wait for the next; note dropped participants, send the heartbeat of this instant."""
        t = await self.clock.tick()
        self.tick_msg = t
        if self._first_tick is None:
            self._first_tick = (t.time_s, time.monotonic())
        for cid in t.silent_copters:  # its firmware hangs (the world's error event says so): a firmware that stopped
            self.firmware_silent.setdefault(cid, round(t.time_s, 3))
        for cid in set(t.dropped_copters) - self._out_of_lockstep:  # out of lockstep for good: said once
            self._out_of_lockstep.add(cid)
            tr = self.tracks.get(cid)
            if tr is not None and not tr.lost:
                tr.lost = True
                self.log_event(f"copter {tr.copter_id}", "lost: out of lockstep (no answer to a tick)", "error",
                               time_s=t.time_s)
        w = self._window
        if t.collision_s is not None and w is not None and w[0] < t.collision_s <= w[1] + 1e-9 \
                and self.world_collision_s is None:
            self.world_collision_s = t.collision_s - w[0]
        self.pub.put(heartbeat_key(self.fleet), HeartbeatMessage(time_s=t.time_s, source=self.run_id, seq=t.tick))
        if self.on_tick is not None:
            self.on_tick(self)
        return t

    async def _ticks_until(self, ok, budget_s: float, what: str, phase: str | None = None) -> None:
        """Answer ticks until ok() at one of them (then that tick is still ours to act on), within budget_s sim s;
        with `phase`, CopterFailed as soon as a copter errs."""
        t0 = self.clock.now_s if self.tick_msg is not None else None  # before the first tick: from that tick (a
        #   world of real firmware runs free until its copters are ready, so the first tick comes late in sim time)
        last = None
        while True:
            t = await self._tick()
            if t0 is None:
                t0 = t.time_s
            if ok():
                return
            if phase is not None:
                self._check_failed(phase)
            if t.time_s - t0 > budget_s:
                raise FleetNotReady(f"{what}: not done after {budget_s:.0f} s of sim time ({self._tick_phases()})")
            text = self._tick_phases()
            if text != last:
                last = text
                self.progress(f"{what} (sim time {t.time_s:.1f} s): {text}")

    def _tick_phases(self) -> str:
        return ", ".join(f"{i}:{self._phase(i) or 'unseen'}{' LOST' if t.lost else ''}" for i, t in self.tracks.items())

    async def _mission_lockstep(self, ready_timeout_s: float) -> FlightRecord:
        tr = self.tracks
        try:
            await self._ticks_until(lambda: all(self._phase(i) == "ready" for i in tr), ready_timeout_s, "take-off",
                                    phase="before take-off")
        except FleetNotReady as exc:
            if isinstance(exc, CopterFailed):
                self.log_event("coordinator", f"{exc}: landing the fleet", "error")
            self.command("land")
            await self._tick()
            raise
        self.command("start", leader_id=self.leader_id)  # stamped with this tick: the agents act at the next
        await self._tick()
        start_sim = self.clock.now_s
        self.log_event("coordinator", f"swarm phase starts at sim time {start_sim:.2f} s for {self.duration_s:g} s")
        end_sim = start_sim + self.duration_s
        self._window = (start_sim, end_sim)
        self._swarm_wall = [time.monotonic(), None]
        try:
            await self._ticks_until(lambda: self.clock.now_s >= end_sim - 1e-6 and all(
                t.poses and t.poses[-1][0] >= end_sim - 1e-6 for t in tr.values()),
                self.duration_s + self.mission.safety.coordinator_swarm_slack_s, "swarm phase")
            self._swarm_wall[1] = time.monotonic()
        finally:
            self.command("land")
        try:
            # an agent that left the ticks to land (real firmware) says "landed" in its status, not in an answer
            await self._ticks_until(lambda: all(t.lost or self._phase(i) in ("landed", "error", "left") or (
                t.status is not None and t.status.phase in ("landed", "error")) for i, t in tr.items()),
                                    self.mission.safety.coordinator_landing_s,
                                    "landing")
        except FleetNotReady as exc:
            self.log_event("coordinator", str(exc), "warning")
        else:  # the ticks' phases come first; each copter's own status (what the record keeps) follows
            end = time.monotonic() + STATUS_CATCH_UP_S
            while time.monotonic() < end and not all(t.lost or (t.status is not None and t.status.phase in (
                    "landed", "error")) for t in tr.values()):
                await asyncio.sleep(0.05)
        return self.record(start_sim)

    def _sim_now(self) -> float:
        return max((t.poses[-1][0] for t in self.tracks.values() if t.poses), default=0.0)

    # ---- the record --------------------------------------------------------------------------
    def record(self, start_sim: float) -> FlightRecord:
        """Sample every copter's pose at the record rate over exactly the swarm phase (linear interpolation)."""
        sc = self.mission.scenario
        n = int(round(self.duration_s * sc.record_rate_hz)) + 1
        times = np.arange(n) / sc.record_rate_hz
        c = len(self.ids)
        pos = np.full((n, c, 3), np.nan)
        yaw = np.zeros((n, c))
        s = self.mission.sensors.max_sensors
        readings = np.full((n, c, s), np.nan)
        have_ranges = False
        for j, i in enumerate(self.ids):
            poses = self.tracks[i].poses
            if not poses:
                continue
            t = np.array([p[0] for p in poses])
            order = np.argsort(t, kind="stable")
            t = t[order]
            p = np.array([poses[k][1] for k in order])
            y = np.unwrap(np.array([poses[k][2][2] for k in order]))
            for axis in range(3):
                pos[:, j, axis] = np.interp(start_sim + times, t, p[:, axis], left=np.nan, right=np.nan)
            yaw[:, j] = np.interp(start_sim + times, t, y)
            rng = self.tracks[i].ranges
            if rng:
                have_ranges = True
                rt = np.array([r[0] for r in rng])
                for k, tk in enumerate(start_sim + times):
                    q = int(np.searchsorted(rt, tk + 1e-9)) - 1  # latest reading at or before the sample
                    if q >= 0:
                        full = np.full(s, np.nan)
                        full[list(rng[q][1])] = rng[q][2]
                        readings[k, j] = full
        # a copter whose poses stopped early keeps its last known position (it is reported lost)
        for j in range(c):
            col = pos[:, j]
            ok = ~np.isnan(col[:, 0])
            if ok.any() and not ok.all():
                last = np.flatnonzero(ok)[-1]
                col[last + 1:] = col[last]
                first = np.flatnonzero(ok)[0]
                col[:first] = col[first]
        collided, first = self._collisions(times, pos)
        if self.world_collision_s is not None:  # lockstep: the world checked every physics step
            collided, first = True, min(self.world_collision_s, first if first is not None else math.inf)
        detected = None
        if have_ranges:
            from spoc_fleet.core.genome import genome_arrays

            g = genome_arrays([self.genome], self.mission)
            rmax = np.broadcast_to(g.range_m[0], readings.shape)
            readings = np.where(np.isnan(readings), rmax, readings)
            detected = (readings < rmax) & g.enabled[0]
        statuses = {i: (t.status.model_dump(by_alias=True, exclude={"params"}) if t.status else None)
                    for i, t in self.tracks.items()}
        clock = None
        if self._first_tick is not None:
            sim_s, wall_s = self.clock.now_s - self._first_tick[0], time.monotonic() - self._first_tick[1]
            clock = {"sim_s": round(sim_s, 3), "wall_s": round(wall_s, 3),
                     "sim_per_wall": round(sim_s / wall_s, 3) if wall_s > 0 else None}
            if self._swarm_wall is not None and self._swarm_wall[1] is not None:  # the swarm phase alone
                swarm_wall = self._swarm_wall[1] - self._swarm_wall[0]
                clock["swarm_wall_s"] = round(swarm_wall, 3)
                clock["swarm_sim_per_wall"] = round(self.duration_s / swarm_wall, 3) if swarm_wall > 0 else None
        return FlightRecord(times, pos, yaw, readings if have_ranges else None, detected, collided, first,
                            self.events, statuses, start_sim, self.inbox.dropped, clock)

    def _collisions(self, times, pos) -> tuple[bool, float | None]:
        """The thesis's rule on the record (`core.episode`): centres too close, or a copter too low."""
        return first_collision(times, pos, self.mission)
