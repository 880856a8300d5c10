"""File formats, their versions and the migrations between them: a file written by an older version is read.

Every file the project writes names its format and version in a `schema` field (`spoc.mission/2`). Reading
one of an older version applies the migrations of this table in order, each a pure dict → dict with the reason
it exists; a newer version than this code knows is an error naming the field, never a silent guess.
Adding a migration: bump the format's version in `CURRENT`, add a `Migration(from_version=old, ...)`, and a
test that reads a file exactly as the old version wrote it (tests/test_schema_migrations.py).
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from typing import Callable

from .errors import SpocInputError

# format -> the version this code writes
CURRENT: dict[str, int] = {
    "spoc.genome": 2,
    "spoc.mission": 2,
    "spoc.fleet": 1,
    "spoc.agent": 1,
    "spoc.flight": 1,
    "spoc.archive": 3,
}

_NAME = re.compile(r"^(spoc\.[a-z_-]+)/(\d+)$")


def schema_name(fmt: str) -> str:
    """The schema tag this code writes for a format: `spoc.mission/2`."""
    return f"{fmt}/{CURRENT[fmt]}"


@dataclass(frozen=True)
class Migration:
    fmt: str
    from_version: int  # turns a file of this version into one of from_version + 1
    apply: Callable[[dict], dict]
    why: str


def _rename(section: str, old: str, new: str) -> Callable[[dict], dict]:
    def apply(data: dict) -> dict:
        table = data.get(section)
        if isinstance(table, dict) and old in table:
            if new in table:
                raise SpocInputError(f"{section}.{old}", f"was renamed {section}.{new}, and the file has both")
            table[new] = table.pop(old)
        return data
    return apply


MIGRATIONS: tuple[Migration, ...] = (
    Migration("spoc.mission", 1, _rename("safety", "agent_takeoff_timeout_s", "takeoff_timeout_s"),
              "the take-off budget became one field for the agent and the JSBSim backend (commit b9ca64b); "
              "archives store their mission and were unreadable after the rename"),
    Migration("spoc.genome", 1, lambda data: data,
              "the damping gene `damping_n_s_per_m` (issue 24) is new in version 2; a version 1 genome has none, "
              "which is damping 0, the field's default: its behaviour, file and hash stay as they were"),
)


def parse_schema(tag) -> tuple[str, int] | None:
    m = _NAME.match(tag) if isinstance(tag, str) else None
    return (m.group(1), int(m.group(2))) if m else None


def migrate(data: dict, expected: str, source: str | None = None) -> dict:
    """`data` as the current version of `expected`'s format (a copy when anything changed).

    A tag of another format, or no tag, is left for the caller's check to name; a newer version is an error.
    """
    fmt, want = parse_schema(expected) or (None, None)
    got = parse_schema(data.get("schema"))
    if fmt is None or got is None or got[0] != fmt or got[1] == want:
        return data
    if got[1] > want:
        raise SpocInputError("schema", f"{data['schema']} was written by a newer SPOC fleet; this one reads "
                                       f"{fmt} up to version {want} (upgrade spoc-fleet)", source)
    out = copy.deepcopy(data)
    for version in range(got[1], want):
        for m in MIGRATIONS:
            if m.fmt == fmt and m.from_version == version:
                out = m.apply(out)
        out["schema"] = f"{fmt}/{version + 1}"
    return out
