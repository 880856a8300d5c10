"""The archive of an EA run: one SQLite database holding every individual and every evaluation.

Crash safety: WAL journal, synchronous=FULL, and every write is one transaction: a batch of
finished evaluations, or the close of a generation (running means and ages, selection, the
offspring, the next population and the RNG state after breeding). A run killed at any moment
resumes from the last commit: evaluations already stored are not repeated, and because run
seeds depend only on (seed, generation, slot) and the RNG state is stored, the resumed run
ends with the same archive as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.schema import schema_name

ARCHIVE_SCHEMA = schema_name("spoc.archive")
OLD_SCHEMAS = ("spoc.archive/1", "spoc.archive/2")  # migrated when opened (`_migrated`)
ARCHIVE_FILE = "archive.sqlite"

SCHEMA_SQL = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY, started_at TEXT NOT NULL, pid INTEGER, argv TEXT, version TEXT
);
CREATE TABLE individuals (
    id INTEGER PRIMARY KEY,              -- 1, 2, ... in order of creation
    genome TEXT NOT NULL,                -- spoc.genome/2 JSON
    genome_sha256 TEXT NOT NULL,         -- Genome.sha256(): hash of the genes
    parent1 INTEGER REFERENCES individuals(id),
    parent2 INTEGER REFERENCES individuals(id),
    generation_born INTEGER NOT NULL,    -- first generation it belongs to
    phase_born TEXT NOT NULL CHECK (phase_born IN ('init', 'sensor', 'ar')),
    operator TEXT NOT NULL,              -- random | cxTwoPoint(sensors)[+mutGaussian] | cxOnePoint(ar)[+mutGaussian]
    n_sensors INTEGER NOT NULL,          -- enabled sensors
    age INTEGER NOT NULL DEFAULT 0,      -- evaluations so far (the age objective)
    fit_aggregation REAL,                -- effective fitness = running mean of all its evaluations
    fit_motion REAL,
    fit_cohesion REAL,
    fit_success REAL,                    -- share of its evaluations that were cohesive flight (NULL: none known)
    fit_score REAL                       -- mean flight score of its evaluations (NULL: none known)
);
CREATE INDEX individuals_sha ON individuals (genome_sha256);
CREATE TABLE evaluations (
    generation INTEGER NOT NULL,
    slot INTEGER NOT NULL,               -- position in that generation's population
    individual_id INTEGER NOT NULL REFERENCES individuals(id),
    aggregation REAL NOT NULL,           -- minimise (collision penalty applied)
    motion REAL NOT NULL,                -- maximise (collision penalty applied)
    cohesion REAL NOT NULL,              -- minimise, mean distance to the swarm centre [m]
    collided INTEGER NOT NULL,
    seed INTEGER NOT NULL,               -- run seed of the simulator
    backend TEXT NOT NULL,
    session_id INTEGER REFERENCES sessions(id),
    success INTEGER,                     -- cohesive flight (core.objectives.cohesive_flight), NULL in a /1 archive
    score REAL,                          -- flight score in [0, 1] (core.objectives.flight_score), NULL before /3
    PRIMARY KEY (generation, slot)
) WITHOUT ROWID;
CREATE INDEX evaluations_individual ON evaluations (individual_id);
CREATE TABLE population (
    generation INTEGER NOT NULL,
    slot INTEGER NOT NULL,
    individual_id INTEGER NOT NULL REFERENCES individuals(id),
    role TEXT NOT NULL CHECK (role IN ('initial', 'parent', 'offspring', 'clone')),  -- clone: a child equal to an archive member
    age INTEGER,                         -- snapshot after this generation's evaluation
    fit_aggregation REAL,
    fit_motion REAL,
    fit_cohesion REAL,
    fit_success REAL,
    fit_score REAL,
    PRIMARY KEY (generation, slot)
) WITHOUT ROWID;
CREATE TABLE generations (
    generation INTEGER PRIMARY KEY,      -- a row here = the generation is closed
    phase TEXT NOT NULL,
    archive_size INTEGER NOT NULL,       -- evaluated individuals
    front_size INTEGER NOT NULL,         -- non-dominated on the objectives (without age)
    hypervolume REAL,                    -- of that front, (aggregation, motion) vs the experiment's ref point
    best_aggregation REAL, best_motion REAL, best_cohesion REAL, max_age INTEGER,
    parents TEXT NOT NULL,               -- JSON list of the selected individual ids
    rng_state TEXT NOT NULL,             -- numpy bit generator state after breeding (JSON)
    wall_s REAL, closed_at TEXT
);
"""

TABLES = ("meta", "sessions", "individuals", "evaluations", "population", "generations")

# spoc.archive/1 -> /2: each evaluation's cohesive-flight success, so that success can be an objective (its running
# mean is the individual's success rate). A /1 archive gains the columns, empty: its runs' success is not known.
MIGRATE_1_TO_2 = (
    "ALTER TABLE evaluations ADD COLUMN success INTEGER",
    "ALTER TABLE individuals ADD COLUMN fit_success REAL",
    "ALTER TABLE population ADD COLUMN fit_success REAL",
)
# /2 -> /3: each evaluation's flight score (how close to cohesive flight), the `cohesive-first` selection's signal.
MIGRATE_2_TO_3 = (
    "ALTER TABLE evaluations ADD COLUMN score REAL",
    "ALTER TABLE individuals ADD COLUMN fit_score REAL",
    "ALTER TABLE population ADD COLUMN fit_score REAL",
)
MIGRATIONS = {"spoc.archive/1": MIGRATE_1_TO_2 + MIGRATE_2_TO_3, "spoc.archive/2": MIGRATE_2_TO_3}


@dataclass(frozen=True)
class EvalRow:
    generation: int
    slot: int
    individual_id: int
    aggregation: float
    motion: float
    cohesion: float
    collided: bool
    seed: int
    backend: str
    success: bool | None = None
    score: float | None = None


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class Archive:
    """A SPOC archive database; open with `Archive.create` or `Archive.open`."""

    def __init__(self, path: Path, con: sqlite3.Connection):
        self.path = path
        self.con = con
        self.session_id: int | None = None

    # ---- opening ---------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        con = sqlite3.connect(str(path), isolation_level=None, timeout=30.0)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=FULL")
        con.execute("PRAGMA foreign_keys=ON")
        return con

    @classmethod
    def create(cls, path: Path, meta: dict, init=None) -> "Archive":
        """A new archive: schema, meta and `init(con)` (the initial population) written in one go."""
        path = Path(path)
        if path.exists():
            raise SpocInputError("--out", f"{path} already exists; use --resume to continue it")
        if not path.parent.exists():
            raise SpocInputError("--out", f"folder {path.parent} does not exist")
        tmp = path.with_name(path.name + ".creating")
        if tmp.exists():
            tmp.unlink()
        con = cls._connect(tmp)
        con.execute("BEGIN")
        for stmt in SCHEMA_SQL.split(";"):
            if stmt.strip():
                con.execute(stmt)
        full = {"schema": ARCHIVE_SCHEMA, "version": spoc_fleet.__version__, "created_at": _now(), **meta}
        con.executemany("INSERT INTO meta VALUES (?, ?)",
                        [(k, v if isinstance(v, str) else json.dumps(v)) for k, v in full.items()])
        if init is not None:
            init(con)
        con.execute("COMMIT")
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.close()
        for suffix in ("-wal", "-shm"):
            p = Path(str(tmp) + suffix)
            if p.exists():
                p.unlink()
        os.replace(tmp, path)  # the archive appears whole or not at all
        return cls.open(path)

    @classmethod
    def open(cls, path: Path, readonly: bool = False) -> "Archive":
        path = Path(path)
        if not path.exists():
            raise SpocInputError("archive", f"{path} does not exist")
        if path.is_dir():
            raise SpocInputError("archive", f"{path} is a folder, not an archive file")
        with open(path, "rb") as f:
            head = f.read(16)
        if head != b"SQLite format 3\x00":
            raise SpocInputError("archive", "not an SQLite database (corrupt, or some other file)", str(path))
        try:
            if readonly:
                con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, isolation_level=None, timeout=30.0)
            else:
                con = cls._connect(path)
            check = con.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise SpocInputError("archive", f"the database is corrupt ({check})", str(path))
            names = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            schema = None
            if "meta" in names:
                row = con.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                schema = row[0] if row else None
        except sqlite3.DatabaseError as exc:
            raise SpocInputError("archive", f"the database cannot be read ({exc}); corrupt or not an archive",
                                 str(path)) from None
        if schema in OLD_SCHEMAS and set(TABLES) <= names:
            con = _migrated(con, schema, readonly)
            schema = ARCHIVE_SCHEMA
        if schema != ARCHIVE_SCHEMA or not set(TABLES) <= names:
            con.close()
            found = f"schema {schema!r}" if schema else f"tables {', '.join(sorted(names)) or 'none'}"
            raise SpocInputError("archive", f"an SQLite database but not a SPOC archive ({ARCHIVE_SCHEMA}); "
                                 f"found {found}", str(path))
        return cls(path, con)

    def close(self) -> None:
        self.con.close()

    def start_session(self) -> int:
        with self.transaction():
            cur = self.con.execute("INSERT INTO sessions (started_at, pid, argv, version) VALUES (?, ?, ?, ?)",
                                   (_now(), os.getpid(), json.dumps(sys.argv), spoc_fleet.__version__))
        self.session_id = cur.lastrowid
        return self.session_id

    # ---- transactions ----------------------------------------------------------------------
    class _Tx:
        def __init__(self, con):
            self.con = con

        def __enter__(self):
            self.con.execute("BEGIN IMMEDIATE")
            return self.con

        def __exit__(self, exc_type, *a):
            self.con.execute("ROLLBACK" if exc_type else "COMMIT")
            return False

    def transaction(self) -> "_Tx":
        return Archive._Tx(self.con)

    # ---- reading ---------------------------------------------------------------------------
    def meta(self) -> dict:
        out = {}
        for k, v in self.con.execute("SELECT key, value FROM meta"):
            try:
                out[k] = json.loads(v)
            except json.JSONDecodeError:
                out[k] = v
        return out

    def mission(self):
        """The mission the run was made with (stored whole in its metadata, so a run explains itself)."""
        import tomllib

        from ..core.mission import parse_mission

        return parse_mission(tomllib.loads(self.meta()["mission"]), source=str(self.path))

    def closed_generations(self) -> int:
        """Number of closed generations (= the next generation to evaluate)."""
        return self.con.execute("SELECT COALESCE(MAX(generation) + 1, 0) FROM generations").fetchone()[0]

    def population(self, generation: int) -> list[tuple[int, int, str]]:
        """(slot, individual id, genome JSON) of a generation."""
        return self.con.execute(
            "SELECT p.slot, p.individual_id, i.genome FROM population p JOIN individuals i ON i.id = p.individual_id "
            "WHERE p.generation = ? ORDER BY p.slot", (generation,)).fetchall()

    def evaluated_slots(self, generation: int) -> set[int]:
        return {r[0] for r in self.con.execute("SELECT slot FROM evaluations WHERE generation = ?", (generation,))}

    def rng_state(self, generation: int) -> dict:
        """Bit-generator state to breed from after `generation` - 1 (the initial state for generation 0)."""
        if generation == 0:
            return self.meta()["rng_initial"]
        row = self.con.execute("SELECT rng_state FROM generations WHERE generation = ?", (generation - 1,)).fetchone()
        return json.loads(row[0])

    def evaluated(self):
        """(id, age, aggregation, motion, cohesion, success, score) effective fitness of every evaluated individual,
        by id."""
        rows = self.con.execute("SELECT id, age, fit_aggregation, fit_motion, fit_cohesion, fit_success, fit_score "
                                "FROM individuals WHERE age > 0 ORDER BY id").fetchall()
        return rows

    def histories(self, ids) -> dict[int, dict]:
        out = {int(i): {"aggregation": [], "motion": [], "cohesion": [], "success": []} for i in ids}
        q = ",".join("?" * len(out))
        for iid, a, m, c, ok in self.con.execute(
                f"SELECT individual_id, aggregation, motion, cohesion, success FROM evaluations "
                f"WHERE individual_id IN ({q}) ORDER BY generation, slot", list(out)):
            h = out[iid]
            h["aggregation"].append(a)
            h["motion"].append(m)
            h["cohesion"].append(c)
            if ok is not None:
                h["success"].append(float(ok))
        return out

    def parents(self, generation: int) -> list[int]:
        """Ids selected when `generation` closed (SPOC's parents, plain NSGA-II's survivors); [] before gen 0."""
        row = self.con.execute("SELECT parents FROM generations WHERE generation = ?", (generation,)).fetchone()
        return json.loads(row[0]) if row else []

    def genome_json(self, iid: int) -> str:
        return self.con.execute("SELECT genome FROM individuals WHERE id = ?", (iid,)).fetchone()[0]

    def generation_rows(self) -> list[dict]:
        cur = self.con.execute("SELECT * FROM generations ORDER BY generation")
        cols = [d[0] for d in cur.description]
        return [dict(zip(cols, r)) for r in cur.fetchall()]

    def counts(self) -> dict:
        q = self.con.execute
        return {
            "individuals": q("SELECT COUNT(*) FROM individuals").fetchone()[0],
            "evaluated": q("SELECT COUNT(*) FROM individuals WHERE age > 0").fetchone()[0],
            "evaluations": q("SELECT COUNT(*) FROM evaluations").fetchone()[0],
            "generations": self.closed_generations(),
        }

    # ---- writing ---------------------------------------------------------------------------
    def add_evaluations(self, rows: list[EvalRow]) -> None:
        """Store finished evaluations (one transaction); a slot already stored is never written twice."""
        with self.transaction() as con:
            con.executemany(
                "INSERT INTO evaluations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(r.generation, r.slot, r.individual_id, float(r.aggregation), float(r.motion), float(r.cohesion),
                  int(bool(r.collided)), int(r.seed), r.backend, self.session_id,
                  None if r.success is None else int(bool(r.success)),
                  None if r.score is None else float(r.score)) for r in rows])

    def set_meta(self, con, key: str, value) -> None:
        con.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value if isinstance(value, str)
                                                                   else json.dumps(value)))


def _migrated(con: sqlite3.Connection, schema: str, readonly: bool) -> sqlite3.Connection:
    """An older archive as the current one: in place in one transaction, or (read-only) in a copy in memory, the
    file untouched."""
    if readonly:
        mem = sqlite3.connect(":memory:", isolation_level=None)
        con.backup(mem)
        con.close()
        con = mem
    con.execute("BEGIN IMMEDIATE")
    for stmt in MIGRATIONS[schema]:
        con.execute(stmt)
    con.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (ARCHIVE_SCHEMA,))
    con.execute("COMMIT")
    return con


def archive_path(out_dir: Path) -> Path:
    return Path(out_dir) / ARCHIVE_FILE


def content_digest(path: Path) -> dict:
    """The archive's content without timings and sessions: equal for a resumed and an uninterrupted run."""
    a = Archive.open(path, readonly=True)
    q = a.con.execute
    out = {
        "individuals": q("SELECT * FROM individuals ORDER BY id").fetchall(),
        "evaluations": q("SELECT generation, slot, individual_id, aggregation, motion, cohesion, collided, seed, "
                         "backend, success, score FROM evaluations ORDER BY generation, slot").fetchall(),
        "population": q("SELECT * FROM population ORDER BY generation, slot").fetchall(),
        "generations": q("SELECT generation, phase, archive_size, front_size, hypervolume, best_aggregation, "
                         "best_motion, best_cohesion, max_age, parents, rng_state FROM generations "
                         "ORDER BY generation").fetchall(),
    }
    a.close()
    return out
