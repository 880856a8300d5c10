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


THRESHOLDS = {"vehicle": ["lift_check_tilt_deg"],
              "safety": ["agent_connect_timeout_s", "agent_health_timeout_s", "agent_command_timeout_s",
                         "takeoff_timeout_s", "agent_call_timeout_s", "landing_timeout_s", "landed_height_m", "coordinator_ready_s",
                         "coordinator_ready_rehearsal_s", "coordinator_ready_fleet_s", "copter_lost_after_s",
                         "coordinator_swarm_slack_s",
                         "coordinator_wall_factor", "coordinator_wall_slack_s", "coordinator_landing_s",
                         "coordinator_landing_wall_slack_s"]}


def test_thresholds_are_mission_fields_with_their_reason_in_both_shipped_missions():
    from spoc_fleet.core.mission import Mission, default_mission_path

    for section, names in THRESHOLDS.items():
        model = type(getattr(Mission(), section))
        for name in names:
            assert (model.model_fields[name].description or "").startswith(("chosen:", "thesis")), name
    for path in (default_mission_path(), default_mission_path().with_name("thesis-aggregation-calibrated.toml")):
        m = load_mission(path)
        assert m.safety.landing_timeout_s == 60.0 and m.vehicle.lift_check_tilt_deg == 30.0
        text = path.read_text()
        assert all(f"\n{n} = " in text for names in THRESHOLDS.values() for n in names), path


@pytest.mark.parametrize("patch, field", [
    ({"safety": {"landing_timeout_s": 0.0}}, "safety.landing_timeout_s"),
    ({"safety": {"landed_height_m": -1.0}}, "safety.landed_height_m"),
    ({"safety": {"coordinator_wall_factor": 0.5}}, "safety.coordinator_wall_factor"),
    ({"vehicle": {"lift_check_tilt_deg": 90.0}}, "vehicle.lift_check_tilt_deg"),
    ({"safety": {"landed_height_m": 2.5}}, "safety"),  # at or above the fence floor
    ({"safety": {"coordinator_landing_s": 30.0}}, "safety"),  # the agents' landing timeout must be heard first
])
def test_bad_thresholds_name_the_field(patch, field):
    with pytest.raises(SpocInputError) as e:
        load_mission().with_changes(**patch)
    assert e.value.field == field, e.value


def test_the_lift_check_reads_its_tilt_from_the_mission():
    from sim_bridge.jsbsim_backend import validate
    from spoc_fleet.core.genome import reference_genome

    m = load_mission()
    validate([reference_genome("III")], m)  # the thesis genome flies at the 30 deg default
    with pytest.raises(SpocInputError, match=r"at a 89 deg tilt \(vehicle.lift_check_tilt_deg\)"):
        validate([reference_genome("III")], m.with_changes(vehicle={"lift_check_tilt_deg": 89.0}))
