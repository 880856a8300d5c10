"""The sonar part catalogue shipped with the domain (`sonar_catalogue.toml`) and the part suggestion per sensor.

A part *covers* a sensor gene when its beam is at least the gene's FOV and its range at least the gene's
range. We suggest, among the parts that cover it, an I2C part first (sixteen sonars are wired on one I2C
bus; a flight controller has a handful of analog inputs) and then the narrowest beam, so the real sensor
sees as little as possible outside the evolved cone.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .choices import INTERFACES
from .errors import SpocInputError, from_pydantic
from .genome import Sensor

CATALOGUE_SCHEMA = "spoc.sonar-catalogue/1"
CATALOGUE_FILE = "sonar_catalogue.toml"

# ArduPilot RNGFNDx_TYPE per interface (AP_RangeFinder_Params: 1 Analog, 2 MaxbotixI2C, 100 SITL).
RNGFND_TYPE = {"analog": 1, "i2c": 2}
RNGFND_TYPE_SITL = 100


class Part(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    part: str
    name: str
    interface: Literal[INTERFACES]
    beam_deg: float = Field(gt=0, lt=180, description="full cone angle on a copter-sized target (beam plot C/D)")
    beam_small_deg: float = Field(gt=0, lt=180, description="full cone angle on a 1 in dowel (beam plot B)")
    max_range_m: float = Field(gt=0)
    min_range_m: float = Field(ge=0)
    rate_hz: float = Field(gt=0)
    mass_g: float = Field(gt=0)
    datasheet: str
    analog_scaling_m_per_v: float | None = Field(None, gt=0, description="RNGFNDn_SCALING of the AN output")

    @model_validator(mode="after")
    def _analog_scaling(self):
        if self.interface == "analog" and self.analog_scaling_m_per_v is None:
            raise ValueError(f"{self.part}: an analog part needs analog_scaling_m_per_v (ArduPilot RNGFNDn_SCALING)")
        return self

    @property
    def rngfnd_type(self) -> int:
        return RNGFND_TYPE[self.interface]

    def covers(self, sensor: Sensor) -> bool:
        return self.beam_deg >= sensor.fov_deg and self.max_range_m >= sensor.range_m


class Catalogue(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: Literal["spoc.sonar-catalogue/1"] = Field(CATALOGUE_SCHEMA, alias="schema")
    part: tuple[Part, ...] = Field(min_length=1)


@dataclass(frozen=True)
class Suggestion:
    """The part for one sensor; `covers` is False when no part does (then the closest one is named)."""

    part: Part
    covers: bool
    note: str


def load_catalogue(path: str | Path | None = None) -> Catalogue:
    """Load a catalogue file; None means the one shipped in the package."""
    if path is None:
        text = resources.files("spoc_fleet.core").joinpath(CATALOGUE_FILE).read_text(encoding="utf-8")
        source = CATALOGUE_FILE
    else:
        p = Path(path)
        if not p.exists():
            raise SpocInputError("catalogue", f"file {p} does not exist")
        text, source = p.read_text(encoding="utf-8"), str(p)
    try:
        data = tomllib.loads(text)
        return Catalogue.model_validate(data)
    except tomllib.TOMLDecodeError as exc:
        raise SpocInputError("(file)", f"not valid TOML: {exc}", source) from None
    except ValidationError as exc:
        raise from_pydantic(exc, source) from None


@lru_cache(maxsize=1)
def default_catalogue() -> Catalogue:
    return load_catalogue(None)


def suggest_part(sensor: Sensor, catalogue: Catalogue | None = None) -> Suggestion:
    """The part to buy for one sensor gene (see the module docstring for the rule)."""
    parts = (catalogue or default_catalogue()).part
    covering = [p for p in parts if p.covers(sensor)]
    if covering:
        best = min(covering, key=lambda p: (p.interface != "i2c", p.beam_deg, p.max_range_m))
        return Suggestion(best, True, f"beam {best.beam_deg:g} deg >= FOV, range {best.max_range_m:g} m >= gene")
    # Nothing covers: the part that misses least (in FOV deficit, then range deficit), said plainly.
    def deficit(p: Part):
        return (max(0.0, sensor.fov_deg - p.beam_deg), max(0.0, sensor.range_m - p.max_range_m), p.interface != "i2c")

    best = min(parts, key=deficit)
    short = []
    if best.beam_deg < sensor.fov_deg:
        short.append(f"beam {best.beam_deg:g} deg < FOV {sensor.fov_deg:.1f} deg")
    if best.max_range_m < sensor.range_m:
        short.append(f"range {best.max_range_m:g} m < {sensor.range_m:.2f} m")
    return Suggestion(best, False, "NO PART COVERS this gene; closest: " + ", ".join(short))
