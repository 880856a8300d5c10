"""The fleet bus: Zenoh sessions, a decoding inbox, publishers, and the world's range/pose publisher.

One module for every side of the bus (the agent, the coordinator, the simulated world). Sessions meet only
through the endpoints given (`listen` / `connect`, e.g. `tcp/127.0.0.1:7447`), with multicast scouting
off, so parallel runs on one machine never mix. Zenoh calls subscribers on its own threads; `Inbox` hands
decoded messages to an asyncio loop, and the decoder drops, counts and logs what is malformed or foreign
instead of raising.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading

import zenoh

from .errors import SpocInputError
from .fleet import Zenoh
from .messages import (BusDecoder, EventMessage, PoseMessage, RangesMessage, copter_key, event_key, pose_key,
                       ranges_key, sim_control_key)

log = logging.getLogger("spoc_fleet.core.bus")


def is_loopback(endpoint: str) -> bool:
    """A Zenoh locator on this machine only (tcp/127.0.0.1:7447, tcp/localhost:..., unixsock-stream/...)."""
    import ipaddress

    proto, _, rest = endpoint.partition("/")
    if proto == "unixsock-stream":
        return True
    host = rest.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoint(endpoint: str, field: str = "--zenoh-listen") -> str:
    """A Zenoh locator such as tcp/127.0.0.1:7447 (protocol/host:port)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "udp", "quic", "tls", "ws", "unixsock-stream") or (
        proto != "unixsock-stream" and not (host and port.isdigit() and 0 < int(port) < 65536)
    ):
        raise SpocInputError(field, f"must look like tcp/127.0.0.1:7447 (got {endpoint!r})")
    return endpoint


def zenoh_config(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = ()) -> zenoh.Config:
    """No multicast scouting, only the given endpoints. A session that only connects is a client (it reaches
    everyone through the router or peer it connects to; a listener-less peer behind a router receives
    nothing in zenoh 1.x), one that listens is a peer."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"' if connect and not listen else '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(listen=(), connect=()) -> zenoh.Session:
    for e in listen:
        check_endpoint(e, "--zenoh-listen")
    for e in connect:
        check_endpoint(e, "--zenoh-connect")
    try:
        return zenoh.open(zenoh_config(listen, connect))
    except zenoh.ZError as exc:
        raise SpocInputError("--zenoh-listen", f"cannot open a Zenoh session on {list(listen) or list(connect)}: {exc}")



def open_bus(zenoh_settings: Zenoh | None = None, listen=(), connect=(), password: str | None = None,
             base=None) -> zenoh.Session:
    """A session from a fleet/agent file's [zenoh] section (its relative paths under `base`), or from endpoints
    (simulation: a client of the coordinator's router when it only connects)."""
    if zenoh_settings is None:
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


class FleetPublisher:
    """Publishes each copter's ranges and pose; watches the fleet's keys for messages that are not its own."""

    def __init__(self, session: zenoh.Session, fleet: str, n_copters: int, source: str, watch: bool = True):
        self.session = session
        self.fleet = fleet
        self.source = source
        self._ranges = [session.declare_publisher(ranges_key(fleet, i)) for i in range(n_copters)]
        self._pose = [session.declare_publisher(pose_key(fleet, i)) for i in range(n_copters)]
        self.published = 0
        self.decoder = BusDecoder(fleet)
        self.foreign_sources: set[str] = set()
        self._lock = threading.Lock()
        # watch the kinds this world publishes (agents' status and events on the same copter keys are theirs)
        self._subs = [session.declare_subscriber(copter_key(fleet, "*", kind), self._on_sample)
                      for kind in ("ranges", "pose")] if watch else []
        self.control: list = []  # fault-injection messages for a simulated world (spoc/<fleet>/cmd/sim)
        if watch:
            self._subs.append(session.declare_subscriber(sim_control_key(fleet), self._on_control))

    def _on_sample(self, sample) -> None:
        # Zenoh calls this on its own thread: decode, and only count what is not ours.
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            if b'"source":"' + self.source.encode() + b'"' in payload:
                return  # our own publication, looped back
            with self._lock:
                msg = self.decoder.decode(key, payload)
                if msg is not None:
                    self.foreign_sources.add(msg.source)
                    self.decoder._drop("foreign", key, f"another publisher ({msg.source!r}) on this fleet's keys")
                    self.decoder.accepted -= 1
        except Exception as exc:  # never let a peer's message reach Zenoh's thread as an exception
            log.warning("bus watcher: %s", exc)

    def _on_control(self, sample) -> None:
        try:
            with self._lock:
                msg = self.decoder.decode(str(sample.key_expr), sample.payload.to_bytes())
                if msg is not None:
                    self.control.append(msg)
        except Exception as exc:
            log.warning("sim control: %s", exc)

    def take_control(self) -> list:
        with self._lock:
            out, self.control = self.control, []
        return out

    @property
    def dropped(self) -> dict[str, int]:
        with self._lock:
            return dict(self.decoder.dropped)

    def publish_ranges(self, msg: RangesMessage) -> None:
        self._ranges[msg.copter_id].put(msg.to_bytes())
        self.published += 1

    def publish_pose(self, msg: PoseMessage) -> None:
        self._pose[msg.copter_id].put(msg.to_bytes())
        self.published += 1

    def publish_event(self, copter_id: int, time_s: float, text: str, level: str = "info") -> None:
        """An event of copter `copter_id`'s simulated flight controller, on that copter's event key."""
        self.session.put(event_key(self.fleet, copter_id), EventMessage(
            copter_id=copter_id, time_s=max(time_s, 0.0), source=self.source, text=text[:500], level=level).to_bytes())
        self.published += 1

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        for p in self._ranges + self._pose:
            p.undeclare()
        self._ranges, self._pose = [], []
