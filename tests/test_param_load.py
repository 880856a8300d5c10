"""The parameter loader (`spoc_fleet.core.param_load`): a `.param` file into the real ArduCopter SITL the way a
ground station loads it (file order, PARAM_SET each, confirmed by PARAM_VALUE), failures named, read back,
rebooted when the firmware's metadata says a parameter needs it."""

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
