"""The swarm caps and the mission's safety thresholds: one named value each, checked in one place, and bad values
refused with one line naming the field and what is allowed (exit 2 at the CLI)."""

import subprocess
import sys

import pytest

from spoc_fleet.core.constants import MAX_BATCH_SWARM, MAX_JSBSIM_SWARM, MAX_MAVLINK_COPTERS
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.mission import load_mission


def run(*args):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("args, cap", [
    (("sim", "--genome", "unused.json", "--copters"), MAX_MAVLINK_COPTERS),
    (("fleet", "init", "--name", "lab", "-o", "unused", "--copters"), MAX_MAVLINK_COPTERS),
    (("fly", "--sim", "--copters"), MAX_JSBSIM_SWARM),
])
def test_cli_swarm_caps_name_the_option_and_range(args, cap):
    r = run(*args, cap + 1)
    assert r.returncode == 2, r.stderr
    assert "--copters" in r.stderr and f"[1, {cap}]" in r.stderr and f"(got {cap + 1})" in r.stderr


def test_model_swarm_caps():
    m = load_mission()
    assert m.with_changes(scenario={"swarm_size": MAX_BATCH_SWARM}).scenario.swarm_size == MAX_BATCH_SWARM
    with pytest.raises(SpocInputError, match="swarm_size"):
        m.with_changes(scenario={"swarm_size": MAX_BATCH_SWARM + 1})
    from sim_bridge.jsbsim_backend import validate
    from spoc_fleet.core.genome import reference_genome

    with pytest.raises(SpocInputError, match=rf"swarm_size: must lie in \[1, {MAX_JSBSIM_SWARM}\]"):
        validate([reference_genome("III")], m, MAX_JSBSIM_SWARM + 1)
    from spoc_fleet.core.fleet import AgentConfig

    with pytest.raises(Exception, match="copter_id"):
        AgentConfig.model_validate({"schema": "spoc.agent/1", "copter_id": MAX_MAVLINK_COPTERS + 1, "fleet": "f",
                                    "connection": "udpin://0.0.0.0:14540", "genome": "g", "mission": "m"})
