"""Fleet config (`spoc.fleet/1`) and companion-agent config (`spoc.agent/1`), both TOML.

The fleet file describes the real (or simulated) fleet once: its name, how Zenoh connects, optional TLS,
user/password and access control, and per copter its id, MAVLink connection and genome. `spoc-export
bundle` turns one copter of it into that copter's `agent.toml`, which `spoc-fleet agent --config FILE`
loads with `load_agent_config`. Validation lives here only; paths in a file are relative to its folder.

Access control (enforced by the router, `spoc-fleet router` or `zenohd -c` with `fleet router-config`):
only the coordinator publishes commands (`coordinator_publish`), each copter publishes only its own
keys (`copter_publish`, `{id}` = its copter id); everyone may subscribe to the fleet's keys. With mutual
TLS a participant's user name must also be its certificate's common name.

Secure by default: `security_gaps` names what a fleet lacks of TLS (mutual), authentication and the ACL;
`fly --fleet` and `agent` refuse such a bus unless `--insecure`. `spoc-fleet fleet init` writes a fleet
whose `[zenoh.tls]`/`[zenoh.auth]` paths are per copter (`{id}`), with `[coordinator]` and `[router]`
holding the ground side's credentials. Zenoh config keys: eclipse-zenoh DEFAULT_CONFIG.json5
(`transport.link.tls.*`, `transport.auth.usrpwd.*`, `access_control`; github.com/eclipse-zenoh/zenoh
commit 98fc881, the behaviour tested against eclipse-zenoh 1.10.2 in tests/test_fleet_security.py).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .choices import RANGES_SOURCES
from .constants import MAX_MAVLINK_COPTERS
from .fc_params import FlightController
from .errors import SpocInputError, validate_file
from .fileio import dumps_toml, read_toml
from .firmware import FIRMWARES
from .schema import schema_name

FLEET_SCHEMA = schema_name("spoc.fleet")
AGENT_SCHEMA = schema_name("spoc.agent")

_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
_CONNECTION = re.compile(r"^(serial://[^:]+:\d+|udpin://\S+:\d+|udpout://\S+:\d+|tcp(in|out)?://\S+:\d+)$")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)


def _endpoints(v: list[str], field_name: str) -> list[str]:
    for e in v:
        if not _ENDPOINT.match(e):
            raise ValueError(f"{field_name} endpoint {e!r} is not a Zenoh locator like 'tcp/192.168.1.10:7447'")
    return v


class ZenohTls(_Model):
    """TLS files for `tls/` endpoints (zenoh `transport.link.tls`)."""

    root_ca_certificate: str
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    enable_mtls: bool = False


class ZenohAuth(_Model):
    """User/password authentication (zenoh `transport.auth.usrpwd`). Prefer `password_file` to an inline password."""

    user: str = Field(min_length=1)
    password: str | None = None
    password_file: str | None = None
    dictionary_file: str | None = Field(None, description="listener side (router): file of user:password lines")

    @model_validator(mode="after")
    def _one_secret(self):
        if (self.password is None) == (self.password_file is None):
            raise ValueError("give exactly one of password or password_file")
        return self


class Zenoh(_Model):
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = Field(default_factory=list)
    listen: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    tls: ZenohTls | None = None
    auth: ZenohAuth | None = None

    @field_validator("connect")
    @classmethod
    def _c(cls, v):
        return _endpoints(v, "connect")

    @field_validator("listen")
    @classmethod
    def _l(cls, v):
        return _endpoints(v, "listen")

    @model_validator(mode="after")
    def _reachable(self):
        if not self.connect and not self.listen and not self.multicast_scouting:
            raise ValueError("give connect or listen endpoints (or enable multicast_scouting)")
        if any(e.startswith(("tls/", "quic/")) for e in self.connect + self.listen) and self.tls is None:
            raise ValueError("tls/ or quic/ endpoints need a [zenoh.tls] section")
        return self

    def config_dict(self, auth_password: str | None = None, base: str | Path | None = None) -> dict:
        """The zenoh 1.x configuration as a dict (for `zenoh.Config.from_json5(json.dumps(...))`).

        `auth_password` overrides the password (e.g. read from `password_file` by the caller); relative
        file paths are taken relative to `base` (the folder of the file they came from).
        """
        cfg: dict = {
            "mode": self.mode,
            "connect": {"endpoints": list(self.connect)},
            "listen": {"endpoints": list(self.listen)},
            "scouting": {"multicast": {"enabled": self.multicast_scouting}},
        }
        transport: dict = {}
        if self.tls is not None:
            transport["link"] = {"tls": {k: (str(_under(base, v)) if isinstance(v, str) else v)
                                         for k, v in self.tls.model_dump(exclude_none=True).items()}}
        if self.auth is not None:
            pw = auth_password if auth_password is not None else self.auth.password
            if pw is None:
                pw = read_secret(_under(base, self.auth.password_file), "zenoh.auth.password_file")
            transport["auth"] = {"usrpwd": {"user": self.auth.user, "password": pw}}
            if self.auth.dictionary_file is not None:
                transport["auth"]["usrpwd"]["dictionary_file"] = self.auth.dictionary_file
        if transport:
            cfg["transport"] = transport
        return cfg


def _under(base: str | Path | None, rel: str) -> Path:
    p = Path(rel)
    return p if p.is_absolute() or base is None else Path(base) / p


def read_secret(path: Path, field: str) -> str:
    """A password file's one line; a missing or empty file is named."""
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise SpocInputError(field, f"{path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpocInputError(field, f"cannot read {path}: {exc}") from None
    if not text:
        raise SpocInputError(field, f"{path} is empty")
    return text


class Coordinator(_Model):
    """The ground station's own credentials (`fly --fleet`): its Zenoh user, password and certificate."""

    user: str = "coordinator"
    password_file: str
    certificate: str | None = None
    private_key: str | None = None


class Router(_Model):
    """The ground router (`spoc-fleet router`, or `zenohd` with `fleet router-config`)."""

    listen: list[str] = Field(default_factory=lambda: ["tls/0.0.0.0:7447"])
    certificate: str | None = None
    private_key: str | None = None
    users_file: str | None = Field(None, description="user:password lines the router accepts (0600)")

    @field_validator("listen")
    @classmethod
    def _l(cls, v):
        return _endpoints(v, "listen")


class Acl(_Model):
    """Who may publish what; key templates use `{fleet}` and `{id}`."""

    enabled: bool = True
    coordinator_user: str = "coordinator"
    copter_user: str = "copter-{id}"
    coordinator_publish: list[str] = Field(default_factory=lambda: ["spoc/{fleet}/cmd/**"])
    copter_publish: list[str] = Field(default_factory=lambda: ["spoc/{fleet}/copter/{id}/**"])
    subscribe: list[str] = Field(default_factory=lambda: ["spoc/{fleet}/**"])

    def user(self, copter_id: int | None) -> str:
        return self.coordinator_user if copter_id is None else self.copter_user.format(id=copter_id)

    def publish_keys(self, fleet: str, copter_id: int | None) -> list[str]:
        """Key expressions one participant may publish on (copter_id None = the coordinator)."""
        tmpl = self.coordinator_publish if copter_id is None else self.copter_publish
        return [t.format(fleet=fleet, id=copter_id) for t in tmpl]

    def access_control(self, fleet: str, copter_ids: list[int], bind_certificates: bool = False) -> dict:
        """zenoh 1.x `access_control` section: deny by default, allow the publications above.

        `bind_certificates` (mutual TLS): a subject is its user name AND a certificate of that common name."""
        pub = ["put", "delete"]
        sub = ["declare_subscriber", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
        everyone = [self.coordinator_user] + [self.user(c) for c in copter_ids]
        rules = [{"id": "subscribe", "messages": sub, "flows": ["ingress", "egress"], "permission": "allow",
                  "key_exprs": [t.format(fleet=fleet, id="*") for t in self.subscribe]},
                 {"id": "deliver", "messages": ["put", "delete"], "flows": ["egress"], "permission": "allow",
                  "key_exprs": [t.format(fleet=fleet, id="*") for t in self.subscribe]},
                 {"id": "coordinator-publish", "messages": pub, "flows": ["ingress"], "permission": "allow",
                  "key_exprs": self.publish_keys(fleet, None)}]
        def subject(sid: str, users: list[str]) -> dict:
            return {"id": sid, "usernames": users, **({"cert_common_names": users} if bind_certificates else {})}

        subjects = [subject("everyone", everyone), subject("coordinator", [self.coordinator_user])]
        policies = [{"rules": ["subscribe", "deliver"], "subjects": ["everyone"]},
                    {"rules": ["coordinator-publish"], "subjects": ["coordinator"]}]
        for c in copter_ids:
            rules.append({"id": f"copter-{c}-publish", "messages": pub, "flows": ["ingress"], "permission": "allow",
                          "key_exprs": self.publish_keys(fleet, c)})
            subjects.append(subject(f"copter-{c}", [self.user(c)]))
            policies.append({"rules": [f"copter-{c}-publish"], "subjects": [f"copter-{c}"]})
        return {"enabled": self.enabled, "default_permission": "deny", "rules": rules, "subjects": subjects,
                "policies": policies}


def _connection(v: str) -> str:
    if not _CONNECTION.match(v):
        raise ValueError(
            f"{v!r} is not a MAVLink connection like 'serial:///dev/ttyAMA0:921600', 'udpin://0.0.0.0:14540' "
            "or 'udpout://127.0.0.1:14550'"
        )
    return v


class Copter(_Model):
    id: int = Field(ge=1, le=MAX_MAVLINK_COPTERS, description="copter id, also its MAVLink system id")
    connection: str = Field(description="MAVLink connection URL (mavsdk >= 4 form)")
    genome: str | None = Field(None, description="genome file for this copter, relative to the fleet file")
    ranges_source: Literal[RANGES_SOURCES] = "mavlink"
    home_ne_m: tuple[float, float] = Field((0.0, 0.0), description="where the copter stands before take-off, "
                                           "north/east in m of the fleet's frame (its place in the formation); the "
                                           "agent publishes its pose in that frame")

    @field_validator("connection")
    @classmethod
    def _conn(cls, v):
        return _connection(v)


class Fleet(_Model):
    schema_: Literal[FLEET_SCHEMA] = Field(FLEET_SCHEMA, alias="schema")
    name: str
    description: str = ""
    mission: str | None = Field(None, description="mission file relative to the fleet file; None = thesis mission")
    genome: str | None = Field(None, description="default genome for copters that name none")
    zenoh: Zenoh
    coordinator: Coordinator | None = None
    router: Router | None = None
    acl: Acl | None = None
    flight_controller: FlightController = Field(
        default_factory=FlightController, description="the copters' board: analog pins, I2C bus, companion port")
    copter: tuple[Copter, ...] = Field(min_length=1)

    @field_validator("name")
    @classmethod
    def _name(cls, v):
        if not _NAME.match(v):
            raise ValueError(f"{v!r}: lower-case letters, digits, '-' and '_' (it is part of Zenoh keys)")
        return v

    @model_validator(mode="after")
    def _unique(self):
        ids = [c.id for c in self.copter]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"copter ids must be unique (repeated: {dup})")
        if self.acl is not None and self.acl.enabled and self.zenoh.auth is None:
            raise ValueError("an enabled [acl] needs [zenoh.auth]: access control is by user name")
        return self

    def copter_zenoh(self, copter_id: int) -> Zenoh:
        """The [zenoh] section as copter `copter_id` uses it: `{id}` in user and file names filled in."""
        z = self.zenoh
        fill = {"id": copter_id}
        tls = z.tls
        if tls is not None:
            tls = tls.model_copy(update={k: v.format(**fill) for k, v in tls.model_dump(exclude_none=True).items()
                                         if isinstance(v, str)})
        auth = z.auth
        if auth is not None:
            auth = auth.model_copy(update={"user": auth.user.format(**fill), "password_file":
                                           auth.password_file.format(**fill) if auth.password_file else None})
        return z.model_copy(update={"tls": tls, "auth": auth})

    def coordinator_zenoh(self) -> tuple[Zenoh, str | None]:
        """The [zenoh] section as the coordinator uses it (its [coordinator] credentials) and its password file."""
        z, c = self.zenoh, self.coordinator
        if c is None:  # an older file: the [zenoh] section is the coordinator's own
            return z, z.auth.password_file if z.auth is not None else None
        tls = z.tls
        if tls is not None:
            tls = tls.model_copy(update={"connect_certificate": c.certificate, "connect_private_key": c.private_key})
        auth = ZenohAuth(user=c.user, password_file=c.password_file)
        return z.model_copy(update={"tls": tls, "auth": auth}), c.password_file

    def copter_by_id(self, copter_id: int) -> Copter:
        for c in self.copter:
            if c.id == copter_id:
                return c
        raise SpocInputError("--copter-id", f"fleet {self.name!r} has no copter {copter_id} "
                             f"(ids: {', '.join(str(c.id) for c in self.copter)})")


def check_homes(ids, homes_ne_m, mission) -> None:
    """Copters of one fleet must stand apart: two places closer than the mission's collision distance would be a
    collision on the record before anything flew (each copter's pose is its own local position + its `home_ne_m`)."""
    import numpy as np

    from spoc_fleet.core.episode import centres_collide

    h = np.asarray(homes_ne_m, float).reshape(-1, 2)
    dx, dy = (h[:, None, :] - h[None, :, :]).transpose(2, 0, 1)
    d = np.hypot(dx, dy)
    lim = mission.vehicle.collision_distance_m
    close = centres_collide(dx, dy, lim)  # the one collision rule
    for a in range(len(h)):
        for b in range(a + 1, len(h)):
            if close[a, b]:
                raise SpocInputError("home_ne_m", f"copters {ids[a]} and {ids[b]} stand {d[a, b]:.2f} m apart "
                                     f"({tuple(h[a])} and {tuple(h[b])}), closer than the collision distance "
                                     f"{lim:g} m: give each [[copter]] its own home_ne_m (its place in the "
                                     "formation, north/east m), as spoc-fleet fleet init writes them")


def security_gaps(zenoh: Zenoh, acl_enabled: bool | None = None) -> list[str]:
    """What a bus lacks of being secure: mutual TLS on every endpoint, user/password auth, the ACL.

    `acl_enabled` None = not known here (an agent's file: the ACL lives in the router)."""
    gaps = []
    endpoints = zenoh.connect + zenoh.listen
    if zenoh.multicast_scouting:
        gaps.append("multicast scouting is on (anyone on the network finds the fleet)")
    if not endpoints or not all(e.startswith(("tls/", "quic/")) for e in endpoints):
        gaps.append("TLS (every endpoint tls/...)")
    elif zenoh.tls is None or not zenoh.tls.enable_mtls:
        gaps.append("mutual TLS ([zenoh.tls] enable_mtls = true with a certificate)")
    elif zenoh.mode != "peer" and not (zenoh.tls.connect_certificate and zenoh.tls.connect_private_key):
        gaps.append("a client certificate ([zenoh.tls] connect_certificate and connect_private_key)")
    if zenoh.auth is None:
        gaps.append("authentication ([zenoh.auth] user and password_file)")
    if acl_enabled is False:
        gaps.append("the ACL ([acl] enabled = true)")
    return gaps


def fleet_security_gaps(fleet: Fleet) -> list[str]:
    return security_gaps(fleet.coordinator_zenoh()[0], bool(fleet.acl and fleet.acl.enabled))


def router_config(fleet: Fleet, base: str | Path, listen: list[str] | None = None,
                  users_file: str | Path | None = None) -> dict:
    """The ground router's zenoh config (`spoc-fleet router` opens it in-process; `fleet router-config` writes
    it for `zenohd -c`): endpoints, the TLS listener (mutual when the fleet's is), the user dictionary, the ACL.
    """
    r = fleet.router or Router(listen=listen or ["tcp/0.0.0.0:7447"])
    listen = list(listen or r.listen)
    cfg: dict = {"mode": "router", "listen": {"endpoints": listen},
                 "scouting": {"multicast": {"enabled": fleet.zenoh.multicast_scouting}}}
    tls = fleet.zenoh.tls
    if any(e.startswith(("tls/", "quic/")) for e in listen):
        if tls is None or not (r.certificate and r.private_key):
            raise SpocInputError("router", "tls/ endpoints need [zenoh.tls] root_ca_certificate and [router] "
                                           "certificate and private_key (spoc-fleet fleet init writes them)")
        cfg["transport"] = {"link": {"tls": {
            "root_ca_certificate": str(_under(base, tls.root_ca_certificate).resolve()),
            "listen_certificate": str(_under(base, r.certificate).resolve()),
            "listen_private_key": str(_under(base, r.private_key).resolve()),
            "enable_mtls": tls.enable_mtls}}}
    users = users_file if users_file is not None else (_under(base, r.users_file) if r.users_file else None)
    if fleet.acl is not None and fleet.acl.enabled:
        if users is None:
            raise SpocInputError("--users", "the fleet's [acl] identifies users: give the router's user:password "
                                            "file ([router] users_file)")
        if not Path(users).exists():
            raise SpocInputError("--users", f"{users} does not exist")
        cfg.setdefault("transport", {})["auth"] = {"usrpwd": {"dictionary_file": str(Path(users).resolve())}}
        cfg["access_control"] = fleet.acl.access_control(fleet.name, [c.id for c in fleet.copter],
                                                         bind_certificates=bool(tls and tls.enable_mtls))
    return cfg


class AgentConfig(_Model):
    """What one companion agent needs; written by `spoc-export bundle`, read by `spoc-fleet agent --config`."""

    schema_: Literal[AGENT_SCHEMA] = Field(AGENT_SCHEMA, alias="schema")
    copter_id: int = Field(ge=1, le=MAX_MAVLINK_COPTERS)
    fleet: str
    connection: str
    genome: str = Field(description="genome file, relative to this file's folder")
    mission: str = Field(description="mission file, relative to this file's folder")
    ranges_source: Literal[RANGES_SOURCES] = "mavlink"
    params: str | None = Field(None, description="expected spoc-fork parameter file (the agent may check the FC)")
    firmware: Literal[FIRMWARES] = Field(
        "spoc-fork", description="the flight controller's firmware: its rangefinder instance table (the bundle's)")
    home_ne_m: tuple[float, float] = Field((0.0, 0.0), description="the copter's take-off place in the fleet's frame")
    zenoh: Zenoh
    provenance: dict = Field(default_factory=dict, description="genome sha256, tool version, date")

    @field_validator("connection")
    @classmethod
    def _conn(cls, v):
        return _connection(v)

    def resolve(self, config_path: str | Path, rel: str) -> Path:
        p = Path(rel)
        return p if p.is_absolute() else Path(config_path).resolve().parent / p

    def to_toml(self) -> str:
        return dumps_toml(self.model_dump(by_alias=True, exclude_none=True))


# ---- loading ----------------------------------------------------------------------------------
def _load_toml(path: str | Path, what: str) -> tuple[dict, str]:
    return read_toml(path, what), str(Path(path))


def _validate(model, data: dict, schema: str, source: str):
    return validate_file(model, data, schema, source)


def parse_fleet(data: dict, source: str | None = None) -> Fleet:
    return _validate(Fleet, data, FLEET_SCHEMA, source or "(fleet)")


def load_fleet(path: str | Path) -> Fleet:
    data, src = _load_toml(path, "fleet")
    return parse_fleet(data, src)


def parse_agent_config(data: dict, source: str | None = None) -> AgentConfig:
    return _validate(AgentConfig, data, AGENT_SCHEMA, source or "(agent config)")


def load_agent_config(path: str | Path) -> AgentConfig:
    """Load `agent.toml`; use `cfg.resolve(path, cfg.genome)` for the files it names."""
    data, src = _load_toml(path, "--config")
    return parse_agent_config(data, src)
