"""The world's side of lockstep: the sim clock stands at each control tick until every live participant answered.

Participants are the copters' agents (`copter-<id>`) and the coordinator. Each tick the world publishes the
ranges and poses of that instant, then a `spoc.tick/1`; a participant answers it with one `spoc.answer/1`
(a copter's answer names the one acceleration setpoint it sent through MAVSDK for this tick, and the world
also waits until that setpoint has arrived over MAVLink). The world never waits forever: a participant
that has not answered within `grace_s` of wall time is out of lockstep for good (an event on its copter's
event key; its vehicle ignores its setpoints, times them out and holds, as with a dead agent). Before the
first tick the clock stands at 0 until everyone has joined (answered tick 0), within `join_timeout_s`.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time

from spoc_fleet.core.messages import (AnswerMessage, EventMessage, TickMessage, answer_key, copter_participant,
                                 decode_lockstep, event_key, tick_key)

log = logging.getLogger("sim_bridge.lockstep")

KEEPALIVE_S = 0.5  # wall: re-send the tick and the vehicles' streams this often while the clock is slow or stands
SERVICE_PERIOD_S = 0.005  # wall: while waiting, serve a vehicle that is sending its parameter list this often


def _arrived(vehicle, answer: AnswerMessage) -> bool:
    """Has what the answer names come over MAVLink: its setpoint, and (real firmware, the world's relay) its commands?"""
    return ((answer.setpoint_ned is None or vehicle.has_setpoint(answer.setpoint_ned))
            and (not answer.commands or vehicle.has_commands(answer.commands)))


class LockstepGate:
    """Publishes ticks and collects answers; `wait()` blocks (serving MAVLink) until the tick is answered."""

    def __init__(self, session, fleet: str, n_copters: int, source: str, grace_s: float = 10.0,
                 join_timeout_s: float = 180.0, coordinator: bool = True):
        self.session, self.fleet, self.source = session, fleet, source
        self.grace_s, self.join_timeout_s = float(grace_s), float(join_timeout_s)
        self.live: set[str] = {copter_participant(i) for i in range(n_copters)}
        if coordinator:
            self.live.add("coordinator")
        self.phases: dict[str, str] = {}
        self.dropped: list[str] = []
        self.dropped_copters: list[int] = []
        self.silent_copters: dict[int, float] = {}  # real firmware: copter id -> the sim time its firmware fell silent
        self.command_seq = 0  # the newest command the coordinator has answered with
        self.left: set[str] = set()
        self._answers: dict[str, AnswerMessage] = {}
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._tick_pub = session.declare_publisher(tick_key(fleet))
        self._sub = session.declare_subscriber(answer_key(fleet, "*"), self._on_answer)
        self._events: dict[int, object] = {}
        self.waited_wall_s = 0.0
        # when the vehicles' streams last went out in wall time, over ticks: a run that answers every tick but
        # runs at < 1/3 of real time (a loaded laptop) sends its sim-time 1 Hz HEARTBEATs > 3 s of wall apart,
        # and MAVSDK declares the link lost after 3 s (every agent then stops: all copters land)
        self._keepalive_wall_s = time.monotonic()

    def _on_answer(self, sample) -> None:  # Zenoh's thread
        msg = decode_lockstep(AnswerMessage, sample.payload.to_bytes())
        if msg is None:
            return
        with self._lock:
            old = self._answers.get(msg.who)
            if old is None or msg.tick >= old.tick:
                self._answers[msg.who] = msg
                if msg.command_seq is not None:
                    self.command_seq = max(self.command_seq, msg.command_seq)
        try:
            self._wake_w.send(b"\0")
        except OSError:  # the pipe is full: the loop is awake anyway
            pass

    def _publish_tick(self, tick: int, time_s: float, muted, collision_s=None) -> None:
        self._tick_pub.put(TickMessage(tick=tick, time_s=time_s, source=self.source, phases=dict(self.phases),
                                       muted=tuple(sorted(muted)), dropped=tuple(self.dropped),
                                       dropped_copters=tuple(self.dropped_copters), command_seq=self.command_seq,
                                       silent_copters=tuple(sorted(self.silent_copters)),
                                       collision_s=collision_s).to_bytes())

    @property
    def active(self) -> bool:
        return bool(self.live)

    def wait(self, tick: int, time_s: float, vehicles, muted=(), stop=None, collision_s=None) -> dict[str, AnswerMessage]:
        """Publish tick `tick` and serve the vehicles until every live participant has answered it.

        Returns the answers of this tick (a copter's setpoint has arrived over MAVLink when it is returned).
        """
        t0 = time.monotonic()
        budget = self.join_timeout_s if tick == 0 else self.grace_s
        self._publish_tick(tick, time_s, muted, collision_s)
        self._keep_alive(vehicles, t0)
        by_id = {copter_participant(v.copter_id): v for v in vehicles}
        while True:
            with self._lock:
                answers = {w: a for w, a in self._answers.items() if w in self.live and a.tick >= tick}
            for who, a in list(answers.items()):
                if a.leaving:
                    self.live.discard(who)
                    self.left.add(who)
                    self.phases[who] = a.phase or "left"
                    answers.pop(who)
            missing = [w for w in self.live if w not in answers or (w in by_id and not _arrived(by_id[w], answers[w]))]
            if not missing or (stop is not None and stop.is_set()):
                break
            now = time.monotonic()
            if now - t0 > budget:
                for who in missing:
                    self._drop(who, tick, time_s, budget, by_id.get(who))
                break
            if self._keep_alive(vehicles, now):
                self._publish_tick(tick, time_s, muted, collision_s)
            sending = [v for v in vehicles if v.sending_params]  # a parameter list goes out while the clock stands
            for v in sending:
                v.service()
            try:
                ready, _, _ = select.select([self._wake_r, *vehicles], [], [],
                                            max(0.0, min(SERVICE_PERIOD_S if sending else KEEPALIVE_S,
                                                         t0 + budget - now)))
            except (InterruptedError, ValueError, OSError):
                ready = []
            for r in ready:
                if r is self._wake_r:
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except (BlockingIOError, OSError):
                        pass
                else:
                    r.receive()
        for who, a in answers.items():
            if who in self.live:
                self.phases[who] = a.phase
        self.waited_wall_s += time.monotonic() - t0
        return {w: a for w, a in answers.items() if w in self.live}

    def _keep_alive(self, vehicles, now: float) -> bool:
        """Every KEEPALIVE_S of wall time, whether the clock stands or creeps: each vehicle sends its enabled
        streams (HEARTBEAT among them) as of this sim instant. True when it did."""
        if now - self._keepalive_wall_s < KEEPALIVE_S:
            return False
        self._keepalive_wall_s = now
        for v in vehicles:
            v.keepalive()
        return True

    def _drop(self, who: str, tick: int, time_s: float, budget: float, vehicle) -> None:
        self.live.discard(who)
        self.dropped.append(who)
        if vehicle is not None:
            self.dropped_copters.append(vehicle.copter_id)
        self.phases[who] = "out of lockstep"
        what = "join" if tick == 0 else f"answer tick {tick} (sim time {time_s:.2f} s)"
        text = (f"out of lockstep: did not {what} within {budget:g} s of wall time; the world goes on without it"
                + ("; its vehicle ignores its setpoints and holds when they time out" if vehicle is not None else ""))
        log.warning("%s: %s", who, text)
        if vehicle is not None:
            vehicle.lockstep_out = True
            self._event(vehicle.copter_id, time_s, text)

    def firmware_silent(self, copter_id: int, time_s: float, text: str) -> None:
        """A copter's firmware stopped sending physics frames (hung or dead, its process still there): named in
        every tick from now on (`TickMessage.silent_copters`) and in an error event on its copter's key."""
        if copter_id not in self.silent_copters:
            self.silent_copters[copter_id] = time_s
            self._event(copter_id, time_s, text)

    def _event(self, copter_id: int, time_s: float, text: str) -> None:
        try:
            pub = self._events.get(copter_id)
            if pub is None:
                pub = self._events[copter_id] = self.session.declare_publisher(event_key(self.fleet, copter_id))
            pub.put(EventMessage(copter_id=copter_id, time_s=time_s, source=self.source, text=text,
                                 level="error").to_bytes())
        except Exception as exc:  # the bus is best effort
            log.warning("lockstep event not published: %s", exc)

    def close(self) -> None:
        for x in (self._sub, self._tick_pub, *self._events.values()):
            try:
                x.undeclare()
            except Exception:
                pass
        self._events = {}
        self._wake_r.close()
        self._wake_w.close()
