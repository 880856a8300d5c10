"""The FINken's physical parameters (`finken.toml`, schema `spoc.finken/1`) and what follows from them.

Masses are not here: they come from the mission (thesis table 2.1) and the genome at load time.
"""

from __future__ import annotations

import math
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from spoc_fleet.core.errors import SpocInputError, from_pydantic
from spoc_fleet.core.fileio import read_toml
from spoc_fleet.core.constants import GRAVITY_MPS2

FINKEN_SCHEMA = "spoc.finken/1"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Geometry(_Section):
    rotor_arm_m: float = Field(gt=0)
    prop_diameter_m: float = Field(gt=0)
    rotor_height_m: float
    battery_below_m: float = Field(ge=0)
    outer_frame_points: int = Field(ge=3, le=64)
    centre_frame_side_m: float = Field(gt=0)
    battery_size_m: tuple[float, float, float]


class Motors(_Section):
    hover_throttle_reference: float = Field(gt=0, lt=1)
    reference_sensor_count: int = Field(ge=0, le=64)
    thrust_expo: float = Field(ge=0, le=1)
    max_thrust_per_motor_n: float = Field(gt=0)
    motor_time_constant_s: float = Field(gt=0)
    yaw_torque_per_thrust_m: float = Field(ge=0)
    rotor_azimuth_deg: tuple[float, ...]
    rotor_spin_ccw: tuple[bool, ...]

    @model_validator(mode="after")
    def _same_count(self):
        if len(self.rotor_azimuth_deg) != len(self.rotor_spin_ccw) or len(self.rotor_azimuth_deg) < 3:
            raise ValueError("rotor_azimuth_deg and rotor_spin_ccw need one entry per rotor (at least 3)")
        return self

    def thrust_fraction(self, u):
        """Thrust / max thrust for a motor command u in [0, 1] (ArduPilot's MOT_THST_EXPO curve)."""
        e = self.thrust_expo
        return (1.0 - e) * u + e * u * u

    def command_for_fraction(self, f):
        """Inverse of `thrust_fraction` (works on numpy arrays)."""
        e = self.thrust_expo
        if e == 0:
            return f
        return (-(1.0 - e) + ((1.0 - e) ** 2 + 4.0 * e * f) ** 0.5) / (2.0 * e)


class Aero(_Section):
    rotor_drag_per_n_s_per_m: float = Field(ge=0)
    cd_area_horizontal_m2: float = Field(ge=0)
    cd_area_vertical_m2: float = Field(ge=0)


class Ground(_Section):
    foot_radius_m: float = Field(gt=0)
    foot_below_m: float = Field(gt=0)
    spring_n_per_m: float = Field(gt=0)
    damping_n_s_per_m: float = Field(ge=0)
    static_friction: float = Field(ge=0)
    dynamic_friction: float = Field(ge=0)


class Site(_Section):
    latitude_deg: float = Field(ge=-85, le=85)
    longitude_deg: float = Field(ge=-180, le=180)


class FinkenParams(_Section):
    schema_: Literal["spoc.finken/1"] = Field(FINKEN_SCHEMA, alias="schema")
    geometry: Geometry
    motors: Motors
    aero: Aero
    ground: Ground
    site: Site

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    @property
    def rotor_count(self) -> int:
        return len(self.motors.rotor_azimuth_deg)

    def rotor_positions_body_m(self):
        """(R, 3) rotor hub positions in the FRD body frame (z down, so the rotors sit at negative z)."""
        g = self.geometry
        return [
            (g.rotor_arm_m * math.cos(math.radians(a)), g.rotor_arm_m * math.sin(math.radians(a)), -g.rotor_height_m)
            for a in self.motors.rotor_azimuth_deg
        ]


def default_params_path() -> Path:
    return Path(str(resources.files("sim_bridge.jsbsim").joinpath("finken.toml")))


@lru_cache(maxsize=8)
def _load(path: str) -> FinkenParams:
    p = Path(path)
    data = read_toml(p, "finken")
    if data.get("schema") != FINKEN_SCHEMA:
        raise SpocInputError("schema", f"must be {FINKEN_SCHEMA!r} (got {data.get('schema')!r})", str(p))
    try:
        return FinkenParams.model_validate(data)
    except ValidationError as exc:
        raise from_pydantic(exc, str(p)) from None


def load_params(path: str | Path | None = None) -> FinkenParams:
    """Load and validate finken.toml (None: the shipped one)."""
    return _load(str(Path(path) if path is not None else default_params_path()))
