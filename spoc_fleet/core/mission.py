"""Mission files (`spoc.mission/2`, TOML; version 1 files are migrated: core.schema): the scenario, vehicle, sensor catalogue, behaviour and simulator.

Validation lives here and only here; the rest of the code takes a `Mission` as correct.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .constants import MAX_BATCH_SWARM
from .errors import SpocInputError, validate_file
from .fileio import dumps_toml, read_toml
from .schema import schema_name

MISSION_SCHEMA = schema_name("spoc.mission")
DEFAULT_MISSION = "thesis-aggregation"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_numbers(cls, value, info):
        """`latency_s = true` is a typo, not 1.0: numbers must be written as numbers."""
        if isinstance(value, bool) and cls.model_fields[info.field_name].annotation in (int, float):
            raise ValueError(f"must be a number, not {str(value).lower()}")
        return value


class Scenario(_Section):
    swarm_size: int = Field(7, ge=1, le=MAX_BATCH_SWARM)
    formation_radius_m: float = Field(2.5, gt=0)
    takeoff_altitude_m: float = Field(5.0, gt=0)
    leader_force_n: float = Field(1.0, ge=0)
    leader_heading_deg: float = 45.0
    initial_yaw_deg: float = 0.0
    swarm_phase_s: float = Field(60.0, gt=0)
    record_rate_hz: float = Field(10.0, gt=0)
    objective_window: int = Field(25, ge=3)
    collision_min_altitude_m: float = Field(4.0, ge=0)
    penalty_maximised: float = Field(0.2, ge=0, le=1)
    penalty_minimised: float = Field(1.8, ge=1)

    @model_validator(mode="after")
    def _window_fits(self):
        samples = int(round(self.swarm_phase_s * self.record_rate_hz)) + 1
        if self.objective_window > samples:
            raise ValueError(
                f"objective_window {self.objective_window} needs {self.objective_window} samples but "
                f"swarm_phase_s x record_rate_hz gives only {samples}"
            )
        if self.collision_min_altitude_m >= self.takeoff_altitude_m:
            raise ValueError("collision_min_altitude_m must be below takeoff_altitude_m")
        return self

    @property
    def samples(self) -> int:
        """Recorded positions in the swarm phase, t = 0 included."""
        return int(round(self.swarm_phase_s * self.record_rate_hz)) + 1


class Vehicle(_Section):
    centre_frame_kg: float = Field(0.168, gt=0)
    outer_frame_kg: float = Field(0.190, ge=0)
    battery_kg: float = Field(0.054, ge=0)
    rotor_kg: float = Field(0.010, ge=0)
    rotor_count: int = Field(4, ge=3, le=8)
    frame_radius_m: float = Field(0.18, gt=0, le=2)
    collision_distance_m: float = Field(0.45, ge=0)
    lift_check_tilt_deg: float = Field(30.0, ge=0, lt=90, description=(
        "chosen: a genome's copter must hold its weight with its rotors tilted this far (thrust x cos tilt), else "
        "the JSBSim backend refuses it: ArduPilot's ANGLE_MAX default (30 deg), the tilt its controller may use"))

    @property
    def bare_mass_kg(self) -> float:
        """Mass without sonars (thesis table 2.1)."""
        return self.centre_frame_kg + self.outer_frame_kg + self.battery_kg + self.rotor_kg * self.rotor_count


class SensorCatalogue(_Section):
    max_sensors: int = Field(16, ge=1, le=64)
    fov_deg_min: float = Field(10.0, gt=0, lt=180)
    fov_deg_max: float = Field(80.0, gt=0, lt=180)
    range_m_min: float = Field(0.5, gt=0)
    range_m_max: float = Field(7.65, gt=0)
    min_reading_m: float = Field(0.1524, ge=0)
    resolution_m: float = Field(0.01, ge=0)
    sensor_kg: float = Field(0.006, ge=0)
    update_rate_hz: float = Field(10.0, gt=0)
    noise_sd_m: float = Field(0.02, ge=0)
    noise_sd_fraction: float = Field(0.01, ge=0)
    dropout_probability: float = Field(0.05, ge=0, le=1)

    @model_validator(mode="after")
    def _ordered(self):
        if self.fov_deg_min > self.fov_deg_max:
            raise ValueError("fov_deg_min must not exceed fov_deg_max")
        if self.range_m_min > self.range_m_max:
            raise ValueError("range_m_min must not exceed range_m_max")
        if self.min_reading_m >= self.range_m_min:
            raise ValueError("min_reading_m must be below range_m_min")
        return self


class Behaviour(_Section):
    comfort_distance_m: float = Field(3.5, gt=0)


class Success(_Section):
    """Cohesive flight, the success criterion of one run (docs/evolution.md, "Cohesive flight")."""

    radius_m: float | None = Field(None, gt=0, description=(
        "every copter within this distance of the swarm centre over the objective window; default "
        "min(2 x behaviour.comfort_distance_m, sensors.range_m_max)"))
    follow_fraction: float = Field(0.5, gt=0, le=1, description=(
        "the centre's displacement along the leader's heading over the swarm phase must be at least this "
        "fraction of the leader's own"))
    min_travel_m: float | None = Field(None, ge=0, description=(
        "and at least this many metres (the swarm moves, not only the leader); default the radius"))


class Simulator(_Section):
    fidelity: Literal["realistic", "ideal"] = "realistic"
    control_rate_hz: float = Field(10.0, gt=0)
    physics_rate_hz: float = Field(50.0, gt=0)
    latency_s: float = Field(0.1, ge=0)
    response_lag_s: float = Field(0.3, ge=0)
    max_accel_mps2: float = Field(3.0, gt=0)
    max_speed_mps: float = Field(5.0, gt=0)
    drag_per_s: float = Field(0.25, ge=0)
    gust_accel_sd_mps2: float = Field(0.15, ge=0)
    gust_time_constant_s: float = Field(2.0, gt=0)
    # Model switches of the batch simulator (docs/fidelity.md's ablation); the defaults are the model above.
    sensing: Literal["cones", "true-neighbours"] = "cones"
    reciprocal_sensing: bool = False
    control: Literal["acceleration", "velocity"] = "acceleration"
    velocity_gain_mps_per_n: float = Field(1.0, gt=0)
    velocity_time_constant_s: float = Field(0.5, gt=0)
    ar3_short_range: Literal["gazi-passino", "held-at-peak"] = "gazi-passino"

    @property
    def model_switches(self) -> dict:
        """The switches that differ from the default model (empty for the model every backend flies)."""
        return {k: getattr(self, k) for k in MODEL_SWITCH_DEFAULTS if getattr(self, k) != MODEL_SWITCH_DEFAULTS[k]}

    @model_validator(mode="after")
    def _rates(self):
        ratio = self.physics_rate_hz / self.control_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics_rate_hz must be a whole multiple of control_rate_hz (got {self.physics_rate_hz} / "
                f"{self.control_rate_hz})"
            )
        return self

    @property
    def substeps(self) -> int:
        return int(round(self.physics_rate_hz / self.control_rate_hz))


MODEL_SWITCH_DEFAULTS = {"sensing": "cones", "reciprocal_sensing": False, "control": "acceleration",
                         "ar3_short_range": "gazi-passino"}


class Safety(_Section):
    """The flying agent's safety layer (spoc-fleet agent / fly)."""

    geofence_radius_m: float = Field(400.0, gt=0)
    geofence_min_altitude_m: float = Field(2.0, ge=0)
    geofence_max_altitude_m: float = Field(10.0, gt=0)
    stale_range_periods: float = Field(3.0, gt=0)
    coordinator_timeout_s: float = Field(2.0, gt=0)
    hold_before_land_s: float = Field(5.0, ge=0)
    altitude_kp_per_s2: float = Field(2.0, gt=0)
    altitude_kd_per_s: float = Field(2.5, ge=0)
    hold_kp_per_s2: float = Field(1.0, gt=0)
    hold_kd_per_s: float = Field(1.8, ge=0)
    ready_altitude_m: float = Field(0.25, gt=0)
    ready_climb_mps: float = Field(0.25, gt=0)
    # the agent's time budgets and its landing test (spoc-fleet agent); wall = wall-clock s, else mission s
    agent_connect_timeout_s: float = Field(30.0, gt=0, description=(
        "chosen: wall s for MAVSDK to find the autopilot on its link; seconds when it is up, 30 s covers a flight "
        "controller still booting"))
    agent_health_timeout_s: float = Field(60.0, gt=0, description=(
        "chosen: wall s for the flight controller to report a good position estimate before the agent gives up"))
    agent_command_timeout_s: float = Field(300.0, gt=0, description=(
        "chosen: wall s the agent waits in preflight for the coordinator's take-off command (time to start it)"))
    takeoff_timeout_s: float = Field(60.0, gt=0, description=(
        "chosen: mission s for the take-off to reach the ready barrier (agent, the JSBSim backend); a working "
        "climb takes seconds (5 m at 1 m/s), past this it is stuck"))
    agent_call_timeout_s: float = Field(5.0, gt=0, description=(
        "chosen: wall s for any single MAVSDK call (arm, take-off, mode, disarm) to answer; a live link answers "
        "in milliseconds"))
    landing_timeout_s: float = Field(60.0, gt=0, description=(
        "chosen: mission s a copter may still be in the air after its land command before the agent reports an "
        "error; 3x a descent from the 10 m fence ceiling at ArduPilot's LAND_SPEED (50 cm/s)"))
    landed_height_m: float = Field(0.3, gt=0, description=(
        "chosen: a copter not in the air (MAVSDK) and lower than this above home has landed; above the FINken's "
        "feet and the height estimate's noise, below the fence floor"))
    # the coordinator's time budgets (spoc-fleet fly, fly --sim, rehearse)
    coordinator_ready_s: float = Field(120.0, gt=0, description=(
        "chosen: s for every copter to report, pass preflight, take off and reach the ready barrier (fly --sim)"))
    coordinator_ready_rehearsal_s: float = Field(180.0, gt=0, description=(
        "chosen: the same for a rehearsal, whose router, TLS sessions, serial links and agents start too"))
    coordinator_ready_fleet_s: float = Field(300.0, gt=0, description=(
        "chosen: the same for a real fleet: flight controllers boot and find their position estimate"))
    copter_lost_after_s: float = Field(2.0, gt=0, description=(
        "chosen: mission s without a copter's status (sent every 0.25 s) before the coordinator counts it lost"))
    coordinator_swarm_slack_s: float = Field(5.0, ge=0, description=(
        "chosen: lockstep: sim s past the swarm phase's end for every copter's last pose to arrive (10 Hz poses)"))
    coordinator_wall_factor: float = Field(2.0, ge=1, description=(
        "chosen: without lockstep the swarm phase may take this many times its wall time (duration / speed) "
        "on a loaded host ..."))
    coordinator_wall_slack_s: float = Field(30.0, ge=0, description=(
        "chosen: ... plus this many wall s, before the coordinator gives up and lands the fleet"))
    coordinator_landing_s: float = Field(90.0, gt=0, description=(
        "chosen: mission s the coordinator waits after land-all for every copter to report landed: the agents' "
        "landing_timeout_s plus 30 s for the command and the disarm (so an agent's own timeout is heard first)"))
    coordinator_landing_wall_slack_s: float = Field(10.0, ge=0, description=(
        "chosen: without lockstep, wall s added to coordinator_landing_s / speed for the agents to report"))

    @model_validator(mode="after")
    def _band(self):
        if self.geofence_min_altitude_m >= self.geofence_max_altitude_m:
            raise ValueError("geofence_min_altitude_m must be below geofence_max_altitude_m")
        if self.landed_height_m >= self.geofence_min_altitude_m:
            raise ValueError("landed_height_m must be below geofence_min_altitude_m (a landed copter is under "
                             "the fence floor)")
        if self.coordinator_landing_s < self.landing_timeout_s:
            raise ValueError("coordinator_landing_s must be at least landing_timeout_s (the agents time out first "
                             "and say why)")
        return self


class Mission(_Section):
    """A whole mission file. Sections may be omitted; then the thesis defaults apply."""

    schema_: Literal[MISSION_SCHEMA] = Field(MISSION_SCHEMA, alias="schema")
    name: str = "unnamed"
    description: str = ""
    scenario: Scenario = Scenario()
    vehicle: Vehicle = Vehicle()
    sensors: SensorCatalogue = SensorCatalogue()
    behaviour: Behaviour = Behaviour()
    simulator: Simulator = Simulator()
    safety: Safety = Safety()
    success: Success = Success()

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    @model_validator(mode="after")
    def _control_matches_record(self):
        alt = self.scenario.takeoff_altitude_m
        if not self.safety.geofence_min_altitude_m < alt < self.safety.geofence_max_altitude_m:
            raise ValueError(
                f"scenario.takeoff_altitude_m {alt} must lie inside the safety altitude band "
                f"({self.safety.geofence_min_altitude_m}, {self.safety.geofence_max_altitude_m})"
            )
        ratio = self.simulator.control_rate_hz / self.scenario.record_rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                "simulator.control_rate_hz must be a whole multiple of scenario.record_rate_hz "
                f"(got {self.simulator.control_rate_hz} / {self.scenario.record_rate_hz})"
            )
        return self

    # Derived quantities used throughout, in SI units.
    @property
    def leader_force_ne(self) -> tuple[float, float]:
        h = math.radians(self.scenario.leader_heading_deg)
        f = self.scenario.leader_force_n
        return (f * math.cos(h), f * math.sin(h))

    @property
    def cohesive_radius_m(self) -> float:
        """The cohesive-flight radius: `success.radius_m`, else min(2 x comfort distance, longest sensor range)."""
        if self.success.radius_m is not None:
            return self.success.radius_m
        return min(2.0 * self.behaviour.comfort_distance_m, self.sensors.range_m_max)

    @property
    def cohesive_min_travel_m(self) -> float:
        """How far the swarm centre must move along the leader's heading: `success.min_travel_m`, else the radius."""
        t = self.success.min_travel_m
        return self.cohesive_radius_m if t is None else t

    def with_changes(self, **sections) -> "Mission":
        """A copy with some fields of some sections replaced: `with_changes(scenario={"swarm_size": 5})`."""
        data = self.model_dump(by_alias=True)
        for section, values in sections.items():
            if isinstance(values, dict):
                data[section] = {**data[section], **values}
            else:
                data[section] = values
        return parse_mission(data, source="(changed mission)")

    def to_toml(self) -> str:
        """The mission as TOML text through tomli-w, so any string round-trips (comments are not kept)."""
        return dumps_toml(self.model_dump(by_alias=True, exclude_none=True))


def apply_settings(mission: Mission, settings: list[str], option: str = "--set") -> Mission:
    """The mission with `SECTION.FIELD=VALUE` settings applied (the CLI's `--set`, repeatable).

    VALUE is a TOML scalar (`0`, `0.5`, `true`, `"ideal"`; a bare word that is not TOML is taken as a
    string), and the changed mission is validated by the same model as a file, so an unknown key or an
    ill-typed value is an error naming `--set KEY`.
    """
    data = mission.model_dump(by_alias=True)
    for item in settings:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SpocInputError(option, f"must be KEY=VALUE with KEY a dotted mission field, e.g. "
                                         f"simulator.latency_s=0 (got {item!r})")
        section, dot, field = key.partition(".")
        sections = {k for k, v in Mission.model_fields.items() if isinstance(v.default, BaseModel)}
        if not dot:
            if section in sections:
                raise SpocInputError(f"{option} {key}", f"is a section; name a field in it, e.g. {section}."
                                     f"{next(iter(type(Mission.model_fields[section].default).model_fields))}")
            if section not in ("name", "description"):
                raise SpocInputError(f"{option} {key}", "unknown mission field (allowed: name, description, or "
                                     f"SECTION.FIELD with SECTION one of {', '.join(sorted(sections))})")
        elif section not in sections:
            raise SpocInputError(f"{option} {key}", f"unknown mission section (allowed: {', '.join(sorted(sections))})")
        elif field not in type(Mission.model_fields[section].default).model_fields:
            allowed = ", ".join(type(Mission.model_fields[section].default).model_fields)
            raise SpocInputError(f"{option} {key}", f"unknown field of section {section} (allowed: {allowed})")
        value = _toml_scalar(text.strip())
        if dot:
            data[section] = {**data[section], field: value}
        else:
            data[section] = value
    try:
        return parse_mission(data, source=None)
    except SpocInputError as exc:
        raise SpocInputError(f"{option} {exc.field}", exc.problem) from None


def _toml_scalar(text: str):
    """A TOML scalar from the command line; a bare word (`ideal`) is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_mission(data: dict, source: str | None = None) -> Mission:
    return validate_file(Mission, data, MISSION_SCHEMA, source, "mission file")


def default_mission_path() -> Path:
    return Path(str(resources.files("missions").joinpath(f"{DEFAULT_MISSION}.toml")))


def load_mission(path: str | Path | None = None) -> Mission:
    """Load and validate a mission file; None means the shipped thesis mission."""
    p = Path(path) if path is not None else default_mission_path()
    return parse_mission(read_toml(p, "mission"), source=str(p))
