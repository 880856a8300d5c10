"""`spoc-export` end to end: bundle + manifest + verify, and every bad input -> exit 2, named field, no output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from genome_export.cli import main
from spoc_fleet.core.fleet import load_agent_config
from spoc_fleet.core.genome import Genome, Sensor, load_genome
from spoc_fleet.core.mission import load_mission

EXPORT = str(Path(sys.executable).parent / "spoc-export")


def run(argv, capsys):
    """Run the CLI in-process; returns (exit status, stdout, stderr)."""
    try:
        main([str(a) for a in argv])
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def genome_file(tmp_path, ref3):
    p = tmp_path / "ref.json"
    p.write_text(ref3.to_json())
    return p


@pytest.fixture
def mixed_file(tmp_path):
    g = Genome(ar_function="II", pa=3.3, pb=1.1, sensors=(
        Sensor(yaw_rad=0.7, fov_deg=20.0, range_m=6.0), Sensor(yaw_rad=-1.0, fov_deg=33.3, range_m=3.21),
        Sensor(yaw_rad=3.9, fov_deg=30.0, range_m=5.0)))
    p = tmp_path / "mixed.json"
    p.write_text(g.to_json())
    return p


def test_params_to_stdout_and_file(tmp_path, genome_file, capsys):
    code, out, _ = run(["params", genome_file], capsys)
    assert code == 0 and "SWARM_AP_PRM_A,1" in out and out.startswith("# spoc.params/1")
    code, _, err = run(["params", genome_file, "--flavour", "ardupilot", "--firmware", "copter-4.5",
                        "-o", tmp_path / "s.param"], capsys)
    assert code == 0 and "RNGFND2_MAX_CM,700" in (tmp_path / "s.param").read_text()
    assert "cannot be held" in err and "ORIENT" in err  # the 10-instance limit and quantisation, told plainly


def test_bundle_verify_and_tamper(tmp_path, mixed_file, capsys):
    out = tmp_path / "bundle"
    code, stdout, err = run(["bundle", mixed_file, "--copter-id", 4, "-o", out], capsys)
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["MANIFEST.json", "agent.toml", "ardupilot.param", "ardupilot.params", "genome.json",
                            "mission.toml", "sheet.pdf", "spoc-agent.service", "spoc-fork.param"])
    manifest = json.loads((out / "MANIFEST.json").read_text())
    assert manifest["schema"] == "spoc.bundle/1" and manifest["copter_id"] == 4
    assert set(manifest["files"]) == set(names) - {"MANIFEST.json"}
    # the agent config loads with the model spoc-fleet agent uses, and names files that load
    cfg = load_agent_config(out / "agent.toml")
    assert (cfg.copter_id, cfg.fleet, cfg.connection) == (4, "finken", "serial:///dev/ttyAMA0:921600")
    mission = load_mission(cfg.resolve(out / "agent.toml", cfg.mission))
    g = load_genome(cfg.resolve(out / "agent.toml", cfg.genome), mission.sensors)
    assert g.sha256() == load_genome(mixed_file).sha256() == manifest["genome_sha256"]
    unit = (out / "spoc-agent.service").read_text()
    assert "Restart=on-failure" in unit
    assert "ExecStart=/opt/spoc-fleet/venv/bin/spoc-fleet agent --config /opt/spoc-fleet/bundle/agent.toml" in unit
    # a disabled sensor appears in no hardware file (only in the genome copy, which is the genome)
    for name in ("spoc-fork.param", "ardupilot.param", "agent.toml"):
        text = (out / name).read_text()
        assert "321" not in text and "33.3" not in text and "RNGFND4" not in text, name
    assert subprocess.run([EXPORT, "verify", out], capture_output=True).returncode == 0
    # a changed file -> exit 1 naming it; a missing one too
    (out / "spoc-fork.param").write_text((out / "spoc-fork.param").read_text().replace("SWARM_AP_FUNC,1", "SWARM_AP_FUNC,2"))
    code, _, err = run(["verify", out], capsys)
    assert code == 1 and "spoc-fork.param: changed" in err
    (out / "spoc-agent.service").unlink()
    (out / "extra.txt").write_text("x")
    code, _, err = run(["verify", out], capsys)
    assert code == 1 and "spoc-agent.service: missing" in err and "extra.txt: not in the manifest" in err


def test_sheet_cli_writes_all_three(tmp_path, genome_file, capsys):
    code, out, err = run(["sheet", genome_file, "-o", tmp_path / "s.pdf", "--svg", tmp_path / "s.svg",
                          "--png", tmp_path / "s.png", "--paper", "letter"], capsys)
    assert code == 0, err
    assert all((tmp_path / n).stat().st_size > 1000 for n in ("s.pdf", "s.svg", "s.png"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def _bad_genome(tmp_path, text, name="bad.json"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    # (argv builder, field named in the message)
    (lambda t, g: ["params", _bad_genome(t, '{"schema": "spoc.genome/9"}'), "-o", t / "o.param"], "schema"),
    (lambda t, g: ["params", _bad_genome(t, "not json"), "-o", t / "o.param"], "not JSON"),
    (lambda t, g: ["params", _bad_genome(t, g.read_text().replace('"fov_deg": 22.5', '"fov_deg": 150.0', 1)),
                   "-o", t / "o.param"], "sensors[0].fov_deg"),
    (lambda t, g: ["params", _bad_genome(t, g.read_text().replace('"fov_deg": 22.5', '"fov_deg": 95.0', 1)),
                   "-o", t / "o.param"], "catalogue"),  # valid genome, outside the mission's sensor bounds
    (lambda t, g: ["params", t / "missing.json", "-o", t / "o.param"], "genome"),
    (lambda t, g: ["params", g, "--flavour", "px4", "-o", t / "o.param"], "--flavour"),
    (lambda t, g: ["params", g, "--firmware", "copter-4.4", "-o", t / "o.param"], "--firmware"),
    (lambda t, g: ["params", g, "--flavour", "qgc", "--sysid", "0", "-o", t / "o.params"], "--sysid"),
    (lambda t, g: ["params", g, "--flavour", "qgc-ardupilot", "--sysid", "256", "-o", t / "o.params"], "--sysid"),
    (lambda t, g: ["bundle", g, "--copter-id", "1", "--firmware", "4.6", "-o", t / "o"], "--firmware"),
    (lambda t, g: ["params", g, "-o", t / "nodir" / "o.param"], "--output"),
    (lambda t, g: ["params", g, "-o", g / "o.param"], "--output"),  # parent is a file: unwritable even as root
    (lambda t, g: ["params", g, "--mission", t / "nomission.toml", "-o", t / "o.param"], "mission"),
    (lambda t, g: ["sheet", g, "-o", t / "o.pdf", "--paper", "a3"], "--paper"),
    (lambda t, g: ["sheet", g, "-o", t / "o.pdf", "--svg", t / "nodir" / "o.svg"], "--svg"),
    (lambda t, g: ["sheet", g, "-o", t / "o.png"], "--output"),
    (lambda t, g: ["sheet", g, "-o", t / "o.pdf", "--max-thrust-n", "-1"], "--max-thrust-n"),
    (lambda t, g: ["bundle", g, "--copter-id", "99", "-o", t / "o"], "--copter-id"),
    (lambda t, g: ["bundle", g, "--copter-id", "1", "--fleet", _bad_genome(t, 'schema = "spoc.fleet/1"\nname = "x"\n', "f.toml"),
                   "-o", t / "o"], "zenoh"),
    (lambda t, g: ["bundle", g, "--copter-id", "1", "--install-dir", "opt/x", "-o", t / "o"], "--install-dir"),
    (lambda t, g: ["bundle", g, "--copter-id", "1", "--spoc-fleet-bin", "/opt/my venv/spoc-fleet", "-o", t / "o"],
     "--spoc-fleet-bin"),
    (lambda t, g: ["verify", t / "o"], "DIR"),
]


@pytest.mark.parametrize("case", range(len(BAD)))
def test_bad_input_exits_2_names_the_field_and_writes_nothing(tmp_path, genome_file, capsys, case):
    argv = BAD[case][0](tmp_path, genome_file)
    before = {p.name for p in tmp_path.iterdir()}
    code, out, err = run(argv, capsys)
    assert code == 2, (argv, out, err)
    assert BAD[case][1] in err and "Traceback" not in err
    after = {p.name for p in tmp_path.iterdir()}
    assert after == before  # no output file, no temporary left behind
    for p in (tmp_path / "o.param", tmp_path / "o.pdf", tmp_path / "o.svg", tmp_path / "o"):
        assert not p.exists()


def test_bundle_refuses_a_non_empty_folder(tmp_path, genome_file, capsys):
    out = tmp_path / "b"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code, _, err = run(["bundle", genome_file, "--copter-id", 1, "-o", out], capsys)
    assert code == 2 and "--output" in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_failure_mid_sheet_leaves_no_file(tmp_path, genome_file, capsys, monkeypatch):
    """A crash while drawing (after the checks) must not leave a half-written PDF."""
    import genome_export.sheet as sheet

    def boom(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "s.pdf"))

    monkeypatch.setattr(sheet, "ar_page", boom)
    code, _, err = run(["sheet", genome_file, "-o", tmp_path / "s.pdf", "--svg", tmp_path / "s.svg"], capsys)
    assert code == 2 and "No space left" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.json"]


def test_console_script_exit_status(tmp_path, genome_file):
    bad = subprocess.run([EXPORT, "params", genome_file, "--flavour", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--flavour" in bad.stderr
