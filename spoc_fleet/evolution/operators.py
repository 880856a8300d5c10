"""Variation operators of SPOC (thesis 4.3.2), built on DEAP's and registered in a DEAP toolbox.

A chromosome is two mutable lists, the shape DEAP's sequence operators expect:
`ar = [Pa, Pb]` (`[Pa, Pb, damping]` when the experiment evolves the damping gene, beyond the thesis) and `sensors = [[yaw_rad, fov_deg, range_m], ...]` (one list per sensor, so
DEAP's two-point crossover over `sensors` exchanges whole sensors). Each operator works on
copies and returns new chromosomes. DEAP's operators draw from Python's `random` module; here they
draw from a generator of this thread alone, seeded by `python_random(seed)` from the run's numpy
Generator for one breeding step. A shared global would let any other thread of the process (a Dask
worker's heartbeat jitter, tornado's periodic callbacks) take draws in the middle of a breeding step
and change the children, so the same run would give another archive under Dask.
"""

from __future__ import annotations

import contextlib
import copy
import random
import threading
from dataclasses import dataclass, field

from deap import base, tools

from spoc_fleet.core.behaviour import AR
from spoc_fleet.core.genome import TWO_PI, Genome, Sensor
from spoc_fleet.core.rebind import rebound
from spoc_fleet.core.mission import SensorCatalogue

PHASES = ("sensor", "ar")


@dataclass
class Chromosome:
    ar_function: str
    ar: list[float]
    sensors: list[list[float]]
    mutated: bool = field(default=False, compare=False)

    @classmethod
    def from_genome(cls, g: Genome, damping: bool = False) -> "Chromosome":
        """With `damping`, the damping gene is the third behaviour gene (it mutates and crosses with Pa, Pb)."""
        ar = [g.pa, g.pb] + ([g.damping_n_s_per_m] if damping else [])
        return cls(g.ar_function, ar, [[s.yaw_rad, s.fov_deg, s.range_m] for s in g.sensors])

    def to_genome(self) -> Genome:
        sensors = tuple(Sensor(yaw_rad=float(y), fov_deg=float(f), range_m=float(r)) for y, f, r in self.sensors)
        damping = float(self.ar[2]) if len(self.ar) > 2 else 0.0
        return Genome(ar_function=self.ar_function, pa=float(self.ar[0]), pb=float(self.ar[1]),
                      damping_n_s_per_m=damping, sensors=sensors)

    def copy(self) -> "Chromosome":
        return Chromosome(self.ar_function, list(self.ar), [list(s) for s in self.sensors], self.mutated)


class _ThreadRandom(threading.local):
    """Python `random`'s API, drawing from the generator `python_random` set for the calling thread."""

    rng: random.Random | None = None

    def __getattr__(self, name):
        if self.rng is None:
            raise RuntimeError("SPOC's variation operators draw only inside python_random(seed)")
        return getattr(self.rng, name)


_RANDOM = _ThreadRandom()


def _own_random(fn):
    """A DEAP operator that looks up `random` in globals of its own, pointing at this thread's generator."""
    return rebound(fn, random=_RANDOM)


cxTwoPoint, cxOnePoint, mutGaussian = (_own_random(f) for f in (tools.cxTwoPoint, tools.cxOnePoint, tools.mutGaussian))


@contextlib.contextmanager
def python_random(seed: int):
    """For a block, DEAP's operators in this thread draw from `random.Random(seed)` (the same sequence
    as `random.seed(seed)` gives the global), untouched by any other thread."""
    saved, _RANDOM.rng = _RANDOM.rng, random.Random(seed)
    try:
        yield
    finally:
        _RANDOM.rng = saved


# ---- crossover ---------------------------------------------------------------------------
def crossover_sensor(c1: Chromosome, c2: Chromosome) -> tuple[Chromosome, Chromosome]:
    """DEAP two-point crossover over the sensor list: whole sensors change hands, AR genes stay."""
    a, b = c1.copy(), c2.copy()
    cxTwoPoint(a.sensors, b.sensors)
    return a, b


def crossover_ar(c1: Chromosome, c2: Chromosome) -> tuple[Chromosome, Chromosome]:
    """DEAP one-point crossover of [Pa, Pb]: the only cut point swaps Pb; sensors stay. With the damping gene,
    [Pa, Pb, damping] is cut after Pa or after Pb."""
    a, b = c1.copy(), c2.copy()
    cxOnePoint(a.ar, b.ar)
    return a, b


# ---- mutation ----------------------------------------------------------------------------
def sensor_sigmas(catalogue: SensorCatalogue, scale: float) -> tuple[float, float, float]:
    """sigma = p (g_max - g_min) for yaw ([0, 2 pi)), FOV and range (the catalogue's bounds)."""
    return (
        scale * TWO_PI,
        scale * (catalogue.fov_deg_max - catalogue.fov_deg_min),
        scale * (catalogue.range_m_max - catalogue.range_m_min),
    )


def mutate_sensor(c: Chromosome, rate: float, scale: float, catalogue: SensorCatalogue) -> Chromosome:
    """Gaussian mutation of the 3n sensor genes, each with probability P_M / 3n; FOV and range clipped,
    yaw left free (outside [0, 2 pi) the sensor is disabled)."""
    out = c.copy()
    flat = [g for s in out.sensors for g in s]
    before = list(flat)
    sig = sensor_sigmas(catalogue, scale) * len(out.sensors)
    mutGaussian(flat, 0.0, list(sig), rate / len(flat))
    for i, s in enumerate(out.sensors):
        yaw, fov, rng_m = flat[3 * i : 3 * i + 3]
        s[0] = yaw
        s[1] = min(max(fov, catalogue.fov_deg_min), catalogue.fov_deg_max)
        s[2] = min(max(rng_m, catalogue.range_m_min), catalogue.range_m_max)
    out.mutated = c.mutated or flat != before
    return out


def mutate_ar(c: Chromosome, rate: float, scale: float, init_range: float,
              damping_range_n_s_per_m: float = 0.0) -> Chromosome:
    """Gaussian mutation of Pa, Pb (each with probability P_M / 2, sigma = p * init_range), kept >= 0;
    for AR III the genes are then swapped if Pa > Pb (so Pc exists). A damping gene (third) mutates with them
    (each of the three with probability P_M / 3), sigma = p * its initial range."""
    out = c.copy()
    before = list(out.ar)
    sigma = scale * init_range if len(out.ar) == 2 else [scale * init_range] * 2 + [scale * damping_range_n_s_per_m]
    mutGaussian(out.ar, 0.0, sigma, rate / len(out.ar))
    out.ar = [max(0.0, g) for g in out.ar]
    out.mutated = c.mutated or out.ar != before
    return repair_ar3(out)


def repair_ar3(c: Chromosome) -> Chromosome:
    """AR III (an AR function with a comfort distance) needs Pb >= Pa: swap them otherwise (thesis 4.3.2)."""
    if AR[c.ar_function].has_comfort_distance and c.ar[0] > c.ar[1]:
        c = c.copy()
        c.ar = [c.ar[1], c.ar[0]]
    return c


# ---- toolbox -----------------------------------------------------------------------------
def make_toolbox(evolution, catalogue: SensorCatalogue) -> base.Toolbox:
    """The DEAP toolbox of one experiment: mate/mutate per phase, with the experiment's rates bound."""
    tb = base.Toolbox()
    tb.register("mate_sensor", crossover_sensor)
    tb.register("mate_ar", crossover_ar)
    tb.register("mutate_sensor", mutate_sensor, rate=evolution.mutation_rate, scale=evolution.mutation_scale,
                catalogue=catalogue)
    tb.register("mutate_ar", mutate_ar, rate=evolution.mutation_rate, scale=evolution.mutation_scale,
                init_range=evolution.init_range, damping_range_n_s_per_m=evolution.damping_init_range_n_s_per_m)
    return tb


def breed_pair(tb: base.Toolbox, phase: str, p1: Chromosome, p2: Chromosome) -> tuple[Chromosome, Chromosome]:
    """Algorithm 2 lines 10-15: the phase's crossover, then the phase's mutation of both children."""
    mate, mutate = (tb.mate_sensor, tb.mutate_sensor) if phase == "sensor" else (tb.mate_ar, tb.mutate_ar)
    a, b = mate(copy.copy(p1), copy.copy(p2))
    a.mutated = b.mutated = False
    return mutate(a), mutate(b)


__all__ = [
    "Chromosome", "python_random", "crossover_sensor", "crossover_ar", "mutate_sensor", "mutate_ar",
    "repair_ar3", "sensor_sigmas", "make_toolbox", "breed_pair", "PHASES",
]
