"""Zenoh for the agent and the coordinator: open a session, subscribe with a decoder, publish models.

Zenoh calls subscribers on its own threads; `Inbox` hands decoded messages to an asyncio loop, and
the decoder drops, counts and logs what is malformed or foreign instead of raising.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading

import zenoh

from spoc_fleet.errors import SpocInputError
from spoc_fleet.fleet import Zenoh
from spoc_fleet.messages import BusDecoder

log = logging.getLogger("spoc_fleet.fly.bus")


def open_bus(zenoh_settings: Zenoh | None = None, listen=(), connect=(), password: str | None = None,
             base=None) -> zenoh.Session:
    """A session from a fleet/agent file's [zenoh] section (its relative paths under `base`), or from endpoints
    (simulation: a client of the coordinator's router when it only connects)."""
    if zenoh_settings is None:
        from sim_bridge.zenoh_bus import open_session

        return open_session(tuple(listen), tuple(connect))
    cfg = zenoh_settings.config_dict(password, base)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as exc:
        raise SpocInputError("zenoh", f"cannot open a Zenoh session with {cfg.get('connect')}: {exc}") from None


def open_router(listen) -> zenoh.Session:
    """A Zenoh router session on loopback endpoints: the hub of a simulated fleet (the ground router's role).

    Peers do not forward each other's messages; a router does, so the world, the agents and the
    coordinator meet through it without knowing each other's addresses.
    """
    from sim_bridge.zenoh_bus import check_endpoint

    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise SpocInputError("zenoh", f"cannot open a Zenoh router on {list(listen)}: {exc}") from None


class Inbox:
    """Decoded messages from Zenoh subscriptions, delivered to callbacks on an asyncio loop."""

    def __init__(self, session: zenoh.Session, fleet: str, loop: asyncio.AbstractEventLoop):
        self.session = session
        self.loop = loop
        self.decoder = BusDecoder(fleet)
        self._lock = threading.Lock()
        self._subs = []

    def subscribe(self, key_expr: str, handler) -> None:
        """Call `handler(message)` on the loop for every valid message on `key_expr`."""

        def on_sample(sample) -> None:
            try:
                key = str(sample.key_expr)
                payload = sample.payload.to_bytes()
                with self._lock:
                    msg = self.decoder.decode(key, payload)
                if msg is not None:
                    self.loop.call_soon_threadsafe(handler, msg)
            except RuntimeError:  # the loop is closed: we are shutting down
                pass
            except Exception as exc:  # never raise into Zenoh's thread
                log.warning("subscriber %s: %s", key_expr, exc)

        self._subs.append(self.session.declare_subscriber(key_expr, on_sample))

    @property
    def dropped(self) -> dict[str, int]:
        with self._lock:
            return dict(self.decoder.dropped)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may be gone already
                pass
        self._subs = []


class Publisher:
    """Declared publishers by key, so the hot path is one put."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._pubs: dict[str, object] = {}
        self.sent = 0

    def put(self, key: str, message) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(key)
        pub.put(message.to_bytes())
        self.sent += 1

    def close(self) -> None:
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._pubs = {}
