"""Shared by the MAVLink / Zenoh / sim CLI tests: free ports and a running world."""

from __future__ import annotations

import os
import random
import socket
import sys
import time


def free_udp_base(n: int, tries: int = 200) -> int:
    """A base port such that base .. base + n - 1 are all free for UDP on this machine now."""
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(tries):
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
    raise RuntimeError("no free UDP port range")


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def world_factory():
    """The world class the tests fly: the real lockstep `sim_bridge.world.World`."""
    dev = os.environ.get("SPOC_DEV_STANDIN_WORLD")  # development only, before the real world existed
    if dev:
        sys.path.insert(0, os.path.dirname(dev))
        return __import__(os.path.splitext(os.path.basename(dev))[0]).World
    from sim_bridge.world import World

    return World
