"""Messages of the fleet bus (Zenoh): schema-tagged JSON, one pydantic model each, validated here only.

Keys (`<fleet>` is the fleet name, `<id>` the copter index):
  spoc/<fleet>/copter/<id>/ranges  ->  RangesMessage (`spoc.ranges/1`)
  spoc/<fleet>/copter/<id>/pose    ->  PoseMessage   (`spoc.pose/1`)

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
from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

log = logging.getLogger("spoc_fleet.bus")

RANGES_SCHEMA = "spoc.ranges/1"
POSE_SCHEMA = "spoc.pose/1"
KEY_ROOT = "spoc"


def ranges_key(fleet: str, copter_id: int | str) -> str:
    return f"{KEY_ROOT}/{fleet}/copter/{copter_id}/ranges"


def pose_key(fleet: str, copter_id: int | str) -> str:
    return f"{KEY_ROOT}/{fleet}/copter/{copter_id}/pose"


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


BusMessage = Union[RangesMessage, PoseMessage]
_BY_KIND = {"ranges": (RANGES_SCHEMA, RangesMessage), "pose": (POSE_SCHEMA, PoseMessage)}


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
        if len(parts) != 5 or parts[0] != KEY_ROOT or parts[2] != "copter" or parts[4] not in _BY_KIND:
            self._drop("foreign", key, "not a copter key of the form spoc/<fleet>/copter/<id>/<kind>")
            return None
        if parts[1] != self.fleet:
            self._drop("foreign", key, f"fleet {parts[1]!r}, expected {self.fleet!r}")
            return None
        if not parts[3].isdigit():
            self._drop("foreign", key, f"copter id {parts[3]!r} is not a number")
            return None
        schema, model = _BY_KIND[parts[4]]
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
            msg = model.model_validate(data)
        except ValidationError as exc:
            self._drop("malformed", key, str(exc.errors()[0].get("msg", exc)))
            return None
        if msg.copter_id != int(parts[3]):
            self._drop("foreign", key, f"copter_id {msg.copter_id} on the key of copter {parts[3]}")
            return None
        if self.source_filter is not None and msg.source != self.source_filter:
            self._drop("foreign", key, f"source {msg.source!r}, expected {self.source_filter!r}")
            return None
        self.accepted += 1
        return msg

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())
