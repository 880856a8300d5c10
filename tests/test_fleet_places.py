"""Where a fleet's copters stand: `fleet init` places them in the formation, `fly --fleet` refuses copters standing
on each other (separate flight controllers all at their own origin would be a collision at 0 s on the record),
and north/east metres become latitude/longitude exactly as ArduPilot converts them."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import check_homes, load_fleet
from spoc_fleet.core.geo import LOCATION_SCALING_FACTOR, distance_ne_m, offset_lat_lon_e7, place
from spoc_fleet.core.mission import load_mission

REFERENCE = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"
FINKEN = Path(__file__).resolve().parents[1] / "missions" / "fleets" / "finken.toml"


def spoc(*args):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_ardupilot_arithmetic_round_trips_to_its_resolution():
    # AP_Common/Location.cpp: 1 m north is int(1 * 89.83204953368922) = 89 units of 1e-7 degree
    lat, lon = offset_lat_lon_e7(-353632610, 1491652300, 1.0, 0.0)
    assert (int(lat), int(lon)) == (-353632610 + 89, 1491652300)
    # east is scaled by cos(latitude) at the midpoint: 1 m east at 60 degrees is twice the units of the equator
    assert int(offset_lat_lon_e7(600000000, 0, 0.0, 1.0)[1]) == int(89.83204953368922 / np.cos(np.radians(60)))
    rng = np.random.default_rng(3)
    ne = rng.uniform(-50, 50, (200, 2))
    ll = place(-35.363261, 149.165230, ne)
    back = distance_ne_m(-353632610, 1491652300, np.round(ll[:, 0] * 1e7), np.round(ll[:, 1] * 1e7))
    step_m = LOCATION_SCALING_FACTOR / np.cos(np.radians(35.37))  # one 1e-7 degree of longitude here, 1.4 cm
    assert np.abs(back - ne).max() < step_m  # within the firmware's own resolution


def test_fleet_init_places_the_copters_in_the_formation_and_the_shipped_fleet_has_places(tmp_path):
    r = spoc("fleet", "init", "--name", "lab", "--copters", 4, "-o", tmp_path / "lab")
    assert r.returncode == 0, r.stderr
    fleet = load_fleet(tmp_path / "lab" / "fleet.toml")
    homes = np.array([c.home_ne_m for c in fleet.copter])
    np.testing.assert_allclose(homes[0], [0, 0])
    np.testing.assert_allclose(np.hypot(*homes[1:].T), 2.5, atol=0.01)  # the thesis formation circle
    check_homes([c.id for c in fleet.copter], homes, load_mission())
    finken = load_fleet(FINKEN)
    check_homes([c.id for c in finken.copter], [c.home_ne_m for c in finken.copter], load_mission())
    assert len({c.home_ne_m for c in finken.copter}) == 7


def test_fly_fleet_refuses_copters_standing_on_each_other(tmp_path):
    r = spoc("fleet", "init", "--name", "lab", "--copters", 3, "-o", tmp_path / "lab", "--router-host", "127.0.0.1")
    assert r.returncode == 0, r.stderr
    f = tmp_path / "lab" / "fleet.toml"
    f.write_text(re.sub(r"home_ne_m = \[[^\]]*\]", "home_ne_m = [0.0, 0.0]", f.read_text()))
    r = spoc("fly", "--fleet", f, "--genome", REFERENCE, "--out", tmp_path / "out")
    err = " ".join(r.stderr.split())
    assert r.returncode == 2 and "home_ne_m" in err and "copters 1 and 2 stand 0.00 m apart" in err, err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SpocInputError, match="copters 2 and 3 stand 0.30 m apart"):
        check_homes([1, 2, 3], [(0, 0), (2.5, 0), (2.5, 0.3)], load_mission())
