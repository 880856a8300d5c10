import numpy as np
import pytest

from spoc_fleet.genome import reference_genome
from spoc_fleet.mission import load_mission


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
