import os
from pathlib import Path

import numpy as np
import pytest

from spoc_fleet.core.genome import reference_genome
from spoc_fleet.core.mission import load_mission


@pytest.fixture(scope="session")
def mission():
    return load_mission()


@pytest.fixture(scope="session")
def short_mission(mission):
    """The thesis mission with a 6 s swarm phase: fast, still 61 samples for the 25-sample window."""
    return mission.with_changes(scenario={"swarm_phase_s": 6.0})


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def ref3():
    return reference_genome("III")


@pytest.fixture(scope="session")
def noiseless(mission):
    """The thesis mission with exact sonars, so readings can be compared with the sensing implementation."""
    return mission.with_changes(sensors={"noise_sd_m": 0.0, "noise_sd_fraction": 0.0, "dropout_probability": 0.0,
                                         "resolution_m": 0.0})


# --- the real ArduCopter SITL (../shared/ardupilot, or $SPOC_ARDUCOPTER) -------------------------------------
SHARED_ARDUPILOT = Path(__file__).resolve().parents[1].parent / "shared" / "ardupilot"


def _need_arducopter(what: str) -> Path:
    """The file `what` of the real-firmware kit: fail in CI (CI=true), else skip saying how to get it."""
    from spoc_fleet.fly.arducopter import ENV_VAR, HOW_TO_BUILD

    env = os.environ.get(ENV_VAR)
    base = Path(env).parent if env else SHARED_ARDUPILOT
    p = Path(env) if (env and what == "arducopter") else base / what
    if not p.exists():
        msg = f"no {p}: {HOW_TO_BUILD}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI=true but the real-firmware test cannot run: {msg}")
        pytest.skip(msg)
    return p


@pytest.fixture(scope="session")
def arducopter():
    """The real ArduCopter SITL binary, checked (`spoc_fleet.fly.arducopter.ArduCopterBinary`)."""
    from spoc_fleet.fly.arducopter import check_arducopter

    return check_arducopter(_need_arducopter("arducopter"))


@pytest.fixture(scope="session")
def arducopter_defaults():
    """ArduPilot's own autotest defaults file for copter (copter.parm beside the binary)."""
    return _need_arducopter("copter.parm")


@pytest.fixture(scope="session")
def arducopter_pdef():
    """The binary's own parameter metadata (apm.pdef.xml.gz beside it)."""
    return _need_arducopter("apm.pdef.xml.gz")
