"""Each closed set has one home whose rows every other module reads (docs/architecture.md, "Closed sets")."""

import importlib
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from spoc_fleet.core import backend as backends
from spoc_fleet.core.behaviour import AR, AR_FUNCTIONS, ar_force, ar_magnitude, parse_ar_function
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.firmware import AUTOPILOTS, FIRMWARE, FIRMWARES, FLAVOUR, FLAVOURS, STOCK_FIRMWARES

ROOT = Path(__file__).resolve().parents[1]


def test_ar_rows_are_what_the_kernels_compute():
    for f in AR.values():
        for r in (0.3, 1.0, 3.5, 7.0):
            pa, pb, pc = f.reference_pa_pb + (2.5,)
            want = f.kernel(r, pa, pb, pc) if f.has_comfort_distance else f.kernel(r, pa, pb)
            assert ar_magnitude(f.id, r, pa, pb, pc) == pytest.approx(want, rel=1e-12)
            assert float(ar_force(f.id, r, pa, pb, pc)) == pytest.approx(want, rel=1e-12)
    assert [f.id for f in AR.values()] == list(range(len(AR)))  # the kernels' codes are the rows' order


@pytest.mark.parametrize("spelling, name", [("III", "III"), ("ar3", "III"), ("AR II", "II"), ("i", "I"), ("2", "II")])
def test_ar_spellings(spelling, name):
    assert parse_ar_function(spelling).name == name


def test_ar_cli_and_files_list_the_rows():
    with pytest.raises(SpocInputError, match="--ar: must be one of I, II, III"):
        parse_ar_function("IV", "--ar")
    from spoc_fleet.core.genome import Genome
    from spoc_fleet.evolution.experiment import Evolution

    assert typing.get_args(Genome.model_fields["ar_function"].annotation) == AR_FUNCTIONS
    assert typing.get_args(Evolution.model_fields["ar_function"].annotation) == AR_FUNCTIONS
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "genome", "new", "--reference", "--ar", "IV", "-o", "x"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "I, II, III" in r.stderr


def test_firmware_rows_and_what_reads_them():
    from sim_bridge.mavlink.ardupilot import STOCK_RELEASES
    from sim_bridge.mavlink.identity import IDENTITIES
    from spoc_fleet.core.fleet import AgentConfig

    assert tuple(IDENTITIES) == AUTOPILOTS
    assert {f.autopilot for f in FIRMWARE.values()} <= set(AUTOPILOTS)
    assert typing.get_args(AgentConfig.model_fields["firmware"].annotation) == FIRMWARES
    for name in STOCK_FIRMWARES:  # a stock firmware has its facts file and reports its release
        assert (ROOT / "genome_export" / "firmware" / f"{name}.json").exists()
        assert STOCK_RELEASES[name] == FIRMWARE[name].release
    for name, f in FIRMWARE.items():
        assert f.spells_like in STOCK_FIRMWARES, name
    out = subprocess.run([sys.executable, "-m", "spoc_fleet", "sim", "--help"], capture_output=True, text=True,
                         timeout=120).stdout
    assert "|".join(AUTOPILOTS) in out.replace(" ", "") and "|".join(FIRMWARES) in out.replace(" ", "")


def test_backend_rows_keep_the_contract():
    for name, info in backends.BACKENDS.items():
        b = importlib.import_module(info.module).BACKEND
        assert callable(b.validate) and callable(b.simulate), name
    with pytest.raises(SpocInputError, match=f"backend: must be one of {', '.join(backends.BACKENDS)}"):
        backends.backend("gazebo")


# ---- the sets of core.choices and their readers -------------------------------------------------------------
from spoc_fleet.core import choices  # noqa: E402


def test_every_must_be_one_of_is_the_one_check():
    """No reader writes its own "must be one of": the message comes from core.choices.check_choice alone."""
    hits = []
    for pkg in ("spoc_fleet", "sim_bridge", "genome_export"):
        for p in (ROOT / pkg).rglob("*.py"):
            if p.name != "choices.py" and "must be one of" in p.read_text(encoding="utf-8"):
                hits.append(str(p.relative_to(ROOT)))
    assert hits == []


def test_choice_check_names_the_field_and_the_rows():
    with pytest.raises(SpocInputError, match=r"^--paper: must be one of a4, letter \(got 'a3'\)$"):
        choices.check_choice("a3", "--paper", choices.PAPERS_MM)
    with pytest.raises(SpocInputError, match=r"^f.toml: --methods: each must be one of spoc, random, nsga2"):
        choices.check_choice("hill", "--methods", choices.ALGORITHMS, "f.toml", each=True)
    assert choices.check_choice("qgc", "flavour", FLAVOURS) == "qgc"


def test_readers_are_held_to_the_rows():
    from genome_export.params import build_parameters, suggested_file_name
    from genome_export.sheet import check_paper
    from spoc_fleet.core.fleet import AgentConfig, Copter
    from spoc_fleet.core.genome import reference_genome
    from spoc_fleet.core.mission import load_mission
    from spoc_fleet.core.rangefinders import RangefinderInstance
    from spoc_fleet.core.sonar_catalogue import Part
    from spoc_fleet.evolution.baselines import baseline_experiment
    from spoc_fleet.evolution.compare import compare
    from spoc_fleet.evolution.experiment import Evolution

    ev = Evolution.model_fields
    assert typing.get_args(ev["algorithm"].annotation) == choices.ALGORITHMS
    assert typing.get_args(ev["selection"].annotation) == choices.SELECTIONS
    assert typing.get_args(AgentConfig.model_fields["ranges_source"].annotation) == choices.RANGES_SOURCES
    assert typing.get_args(Copter.model_fields["ranges_source"].annotation) == choices.RANGES_SOURCES
    assert typing.get_args(Part.model_fields["interface"].annotation) == choices.INTERFACES
    hint = typing.get_type_hints(RangefinderInstance)["interface"]
    assert typing.get_args(typing.get_args(hint)[0]) == choices.INTERFACES
    assert set(choices.BASELINES) < set(choices.ALGORITHMS) and "spoc" not in choices.BASELINES
    assert check_paper("letter") == choices.PAPERS_MM["letter"]
    assert {suggested_file_name(f) for f in FLAVOURS} == {f.file_name for f in FLAVOUR.values()}
    g, m = reference_genome("III"), load_mission()
    for name, f in FLAVOUR.items():  # a stock flavour writes the stock file, a QGC flavour QGC's format
        pset = build_parameters(g, m, name, "copter-4.7")
        assert ("SWARM_AP_FUNC" in {p.name for p in pset.params}) != f.stock, name
    with pytest.raises(SpocInputError, match="flavour: must be one of " + ", ".join(FLAVOURS)):
        build_parameters(g, m, "px4")
    with pytest.raises(SpocInputError, match="seeds: must be one of common, independent"):
        compare(ROOT, None, seeds="paired")
    with pytest.raises(SpocInputError, match="method: must be one of " + ", ".join(choices.BASELINES)):
        baseline_experiment(None, "spoc")


def test_cli_choices_and_docs_list_the_rows():
    def run(*args):
        cmd = ["-m", *args] if args[0] == "spoc_fleet" else ["-c", "from genome_export.cli import main; main()", *args[1:]]
        return subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=120)

    flat = run("spoc-export", "params", "--help").stdout.replace(" ", "").replace("\n", "")
    assert "|".join(FLAVOURS) in flat
    assert "|".join(choices.PAPERS_MM) in run("spoc-export", "sheet", "--help").stdout.replace(" ", "")
    r = run("spoc_fleet", "sim", "--backend", "gazebo")
    assert r.returncode == 2 and "--backend: must be one of mavlink, ardupilot-json (got 'gazebo')" in r.stderr
    r = run("spoc_fleet", "baseline", "--help")
    for name in choices.BASELINES:
        assert name in r.stdout
    assert ",".join(choices.ALGORITHMS) in run("spoc_fleet", "baseline", "study", "--help").stdout
    doc = (ROOT / "docs" / "export.md").read_text(encoding="utf-8").split("| flavour | for | content |")[1]
    rows = [line.split("|")[1].split("`")[1] for line in doc.split("\n\n")[0].splitlines()[2:]]
    assert rows == list(FLAVOURS)  # the docs' flavour table has one row per flavour, in the rows' order


def test_fault_kinds_are_the_rows():
    from spoc_fleet.fly.launcher import parse_fault

    for name in choices.FAULTS:
        assert parse_fault(f"{name}:1@2.5", 3).kind == name
    with pytest.raises(SpocInputError, match="--fault: .*KIND one of " + ", ".join(choices.FAULTS)):
        parse_fault("explode:1@2", 3)
    assert [n for n, k in choices.FAULT.items() if k.needs_firmware] == ["kill-firmware", "freeze-firmware"]
