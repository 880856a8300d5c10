"""The commands are module-level functions; `sim` and `fly` build their option objects once and pass them down
(the CLI surface itself is held by the CLI tests: test_sim_cli.py, test_fly_sim.py, test_limits.py, ...)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from spoc_fleet.cli.typer_app import load_command
from spoc_fleet.core.choices import ALGORITHM, BASELINES
from spoc_fleet.core.errors import SpocInputError

ROOT = Path(__file__).resolve().parents[1]


def _callbacks(cmd, path=()):
    subs = getattr(cmd, "commands", None)
    if subs:
        for name, sub in subs.items():
            yield from _callbacks(sub, path + (name,))
    else:
        cb = cmd.callback
        while hasattr(cb, "__wrapped__"):
            cb = cb.__wrapped__
        yield " ".join(path), cb


@pytest.mark.parametrize("name", ["evolve", "campaign", "compare", "explore", "report", "baseline", "fly", "sim",
                                  "rehearse", "router", "fleet", "genome", "evaluate", "calibrate"])
def test_commands_are_module_level_functions(name):
    for path, cb in _callbacks(load_command(name), (name,)):
        assert "<locals>" not in cb.__qualname__, (path, cb.__qualname__)


def test_the_baseline_group_has_one_command_per_baseline_row():
    group = load_command("baseline")
    assert sorted(group.commands) == sorted(BASELINES + ("study",))
    for name in BASELINES:
        assert group.commands[name].help == ALGORITHM[name].summary


def test_sim_options_are_checked_once_into_the_runtimes_config(ref3, tmp_path):
    from spoc_fleet.cli.sim_cmd import BusOptions, WorldOptions, world_setup

    g = tmp_path / "g.json"
    g.write_text(ref3.to_json())
    world = WorldOptions("mavlink", 3, g, None, "px4", "copter-4.6", 5, 0.0, 2.0, ("1:GUID_TIMEOUT=3",), 15000,
                         "3,5,7", 0, False)
    bus = BusOptions("lab", (), (), True, True, 20.0, False)
    cfg, genome, mission = world_setup(world, bus)
    assert (cfg.n_copters, cfg.autopilot, cfg.firmware, cfg.seed, cfg.speed, cfg.base_port, cfg.sysids) == \
        (3, "px4", "copter-4.6", 5, 0.0, 15000, (3, 5, 7))
    assert (cfg.fleet, cfg.zenoh, cfg.lockstep, cfg.lockstep_grace_s, cfg.lockstep_coordinator) == \
        ("lab", True, True, 20.0, False)
    assert cfg.param_overrides == ((1, "GUID_TIMEOUT", 3.0),) and genome.sha256() == ref3.sha256()
    with pytest.raises(SpocInputError, match="--lockstep: needs Zenoh"):
        world_setup(world, BusOptions("lab", (), (), False, True, 20.0, False))
    with pytest.raises(SpocInputError, match="--param-override: copter 3 is not in 0..2"):
        world_setup(dataclasses.replace(world, param_overrides=("3:X=1",)), bus)


def test_fly_options_are_checked_before_anything_starts():
    from spoc_fleet.cli.fly_cmd import FlightSource, SimOptions, check_flight

    src = FlightSource(True, None, None, None, False, "III", None, "copter-4.7")
    world = SimOptions(None, 1.0, True, 10.0, 0, "ardupilot", "zenoh", (), (), None, None)
    assert check_flight(src, world) is None
    with pytest.raises(SpocInputError, match="--sim/--fleet"):
        check_flight(FlightSource(True, Path("f.toml"), None, None, False, "III", None, "copter-4.7"), world)
    with pytest.raises(SpocInputError, match="--lockstep-grace"):
        check_flight(src, SimOptions(None, 1.0, True, 0.0, 0, "ardupilot", "zenoh", (), (), None, None))
    with pytest.raises(SpocInputError, match="--arducopter: give --sim --arducopter PATH"):
        check_flight(src, SimOptions(None, 1.0, True, 10.0, 0, "ardupilot", "zenoh", (), (), None, Path("x.xml")))
