"""Refactoring changes no behaviour: fixed seeds give the trajectories and objectives recorded before it.

`tests/data/trajectory_fingerprint.json` was written by this file's `fingerprint()` at commit 3c1dcc8 (before the
backend contract, the schema migrations and the rest of issue 25's restructuring) with
`python tests/test_behaviour_unchanged.py tests/data/trajectory_fingerprint.json`. On the machine that wrote it
the SHA-256 of every trajectory matched bit for bit afterwards; the test compares to 1e-9 so that another CPU's
last-bit differences in libm do not read as a change of behaviour.
"""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "trajectory_fingerprint.json"


def fingerprint() -> dict:
    from spoc_fleet.core.genome import reference_genome
    from spoc_fleet.core.mission import load_mission
    from spoc_fleet.evaluation import evaluate

    m = load_mission().with_changes(scenario={"swarm_phase_s": 3.0})
    out = {}
    for be, reps in (("batch", 3), ("jsbsim", 1)):
        for ar in ("I", "III"):
            rs = evaluate([reference_genome(ar)], m, repeats=reps, seed=7, backend=be, workers=1,
                          keep_trajectories=True)[0]
            pos = np.ascontiguousarray(rs.positions_ned)
            out[f"{be}/AR{ar}"] = {"sha256": hashlib.sha256(pos.tobytes()).hexdigest(),
                                   "aggregation": rs.aggregation.tolist(), "motion": rs.motion.tolist(),
                                   "cohesion": rs.cohesion.tolist(), "collided": rs.collided.tolist(),
                                   "last_positions_ned": pos[:, -1].round(12).tolist()}
    return out


@pytest.fixture(scope="module")
def now():
    return fingerprint()


@pytest.mark.parametrize("key", ["batch/ARI", "batch/ARIII", "jsbsim/ARI", "jsbsim/ARIII"])
def test_same_seeds_same_flights_as_before_the_restructuring(now, key):
    was = json.loads(DATA.read_text())[key]
    got = now[key]
    assert got["collided"] == was["collided"]
    for objective in ("aggregation", "motion", "cohesion"):
        np.testing.assert_allclose(got[objective], was[objective], rtol=0, atol=1e-9, err_msg=objective)
    np.testing.assert_allclose(got["last_positions_ned"], was["last_positions_ned"], rtol=0, atol=1e-9)


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(json.dumps(fingerprint(), indent=1) + "\n")
