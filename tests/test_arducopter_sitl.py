"""The real ArduCopter SITL launcher: the binary is checked before anything starts, instances boot on free ports,
answer MAVLink as the firmware they are, and are gone when stopped."""

import os
import stat
import time

import pytest
from pymavlink import mavutil

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.fly.arducopter import ArduCopterSitl, SitlPorts, _ephemeral_low, check_arducopter


def test_bad_binaries_name_the_option_and_the_problem(tmp_path):
    with pytest.raises(SpocInputError, match="--arducopter.*does not exist.*waf"):
        check_arducopter(tmp_path / "nope")
    with pytest.raises(SpocInputError, match="not an executable"):
        check_arducopter(tmp_path)
    script = tmp_path / "fake"
    script.write_text("#!/bin/sh\necho ArduCopter\n")
    with pytest.raises(SpocInputError, match="not an executable"):
        check_arducopter(script)
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    with pytest.raises(SpocInputError, match="is not ArduCopter"):
        check_arducopter(script)
    empty = tmp_path / "empty"
    empty.touch(mode=0o755)
    with pytest.raises(SpocInputError, match="cannot be read"):
        check_arducopter(empty)
    banner_only = tmp_path / "other-board"
    banner_only.write_bytes(b"\x7fELF ArduCopter V4.5.7 (12345678) no simulator here")
    banner_only.chmod(0o755)
    with pytest.raises(SpocInputError, match="not a SITL build"):
        check_arducopter(banner_only)


def test_firmware_ports_lie_below_the_ephemeral_range_so_no_port_0_socket_takes_one():
    """A firmware binds its ports only when it boots; the world's and the relay's port-0 sockets, bound meanwhile,
    come from the kernel's ephemeral range, so ports chosen below it cannot be handed out twice (a free-port race
    seen as "bind failed on port ... Address already in use")."""
    low = _ephemeral_low()
    for _ in range(20):
        p = SitlPorts.free()
        udp = [p.rc_in, p.irlock, p.sim_in, p.sim_out]
        assert all(1024 < x < low for x in [p.serial0, p.serial2, *udp]) and len(set(udp)) == len(udp)


def test_the_shared_binary_is_the_dev_build_its_readme_names(arducopter):
    assert arducopter.version == "4.7.0-dev" and arducopter.git_hash == "90700977"
    assert arducopter.release == "4.7.0" and not arducopter.is_release


def test_two_instances_boot_on_free_ports_answer_and_are_gone_after_stop(arducopter, arducopter_defaults, tmp_path):
    a = ArduCopterSitl(arducopter, tmp_path / "a", defaults=[arducopter_defaults], sysid=7)
    b = ArduCopterSitl(arducopter, tmp_path / "b", defaults=[arducopter_defaults])
    with a, b:
        assert a.ports.base != b.ports.base
        for sitl, sysid in ((a, 7), (b, 1)):
            m = mavutil.mavlink_connection(sitl.pymavlink_url(2), source_system=sysid, source_component=191)
            try:
                hb = m.wait_heartbeat(timeout=60)  # boot: not timed against anything but a hang
                assert hb is not None and m.target_system == sysid
                assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            finally:
                m.close()
        pids = (a.proc.pid, b.proc.pid)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert (tmp_path / "a" / "eeprom.bin").exists()
