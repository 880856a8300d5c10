"""The world's relay between each agent and its real firmware's SERIAL2 (`fly --sim --arducopter`): what the agent
sends reaches the firmware only while the world's clock stands, and all of it before the clock goes on.

Why: ArduPilot reads MAVLink in its main loop, which runs only while the world steps it (SIM_JSON blocks for each
physics reply). Bytes that reach its socket while the world runs free are read at whatever frame the firmware is at
then, which depends on wall time; so two runs of one seed flew apart from the agents' first command on
(docs/fly.md, "Same seed, same flight?"). Through this relay:

- firmware -> agent: forwarded at every frame and while the clock stands (the firmware's output is a function of
  its frames);
- agent -> firmware, while the copter is *free* (before the ticks, after its agent left them): forwarded the same;
- agent -> firmware, while the copter is *ticked* (its agent answers the world's ticks): held, and written to the
  firmware when the world stands at a tick (`release`), after the agent's answer to that tick and before the world
  replies to the firmware's next frame; the world waits until what the answer names (its setpoint, its commands)
  is here (`has_setpoint`, `has_commands`, the LockstepGate's vehicle interface), and `release` returns once every
  byte has left this socket (SIOCOUTQNSD 0: nothing unsent), so the firmware's next frame reads all of it: on
  loopback a sent segment is queued for the receiving socket in the sender's own softirq, before the world's physics
  reply (sent after it, also over loopback) is. Waiting for the ACK as well (TIOCOUTQ) would wait for the
  firmware kernel's delayed ACK (the link carries data both ways, so Linux delays it up to 40 ms), per copter per
  tick (measured, 3 copters, load 2: the swarm phase at 0.62x real time with TIOCOUTQ, 1.42-1.76x with SIOCOUTQNSD).
  Of the held
  acceleration setpoints only the one the answer names is written (MAVSDK re-sends the last setpoint every 50 ms of
  wall time; the simulated vehicle also applies only the answered one), and command retransmissions (COMMAND_LONG
  confirmation > 0: MAVSDK's wall-timed retries) are dropped: the first one was delivered at a tick and its answer
  is on its way.

MAVSDK's other wall-timed traffic (TIMESYNC, stream-rate and message requests) reaches the firmware at whichever
tick follows it: it moves no physics (two runs were bit-equal through the whole boot with it).

HEARTBEAT is the exception: it is what keeps the firmware's GCS failsafe quiet (ArduPilot counts only a HEARTBEAT,
RC_CHANNELS_OVERRIDE or MANUAL_CONTROL from `MAV_GCS_SYSID` as the GCS being there: `GCS_MAVLINK::handle_heartbeat`
-> `sysid_mygcs_seen`, libraries/GCS_MAVLink/GCS_Common.cpp; `Copter::failsafe_gcs_check`, ArduCopter/events.cpp,
compares it with FS_GCS_TIMEOUT, 5 s, in the firmware's own, i.e. sim, time). MAVSDK sends one per second of *wall*
time, so a world running faster than 5x real time (`--speed 0` on a quick machine: 6x measured in CI) would starve
the firmware of heartbeats in sim time: the GCS failsafe came on and off every few seconds, the take-off failed
("PreArm: GCS failsafe on", the copters never left the ground). So at every stand where the agent answered its tick
(it is alive in sim time) the relay writes the agent's own last HEARTBEAT frame again if none was written for
HEARTBEAT_EVERY_S of sim time; an agent that stops answering gets none repeated, and the firmware's failsafe comes on
as it should. Between stands (the world runs free before tick 0, through the landing, and for an agent out of
lockstep) the world feeds the relay its sim time (`SerialRelay.feed_heartbeats`) and the same repeat goes out while
the agent's own heartbeats still come in wall time (one within AGENT_ALIVE_WALL_S): a world at 6x real time lands its
copters in ~2 s of wall, within which MAVSDK's heartbeats left gaps of 6 s of sim. A dead agent's heartbeats stop,
so do the repeats. `heartbeat_gap_max_s` (the relay's counts) is the longest sim time between two heartbeats that
reached the firmware: the measure the flight tests hold under FS_GCS_TIMEOUT on a machine of any speed.
"""

from __future__ import annotations

import fcntl
import logging
import select
import socket
import struct
import threading
import time

import numpy as np

log = logging.getLogger("sim_bridge.serial_relay")

MSG_HEARTBEAT = 0  # MAVLink common.xml
MSG_COMMAND_LONG = 76
MSG_SET_POSITION_TARGET_LOCAL_NED = 84
COMMAND_LONG_LEN = 33  # 7 float params, command u16, target system/component, confirmation (wire order)
SETPOINT_LEN = 53  # time_boot_ms, x y z, vx vy vz, afx afy afz, yaw, yaw_rate, type_mask, targets, frame
HEARTBEAT_EVERY_S = 1.0  # sim time: MAVSDK's 1 Hz, well inside ArduPilot's FS_GCS_TIMEOUT (5 s)
AGENT_ALIVE_WALL_S = 2.0  # wall: MAVSDK heartbeats once a second; none for this long, its sender is gone
FLUSH_TIMEOUT_S = 2.0  # wall: loopback sends the bytes in microseconds
SIOCOUTQNSD = 0x894B  # linux/sockios.h: bytes of a TCP socket's send queue not sent yet (TIOCOUTQ counts unacked too)


def quick_ack(sock: socket.socket) -> None:
    """ACK what was just read from the agent at once. MAVSDK's TCP client leaves Nagle on (no TCP_NODELAY,
    src/mavsdk/core/tcp_client_connection.cpp), so a setpoint sent while its previous bytes (a HEARTBEAT, a resend)
    are unacknowledged waits for their ACK, which Linux delays up to 40 ms when nothing goes back to piggyback it:
    at a stand the firmwares are silent. Measured (7 copters, --speed 0): the last setpoint of a tick reached the relay
    18 ms after the tick p50, 46 ms p90; with this 9 ms and 12 ms. TCP_QUICKACK is not sticky (tcp(7)): set after
    every read."""
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
    except OSError:
        pass


def split_frames(buf: bytearray) -> list[bytes]:
    """Whole MAVLink v1/v2 frames off the front of `buf` (consumed); bytes before a start marker are dropped."""
    out = []
    while buf:
        if buf[0] not in (0xFD, 0xFE):
            nxt = [i for i in (buf.find(b"\xfd"), buf.find(b"\xfe")) if i > 0]
            del buf[:min(nxt) if nxt else len(buf)]
            continue
        if len(buf) < 3:
            break
        if buf[0] == 0xFD:
            size = 12 + buf[1] + (13 if buf[2] & 1 else 0)
        else:
            size = 8 + buf[1]
        if len(buf) < size:
            break
        out.append(bytes(buf[:size]))
        del buf[:size]
    return out


def frame_msgid(frame: bytes) -> tuple[int, bytes]:
    """(message id, payload zero-padded as MAVLink 2 truncates it) of one frame."""
    if frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16, frame[10:10 + frame[1]]
    return frame[5], frame[6:6 + frame[1]]


def command_of(payload: bytes) -> tuple[int, int]:
    """COMMAND_LONG payload -> (command, confirmation)."""
    p = payload.ljust(COMMAND_LONG_LEN, b"\0")
    return struct.unpack_from("<H", p, 28)[0], p[32]


def acceleration_of(payload: bytes) -> np.ndarray:
    """SET_POSITION_TARGET_LOCAL_NED payload -> (afx, afy, afz) as float32."""
    return np.frombuffer(payload.ljust(SETPOINT_LEN, b"\0"), "<f4", 3, 28)


class RelayEndpoint:
    """One copter: the agent's connection (accepted here), the firmware's SERIAL2 (connected to), what is held."""

    def __init__(self, copter_id: int, firmware_port: int, host: str = "127.0.0.1", relay=None):
        self.copter_id, self.firmware_port, self.host, self.relay = copter_id, int(firmware_port), host, relay
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, 0))
        self.listener.listen(1)
        self.listener.setblocking(False)
        self.agent: socket.socket | None = None  # blocking for sendall; read with MSG_DONTWAIT
        self.firmware: socket.socket | None = None
        self.ticked = False
        self.lockstep_out = False  # LockstepGate sets it when the agent missed a tick (the copter is then free)
        self.sending_params = False
        self._in = bytearray()
        self.held: list[tuple[int, bytes, object]] = []  # (msgid, frame, command id | setpoint) since the last release
        self.heartbeat: bytes | None = None  # the agent's last HEARTBEAT frame
        self.heartbeat_wall = -np.inf  # when it came (monotonic)
        self.heartbeat_passed = False  # one went to the firmware directly (not ticked) since the last feed
        self.heartbeat_written_s = -np.inf  # sim time one last reached the firmware
        self.counts = {"to_firmware": 0, "to_agent": 0, "held": 0, "dropped_setpoints": 0, "dropped_retries": 0,
                       "heartbeats_repeated": 0, "heartbeat_gap_max_s": 0.0}

    @property
    def port(self) -> int:
        return self.listener.getsockname()[1]

    # ---- the LockstepGate's vehicle interface (the gate's wait selects on the relay's epoll and serves it) -------
    def fileno(self) -> int:
        return self.relay.fileno()

    def receive(self) -> None:
        self.relay.poll()

    def keepalive(self) -> None:
        pass

    def service(self) -> None:
        pass

    @property
    def waits(self) -> bool:
        """Ticked and linked: the world waits for what the agent's answer names (a closed link brings nothing)."""
        return self.ticked and self.firmware is not None and self.agent is not None

    def has_setpoint(self, accel_ned) -> bool:
        want = np.asarray(accel_ned, np.float32)
        return not self.waits or any(kind == MSG_SET_POSITION_TARGET_LOCAL_NED and np.array_equal(x, want)
                                      for kind, _f, x in self.held)

    def has_commands(self, commands) -> bool:
        if not self.waits:
            return True
        held = [x for kind, _f, x in self.held if kind == MSG_COMMAND_LONG]
        return all(held.count(c) >= list(commands).count(c) for c in set(commands))

    # ---- the relay's side -------------------------------------------------------------------------------------
    def from_agent(self, data: bytes) -> None:
        self._in += data
        for frame in split_frames(self._in):
            msgid, payload = frame_msgid(frame)
            if msgid == MSG_HEARTBEAT:
                self.heartbeat, self.heartbeat_wall = frame, time.monotonic()
                self.heartbeat_passed |= not self.ticked
            if not self.ticked:
                self._write(frame)
                continue
            key = None
            if msgid == MSG_COMMAND_LONG:
                cmd, confirmation = command_of(payload)
                if confirmation > 0:
                    self.counts["dropped_retries"] += 1
                    continue
                key = cmd
            elif msgid == MSG_SET_POSITION_TARGET_LOCAL_NED:
                key = acceleration_of(payload)
            self.held.append((msgid, frame, key))
            self.counts["held"] += 1

    def _write(self, data: bytes) -> None:
        if self.firmware is not None:
            try:
                self.firmware.sendall(data)
                self.counts["to_firmware"] += 1
            except OSError as exc:
                log.warning("copter %d: relay to the firmware: %s", self.copter_id, exc)

    # ---- the world's side (its thread, while the clock stands) -------------------------------------------------
    def release(self, setpoint_ned, answered_at_s: float | None = None) -> None:
        """Write what was held to the firmware (the answered setpoint only, the rest in order) and wait until all of it
        has been sent. `answered_at_s`: the sim time of the tick the agent answered (None: it did not), when its last
        HEARTBEAT is written again if none was for HEARTBEAT_EVERY_S (the module's docstring says why)."""
        self.relay.poll()  # what came while the world decided
        want = None if setpoint_ned is None else np.asarray(setpoint_ned, np.float32)
        held, self.held = self.held, []
        last = None
        if want is not None:
            last = max((k for k, (kind, _f, x) in enumerate(held) if kind == MSG_SET_POSITION_TARGET_LOCAL_NED
                        and np.array_equal(x, want)), default=None)
        out = []
        for k, (kind, frame, _x) in enumerate(held):
            if kind == MSG_SET_POSITION_TARGET_LOCAL_NED and k != last:
                self.counts["dropped_setpoints"] += 1
                continue
            out.append(frame)
        passed, self.heartbeat_passed = self.heartbeat_passed, False
        if answered_at_s is not None:
            if passed or any(kind == MSG_HEARTBEAT for kind, _f, _x in held):
                self._heartbeat_reached(answered_at_s)
            else:
                out += self._heartbeat_again(answered_at_s)
        if out and self.firmware is not None:
            self._write(b"".join(out))
            self._flushed()

    def feed(self, t_s: float) -> None:
        """Between stands (not ticked), at sim time `t_s`: the agent's last HEARTBEAT again if none reached the
        firmware for HEARTBEAT_EVERY_S, while the agent's own still come (AGENT_ALIVE_WALL_S)."""
        if self.ticked or self.firmware is None or self.agent is None:
            return
        if self.heartbeat_passed:
            self.heartbeat_passed = False
            self._heartbeat_reached(t_s)
        elif time.monotonic() - self.heartbeat_wall <= AGENT_ALIVE_WALL_S:
            for frame in self._heartbeat_again(t_s):
                self._write(frame)

    def _heartbeat_again(self, t_s: float) -> list[bytes]:
        """The agent's last HEARTBEAT, to write at sim time `t_s`, if none reached the firmware for HEARTBEAT_EVERY_S
        (the module's docstring says why); else nothing."""
        if self.heartbeat is None or t_s - self.heartbeat_written_s < HEARTBEAT_EVERY_S - 1e-9:
            return []
        self._heartbeat_reached(t_s)
        self.counts["heartbeats_repeated"] += 1
        return [self.heartbeat]

    def _heartbeat_reached(self, t_s: float) -> None:
        """A HEARTBEAT reached the firmware at sim time `t_s`: the longest gap so far is counted."""
        if np.isfinite(self.heartbeat_written_s):
            gap_s = round(t_s - self.heartbeat_written_s, 3)
            self.counts["heartbeat_gap_max_s"] = max(self.counts["heartbeat_gap_max_s"], gap_s)
        self.heartbeat_written_s = t_s

    def _flushed(self) -> None:
        buf = bytearray(4)
        end = time.monotonic() + FLUSH_TIMEOUT_S
        while time.monotonic() < end:
            try:
                fcntl.ioctl(self.firmware.fileno(), SIOCOUTQNSD, buf)
            except OSError:
                return
            if struct.unpack("i", buf)[0] == 0:
                return
            time.sleep(0.0001)
        log.warning("copter %d: the relayed bytes have not left for the firmware after %g s", self.copter_id,
                    FLUSH_TIMEOUT_S)

    def close(self) -> None:
        for s in (self.agent, self.firmware, self.listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass


class SerialRelay:
    """Every copter's RelayEndpoint, served from the world's own thread: `poll()` at every frame and, while the
    clock stands, from the LockstepGate's wait (it selects on the relay's epoll and calls `RelayEndpoint.receive`).
    Not a thread of its own: one that wakes for the firmwares' telemetry would take the GIL from the world's frame
    loop each time."""

    def __init__(self, firmware_ports: list[int], host: str = "127.0.0.1"):
        self.endpoints = [RelayEndpoint(i, p, host, self) for i, p in enumerate(firmware_ports)]
        self._epoll = select.epoll()
        self._by_fd: dict[int, tuple[RelayEndpoint, str]] = {}
        for e in self.endpoints:
            self._watch(e.listener, e, "listen")

    @property
    def ports(self) -> list[int]:
        return [e.port for e in self.endpoints]

    def _watch(self, sock: socket.socket, e: RelayEndpoint, kind: str) -> None:
        self._epoll.register(sock.fileno(), select.EPOLLIN)
        self._by_fd[sock.fileno()] = (e, kind)

    def _unwatch(self, sock: socket.socket | None) -> None:
        if sock is None:
            return
        try:
            self._epoll.unregister(sock.fileno())
        except (OSError, ValueError):
            pass
        self._by_fd.pop(sock.fileno(), None)
        sock.close()

    def fileno(self) -> int:
        return self._epoll.fileno()

    def all_connected(self) -> bool:
        return all(e.agent is not None and e.firmware is not None for e in self.endpoints)

    def wait_connected(self, stop: threading.Event) -> bool:
        """Until every agent has connected (and its firmware's SERIAL2 with it); False when stopped first."""
        while not self.all_connected():
            if stop.is_set():
                return False
            self.poll(0.05)
        return True

    def _connect_firmware(self, e: RelayEndpoint) -> None:
        """One attempt, never a wait: this is the world's thread (the firmware's SERIAL2 is open before its agent
        starts; a firmware that died refuses at once, and its agent's reconnects are turned away)."""
        try:
            s = socket.create_connection((e.host, e.firmware_port), timeout=1.0)
        except OSError as exc:
            if e.counts.setdefault("refused", 0) == 0:
                log.error("copter %d: the firmware's SERIAL2 (TCP %d) does not answer: %s", e.copter_id,
                          e.firmware_port, exc)
            e.counts["refused"] += 1
            raise
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(None)
        e.firmware = s

    def poll(self, timeout_s: float = 0.0) -> None:
        """Serve every socket that is ready: accept an agent (and connect its firmware), forward the firmware's
        bytes to its agent, hand the agent's to its endpoint (forwarded or held)."""
        try:
            events = self._epoll.poll(timeout_s)
        except (OSError, ValueError):
            return
        for fd, _ev in events:
            e, kind = self._by_fd.get(fd, (None, ""))
            if e is None:
                continue
            if kind == "listen":
                self._accept(e)
                continue
            sock = e.agent if kind == "agent" else e.firmware
            try:
                data = sock.recv(65536, socket.MSG_DONTWAIT) if sock is not None else b""
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:  # one side closed: close both (the agent reconnects if it wants)
                log.warning("copter %d: the %s closed its side of the relay", e.copter_id, kind)
                self._unwatch(e.agent)
                self._unwatch(e.firmware)
                e.agent = e.firmware = None
                continue
            if kind == "agent":
                quick_ack(sock)
                e.from_agent(data)
            elif e.agent is not None:
                try:
                    e.agent.sendall(data)
                    e.counts["to_agent"] += 1
                except OSError:
                    pass

    def _accept(self, e: RelayEndpoint) -> None:
        try:
            conn, _addr = e.listener.accept()
        except OSError:
            return
        if e.agent is not None:  # one agent per copter: a second client is refused
            conn.close()
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            self._connect_firmware(e)
        except OSError:
            conn.close()
            return
        conn.settimeout(None)
        e.agent = conn
        self._watch(conn, e, "agent")
        self._watch(e.firmware, e, "firmware")

    def feed_heartbeats(self, t_s: float) -> None:
        """Every endpoint's `feed` at sim time `t_s` (the world calls it between stands)."""
        for e in self.endpoints:
            e.feed(t_s)

    def stats(self) -> dict:
        return {e.copter_id: dict(e.counts) for e in self.endpoints}

    def close(self) -> None:
        for e in self.endpoints:
            e.close()
        self._epoll.close()
