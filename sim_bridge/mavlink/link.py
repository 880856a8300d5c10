"""The vehicle's UDP link: its socket, where frames go (the target and recent peers), reading and dispatching.

As PX4 SITL, vehicle i sends to 127.0.0.1:(base_port + i) from its own ephemeral port and answers whoever sent
it a valid frame recently. Nothing a peer sends is allowed to raise: bad frames, unknown messages and handler
errors are counted in `stats`. Mixed into `vehicle.MavlinkVehicle`, whose `_handlers` table it dispatches to."""

from __future__ import annotations

import logging
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

log = logging.getLogger("sim_bridge.mavlink")

PEER_TIMEOUT_S = 10.0


class _Peers:
    """Where the vehicle's frames go: the configured target and whoever sent a valid frame recently."""

    def __init__(self, sock: socket.socket, default: tuple[str, int]):
        self.sock = sock
        self.default = default
        self.seen: dict[tuple[str, int], float] = {}
        self.send_errors = 0

    def write(self, buf: bytes) -> None:
        now = time.monotonic()
        targets = {self.default}
        for addr, t in list(self.seen.items()):
            if now - t > PEER_TIMEOUT_S:
                del self.seen[addr]
            else:
                targets.add(addr)
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError:  # nobody listening (ICMP refused), buffer full: UDP drops it, as a radio would
                self.send_errors += 1


class Link:
    """Socket, peers, parser, sending and dispatch of one vehicle."""

    def _init_link(self, target_host: str, base_port: int, bind_host: str) -> None:
        """Bind the vehicle's own UDP port (ephemeral) and aim at base_port + copter_id on `target_host`."""
        self.target = (target_host, base_port + self.copter_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # room for a ground station's bursts
        self.sock.bind((bind_host, 0))
        self._peers = _Peers(self.sock, self.target)
        self.mav = mav.MAVLink(self._peers, srcSystem=self.sysid, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        self._closed = False

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def url(self) -> str:
        """The MAVSDK connection string of a client for this vehicle."""
        return f"udpin://0.0.0.0:{self.target[1]}"

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.sock.close()

    def _reset_parser(self) -> None:
        """UDP carries whole frames: what is left of a datagram is a truncated frame, not the next one's start."""
        if self.mav.buf_len() > 0:
            self.stats["truncated_frames"] += 1
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mav.HEADER_LEN_V1 + 2

    def receive(self, max_datagrams: int = 256) -> int:
        """Read and handle what is waiting on the socket; returns the datagrams read."""
        if self.rebooting:
            return self._drain()
        n = 0
        while n < max_datagrams:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from an earlier send: not a datagram
                self.stats["socket_errors"] += 1
                continue
            n += 1
            self.stats["datagrams"] += 1
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception as exc:  # pymavlink may still raise on odd input; never let it out
                self.stats["parse_errors"] += 1
                log.debug("copter %d: parse error %s", self.copter_id, exc)
                msgs = []
            self._reset_parser()
            valid = False
            for m in msgs:
                try:
                    valid |= self._dispatch(m)
                except Exception as exc:  # a value our handlers did not expect
                    self.stats["handler_errors"] += 1
                    log.warning("copter %d: error handling %s: %s", self.copter_id, m.get_type(), exc)
            if valid:
                self._peers.seen[addr] = time.monotonic()
        return n

    def _drain(self) -> int:
        """While rebooting: what arrives is lost, as on a real firmware that is not running (nor listening)."""
        n = 0
        while True:
            try:
                self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                continue
            n += 1
            self.stats["received_while_rebooting"] += 1

    def _send(self, msg) -> None:
        if self._rebooting_until is not None:  # not running: nothing goes out until it is up again
            self.stats["unsent_while_rebooting"] += 1
            return
        try:
            self.mav.send(msg)
            self.stats["sent"] += 1
        except Exception as exc:  # a value that does not fit its field: count, never crash the loop
            self.stats["send_errors"] += 1
            log.warning("copter %d: cannot send %s: %s", self.copter_id, msg.get_type(), exc)

    def _dispatch(self, m) -> bool:
        """Handle one parsed message; True when it was a valid MAVLink frame from a peer."""
        mid = m.get_msgId()
        if mid == mav.MAVLINK_MSG_ID_BAD_DATA:
            self.stats["bad_frames"] += 1
            return False
        if mid == mav.MAVLINK_MSG_ID_UNKNOWN:
            self.stats["unknown_messages"] += 1
            return True
        if m.get_srcSystem() == self.sysid and m.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1:
            self.stats["own_echo"] += 1
            return False
        self.stats["messages"] += 1
        tgt_sys = getattr(m, "target_system", None)
        if tgt_sys is not None and tgt_sys not in (0, self.sysid):
            self.stats["for_other_systems"] += 1
            return True
        handler = self._handlers.get(mid)
        if handler is None:
            self.stats["unhandled_messages"] += 1
            return True
        handler(self, m)
        return True

    def _on_ping(self, m) -> None:
        if m.target_system == 0:  # a request, not an answer to ours
            self._send(self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self._send(self.mav.timesync_encode(int(self.time_s * 1e9), m.ts1))

    HANDLERS = {
        mav.MAVLINK_MSG_ID_PING: _on_ping,
        mav.MAVLINK_MSG_ID_TIMESYNC: _on_timesync,
    }
