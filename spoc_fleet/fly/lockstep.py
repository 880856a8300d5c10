"""A lockstep participant's clock (`fly --sim`): sim time is the world's tick, never the wall clock.

The world publishes a `spoc.tick/1` at every control tick, after that instant's ranges and poses, and
stands still until every live participant answered it (`sim_bridge.lockstep`). `tick()` answers the
tick being worked on (once: with the one setpoint the agent sent for it, if any) and waits for the next;
so everything a participant does between two `tick()` calls happens at one instant of sim time.
The first answer (to tick 0) is the participant's join; `leave()` tells the world not to wait any more.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from spoc_fleet.core.messages import AnswerMessage, TickMessage, answer_key, decode_lockstep, tick_key

log = logging.getLogger("spoc_fleet.fly.lockstep")

NO_TICK_TIMEOUT_S = 120.0  # wall: no tick from the world for this long -> the world is gone
PROFILE_ENV = "SPOC_AGENT_PROFILE"  # a folder: each agent writes where its swarm ticks' time went (TickProfile)


class TickProfile:
    """Where an agent's wall time goes per lockstep tick of its control loop (`SPOC_AGENT_PROFILE=DIR`,
    bench/realfw_fly.py --profile): the world (answer sent until the next tick came in over Zenoh), the wake-up
    (Zenoh's thread until the control loop runs), waiting for the tick's pose and ranges, the safety layer and
    the behaviour, the setpoint's MAVSDK call, the answer; and the process's CPU (all its threads) per tick."""

    PARTS = ("world", "wake", "inputs", "decide", "send", "answer")

    def __init__(self):
        self.wall = dict.fromkeys(self.PARTS, 0.0)
        self.ticks = 0
        self.cpu_s = 0.0
        self._t = time.perf_counter()
        self._cpu = time.process_time()

    def lap(self, part: str, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        self.wall[part] += now - self._t
        self._t = now

    def tick_done(self) -> None:
        """One tick's laps are in; the first tick only starts the count (its laps began before the loop)."""
        cpu = time.process_time()
        if self.ticks:
            self.cpu_s += cpu - self._cpu
        else:
            self.wall = dict.fromkeys(self.PARTS, 0.0)
        self._cpu = cpu
        self.ticks += 1

    def summary(self) -> dict:
        n = max(1, self.ticks - 1)  # the first tick's laps start at the loop's start
        return {"ticks": self.ticks, "us_per_tick": {k: round(1e6 * v / n, 1) for k, v in self.wall.items()},
                "cpu_us_per_tick": round(1e6 * self.cpu_s / n, 1)}


class LockstepClock:
    def __init__(self, session, fleet: str, who: str, loop: asyncio.AbstractEventLoop, phase=lambda: "",
                 copter_id: int | None = None, command_seq=lambda: None):
        self.who, self.phase, self.copter_id, self.command_seq = who, phase, copter_id, command_seq
        self.now_s = 0.0
        self.current: TickMessage | None = None  # the tick being worked on (not answered yet)
        self.setpoint_ned: tuple[float, float, float] | None = None  # what the answer will name
        self.commands: list[int] = []  # the MAV_CMD ids sent at this tick (real firmware: the relay waits for them)
        self._answered = -1
        self.rx_perf_s = 0.0
        self._latest: TickMessage | None = None
        self._event = asyncio.Event()
        self._loop = loop
        self._pub = session.declare_publisher(answer_key(fleet, who))
        self._sub = session.declare_subscriber(tick_key(fleet), self._on_sample)
        self._left = False

    def _on_sample(self, sample) -> None:  # Zenoh's thread
        self.rx_perf_s = time.perf_counter()  # when the newest tick came in (the agent's profile: its wake-up)
        msg = decode_lockstep(TickMessage, sample.payload.to_bytes())
        if msg is not None:
            try:
                self._loop.call_soon_threadsafe(self._on_tick, msg)
            except RuntimeError:  # loop closed: shutting down
                pass

    def _on_tick(self, msg: TickMessage) -> None:
        if self._latest is None or msg.tick > self._latest.tick:
            self._latest = msg
            self._event.set()

    def _put(self, tick: int, time_s: float, leaving: bool = False) -> None:
        self._pub.put(AnswerMessage(who=self.who, tick=tick, time_s=time_s, phase=self.phase()[:32],
                                    setpoint_ned=self.setpoint_ned, copter_id=self.copter_id,
                                    command_seq=self.command_seq(), commands=tuple(self.commands)[:16],
                                    leaving=leaving).to_bytes())

    def answer(self) -> None:
        """Answer the current tick (idempotent: one answer per tick)."""
        cur = self.current
        if cur is not None and cur.tick > self._answered:
            self._put(cur.tick, cur.time_s)
            self._answered = cur.tick
        self.current, self.setpoint_ned, self.commands = None, None, []

    async def tick(self, timeout_s: float = NO_TICK_TIMEOUT_S) -> TickMessage:
        """Answer the current tick, then wait for the next one; returns it (its time is `now_s`)."""
        self.answer()
        end = time.monotonic() + timeout_s
        while self._latest is None or self._latest.tick <= self._answered:
            self._event.clear()
            left = end - time.monotonic()
            if left <= 0:
                raise ConnectionError(f"{self.who}: no tick from the simulated world for {timeout_s:.0f} s")
            try:
                await asyncio.wait_for(self._event.wait(), left)
            except asyncio.TimeoutError:
                pass
        self.current = self._latest
        self.now_s = self.current.time_s
        return self.current

    def leave(self) -> None:
        """Out of lockstep for good (landed, killed, exiting): the world stops waiting for us."""
        if self._left:
            return
        self._left = True
        cur = self.current
        tick = cur.tick if cur is not None else max(self._answered, 0)
        try:
            self._put(tick, self.now_s if math.isfinite(self.now_s) else 0.0, leaving=True)
        except Exception as exc:  # the session may be closing
            log.warning("%s: leave not published: %s", self.who, exc)

    def close(self) -> None:
        self.leave()
        for x in (self._sub, self._pub):
            try:
                x.undeclare()
            except Exception:
                pass
