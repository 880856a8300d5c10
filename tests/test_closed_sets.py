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
from spoc_fleet.core.firmware import AUTOPILOTS, FIRMWARE, FIRMWARES, STOCK_FIRMWARES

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
