"""`spoc-export params --pdef`: the stock file for exactly the firmware whose metadata is given (names, units,
ranges from its apm.pdef.xml[.gz]), bad metadata files refused; the I2C address plan clear of every address
ArduPilot itself probes or drives; preflight naming the spelling a copter has instead."""

import gzip
import re

import pytest

from genome_export.params import build_parameters, compare_parameters, genome_parameters, names_to_compare
from spoc_fleet.core.fc_params import Naming, renames
from spoc_fleet.core.pdef import load_pdef
from spoc_fleet.core.rangefinders import (
    I2C_ADDRESSES, SITL_MAXSONAR_ADDRESSES, SONAR_REFUSED, ardupilot_i2c_devices,
)

from test_export_cli import genome_file, run  # noqa: F401  (fixture + in-process CLI runner)


def test_the_pdef_names_this_firmware_and_its_own_spellings(arducopter_pdef):
    pdef = load_pdef(arducopter_pdef)
    assert pdef.vehicle == "ArduCopter" and len(pdef.params) == 4996 and pdef.version_tag is None
    n = Naming.from_names(pdef.path, pdef.params, lambda k: pdef.params[k].units)
    # this dev build: 4.7's ids, stream groups and metre limits, but 4.6's ANGLE_MAX (cdeg) and PILOT_TKOFF_ALT (cm)
    assert (n.sysid, n.gcs_sysid, n.stream_prefix(2), n.metres) == ("MAV_SYSID", "MAV_GCS_SYSID", "MAV3_", True)
    assert (n.angle_max, n.angle_max_unit, n.takeoff_alt, n.takeoff_alt_unit) == ("ANGLE_MAX", "cdeg",
                                                                                  "PILOT_TKOFF_ALT", "cm")


def test_params_for_a_pdef_are_scaled_checked_and_headed_by_that_firmware(genome_file, arducopter_pdef, tmp_path,
                                                                          capsys):
    out = tmp_path / "dev.param"
    code, _o, err = run(["params", genome_file, "--flavour", "ardupilot", "--pdef", arducopter_pdef, "-o", out], capsys)
    assert code == 0, err
    text = out.read_text()
    assert re.search(r"^# firmware ArduCopter parameter metadata apm\.pdef\.xml\.gz \(sha256 [0-9a-f]{16}, 4996 "
                     r"parameters; no version tag", text, re.M)
    assert "\nANGLE_MAX,3000\n" in text and "\nPILOT_TKOFF_ALT,500\n" in text  # 30 deg in cdeg, 5 m in cm
    assert "ATC_ANGLE_MAX" not in text and "PILOT_TKO_ALT_M" not in text
    # a release the project knows keeps its facts
    code, _o, _e = run(["params", genome_file, "--flavour", "ardupilot", "--firmware", "copter-4.7", "-o",
                        tmp_path / "r.param"], capsys)
    assert code == 0 and "\nATC_ANGLE_MAX,30\n" in (tmp_path / "r.param").read_text()


def test_a_value_the_firmware_cannot_hold_names_the_parameter(genome_file, arducopter_pdef, tmp_path, capsys):
    text = gzip.decompress(arducopter_pdef.read_bytes()).decode()
    block = re.search(r'name="ArduCopter:ANGLE_MAX".*?</param>', text, re.S).group(0)
    narrow = tmp_path / "narrow.pdef.xml"
    narrow.write_text(text.replace(block, block.replace("1000 8000", "1000 2000")))
    out = tmp_path / "x.param"
    code, _o, err = run(["params", genome_file, "--flavour", "ardupilot", "--pdef", narrow, "-o", out], capsys)
    assert code == 2 and "ANGLE_MAX" in err and "outside the range 1000..2000" in err and not out.exists()


@pytest.mark.parametrize("content, why", [
    (None, "cannot read"),
    (b"\x1f\x8b\x08garbage", "broken gzip"),
    (b"not xml at all", "is not XML"),
    (b"<paramfile><libraries/></paramfile>", "not ArduPilot parameter metadata"),
    (b'<paramfile><vehicles><parameters name="ArduPlane"/></vehicles></paramfile>', "for ArduPlane, not ArduCopter"),
    (b"\xff\xfe\x00binary", "not text"),
])
def test_an_unreadable_or_foreign_pdef_is_one_line_exit_2_nothing_written(genome_file, tmp_path, capsys, content, why):
    pdef = tmp_path / "apm.pdef.xml"
    if content is not None:
        pdef.write_bytes(content)
    out = tmp_path / "x.param"
    code, _o, err = run(["params", genome_file, "--flavour", "ardupilot", "--pdef", pdef, "-o", out], capsys)
    assert code == 2 and why in err and str(pdef) in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == (["apm.pdef.xml"] if content is not None else []) + ["ref.json"]


def test_pdef_goes_with_the_stock_flavours_and_not_with_firmware(genome_file, arducopter_pdef, tmp_path, capsys):
    for extra, why in ((["--flavour", "spoc-fork"], "stock flavours"),
                       (["--flavour", "ardupilot", "--firmware", "copter-4.6"], "not both")):
        code, _o, err = run(["params", genome_file, "--pdef", arducopter_pdef, *extra], capsys)
        assert code == 2 and "--pdef" in err and why in err


def test_the_i2c_plan_avoids_every_address_arducopter_uses(ref3):
    table = ardupilot_i2c_devices()
    assert 0x67 in table and "LM2755" in table[0x67]["name"]  # the stock file's old RNGFNDA_ADDR
    for row in table.values():  # each row names where it comes from: repository@commit:path
        assert re.match(r"^[\w./-]+/[\w.-]+@[0-9a-f]{40}:libraries/|^Mission Planner", row["source"]), row
    assert len(set(I2C_ADDRESSES)) == 10 and not set(I2C_ADDRESSES) & (set(table) | SONAR_REFUSED)
    assert I2C_ADDRESSES[:2] == SITL_MAXSONAR_ADDRESSES == (0x70, 0x71)
    stock = build_parameters(ref3, _mission(), "ardupilot", "copter-4.7")
    used = [int(p.value) for p in stock.params if p.name.endswith("_ADDR")]
    assert len(used) == len(set(used)) == 10 and set(used) <= set(I2C_ADDRESSES)


def _mission():
    from spoc_fleet.core.mission import load_mission

    return load_mission(None)


def test_preflight_names_the_spelling_the_copter_has(ref3):
    assert renames()["ATC_ANGLE_MAX"] == ("ANGLE_MAX",) and renames()["PILOT_TKOFF_ALT"] == ("PILOT_TKO_ALT_M",)
    expected = genome_parameters(ref3, _mission(), "ardupilot", "copter-4.7")
    copter = {p.name: p.value for p in expected if p.name not in ("ATC_ANGLE_MAX", "PILOT_TKO_ALT_M")}
    copter.update(ANGLE_MAX=3000, PILOT_TKOFF_ALT=500)  # what the dev build serves
    asked = names_to_compare(expected)  # what the coordinator asks each copter for
    assert asked[:len(expected)] == [p.name for p in expected] and {"ANGLE_MAX", "PILOT_TKOFF_ALT"} <= set(asked)
    copter = {k: v for k, v in copter.items() if k in asked}  # a status answers exactly what was asked
    problems = compare_parameters(expected, copter)
    assert len(problems) == 2
    assert problems[0].startswith("ATC_ANGLE_MAX: missing on the copter") and "copter has ANGLE_MAX instead" in problems[0]
    assert "copter has PILOT_TKOFF_ALT instead" in problems[1] and "--pdef" in problems[1]


def test_a_bundle_for_a_pdef_carries_that_firmwares_file(genome_file, arducopter_pdef, tmp_path, capsys):
    import json

    out = tmp_path / "bundle"
    code, _o, err = run(["bundle", genome_file, "--copter-id", 3, "--pdef", arducopter_pdef, "-o", out], capsys)
    assert code == 0, err
    text = (out / "ardupilot.param").read_text()
    assert "\nANGLE_MAX,3000\n" in text and text.rstrip().endswith("MAV_SYSID,3") and "4996 parameters" in text
    assert "4996 parameters" in json.loads((out / "MANIFEST.json").read_text())["firmware_metadata"]
    code, _o, err = run(["verify", out], capsys)
    assert code == 0, err
