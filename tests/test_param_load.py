"""The parameter loader (`spoc_fleet.core.param_load`): a `.param` file into the real ArduCopter SITL the way a
ground station loads it (file order, PARAM_SET each, confirmed by PARAM_VALUE), failures named, read back,
rebooted when the firmware's metadata says a parameter needs it."""

import time

import pytest

from spoc_fleet.core import param_load as pl
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.pdef import load_pdef
from spoc_fleet.fly.arducopter import ArduCopterSitl


def test_param_lines_keep_file_order_and_name_a_bad_line():
    lines = pl.read_param_lines("# header\nA_B,1\nC 2.5  # note\n\nA_B,3\n")
    assert [(p.name, p.value, p.line) for p in lines] == [("A_B", 1.0, 2), ("C", 2.5, 3), ("A_B", 3.0, 5)]
    qgc = pl.read_param_lines("# QGC\n3\t1\tMAV_SYSID\t3\t4\n")
    assert qgc == [pl.ParamLine("MAV_SYSID", 3.0, 2, 4)]
    with pytest.raises(SpocInputError, match="line 2.*not NAME,VALUE"):
        pl.read_param_lines("A,1\nA,1,2\n", "x.param")


def test_same_value_is_what_the_firmware_stores():
    assert pl.same_value(0.1, float.fromhex("0x1.99999ap-4"), 9)  # the float32 nearest 0.1
    assert not pl.same_value(0.1, 0.1001, 9)
    assert pl.same_value(3.0, 3.2, 2) and not pl.same_value(3.0, 4.0, 2)
    assert not pl.same_value(float("nan"), 1.0, 9)


@pytest.fixture
def sitl(arducopter, arducopter_defaults, tmp_path):
    (tmp_path / "fc").mkdir()
    (tmp_path / "fc" / "eeprom.bin").write_bytes(b"\xff" * 16)  # a previous run's: wipe=True starts from defaults
    with ArduCopterSitl(arducopter, tmp_path / "fc", defaults=[arducopter_defaults], wipe=True) as s:
        yield s


def test_a_file_loads_in_file_order_and_every_failure_is_named(sitl, tmp_path):
    f = tmp_path / "x.param"
    f.write_text("# the last of two lines wins, as in a GCS\nFENCE_RADIUS,40\nGUID_TIMEOUT,1.5\nNOT_A_PARAM,3\n"
                 "WP_YAW_BEHAVIOR,0\nRNGFND1_TYPE,300\nFENCE_RADIUS,55.5\n")
    conn = pl.connect(sitl.pymavlink_url(0))  # boot: untimed
    try:
        report = pl.load_params(conn, pl.read_param_path(f), timeout_s=1.0, retries=2)
        assert not report.ok and report.answers_as == 1
        failed = {x.name: x for x in report.failures}
        assert set(failed) == {"NOT_A_PARAM", "RNGFND1_TYPE"}
        assert failed["NOT_A_PARAM"].line == 4 and "has no parameter NOT_A_PARAM" in failed["NOT_A_PARAM"].reason
        assert "holds 127, the file says 300" in failed["RNGFND1_TYPE"].reason  # an INT8 cannot hold 300
        assert failed["NOT_A_PARAM"].missing and not failed["RNGFND1_TYPE"].missing  # typed: no text parsed back
        assert report.confirmed == ["FENCE_RADIUS", "GUID_TIMEOUT", "WP_YAW_BEHAVIOR", "FENCE_RADIUS"]
        got = pl.fetch_params(conn)
        assert len(got) > 1000  # the whole list, as a GCS fetches it
        assert got["FENCE_RADIUS"][0] == 55.5 and got["GUID_TIMEOUT"][0] == 1.5 and got["WP_YAW_BEHAVIOR"][0] == 0
    finally:
        conn.close()


def test_reboot_required_parameters_are_applied_by_a_reboot_and_kept(sitl, arducopter_pdef, tmp_path):
    pdef = load_pdef(arducopter_pdef)
    assert {"SERIAL2_PROTOCOL", "FRAME_CLASS", "PRX1_TYPE"} <= pdef.reboot_required()
    assert "GUID_TIMEOUT" not in pdef.reboot_required()
    f = tmp_path / "y.param"
    f.write_text("PRX1_TYPE,4\nGUID_TIMEOUT,2\n")
    report = pl.load_param_file(sitl.pymavlink_url(0), f, reboot_names=pdef.reboot_required())
    assert report.ok and report.reboot_required == ["PRX1_TYPE"]  # rebooted: kept even on a wipe=True instance
    conn = pl.connect(sitl.pymavlink_url(0))
    try:
        got = pl.fetch_params(conn)
        assert got["PRX1_TYPE"][0] == 4 and got["GUID_TIMEOUT"][0] == 2
        assert "PRX1_ORIENT" in got  # the proximity group exists only after the reboot made PRX1_TYPE 4 real
    finally:
        conn.close()
    with pytest.raises(pl.ParamLoadError, match="NOPE.*has no parameter"):
        bad = tmp_path / "z.param"
        bad.write_text("NOPE,1\n")
        pl.load_param_file(sitl.pymavlink_url(0), bad, timeout_s=0.5, retries=1)


def test_a_file_loads_into_the_simulated_vehicle_which_reboots_as_the_real_one(ref3, mission, tmp_path):
    """`load_param_file` against the simulated ArduPilot (stock copter-4.7 file, PRX1_TYPE 4): the file in order,
    each confirmed, then the reboot a RebootRequired name asks for (ACK, the vehicle silent, back as system 1); the
    values kept, and PRX1_TYPE 0 changes what it sends only after that reboot (the horizontal sonars come as their
    own DISTANCE_SENSOR ids instead of proximity sectors)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from sim_bridge.runtime import SimConfig, SimRuntime
    from sim_helpers import free_udp_base, wait_sim_time, world_factory

    def instance_ids(url):
        conn = pl.connect(url)
        try:
            conn.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       mav.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1e5, 0, 0, 0, 0, 0)
            ids, end = set(), time.monotonic() + 2.0
            while time.monotonic() < end:
                m = conn.recv_match(type="DISTANCE_SENSOR", blocking=True, timeout=0.2)
                if m is not None:
                    ids.add(m.id)
            return {i for i in ids if i < 10}  # rangefinder instances; 10 + sector are proximity sectors
        finally:
            conn.close()

    base = free_udp_base(1)
    url = f"udpin:127.0.0.1:{base}"
    rt = SimRuntime(ref3, mission, SimConfig(n_copters=1, base_port=base, zenoh=False, firmware="copter-4.7"),
                    world_factory=world_factory())
    try:
        rt.start()
        wait_sim_time(rt, 0.3, timeout_s=600.0)
        v = rt.vehicles[0]
        assert v.params.get("PRX1_TYPE") == 4 and instance_ids(url) == {0}  # horizontal sonars: sectors only
        f = tmp_path / "load.param"
        f.write_text("GUID_TIMEOUT,2.5\nPRX1_TYPE,0\n")
        before = pl.load_param_file(url, f, reboot_after=False)
        assert before.ok and v.stats["reboots"] == 0 and instance_ids(url) == {0}  # read at boot only
        report = pl.load_param_file(url, f, reboot_names={"PRX1_TYPE"})
        assert report.ok and report.reboot_required == ["PRX1_TYPE"] and report.answers_as == 1
        assert v.stats["reboots"] == 1
        conn = pl.connect(url)
        try:
            got = pl.fetch_params(conn)
        finally:
            conn.close()
        assert got["GUID_TIMEOUT"][0] == 2.5 and got["PRX1_TYPE"][0] == 0
        assert instance_ids(url) == {row.mavlink_id for row in v.instances}  # every sonar as itself now
    finally:
        rt.close()
