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
