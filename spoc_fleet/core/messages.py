"""Messages of the fleet bus (Zenoh): schema-tagged JSON, one pydantic model each, validated here only.

Keys (`<fleet>` is the fleet name, `<id>` the copter index):
  spoc/<fleet>/copter/<id>/ranges  ->  RangesMessage    (`spoc.ranges/1`)   world or on-board sonar driver
  spoc/<fleet>/copter/<id>/pose    ->  PoseMessage      (`spoc.pose/1`)     world (sim) or agent (real)
  spoc/<fleet>/copter/<id>/status  ->  StatusMessage    (`spoc.status/1`)   agent, a few times a second
  spoc/<fleet>/copter/<id>/event   ->  EventMessage     (`spoc.event/1`)    agent, each safety transition
  spoc/<fleet>/cmd/heartbeat       ->  HeartbeatMessage (`spoc.heartbeat/1`) coordinator
  spoc/<fleet>/cmd/command         ->  CommandMessage   (`spoc.command/1`)  coordinator
  spoc/<fleet>/cmd/params          ->  ParamRequestMessage (`spoc.paramrequest/1`) coordinator, in preflight
Only the coordinator publishes under cmd/ and each copter only under its own copter/<id>/ (the
fleet file's access control enforces it on real fleets).

A consumer decodes with `BusDecoder.decode(key, payload)`: a malformed message (not JSON, wrong
fields) or a foreign one (other schema, a key that does not match the payload or this fleet) is
dropped, counted by reason and logged (rate-limited), never raised.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator

log = logging.getLogger("spoc_fleet.bus")

RANGES_SCHEMA = "spoc.ranges/1"
POSE_SCHEMA = "spoc.pose/1"
KEY_ROOT = "spoc"


def copter_key(fleet: str, copter_id: int | str, kind: str) -> str:
    """spoc/<fleet>/copter/<id>/<kind>: everything one copter (or its world stand-in) publishes."""
    return f"{KEY_ROOT}/{fleet}/copter/{copter_id}/{kind}"


def ranges_key(fleet: str, copter_id: int | str) -> str:
    return copter_key(fleet, copter_id, "ranges")


def pose_key(fleet: str, copter_id: int | str) -> str:
    return copter_key(fleet, copter_id, "pose")


def status_key(fleet: str, copter_id: int | str) -> str:
    return copter_key(fleet, copter_id, "status")


def event_key(fleet: str, copter_id: int | str) -> str:
    return copter_key(fleet, copter_id, "event")


def cmd_key(fleet: str, kind: str) -> str:
    """spoc/<fleet>/cmd/<kind>: what only the coordinator publishes."""
    return f"{KEY_ROOT}/{fleet}/cmd/{kind}"


def fleet_keys(fleet: str) -> str:
    """Key expression matching every copter message of a fleet."""
    return f"{KEY_ROOT}/{fleet}/copter/*/*"


def check_fleet_name(fleet: str, field: str = "--fleet") -> str:
    """A fleet name is one key chunk, with the fleet file's rule (lower-case letters, digits, '-', '_')."""
    from .errors import SpocInputError
    from .fleet import _NAME

    if not isinstance(fleet, str) or not _NAME.match(fleet):
        raise SpocInputError(field, f"must be lower-case letters, digits, '-' and '_' (got {fleet!r})")
    return fleet


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    copter_id: int = Field(ge=0, le=65535)
    time_s: float = Field(ge=0, description="sim time of the reading")
    source: str = Field("", max_length=64, description="run id of the publisher (tells two sims apart)")

    def to_bytes(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()


class RangesMessage(_Message):
    """One copter's sonar readings at one instant: one reading per enabled sensor, in metres.

    `sensor_index[k]` is the genome index of the sensor that read `ranges_m[k]`; a reading equal
    to that sensor's `max_range_m[k]` means nothing was detected.
    """

    schema_: Literal["spoc.ranges/1"] = Field(RANGES_SCHEMA, alias="schema")
    sensor_index: tuple[int, ...] = Field(max_length=64)
    ranges_m: tuple[float, ...] = Field(max_length=64)
    max_range_m: tuple[float, ...] = Field(max_length=64)
    genome_sha256: str = Field("", max_length=64)

    @model_validator(mode="after")
    def _consistent(self):
        n = len(self.sensor_index)
        if len(self.ranges_m) != n or len(self.max_range_m) != n:
            raise ValueError("sensor_index, ranges_m and max_range_m must have the same length")
        if any(i < 0 for i in self.sensor_index):
            raise ValueError("sensor_index must be >= 0")
        for r, m in zip(self.ranges_m, self.max_range_m):
            if not (m > 0 and 0 <= r <= m + 1e-9):
                raise ValueError("every reading lies in [0, max_range_m] and max_range_m > 0")
        return self

    def detected(self) -> tuple[bool, ...]:
        return tuple(r < m for r, m in zip(self.ranges_m, self.max_range_m))


class PoseMessage(_Message):
    """One copter's true pose at one instant: NED world position and velocity, roll/pitch/yaw."""

    schema_: Literal["spoc.pose/1"] = Field(POSE_SCHEMA, alias="schema")
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]
    attitude_rpy_rad: tuple[float, float, float]

    @property
    def yaw_rad(self) -> float:
        return self.attitude_rpy_rad[2]


STATUS_SCHEMA = "spoc.status/1"
EVENT_SCHEMA = "spoc.event/1"
HEARTBEAT_SCHEMA = "spoc.heartbeat/1"
COMMAND_SCHEMA = "spoc.command/1"
PARAM_REQUEST_SCHEMA = "spoc.paramrequest/1"


def heartbeat_key(fleet: str) -> str:
    return cmd_key(fleet, "heartbeat")


def command_key(fleet: str) -> str:
    return cmd_key(fleet, "command")


def params_request_key(fleet: str) -> str:
    """The coordinator's preflight parameter request (`ParamRequestMessage`)."""
    return cmd_key(fleet, "params")


def sim_control_key(fleet: str) -> str:
    """Fault injection into a simulated world (never present on a real fleet)."""
    return cmd_key(fleet, "sim")


MAX_PREFLIGHT_PARAMS = 4096  # names one preflight request may check (an exported file has ~150; see below)
PARAM_NAME_PATTERN = r"^[A-Za-z0-9_]{1,16}$"  # MAVLink PARAM_VALUE.param_id: at most 16 characters


class StatusMessage(_Message):
    """An agent's state: its phase, its safety mode, health, and (in preflight) the parameters the coordinator asked for.

    `time_s` is the agent's mission clock (wall x speed). `latency_ms` holds the range-to-setpoint
    latency percentiles measured so far (p50, p99). A flight controller holds any number of parameters (ArduCopter
    4.7 about 1500); the status never carries them all: `params` holds the values of exactly the names of the
    coordinator's request `params_request` (a `ParamRequestMessage`: source/seq) that the flight controller has, so its
    size is the request's, not the firmware's; a requested name absent from `params` is one the copter lacks.
    `param_count` is how many parameters the agent read from the flight controller.
    """

    schema_: Literal["spoc.status/1"] = Field(STATUS_SCHEMA, alias="schema")
    phase: Literal["connecting", "preflight", "takeoff", "ready", "flying", "landing", "landed", "error"]
    mode: str = Field("", max_length=32)
    healthy: bool = False
    armed: bool = False
    in_air: bool = False
    position_ned_m: tuple[float, float, float] | None = None
    genome_sha256: str = Field("", max_length=64)
    params: dict[str, float] | None = Field(None, max_length=MAX_PREFLIGHT_PARAMS)
    params_request: str = Field("", max_length=96, description="the ParamRequestMessage `params` answers: source/seq")
    param_count: int | None = Field(None, ge=0, description="parameters read from the flight controller")
    setpoints: int = Field(0, ge=0)
    dropped_messages: int = Field(0, ge=0, description="malformed or foreign bus messages the agent dropped")
    latency_ms: tuple[float, float] | None = None
    error: str = Field("", max_length=500)
    firmware: str = Field("", max_length=64, description="what the flight controller's AUTOPILOT_VERSION says, "
                          "e.g. '4.7.0 dev'")


class EventMessage(_Message):
    """One logged transition of an agent (safety layer, phase change, fault)."""

    schema_: Literal["spoc.event/1"] = Field(EVENT_SCHEMA, alias="schema")
    text: str = Field(max_length=500)
    level: Literal["info", "warning", "error"] = "info"


class _CoordinatorMessage(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    time_s: float = Field(ge=0, description="the coordinator's mission clock")
    source: str = Field("", max_length=64, description="run id of the coordinator")
    seq: int = Field(0, ge=0)

    def to_bytes(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()


class HeartbeatMessage(_CoordinatorMessage):
    schema_: Literal["spoc.heartbeat/1"] = Field(HEARTBEAT_SCHEMA, alias="schema")


class CommandMessage(_CoordinatorMessage):
    """A command to all copters (`targets` empty) or to the listed ones; `leader_id` rides on `start`."""

    schema_: Literal["spoc.command/1"] = Field(COMMAND_SCHEMA, alias="schema")
    command: Literal["takeoff", "start", "land", "kill", "abort"]
    targets: tuple[int, ...] = Field((), max_length=1000)
    leader_id: int | None = Field(None, ge=0)

    def addresses(self, copter_id: int) -> bool:
        return not self.targets or copter_id in self.targets


class ParamRequestMessage(_CoordinatorMessage):
    """Preflight: the parameters the coordinator will compare (its expected file's names, and WP_YAW_BEHAVIOR).

    Each agent answers in its status with the values its flight controller holds for these names. The request is
    as large as the expected file (the export's, ~150 names), whatever the firmware's parameter count; a
    coordinator that would ask for more than `MAX_PREFLIGHT_PARAMS` stops with an error naming the count."""

    schema_: Literal["spoc.paramrequest/1"] = Field(PARAM_REQUEST_SCHEMA, alias="schema")
    names: tuple[Annotated[str, StringConstraints(pattern=PARAM_NAME_PATTERN)], ...] = Field(
        max_length=MAX_PREFLIGHT_PARAMS)

    @property
    def request_id(self) -> str:
        """What a status names when it answers this request."""
        return f"{self.source}/{self.seq}"


class SimControlMessage(_CoordinatorMessage):
    """Tell a simulated world to stop publishing some copters' ranges (a sonar fault, for tests), or that some copters'
    firmware processes have exited (real firmware in the loop: the world stops waiting for their frames at once)."""

    schema_: Literal["spoc.simcontrol/1"] = Field("spoc.simcontrol/1", alias="schema")
    mute_ranges: tuple[int, ...] = Field((), max_length=1000)
    firmware_gone: tuple[int, ...] = Field((), max_length=1000)


BusMessage = Union[RangesMessage, PoseMessage, StatusMessage, EventMessage, HeartbeatMessage, CommandMessage,
                   ParamRequestMessage, SimControlMessage]
_BY_KIND = {"ranges": (RANGES_SCHEMA, RangesMessage), "pose": (POSE_SCHEMA, PoseMessage),
            "status": (STATUS_SCHEMA, StatusMessage), "event": (EVENT_SCHEMA, EventMessage)}
_CMD_KINDS = {"heartbeat": (HEARTBEAT_SCHEMA, HeartbeatMessage), "command": (COMMAND_SCHEMA, CommandMessage),
              "params": (PARAM_REQUEST_SCHEMA, ParamRequestMessage), "sim": ("spoc.simcontrol/1", SimControlMessage)}


class BusDecoder:
    """Decode bus messages of one fleet; drop, count and log (at most once a second per reason) the bad ones."""

    def __init__(self, fleet: str, source_filter: str | None = None, log_interval_s: float = 1.0):
        self.fleet = fleet
        self.source_filter = source_filter
        self.dropped: Counter[str] = Counter()
        self.accepted = 0
        self._log_interval_s = log_interval_s
        self._last_log: dict[str, float] = {}

    def _drop(self, reason: str, key: str, detail: str) -> None:
        self.dropped[reason] += 1
        now = time.monotonic()
        if now - self._last_log.get(reason, -math.inf) >= self._log_interval_s:
            self._last_log[reason] = now
            log.warning("dropped %s message on %s: %s (%d so far)", reason, key, detail[:200], self.dropped[reason])

    def decode(self, key: str, payload: bytes) -> BusMessage | None:
        """The message for `key`, or None (dropped and counted) when it is malformed or foreign."""
        parts = str(key).split("/")
        if len(parts) == 4 and parts[0] == KEY_ROOT and parts[2] == "cmd" and parts[3] in _CMD_KINDS:
            return self._decode_cmd(key, parts, payload)
        if len(parts) != 5 or parts[0] != KEY_ROOT or parts[2] != "copter" or parts[4] not in _BY_KIND:
            self._drop("foreign", key, "not a copter key of the form spoc/<fleet>/copter/<id>/<kind>")
            return None
        if parts[1] != self.fleet:
            self._drop("foreign", key, f"fleet {parts[1]!r}, expected {self.fleet!r}")
            return None
        if not parts[3].isdigit():
            self._drop("foreign", key, f"copter id {parts[3]!r} is not a number")
            return None
        msg = self._validate(key, payload, *_BY_KIND[parts[4]])
        if msg is None:
            return None
        if msg.copter_id != int(parts[3]):
            self._drop("foreign", key, f"copter_id {msg.copter_id} on the key of copter {parts[3]}")
            return None
        return self._accept(key, msg)

    def _accept(self, key: str, msg):
        """The last check of every message: from the expected source, if one is set; then count it."""
        if self.source_filter is not None and msg.source != self.source_filter:
            self._drop("foreign", key, f"source {msg.source!r}, expected {self.source_filter!r}")
            return None
        self.accepted += 1
        return msg

    def _validate(self, key: str, payload: bytes, schema: str, model):
        try:
            data = json.loads(bytes(payload))
        except (UnicodeDecodeError, ValueError, TypeError) as exc:
            self._drop("malformed", key, f"not JSON ({exc})")
            return None
        if not isinstance(data, dict):
            self._drop("malformed", key, "not a JSON object")
            return None
        if data.get("schema") != schema:
            self._drop("foreign", key, f"schema {data.get('schema')!r}, expected {schema!r}")
            return None
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first.get("loc", ()))
            self._drop("malformed", key, f"{model.__name__} {where}: {first.get('msg', exc)}" if where
                       else f"{model.__name__}: {first.get('msg', exc)}")
            return None

    def _decode_cmd(self, key: str, parts: list[str], payload: bytes):
        if parts[1] != self.fleet:
            self._drop("foreign", key, f"fleet {parts[1]!r}, expected {self.fleet!r}")
            return None
        msg = self._validate(key, payload, *_CMD_KINDS[parts[3]])
        if msg is None:
            return None
        return self._accept(key, msg)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


# ---- lockstep (simulation only): the world's clock ticks and the participants' answers ---------------------------
TICK_SCHEMA = "spoc.tick/1"
# real firmware behind the world's relay: while a copter is still taking off (phase preflight / takeoff) the world
# stands only at ticks on this sim-time grid, and the agents send their start-up commands there
BOOT_TICK_S = 1.0
BOOT_PHASES = ("", "preflight", "takeoff")
ANSWER_SCHEMA = "spoc.answer/1"


def tick_key(fleet: str) -> str:
    """spoc/<fleet>/sim/tick: the simulated world's control ticks (lockstep, never on a real fleet)."""
    return f"{KEY_ROOT}/{fleet}/sim/tick"


def answer_key(fleet: str, who: str) -> str:
    """spoc/<fleet>/sim/answer/<who>: a lockstep participant's answer to a tick (`copter-3`, `coordinator`)."""
    return f"{KEY_ROOT}/{fleet}/sim/answer/{who}"


def copter_participant(copter_id: int) -> str:
    return f"copter-{int(copter_id)}"


class TickMessage(BaseModel):
    """The world stands at sim time `time_s` (tick `tick`) until every live participant answered this tick.

    Published after this tick's ranges and poses. `phases` are the participants' phases from their answers
    to the previous tick (what the coordinator decides on; for people and logs), `command_seq` the newest command
    the coordinator had sent by then (an agent waits until it has that command), `muted` the copters whose ranges
    were withheld, `dropped` the participants that missed the wall-clock grace (out of lockstep for good),
    `dropped_copters` their copter ids and `silent_copters` the copters whose firmware fell silent.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)
    schema_: Literal["spoc.tick/1"] = Field(TICK_SCHEMA, alias="schema")
    tick: int = Field(ge=0)
    time_s: float = Field(ge=0)
    source: str = Field("", max_length=64)
    phases: dict[str, str] = Field(default_factory=dict, max_length=1000)
    muted: tuple[int, ...] = Field((), max_length=1000)
    dropped: tuple[str, ...] = Field((), max_length=1000)
    dropped_copters: tuple[int, ...] = Field((), max_length=1000)
    command_seq: int = Field(0, ge=0)
    silent_copters: tuple[int, ...] = Field((), max_length=1000, description="real firmware in the loop: copters "
                                            "whose firmware stopped sending physics frames (hung or dead)")
    collision_s: float | None = Field(None, ge=0, description="first physics step since the previous tick at "
                                      "which the collision rule held (thesis 6.1), checked by the world")

    def to_bytes(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()


class AnswerMessage(BaseModel):
    """A participant is done with tick `tick`; a copter names itself and the one setpoint it sent through MAVSDK for
    it (and, on real firmware, the MAV_CMD ids of the COMMAND_LONGs it sent at this tick: the world's relay holds
    the tick until they are in), the coordinator the sequence number of the newest command it has sent."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)
    schema_: Literal["spoc.answer/1"] = Field(ANSWER_SCHEMA, alias="schema")
    who: str = Field(pattern=r"^(coordinator|copter-\d{1,5})$")
    tick: int = Field(ge=0)
    time_s: float = Field(ge=0)
    phase: str = Field("", max_length=32)
    setpoint_ned: tuple[float, float, float] | None = None
    copter_id: int | None = Field(None, ge=0)
    command_seq: int | None = Field(None, ge=0)
    commands: tuple[int, ...] = Field((), max_length=16)
    leaving: bool = False

    def to_bytes(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()


def decode_lockstep(model, payload: bytes):
    """A TickMessage / AnswerMessage from a payload, or None when it is not one (dropped, never raised)."""
    try:
        return model.model_validate_json(bytes(payload))
    except (ValidationError, ValueError, TypeError) as exc:
        log.debug("dropped lockstep message: %s", exc)
        return None
