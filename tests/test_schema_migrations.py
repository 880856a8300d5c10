"""Every file format names its version, the writers write the current one, and older versions are read."""

import json
import sqlite3
import subprocess
import sys

import pytest

from spoc_fleet.core import schema
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import AGENT_SCHEMA, FLEET_SCHEMA
from spoc_fleet.core.genome import GENOME_SCHEMA, reference_genome
from spoc_fleet.core.mission import MISSION_SCHEMA, default_mission_path, load_mission
from spoc_fleet.evolution.archive import ARCHIVE_SCHEMA, Archive
from spoc_fleet.fly.run_folder import FLIGHT_SCHEMA


def _mission_v1_text() -> str:
    """The shipped mission as version 1 wrote it: schema /1, the take-off budget under its old name."""
    text = default_mission_path().read_text()
    assert 'schema = "spoc.mission/2"' in text and "\ntakeoff_timeout_s = 60.0" in text
    return (text.replace('schema = "spoc.mission/2"', 'schema = "spoc.mission/1"')
                .replace("\ntakeoff_timeout_s = 60.0", "\nagent_takeoff_timeout_s = 42.0"))


def test_each_format_has_one_current_tag_and_the_writers_use_it(mission):
    assert {GENOME_SCHEMA, MISSION_SCHEMA, FLEET_SCHEMA, AGENT_SCHEMA, FLIGHT_SCHEMA, ARCHIVE_SCHEMA} == {
        schema.schema_name(f) for f in ("spoc.genome", "spoc.mission", "spoc.fleet", "spoc.agent", "spoc.flight",
                                        "spoc.archive")}
    assert json.loads(reference_genome("III").to_json())["schema"] == GENOME_SCHEMA
    assert f'schema = "{MISSION_SCHEMA}"' in mission.to_toml()
    for m in schema.MIGRATIONS:  # every migration leads up to a version this code knows, and says why
        assert m.fmt in schema.CURRENT and 1 <= m.from_version < schema.CURRENT[m.fmt] and len(m.why) > 20


def test_a_version_1_mission_with_the_renamed_field_is_read(tmp_path):
    p = tmp_path / "old.toml"
    p.write_text(_mission_v1_text())
    m = load_mission(p)
    assert m.schema_ == MISSION_SCHEMA and m.safety.takeoff_timeout_s == 42.0
    # the rest of the file is what the current one says
    assert m.model_dump(exclude={"safety"}) == load_mission().model_dump(exclude={"safety"})


def test_without_the_migration_the_old_file_was_unreadable(tmp_path, monkeypatch):
    p = tmp_path / "old.toml"
    p.write_text(_mission_v1_text())
    monkeypatch.setattr(schema, "MIGRATIONS", ())
    with pytest.raises(SpocInputError, match="agent_takeoff_timeout_s: unknown field"):
        load_mission(p)


def test_an_archive_holding_a_version_1_mission_is_read(tmp_path):
    path = tmp_path / "archive.sqlite"
    Archive.create(path, {"mission": _mission_v1_text(), "label": "old"}).close()
    with sqlite3.connect(path) as con:  # as the old code stored it
        assert "agent_takeoff_timeout_s" in con.execute("SELECT value FROM meta WHERE key='mission'").fetchone()[0]
    m = Archive.open(path).mission()
    assert m.safety.takeoff_timeout_s == 42.0 and m.schema_ == MISSION_SCHEMA


def test_newer_versions_and_both_spellings_are_errors_naming_the_field(tmp_path):
    p = tmp_path / "new.toml"
    p.write_text(default_mission_path().read_text().replace('"spoc.mission/2"', '"spoc.mission/3"'))
    with pytest.raises(SpocInputError, match="schema: spoc.mission/3 was written by a newer SPOC fleet"):
        load_mission(p)
    both = _mission_v1_text().replace("\nagent_takeoff_timeout_s = 42.0",
                                      "\nagent_takeoff_timeout_s = 42.0\ntakeoff_timeout_s = 60.0")
    p.write_text(both)
    with pytest.raises(SpocInputError, match="safety.agent_takeoff_timeout_s: was renamed"):
        load_mission(p)
    (tmp_path / "g.json").write_text(reference_genome("III").to_json())
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "evaluate", "g.json", "--mission", str(p)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and "was renamed" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_migrating_does_not_touch_the_callers_data():
    data = {"schema": "spoc.mission/1", "safety": {"agent_takeoff_timeout_s": 3.0}}
    out = schema.migrate(data, MISSION_SCHEMA)
    assert out == {"schema": MISSION_SCHEMA, "safety": {"takeoff_timeout_s": 3.0}}
    assert data == {"schema": "spoc.mission/1", "safety": {"agent_takeoff_timeout_s": 3.0}}
    assert schema.migrate({"schema": "spoc.genome/1"}, MISSION_SCHEMA) == {"schema": "spoc.genome/1"}  # caller names it
