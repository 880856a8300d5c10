"""The genome (`spoc.genome/2`, JSON): AR function, two AR genes, a damping gene and up to 16 sonar sensors.

`damping_n_s_per_m` (beyond the thesis, issue 24) subtracts damping x the copter's own horizontal velocity from
its swarm force; 0, the thesis's pure AR behaviour, is what every `spoc.genome/1` file reads as, and a genome
without damping is written (bar the schema tag), hashed and flown exactly as before.

A sensor whose yaw lies outside [0, 2*pi) is disabled, so the sensor count evolves. Disabled
sensors stay in the genome (their genes may mutate back), but weigh nothing and sense nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .behaviour import AR, AR_FUNCTIONS, parse_ar_function
from .errors import SpocInputError, validate_file
from .mission import Behaviour, Mission, SensorCatalogue, Vehicle
from .schema import schema_name

if TYPE_CHECKING:
    import numpy as np

GENOME_SCHEMA = schema_name("spoc.genome")
TWO_PI = 2.0 * math.pi


class Sensor(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    yaw_rad: float
    fov_deg: float = Field(gt=0, lt=180)
    range_m: float = Field(gt=0)

    @property
    def enabled(self) -> bool:
        return 0.0 <= self.yaw_rad < TWO_PI


class Genome(BaseModel):
    """One individual: the swarm's shared behaviour genes and one copter's sensor layout."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    schema_: Literal[GENOME_SCHEMA] = Field(GENOME_SCHEMA, alias="schema")
    ar_function: Literal[AR_FUNCTIONS]
    pa: float = Field(ge=0)
    pb: float = Field(ge=0)
    damping_n_s_per_m: float = Field(0.0, ge=0, description="force per m/s of the copter's own velocity, against it")
    sensors: tuple[Sensor, ...] = Field(max_length=16)
    meta: dict = Field(default_factory=dict, description="free-form provenance; not part of the genes")

    @field_validator("ar_function", mode="before")
    @classmethod
    def _ar_name(cls, v):
        try:
            return parse_ar_function(v).name
        except SpocInputError:
            return v  # pydantic's Literal check names the allowed values

    @model_validator(mode="after")
    def _ar3_order(self):
        if AR[self.ar_function].has_comfort_distance and self.pa > self.pb:
            raise ValueError(
                f"AR {self.ar_function} needs pb >= pa so that a comfort distance exists (got pa={self.pa}, "
                f"pb={self.pb}); swap them"
            )
        return self

    # ---- derived -----------------------------------------------------------------------
    @property
    def enabled(self):
        """(S,) bool array: which sensors are enabled."""
        import numpy as np

        return np.array([s.enabled for s in self.sensors], dtype=bool)

    @property
    def n_enabled(self) -> int:
        return sum(s.enabled for s in self.sensors)

    def mass_kg(self, vehicle: Vehicle, catalogue: SensorCatalogue) -> float:
        """Table 2.1 masses plus one sonar per enabled sensor."""
        return vehicle.bare_mass_kg + catalogue.sensor_kg * self.n_enabled

    def pc(self, behaviour: Behaviour) -> float:
        """AR III's third parameter from the comfort distance d (DESIGN.md erratum): Pc = d^2 / ln(Pb/Pa)."""
        return ar3_pc(self.pa, self.pb, behaviour.comfort_distance_m)

    def genes_dict(self) -> dict:
        """The genes as the file holds them; no damping (the thesis's behaviour) is left out, so an undamped
        genome keeps its file and its hash."""
        damping = {"damping_n_s_per_m": self.damping_n_s_per_m} if self.damping_n_s_per_m else {}
        return {
            "ar_function": self.ar_function,
            "pa": self.pa,
            "pb": self.pb,
            **damping,
            "sensors": [s.model_dump() for s in self.sensors],
        }

    def sha256(self) -> str:
        """Hash of the genes only (not `meta`), stable across file formatting."""
        canon = json.dumps(self.genes_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode()).hexdigest()

    def to_json(self) -> str:
        data = {"schema": GENOME_SCHEMA, **self.genes_dict()}
        if self.meta:
            data["meta"] = self.meta
        return json.dumps(data, indent=2) + "\n"

    def check_catalogue(self, catalogue: SensorCatalogue, source: str | None = None) -> "Genome":
        """Raise unless every sensor's genes lie inside the mission's sensor catalogue."""
        if len(self.sensors) > catalogue.max_sensors:
            raise SpocInputError(
                "sensors", f"at most {catalogue.max_sensors} sensors (got {len(self.sensors)})", source
            )
        bounds = (("fov_deg", catalogue.fov_deg_min, catalogue.fov_deg_max, "deg"),
                  ("range_m", catalogue.range_m_min, catalogue.range_m_max, "m"))
        for i, s in enumerate(self.sensors):
            for gene, lo, hi, unit in bounds:
                v = getattr(s, gene)
                if not lo <= v <= hi:
                    raise SpocInputError(f"sensors[{i}].{gene}", f"must lie in the catalogue's [{lo}, {hi}] {unit} "
                                                                 f"(got {v})", source)
        return self


def ar3_pc(pa: float, pb: float, comfort_distance_m: float) -> float:
    """Pc = d^2 / ln(Pb/Pa), so that F_III(d) = 0; inf when Pa == Pb, 0 when Pa == 0 (both limits of F)."""
    if pa == 0:
        return 0.0
    log_ratio = math.log(pb / pa) if pb > 0 else -math.inf
    return comfort_distance_m**2 / log_ratio if log_ratio > 0 else math.inf


# ---- construction ------------------------------------------------------------------------
def reference_genome(ar_function: str = "III", n_sensors: int = 16, range_m: float = 7.0, fov_deg: float = 22.5) -> Genome:
    """The thesis's hand-designed reference (6.4): 16 evenly spaced sensors, 7 m, 22.5 deg; Pa=2, Pb=1 (swapped for III)."""
    ar_function = parse_ar_function(ar_function, "ar_function").name
    pa, pb = AR[ar_function].reference_pa_pb
    sensors = tuple(Sensor(yaw_rad=TWO_PI * i / n_sensors, fov_deg=fov_deg, range_m=range_m) for i in range(n_sensors))
    return Genome(ar_function=ar_function, pa=pa, pb=pb, sensors=sensors, meta={"origin": f"reference AR{ar_function}"})


def random_genome(
    rng,
    catalogue: SensorCatalogue,
    ar_function: str = "III",
    init_range: float = 10.0,
    damping_range_n_s_per_m: float = 0.0,
) -> Genome:
    """A random initial individual (thesis 4.3): all sensors present, genes uniform in their ranges; with a
    damping range > 0 the damping gene too, drawn last (so a draw without it is the thesis's, unchanged)."""
    n = catalogue.max_sensors
    yaw = rng.uniform(0.0, TWO_PI, n)
    fov = rng.uniform(catalogue.fov_deg_min, catalogue.fov_deg_max, n)
    rng_m = rng.uniform(catalogue.range_m_min, catalogue.range_m_max, n)
    pa, pb = rng.uniform(0.0, init_range, 2)
    if AR[ar_function].has_comfort_distance and pa > pb:
        pa, pb = pb, pa
    damping = float(rng.uniform(0.0, damping_range_n_s_per_m)) if damping_range_n_s_per_m > 0 else 0.0
    sensors = tuple(Sensor(yaw_rad=float(y), fov_deg=float(f), range_m=float(r)) for y, f, r in zip(yaw, fov, rng_m))
    return Genome(ar_function=ar_function, pa=float(pa), pb=float(pb), damping_n_s_per_m=damping, sensors=sensors)


# ---- files ------------------------------------------------------------------------------
def parse_genome(data, source: str | None = None, catalogue: SensorCatalogue | None = None) -> Genome:
    if isinstance(data, dict) and data.get("schema") == GENOME_SCHEMA:  # friendlier words for two common slips
        if isinstance(data.get("sensors"), list) and len(data["sensors"]) > 16:
            raise SpocInputError("sensors", f"at most 16 sensors (got {len(data['sensors'])})", source)
        try:
            parse_ar_function(data.get("ar_function", "I"))
        except SpocInputError as e:
            raise SpocInputError(e.field, e.problem, source) from None
    genome = validate_file(Genome, data, GENOME_SCHEMA, source, "genome")
    if catalogue is not None:
        genome.check_catalogue(catalogue, source)
    return genome


DEFAULT_GENOME = "cohesive-ARI"  # missions/genomes/: 100 % cohesive flight on the thesis mission (docs/evolution.md)


def default_genome_path() -> Path:
    """The genome `fly --sim` flies when given none: the shipped cohesive one (issue 24), not the thesis's
    reference, which collides in every run (`--reference` flies that)."""
    from importlib import resources

    return Path(str(resources.files("missions").joinpath(f"genomes/{DEFAULT_GENOME}.json")))


def load_genome(path: str | Path, catalogue: SensorCatalogue | None = None) -> Genome:
    """Load and validate a genome file; with a catalogue, also check the sensor bounds."""
    p = Path(path)
    if not p.exists():
        raise SpocInputError("genome", f"file {p} does not exist")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SpocInputError("(file)", f"not JSON ({exc})", str(p)) from None
    return parse_genome(data, str(p), catalogue)


# ---- the genes as numbers: one copter (plain Python), a batch (numpy) ------------------------
@dataclass(frozen=True)
class CopterGenes:
    """One genome's genes as floats and tuples, sensors padded to the mission's `max_sensors` (a padded sensor is
    disabled): what the agent's per-tick control law reads (no numpy in a companion's process), and the row
    `genome_arrays` stacks for the batched math."""

    ar_id: int  # 0 = I, 1 = II, 2 = III
    pa: float
    pb: float
    pc: float  # AR III only (inf/0 limits elsewhere)
    damping_n_s_per_m: float  # force against the copter's own velocity (0: the thesis's behaviour)
    yaw_rad: tuple[float, ...]  # (S,)
    half_fov_rad: tuple[float, ...]  # (S,)
    range_m: tuple[float, ...]  # (S,)
    enabled: tuple[bool, ...]  # (S,)
    mass_kg: float


def copter_genes(genome: Genome, mission: Mission) -> CopterGenes:
    s = mission.sensors.max_sensors
    pad = s - len(genome.sensors)
    yaw = tuple(x.yaw_rad for x in genome.sensors) + (-1.0,) * pad
    fov = tuple(x.fov_deg for x in genome.sensors) + (1.0,) * pad
    enabled = tuple(0.0 <= y < TWO_PI for y in yaw)
    return CopterGenes(
        ar_id=AR[genome.ar_function].id,
        pa=float(genome.pa),
        pb=float(genome.pb),
        pc=ar3_pc(genome.pa, genome.pb, mission.behaviour.comfort_distance_m),
        damping_n_s_per_m=float(genome.damping_n_s_per_m),
        yaw_rad=yaw,
        half_fov_rad=tuple(math.radians(f) / 2.0 for f in fov),
        range_m=tuple(x.range_m for x in genome.sensors) + (1.0,) * pad,
        enabled=enabled,
        mass_kg=mission.vehicle.bare_mass_kg + mission.sensors.sensor_kg * sum(enabled),
    )


@dataclass(frozen=True)
class GenomeArrays:
    """A batch of genomes as arrays (batch first), sensors padded to `max_sensors` and masked: the rows are
    `copter_genes`."""

    ar_id: np.ndarray  # (B,) int: 0 = I, 1 = II, 2 = III
    pa: np.ndarray  # (B,)
    pb: np.ndarray  # (B,)
    pc: np.ndarray  # (B,) AR III only (inf/0 limits elsewhere)
    damping_n_s_per_m: np.ndarray  # (B,)
    yaw_rad: np.ndarray  # (B, S)
    half_fov_rad: np.ndarray  # (B, S)
    range_m: np.ndarray  # (B, S)
    enabled: np.ndarray  # (B, S) bool
    mass_kg: np.ndarray  # (B,)

    @property
    def size(self) -> int:
        return self.ar_id.shape[0]

    def take(self, idx) -> "GenomeArrays":
        """Rows `idx` (e.g. each genome repeated for its repeats)."""
        return GenomeArrays(**{k: getattr(self, k)[idx] for k in self.__dataclass_fields__})


def genome_arrays(genomes: list[Genome], mission: Mission) -> GenomeArrays:
    import numpy as np

    rows = [copter_genes(g, mission) for g in genomes]
    s = mission.sensors.max_sensors

    def col(name: str, dtype=float) -> np.ndarray:
        a = np.array([getattr(r, name) for r in rows], dtype=dtype)
        return a.reshape(-1, s) if name in ("yaw_rad", "half_fov_rad", "range_m", "enabled") else a

    return GenomeArrays(ar_id=col("ar_id", np.int64), pa=col("pa"), pb=col("pb"), pc=col("pc"),
                        damping_n_s_per_m=col("damping_n_s_per_m"), yaw_rad=col("yaw_rad"),
                        half_fov_rad=col("half_fov_rad"), range_m=col("range_m"), enabled=col("enabled", bool),
                        mass_kg=col("mass_kg"))
