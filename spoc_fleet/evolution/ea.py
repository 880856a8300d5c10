"""SPOC's EA (thesis Algorithm 2, DESIGN.md): archive of every individual, NSGA-II parents, co-evolution.

One generation step, read against Algorithm 2:

    pop <- evaluate(pop)                      pending() -> evaluator -> record()
    archive <- update(archive, pop)           close(): running mean + age of each evaluated individual
    parents <- selNSGA-II(M, archive)         close(): select M of all evaluated individuals
    offspring <- parents                      close(): next population = parents (re-evaluated) + ...
    for o1, o2 in loop_pairs(...)             ... children of randomly paired parents, the phase's
        crossover_<phase>, mutate_<phase>         crossover and mutation, until N (fill_to_n drops o2)

An individual is a genome: a child whose genes equal an archive member's (crossover of parents
that share genes, no mutation) is that member again ("clone"), so its history and age continue.

A step's writes are transactions in the archive (see archive.py), so a run resumes exactly.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome, parse_genome, random_genome
from spoc_fleet.core.mission import Mission

from .archive import Archive, EvalRow, archive_path
from .experiment import Experiment
from .operators import Chromosome, breed_pair, make_toolbox, python_random
from .selection import GOALS, front_ranks, hypervolume, select_cohesive_first, select_mann_whitney, select_nsga2

OBJ_COLUMNS = {"aggregation": 2, "motion": 3, "cohesion": 4, "success": 5, "score": 6}  # Archive.evaluated() columns


def eval_seed(seed: int, generation: int, slot: int) -> int:
    """Run seed of (generation, slot): independent of batching, order and interruptions."""
    return int(np.random.SeedSequence([int(seed), 0x5B0C, int(generation), int(slot)]).generate_state(1, np.uint64)[0]
               >> 1)


def _rng(state: dict) -> np.random.Generator:
    bg = np.random.PCG64()
    bg.state = state
    return np.random.Generator(bg)


@dataclass(frozen=True)
class RunRequest:
    run: "EvolutionRun"
    generation: int
    slot: int
    individual_id: int
    genome: Genome
    seed: int

    @property
    def mission(self) -> Mission:
        return self.run.mission

    @property
    def backend(self) -> str:
        return self.run.experiment.backend


@dataclass(frozen=True)
class GenerationStats:
    generation: int
    phase: str
    archive_size: int
    front_size: int
    hypervolume: float
    best: dict
    max_age: int
    parents: list[int]


class EvolutionRun:
    """One experiment's EA state, backed by its archive."""

    def __init__(self, archive: Archive, experiment: Experiment, out_dir: Path):
        self.archive = archive
        self.experiment = experiment
        self.evo = experiment.evolution
        # the mission as stored when the run began: editing the mission file cannot change a resumed run
        self.mission = archive.mission()
        self.out_dir = Path(out_dir)
        self.toolbox = make_toolbox(self.evo, self.mission.sensors)
        self._t0 = time.perf_counter()

    # ---- opening ---------------------------------------------------------------------------
    @classmethod
    def start(cls, out_dir: Path, experiment: Experiment | None, resume: bool = False,
              mission: Mission | None = None) -> "EvolutionRun":
        """A new run in `out_dir`, or (resume) the run stored there; its experiment must match.
        `mission`: use this one instead of loading the experiment's (a baseline takes its SPOC run's stored mission)."""
        out_dir = Path(out_dir)
        path = archive_path(out_dir)
        if resume and path.exists():
            archive = Archive.open(path)
            stored = Experiment.model_validate(archive.meta()["experiment"])
            if experiment is not None:
                _check_same(stored, experiment, path)
                if experiment.evolution.generations != stored.evolution.generations:
                    stored = stored.with_evolution(generations=experiment.evolution.generations)
                    with archive.transaction() as con:
                        archive.set_meta(con, "experiment", json.loads(stored.model_dump_json(by_alias=True)))
            run = cls(archive, stored, out_dir)
        else:
            if experiment is None:
                raise SpocInputError("--resume", f"no archive at {path} to resume")
            if path.exists():
                raise SpocInputError("--out", f"{out_dir} already holds an archive; add --resume to continue it")
            out_dir.mkdir(parents=True, exist_ok=True)
            mission = mission if mission is not None else experiment.load_mission()
            rng = np.random.default_rng(experiment.evolution.seed)
            e = experiment.evolution
            genomes = [random_genome(rng, mission.sensors, e.ar_function, e.init_range, e.damping_init_range_n_s_per_m)
                       for _ in range(e.generation_size(0))]
            meta = {"experiment": json.loads(experiment.model_dump_json(by_alias=True)),
                    "mission": mission.to_toml(), "seed": e.seed, "label": experiment.label,
                    "rng_initial": rng.bit_generator.state}

            def init(con):
                for slot, g in enumerate(genomes):
                    iid = _insert_individual(con, g, None, None, 0, "init", "random")
                    con.execute("INSERT INTO population (generation, slot, individual_id, role) VALUES (0, ?, ?, ?)",
                                (slot, iid, "initial"))

            archive = Archive.create(path, meta, init)
            run = cls(archive, experiment, out_dir)
        archive.start_session()
        return run

    @property
    def generation(self) -> int:
        return self.archive.closed_generations()

    @property
    def done(self) -> bool:
        return self.generation >= self.evo.generations

    # ---- one generation --------------------------------------------------------------------
    def pending(self) -> list[RunRequest]:
        """Runs of the current generation not yet stored (all of them unless resuming mid-generation)."""
        if self.done:
            return []
        g = self.generation
        have = self.archive.evaluated_slots(g)
        return [RunRequest(self, g, slot, iid, parse_genome(json.loads(gj)), eval_seed(self.evo.seed, g, slot))
                for slot, iid, gj in self.archive.population(g) if slot not in have]

    def record(self, requests: list[RunRequest], results: tuple) -> None:
        """Store finished runs: results = per-run arrays (aggregation, motion, cohesion, collided, success, score)."""
        agg, mot, coh, col, ok, score = results[:6]
        self.archive.add_evaluations([
            EvalRow(r.generation, r.slot, r.individual_id, agg[i], mot[i], coh[i], bool(col[i]), r.seed, r.backend,
                    bool(ok[i]), float(score[i])) for i, r in enumerate(requests)])

    def close(self) -> GenerationStats:
        """Update the archive, select the parents, breed the next population: one transaction."""
        g = self.generation
        pop = self.archive.population(g)
        if len(self.archive.evaluated_slots(g)) != len(pop):
            raise RuntimeError(f"generation {g} is not fully evaluated")
        a = self.archive
        with a.transaction() as con:
            for slot, iid, _ in pop:  # update(archive, pop): running mean and age (success: the success rate)
                vals = np.array(con.execute("SELECT aggregation, motion, cohesion FROM evaluations "
                                            "WHERE individual_id = ? ORDER BY generation, slot", (iid,)).fetchall())
                rate = con.execute("SELECT AVG(success), AVG(score) FROM evaluations WHERE individual_id = ?",
                                   (iid,)).fetchone()
                mean = [float(v) for v in vals.mean(axis=0)] + list(rate)
                fit = "age = ?, fit_aggregation = ?, fit_motion = ?, fit_cohesion = ?, fit_success = ?, fit_score = ?"
                con.execute(f"UPDATE individuals SET {fit} WHERE id = ?", (len(vals), *mean, iid))
                con.execute(f"UPDATE population SET {fit} WHERE generation = ? AND slot = ?", (len(vals), *mean, g, slot))
            rows = a.evaluated()
            if self.evo.restart_generations:  # after a restart SPOC selects only from what was born since
                (first_id,) = con.execute("SELECT MIN(id) FROM individuals WHERE generation_born >= ?",
                                          (self._random_block(g)[0],)).fetchone()
                rows = [r for r in rows if r[0] >= first_id]
            ids = [r[0] for r in rows]
            # age, aggregation, motion, cohesion, success, score (NaN where an older archive does not know it)
            table = np.array([[np.nan if v is None else v for v in r[1:]] for r in rows], dtype=float)
            objs = self.evo.objectives
            values = np.column_stack([table[:, OBJ_COLUMNS[o] - 1] for o in objs])
            parents = self._select(g, ids, values, table)
            next_pop, children = self._breed(g, parents)
            for slot, (role, iid) in enumerate(next_pop):
                con.execute("INSERT INTO population (generation, slot, individual_id, role) VALUES (?, ?, ?, ?)",
                            (g + 1, slot, iid, role))
            phase = self.evo.phase(g)
            for k, (genome, p1, p2, born, op) in enumerate(children):
                same = con.execute("SELECT id FROM individuals WHERE genome_sha256 = ? ORDER BY id LIMIT 1",
                                   (genome.sha256(),)).fetchone()
                if same:  # an unchanged individual: it is the same one, evaluated once more (its age grows)
                    iid, role = same[0], "clone"
                else:
                    iid = _insert_individual(con, genome, p1, p2, g + 1, born, op)
                    role = "initial" if op == "random" else "offspring"
                con.execute("INSERT INTO population (generation, slot, individual_id, role) VALUES (?, ?, ?, ?)",
                            (g + 1, len(next_pop) + k, iid, role))
            stats = self._stats(g, phase, values, parents)
            con.execute("INSERT INTO generations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (g, phase, stats.archive_size, stats.front_size, stats.hypervolume,
                         stats.best.get("aggregation"), stats.best.get("motion"), stats.best.get("cohesion"),
                         stats.max_age, json.dumps(parents), json.dumps(self._rng_after),
                         round(time.perf_counter() - self._t0, 3), time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())))
        self._t0 = time.perf_counter()
        return stats

    def _select(self, g: int, ids: list[int], values: np.ndarray, table: np.ndarray) -> list[int]:
        """SPOC: M parents from the whole archive on (objectives, age), or cohesive-first (the mean flight score,
        then that). Baselines: random search selects nothing; plain NSGA-II keeps N survivors of (last survivors +
        this generation) on the objectives alone. `table`: (age, aggregation, motion, cohesion, success, score)."""
        m = self.evo.parents
        objs = self.evo.objectives
        if self.evo.algorithm == "random":
            return []
        if self.evo.algorithm == "nsga2":
            pool = {iid for _, iid, _ in self.archive.population(g)} | set(self.archive.parents(g - 1))
            idx = [k for k, iid in enumerate(ids) if iid in pool]
            keep = select_nsga2(values[idx], min(self.evo.population, len(idx)), objs)
            return [ids[idx[i]] for i in keep]
        if self.evo.selection == "mann-whitney":
            hist = self.archive.histories(ids)
            idx = select_mann_whitney([hist[i] for i in ids], values, m, objs)
        elif self.evo.selection == "cohesive-first":
            idx = select_cohesive_first(table[:, OBJ_COLUMNS["score"] - 1], np.column_stack([values, table[:, 0]]),
                                        m, objs + ("age",))
        else:
            idx = select_nsga2(np.column_stack([values, table[:, 0]]), m, objs + ("age",))
        return [ids[i] for i in idx]

    def _breed(self, g: int, parents: list[int]):
        """The next population: (members carried over as (role, id), children as (genome, p1, p2, phase, op)).

        SPOC: the parents (re-evaluated) + offspring of randomly paired parents until N (fill_to_n drops o2).
        nsga2: N offspring of randomly paired survivors, same operators, nobody re-evaluated.
        random (and every method's warm-start generations): fresh random genomes, drawn like the initial
        population."""
        rng = _rng(self.archive.rng_state(g))
        phase = self.evo.phase(g)
        size = self.evo.generation_size(g + 1)
        if self.evo.algorithm == "random" or self._draw_random(g):
            cat, e = self.mission.sensors, self.evo
            children = [(random_genome(rng, cat, e.ar_function, e.init_range, e.damping_init_range_n_s_per_m), None,
                         None, "init", "random") for _ in range(size)]
            self._rng_after = rng.bit_generator.state
            return [], children
        carried = [("parent", p) for p in parents] if self.evo.algorithm == "spoc" else []
        damping = self.evo.damping_init_range_n_s_per_m > 0
        chrom = {p: Chromosome.from_genome(parse_genome(json.loads(self.archive.genome_json(p))), damping)
                 for p in parents}
        n_children = size - len(carried)
        children = []
        with python_random(int(rng.integers(2**63))):
            while len(children) < n_children:
                if len(parents) > 1:
                    i, j = rng.choice(len(parents), 2, replace=False)
                else:
                    i = j = 0
                p1, p2 = parents[int(i)], parents[int(j)]
                o1, o2 = breed_pair(self.toolbox, phase, chrom[p1], chrom[p2])
                if self.evo.novel_children:
                    o1 = self._novel(phase, o1, children)
                    o2 = self._novel(phase, o2, children + [(o1, p1, p2)])
                children.append((o1, p1, p2))
                if len(children) < n_children:
                    children.append((o2, p2, p1))
        self._rng_after = rng.bit_generator.state
        op = "cxTwoPoint(sensors)" if phase == "sensor" else "cxOnePoint(ar)"
        return carried, [(c.to_genome(), p1, p2, phase, op + ("+mutGaussian" if c.mutated else ""))
                         for c, p1, p2 in children]

    # ---- warm start and restarts: which generations are random genomes --------------------------
    def _is_random(self, generation: int) -> bool:
        roles = {r for (r,) in self.archive.con.execute("SELECT role FROM population WHERE generation = ?",
                                                        (generation,))}
        return roles == {"initial"}

    def _random_block(self, g: int) -> tuple[int, int]:
        """(first, last) generation of the latest run of random generations at or before `g` (the warm start,
        or a restart's): the epoch `g` belongs to begins there."""
        last = g
        while last > 0 and not self._is_random(last):
            last -= 1
        first = last
        while first > 0 and self._is_random(first - 1):
            first -= 1
        return first, last

    def _draw_random(self, g: int) -> bool:
        """Is generation g + 1 random genomes? During the warm start and a restart's as many generations (at least
        one), and, SPOC with `restart_generations` K, when K bred generations since them flew no cohesive run."""
        if not self.evo.restart_generations and g + 1 >= self.evo.warm_start_generations:
            return False  # no restarts: random only during the warm start (and no walk through the history)
        first, last = self._random_block(g)
        if last == g:
            return g - first + 1 < max(1, self.evo.warm_start_generations)
        k = self.evo.restart_generations
        if not k or self.evo.algorithm != "spoc" or g - last < k:
            return False
        seen = self.archive.con.execute("SELECT 1 FROM evaluations WHERE generation >= ? AND success = 1 LIMIT 1",
                                        (first,)).fetchone()
        return seen is None

    def _novel(self, phase: str, c: Chromosome, children: list, tries: int = 200) -> Chromosome:
        """`c`, mutated again (the phase's operator) while its genes equal an archive member's or a sibling's."""
        mutate = self.toolbox.mutate_sensor if phase == "sensor" else self.toolbox.mutate_ar
        taken = {k.to_genome().sha256() for k, _, _ in children}
        for _ in range(tries):
            sha = c.to_genome().sha256()
            known = self.archive.con.execute("SELECT 1 FROM individuals WHERE genome_sha256 = ?", (sha,)).fetchone()
            if not known and sha not in taken:
                return c
            c = mutate(c)
        return c  # a genome no mutation moves (every gene at a bound): evaluated again, as a clone

    def _stats(self, g, phase, values, parents) -> GenerationStats:
        objs = self.evo.objectives
        rank = front_ranks(values, [GOALS[o] for o in objs], max_needed=1)
        front = values[rank == 0]
        hv_objs = self.evo.hypervolume_objectives
        hv = hypervolume(front[:, [objs.index(o) for o in hv_objs]], hv_objs, self.evo.hypervolume_point)
        best = {o: float(values[:, k].max() if GOALS[o] > 0 else values[:, k].min()) for k, o in enumerate(objs)}
        max_age = self.archive.con.execute("SELECT MAX(age) FROM individuals").fetchone()[0]
        return GenerationStats(g, phase, len(values), int(front.shape[0]), hv, best, int(max_age), parents)

    # ---- results ---------------------------------------------------------------------------
    def front(self) -> list[dict]:
        """The archive's non-dominated individuals on the objectives (effective fitness), best aggregation first."""
        rows = self.archive.evaluated()
        if not rows:
            return []
        objs = self.evo.objectives
        values = np.array([[r[OBJ_COLUMNS[o]] for o in objs] for r in rows], float)
        rank = front_ranks(values, [GOALS[o] for o in objs], max_needed=1)
        out = []
        for r, k in zip(rows, rank):
            if k == 0:
                out.append({"id": r[0], "age": r[1], "aggregation": r[2], "motion": r[3], "cohesion": r[4],
                            "success": r[5]})
        return sorted(out, key=lambda d: d["aggregation"])

    def write_front(self) -> tuple[Path, list[dict]]:
        """Write each non-dominated genome as a spoc.genome/2 file under out_dir/front/."""
        import spoc_fleet
        from spoc_fleet.core.fileio import write_json_atomic, write_text_atomic

        folder = self.out_dir / "front"
        folder.mkdir(exist_ok=True)
        front = self.front()
        for d in front:
            g = parse_genome(json.loads(self.archive.genome_json(d["id"])))
            meta = {"origin": f"evolved, {self.experiment.label}", "archive": str(self.archive.path),
                    "individual_id": d["id"], "experiment": self.experiment.label, "seed": self.evo.seed,
                    "mission": self.mission.name, "swarm_size": self.evo.swarm_size,
                    "fitness": {k: d[k] for k in ("aggregation", "motion", "cohesion", "success", "age")},
                    "version": spoc_fleet.__version__}
            path = folder / f"ind-{d['id']:05d}-{g.sha256()[:8]}.genome.json"
            write_text_atomic(path, g.model_copy(update={"meta": meta}).to_json())
            d["file"] = str(path)
        write_json_atomic(self.out_dir / "summary.json", {
            "schema": "spoc.evolution-summary/1", "experiment": self.experiment.label,
            "archive": str(self.archive.path), "generations": self.generation, "seed": self.evo.seed,
            "mission": self.mission.name, "version": spoc_fleet.__version__, "counts": self.archive.counts(),
            "front": front})
        return folder, front


def _insert_individual(con, g: Genome, p1, p2, gen: int, phase: str, op: str) -> int:
    cur = con.execute(
        "INSERT INTO individuals (genome, genome_sha256, parent1, parent2, generation_born, phase_born, operator, "
        "n_sensors) VALUES (?, ?, ?, ?, ?, ?, ?, ?)", (g.to_json(), g.sha256(), p1, p2, gen, phase, op, g.n_enabled))
    return cur.lastrowid


def _check_same(stored: Experiment, given: Experiment, path: Path) -> None:
    a = json.loads(stored.model_dump_json())
    b = json.loads(given.model_dump_json())
    a["evolution"].pop("generations")
    b["evolution"].pop("generations")
    for section in ("evolution",):
        for k in a[section]:
            if a[section][k] != b[section][k]:
                raise SpocInputError(f"evolution.{k}", f"the archive was made with {a[section][k]!r}, not {b[section][k]!r}; "
                                     "resume with the same settings (or none)", str(path))
    for k in ("mission", "backend"):
        if a[k] != b[k]:
            raise SpocInputError(k, f"the archive was made with {a[k]!r}, not {b[k]!r}", str(path))


def run_lockstep(runs: list[EvolutionRun], evaluator, on_generation=None, on_chunk=None) -> None:
    """Step every run one generation at a time, all their evaluations in one batch per step."""
    while True:
        active = [r for r in runs if not r.done]
        if not active:
            return
        requests = [req for r in active for req in r.pending()]

        def store(reqs, results):
            by_run: dict[int, list] = {}
            for i, rq in enumerate(reqs):
                by_run.setdefault(id(rq.run), []).append(i)
            for idx in by_run.values():
                run = reqs[idx[0]].run
                run.record([reqs[i] for i in idx], tuple(np.asarray(x)[idx] for x in results))
            if on_chunk:
                on_chunk(len(reqs))

        if requests:
            evaluator.evaluate(requests, store)
        for r in active:
            stats = r.close()
            if on_generation:
                on_generation(r, stats)
