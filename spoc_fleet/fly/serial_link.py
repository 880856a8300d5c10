"""A serial line standing in for a FINken's TELEM2 cable: a pty pair whose slave the agent opens as
`serial:///dev/pts/N:921600`, relayed to a simulated vehicle's MAVLink UDP port.

Used by `spoc-fleet rehearse` (every copter's agent on a serial link, as on the real copter) and its tests.
"""

from __future__ import annotations

import os
import pty
import select
import socket
import threading
import tty


class PtyRelay:
    """pty slave (the agent's serial port) <-> pty master <-> UDP to the sim vehicle on `udp_port`."""

    def __init__(self, udp_port: int, host: str = "127.0.0.1"):
        self.master, slave = pty.openpty()
        tty.setraw(slave)  # bytes through unchanged (MAVLink is binary: no echo, no CR/LF mapping)
        self.slave_path = os.ttyname(slave)
        self._slave = slave  # keep it open so the master does not see a hangup before MAVSDK opens it
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, udp_port))
        self.vehicle = None
        self.bytes = 0
        self._stop = False
        self.thread = threading.Thread(target=self._run, name=f"pty-relay-{udp_port}", daemon=True)
        self.thread.start()

    @property
    def connection(self) -> str:
        return f"serial://{self.slave_path}:921600"

    def _run(self) -> None:
        while not self._stop:
            try:
                r, _, _ = select.select([self.sock, self.master], [], [], 0.1)
            except (OSError, ValueError):  # closed under us
                return
            if self.sock in r:
                data, self.vehicle = self.sock.recvfrom(65536)
                os.write(self.master, data)
                self.bytes += len(data)
            if self.master in r:
                try:
                    data = os.read(self.master, 65536)
                except OSError:
                    continue
                if self.vehicle is not None:
                    self.sock.sendto(data, self.vehicle)
                self.bytes += len(data)

    def close(self) -> None:
        self._stop = True
        self.thread.join(2)
        self.sock.close()
        os.close(self.master)
        os.close(self._slave)
