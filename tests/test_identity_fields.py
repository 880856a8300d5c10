"""The PX4/ArduPilot differences are Identity fields: the vehicle and the runtime read them and never ask which
autopilot they wear (issue #11). Proof over real UDP: an identity under another name behaves as the one whose
fields it carries, and a field changed alone changes only its behaviour."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_bridge.mavlink import ARDUPILOT, IDENTITIES, PX4
from sim_helpers import command, recv, vehicles
from spoc_fleet.core.rangefinders import STOCK_FIRMWARES

ROOT = Path(__file__).resolve().parent.parent


def test_vehicle_and_runtime_never_branch_on_the_identity_name():
    parts = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "sim_bridge/mavlink").glob("*.py")
                   if p.name not in ("identity.py", "__init__.py"))  # the vehicle and each of its parts
    assert "sim_bridge/mavlink/vehicle.py" in parts and len(parts) > 5
    for rel in (*parts, "sim_bridge/runtime.py"):
        text = (ROOT / rel).read_text()
        assert "identity.name" not in text and "self.ardupilot" not in text, rel
        assert '== "px4"' not in text and '== "ardupilot"' not in text, rel


def _version(conn, sysid):
    conn.mav.command_long_send(sysid, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                               0, 0, 0, 0, 0, 0)
    return recv(conn, "AUTOPILOT_VERSION", 10.0).flight_sw_version


@pytest.mark.parametrize("base", [ARDUPILOT, PX4], ids=lambda i: i.name)
def test_an_identity_under_another_name_behaves_as_its_fields_say(base, ref3, mission, monkeypatch):
    renamed = dataclasses.replace(base, name="renamed")
    monkeypatch.setitem(IDENTITIES, "renamed", renamed)
    with vehicles(ref3, mission, 255, streams_hz=None) as make:
        _rt, (conn,) = make("renamed", n=1, firmware="spoc-fork")
        assert _version(conn, 1) == base.flight_sw_version
        assert command(conn, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
        # ArduPilot takes off only in GUIDED (it starts in STABILIZE); PX4 in any mode
        result = command(conn, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan"), timeout=10.0)
        want = mav.MAV_RESULT_DENIED if base.takeoff_needs_guided else mav.MAV_RESULT_ACCEPTED
        assert result == want, conn.texts


def test_one_field_changes_one_behaviour(ref3, mission, monkeypatch):
    """ArduPilot with only takeoff_needs_guided off: the take-off outside GUIDED is accepted."""
    monkeypatch.setitem(IDENTITIES, "lenient", dataclasses.replace(ARDUPILOT, name="lenient",
                                                                   takeoff_needs_guided=False))
    with vehicles(ref3, mission, 255, streams_hz=None) as make:
        _rt, (conn,) = make("lenient", n=1, firmware="spoc-fork")
        assert command(conn, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=10.0) == mav.MAV_RESULT_ACCEPTED
        assert command(conn, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0, timeout=10.0) == \
            mav.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("firmware, release", [("copter-4.5", (4, 5, 3)), ("copter-4.6", (4, 6, 3)),
                                               ("copter-4.7", (4, 7, 1))])
def test_a_stock_firmware_reports_the_release_whose_parameters_it_serves(firmware, release, ref3, mission):
    """AUTOPILOT_VERSION of a simulated stock copter says the release of its parameter facts (QGC, MAVSDK's info
    and a log reader see that version), not the fork's."""
    from sim_bridge.mavlink.ardupilot import STOCK_RELEASES

    assert set(STOCK_RELEASES) == set(STOCK_FIRMWARES)
    facts = json.loads((ROOT / "genome_export" / "firmware" / f"{firmware}.json").read_text())["source"]
    assert ".".join(map(str, release)) in json.dumps(facts)  # the release the facts file names as its source
    with vehicles(ref3, mission, 255, streams_hz=None) as make:
        _rt, (conn,) = make("ardupilot", n=1, firmware=firmware)
        sw = _version(conn, 1)
    assert (sw >> 24, (sw >> 16) & 0xFF, (sw >> 8) & 0xFF, sw & 0xFF) == (*release, 255)
