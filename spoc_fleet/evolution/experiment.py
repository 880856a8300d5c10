"""Experiment files (`spoc.experiment/1`, TOML): one EA run's settings, the thesis's choices as defaults.

A campaign file (`spoc.campaign/1`) is a base experiment plus a grid of parameters to cross;
an exploration file (`spoc.explore/1`) is the same, searched by successive halving (thesis 6.2).
Validation lives here; the rest of the evolution code takes these models as correct.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from spoc_fleet.core.behaviour import AR_FUNCTIONS
from spoc_fleet.core.choices import ALGORITHMS, SELECTIONS, check_choice
from spoc_fleet.core.constants import MAX_BATCH_SWARM
from spoc_fleet.core.errors import SpocInputError, from_pydantic, validate_file
from spoc_fleet.core.fileio import read_toml
from spoc_fleet.core.mission import Mission, default_mission_path, load_mission

EXPERIMENT_SCHEMA = "spoc.experiment/1"
CAMPAIGN_SCHEMA = "spoc.campaign/1"
EXPLORE_SCHEMA = "spoc.explore/1"
OBJECTIVES = ("aggregation", "motion", "cohesion")


def _fraction(v) -> str:
    """Accept 0.5, "1/3", "0.3333": keep the exact fraction as text (so floor(N R) is exact)."""
    try:
        f = Fraction(str(v).strip())
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"must be a number or a fraction like \"1/3\" (got {v!r})") from None
    if not 0 < f < 1:
        raise ValueError(f"must lie in (0, 1) (got {v!r})")
    return str(f)


class Evolution(BaseModel):
    """The EA's settings (thesis 4.3 and 6.2; defaults = parameter set 5 of table A.1)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    ar_function: Literal[AR_FUNCTIONS] = "III"
    swarm_size: int = Field(6, ge=2, le=MAX_BATCH_SWARM)
    init_range: float = Field(10.0, gt=0, description="AR genes start uniform in [0, init_range]")
    damping_init_range_n_s_per_m: float = Field(
        0.0, ge=0, le=100, description="beyond the thesis (issue 24): > 0 evolves the damping gene, which starts "
                                       "uniform in [0, this] N s/m; 0 = no damping gene (the thesis's genome)")
    population: int = Field(10, ge=3, le=10_000)
    reevaluation_rate: str = Field("1/3", description="R: M = floor(N R) parents re-evaluated each generation")
    mutation_rate: float = Field(0.3, gt=0, le=1, description="P_M, per individual")
    mutation_scale: float = Field(0.25, gt=0, le=10, description="p: sigma = p (g_max - g_min)")
    cycle: int = Field(5, ge=1, description="C: generations per co-evolution phase")
    generations: int = Field(150, ge=1, le=1_000_000)
    seed: int = Field(0, ge=0)
    cohesion_objective: bool = Field(False, description="also minimise the mean distance to the swarm centre")
    success_objective: bool = Field(False, description=(
        "beyond the thesis (issue 24): also maximise the success rate, the share of an individual's evaluations "
        "that were cohesive flight (a running mean like every objective: SPOC's re-evaluations make it a rate)"))
    selection: Literal[SELECTIONS] = Field("nsga2", description=(
        "SPOC's parent selection: nsga2 (the thesis: NSGA-II on the objectives and age), mann-whitney (thesis 7.2), "
        "cohesive-first (beyond the thesis, issue 24: the mean flight score first, then nsga2 among the tied)"))
    novel_children: bool = Field(False, description=(
        "beyond the thesis (issue 24): a child equal to a genome already in the archive is mutated again (the "
        "phase's mutation) until it is new, so every child's run explores; re-evaluation is the parents' alone"))
    restart_generations: int = Field(0, ge=0, description=(
        "beyond the thesis (issue 24): when K generations of the EA after the random ones have flown no cohesive "
        "run, draw random generations again (as many as the warm start, at least one) and select only from what "
        "is born from then on; 0 = never"))
    warm_start_generations: int = Field(0, ge=0, description=(
        "beyond the thesis (issue 24): the first K generations are random genomes (as random search draws them); "
        "the EA then selects from all of them. 0 = the thesis's start (one random population)"))
    hypervolume_ref: tuple[float, float] = Field(
        (10000.0, 0.0), description="reference point (aggregation m^2, motion) of the per-generation hypervolume"
    )
    algorithm: Literal[ALGORITHMS] = Field(
        "spoc", description="spoc (Algorithm 2) or a baseline: random search, plain NSGA-II (no archive, no age)")
    budget: int | None = Field(None, ge=1, description="baselines: evaluations in all (default population x "
                                                       "generations); the last generation may be smaller")

    @field_validator("ar_function", mode="before")
    @classmethod
    def _ar(cls, v):
        return v.upper().removeprefix("AR") if isinstance(v, str) else v

    @field_validator("reevaluation_rate", mode="before")
    @classmethod
    def _rate(cls, v):
        return _fraction(v)

    @model_validator(mode="after")
    def _parents_fit(self):
        m = self.parents
        if m < 1 or m >= self.population:
            raise ValueError(
                f"reevaluation_rate {self.reevaluation_rate} with population {self.population} gives "
                f"M = {m} parents; need 1 <= M < population"
            )
        if self.algorithm != "spoc" and self.selection != "nsga2":
            raise ValueError(f"selection {self.selection!r} is SPOC's option; the {self.algorithm} baseline has "
                             "its own (use selection = \"nsga2\")")
        if self.warm_start_generations >= self.generations:
            raise ValueError(f"warm_start_generations {self.warm_start_generations} leaves no generation of the EA "
                             f"(generations = {self.generations})")
        if self.budget is not None:
            if self.algorithm == "spoc":
                raise ValueError("budget: SPOC evaluates population x generations; set generations instead")
            need = math.ceil(self.budget / self.population)
            if self.generations != need:
                raise ValueError(f"budget {self.budget} with population {self.population} needs generations = "
                                 f"{need} (got {self.generations})")
        return self

    @property
    def evaluations(self) -> int:
        """Evaluations of the whole run (its budget): population x generations unless `budget` says fewer."""
        return self.budget if self.budget is not None else self.population * self.generations

    def generation_size(self, generation: int) -> int:
        """Members (= evaluations) of a generation: N, except a budget's last generation; N again beyond the
        last (the bred-but-unevaluated population a run could be extended with)."""
        if self.budget is None or generation >= self.generations:
            return self.population
        return max(0, min(self.population, self.budget - generation * self.population))

    @property
    def parents(self) -> int:
        """M = floor(N R)."""
        return math.floor(self.population * Fraction(self.reevaluation_rate))

    @property
    def objectives(self) -> tuple[str, ...]:
        """Objectives the selection sees, besides age."""
        return (("aggregation", "motion") + (("cohesion",) if self.cohesion_objective else ())
                + (("success",) if self.success_objective else ()))

    @property
    def hypervolume_objectives(self) -> tuple[str, ...]:
        """The objectives the hypervolume measures: the selection's, but cohesion (a distance with no natural
        reference point; a cohesion run's hypervolume is the thesis's (aggregation, motion) one, as before)."""
        return tuple(o for o in self.objectives if o != "cohesion")

    @property
    def hypervolume_point(self) -> dict[str, float]:
        """The reference point per objective: `hypervolume_ref` for aggregation and motion, a success rate of 0."""
        return {"aggregation": self.hypervolume_ref[0], "motion": self.hypervolume_ref[1], "success": 0.0}

    def phase(self, generation: int) -> str:
        """Algorithm 2: sensor phase when gen mod 2C < C, else AR phase."""
        return "sensor" if generation % (2 * self.cycle) < self.cycle else "ar"


class Experiment(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: Literal["spoc.experiment/1"] = Field(EXPERIMENT_SCHEMA, alias="schema")
    name: str = ""
    mission: str = Field("", description="mission file (relative to the experiment file); empty = the thesis mission")
    backend: str = "batch"
    evolution: Evolution = Evolution()

    @property
    def label(self) -> str:
        """Thesis shorthand, e.g. `ARIII 7 10`."""
        e = self.evolution
        method = "" if e.algorithm == "spoc" else f" {e.algorithm}"
        return self.name or f"AR{e.ar_function} {e.swarm_size} {e.init_range:g}{method}"

    @property
    def configuration(self) -> str:
        """The thesis shorthand of the problem alone (`ARIII 7 10`), whichever method runs it."""
        e = self.evolution
        return f"AR{e.ar_function} {e.swarm_size} {e.init_range:g}"

    @property
    def slug(self) -> str:
        return "".join(c if c.isalnum() or c in "-_." else "-" for c in self.label)

    def load_mission(self) -> Mission:
        m = load_mission(self.mission or None)
        return m.with_changes(scenario={"swarm_size": self.evolution.swarm_size})

    def with_evolution(self, **changes) -> "Experiment":
        evo = Evolution.model_validate({**self.evolution.model_dump(), **changes})
        return self.model_copy(update={"evolution": evo})


class Grid(BaseModel):
    """Lists of values to cross; any Evolution field may appear."""

    model_config = ConfigDict(extra="allow", frozen=True)

    @model_validator(mode="after")
    def _known(self):
        for k, v in (self.model_extra or {}).items():
            if k not in Evolution.model_fields:
                raise ValueError(f"grid.{k}: unknown parameter; one of {', '.join(Evolution.model_fields)}")
            if not isinstance(v, list) or not v:
                raise ValueError(f"grid.{k}: must be a non-empty list")
        return self

    def items(self) -> list[tuple[str, list]]:
        return list((self.model_extra or {}).items())


class Campaign(BaseModel):
    """A base experiment crossed with a grid (thesis 6.3: 3 swarm sizes x 3 AR functions x 2 init ranges)."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: Literal["spoc.campaign/1", "spoc.explore/1"] = Field(CAMPAIGN_SCHEMA, alias="schema")
    name: str = "campaign"
    description: str = ""
    mission: str = ""
    backend: str = "batch"
    evolution: Evolution = Evolution()
    grid: Grid = Grid()
    keep_fraction: float = Field(0.5, gt=0, lt=1, description="explore: share of sets kept per round (floor)")

    def experiments(self) -> list[Experiment]:
        """The grid in file order; experiment i's seed is the base seed + i."""
        keys = [k for k, _ in self.grid.items()]
        out = []
        for i, values in enumerate(itertools.product(*[v for _, v in self.grid.items()])):
            changes = dict(zip(keys, values))
            changes["seed"] = self.evolution.seed + i
            try:
                evo = Evolution.model_validate({**self.evolution.model_dump(), **changes})
            except ValidationError as exc:
                raise from_pydantic(exc, prefix=f"grid combination {changes}: ") from None
            out.append(Experiment(mission=self.mission, backend=self.backend, evolution=evo))
        labels = [e.label for e in out]
        if self.schema_ == CAMPAIGN_SCHEMA and len(set(labels)) != len(labels):
            # not named by the thesis shorthand alone: name by index
            out = [e.model_copy(update={"name": f"{e.label} #{i + 1}"}) for i, e in enumerate(out)]
        return out


def _read_toml(path: Path) -> dict:
    return read_toml(path, "experiment")


def _resolve_mission(data: dict, path: Path) -> dict:
    m = data.get("mission")
    if isinstance(m, str) and m:
        p = Path(m)
        if not p.is_absolute():
            p = (path.parent / p) if (path.parent / p).exists() else p
        if not p.exists() and not m.endswith(".toml"):
            p = default_mission_path().parent / f"{m}.toml"
        if not p.exists():
            raise SpocInputError("mission", f"mission file {m!r} not found (relative to {path.parent})", str(path))
        data = {**data, "mission": str(p.resolve())}
    return data


def _parse(data: dict, model, schema: str, path: Path, what: str):
    if data.get("schema") == schema:  # find the mission relative to this file; validate_file reports a bad schema
        data = _resolve_mission(data, path)
    obj = validate_file(model, data, schema, str(path), what)
    check_choice(obj.backend, "backend", _backends(), str(path))
    return obj


def _backends():
    from spoc_fleet.evaluation import BACKENDS

    return tuple(BACKENDS)


def load_experiment(path: str | Path) -> Experiment:
    p = Path(path)
    return _parse(_read_toml(p), Experiment, EXPERIMENT_SCHEMA, p, "experiment file")


def load_campaign(path: str | Path, schema: str = CAMPAIGN_SCHEMA) -> Campaign:
    p = Path(path)
    c = _parse(_read_toml(p), Campaign, schema, p, "campaign file" if schema == CAMPAIGN_SCHEMA else "exploration file")
    c.experiments()  # every grid combination must validate
    return c
