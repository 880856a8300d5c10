"""A copter whose firmware is not the one its file was made for is a typed error (`FirmwareMismatch`, a
PreflightRefused) carrying the flight controller's own AUTOPILOT_VERSION and the names it has; the real-firmware
case is tests/test_arducopter_flight.py::test_preflight_reads_the_whole_real_parameter_table_and_names_each_mismatch."""

from __future__ import annotations

import pickle

import pytest

from genome_export.params import genome_parameters, missing_names
from spoc_fleet.core.errors import FirmwareMismatch, FirmwareReport, PreflightRefused
from spoc_fleet.core.fc_params import renames
from spoc_fleet.core.messages import StatusMessage
from spoc_fleet.fly.coordinator import Coordinator


def _answered(ref3, mission, params, firmware):
    expected = genome_parameters(ref3, mission, "ardupilot", "copter-4.7", sysid=1)
    c = Coordinator(None, "test", [1], ref3, mission, expected_params=expected)
    c.tracks[1].answer = StatusMessage(time_s=0.0, source="agent-1", copter_id=1, phase="preflight", healthy=True,
                                       genome_sha256=ref3.sha256(), params=params(expected), firmware=firmware)
    return c, expected


def test_a_copter_with_another_releases_spellings_is_a_firmware_mismatch(ref3, mission):
    other = renames()
    # the copter holds every value, but under 4.6's names where 4.7 renamed one (as a 4.6 flight controller would)
    as_46 = lambda exp: {next(iter(other.get(p.name, ())), p.name) if p.name in other else p.name: p.value
                         for p in exp} | {"WP_YAW_BEHAVIOR": 0.0}
    c, expected = _answered(ref3, mission, as_46, "4.6.3 official")
    renamed = {p.name for p in expected if p.name in other}
    assert renamed, "the 4.7 file must set a renamed parameter for this test to mean anything"
    with pytest.raises(FirmwareMismatch) as info:
        c.preflight()
    exc = info.value
    assert isinstance(exc, PreflightRefused)  # exit 3 at the CLI, as every refused preflight
    (rep,) = exc.reports
    assert rep.copter_id == 1 and rep.firmware == "4.6.3 official"
    assert set(rep.has_instead) == renamed and all(rep.has_instead.values())
    assert rep.has_instead == missing_names(expected, as_46(expected))
    assert any(e["level"] == "error" and "4.6.3 official" in e["text"] for e in c.events)
    back = pickle.loads(pickle.dumps(exc))  # crosses process boundaries intact
    assert type(back) is FirmwareMismatch and back.reports == exc.reports and back.problems == exc.problems


def test_a_wrong_value_is_refused_but_is_no_firmware_mismatch(ref3, mission):
    def off_by_one(exp):
        vals = {p.name: p.value for p in exp} | {"WP_YAW_BEHAVIOR": 0.0}
        vals[exp[-1].name] += 1.0
        return vals

    c, _ = _answered(ref3, mission, off_by_one, "4.7.1 official")
    with pytest.raises(PreflightRefused) as info:
        c.preflight()
    assert not isinstance(info.value, FirmwareMismatch) and len(info.value.problems) == 1


def test_the_cli_names_the_flight_controllers_firmware_and_exits_3(capsys):
    from spoc_fleet.cli.fly_cmd import _guard_flight
    from spoc_fleet.core.cli import EXIT_PREFLIGHT

    def refused():
        raise FirmwareMismatch("preflight refused:\n  copter 2: X: missing", ("copter 2: X: missing",),
                               (FirmwareReport(2, "4.5.3 official", {"X": ("Y",)}),))

    with pytest.raises(SystemExit) as info:
        _guard_flight(refused)
    assert info.value.code == EXIT_PREFLIGHT
    err = capsys.readouterr().err
    assert "copter 2: its flight controller runs 4.5.3 official" in err and "--pdef" in err
