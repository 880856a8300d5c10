"""Firmware-true export: every stock name and value as ArduPilot's own metadata declares it, sonars the firmware
can tell apart, the rangefinder instance table, QGC system ids, bundles whose every file loads."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest

from test_export_cli import run
from test_export_params import mavparm_load
from genome_export.firmware import load_facts
from genome_export.params import build_parameters, header_lines, parse_param_text, render
from spoc_fleet.core.fc_params import FIRMWARES, FlightController, all_parameter_names, stock_parameters
from spoc_fleet.core.rangefinders import rangefinder_instances
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import load_fleet, parse_fleet
from spoc_fleet.core.genome import Genome, Sensor, random_genome, reference_genome

# every analog pin ArduPilot's own PIN values list names (Pixracer 11, Pixhawk ADC4/ADC3/ADC6 13/14/15)
WIDE = FlightController(board="test board", analog_pins=(13, 14, 15, 11))
# MaxBotix I2CXL datasheet (PD11848): the sensor refuses these 8-bit addresses; ArduPilot's ADDR is 7-bit.
I2CXL_REFUSED_7BIT = {0x00 >> 1, 0x50 >> 1, 0xA4 >> 1, 0xAA >> 1}


def genomes(mission, n=50):
    """The three reference individuals and n random initial genomes (FOV and range over the mission's bounds)
    that the WIDE board can wire; a random genome that needs more analog inputs must be refused for that reason."""
    out = [reference_genome(a) for a in ("I", "II", "III")]
    rng = np.random.default_rng(2026)
    refused = 0
    while len(out) < 3 + n:
        g = random_genome(rng, mission.sensors, ("I", "II", "III")[len(out) % 3])
        try:
            rangefinder_instances(g, "copter-4.7", interfaces=_interfaces(g), fc=WIDE)
            out.append(g)
        except SpocInputError as exc:
            assert "analog inputs" in str(exc)
            refused += 1
    assert refused < n
    return out


def _interfaces(g):
    from spoc_fleet.core.fc_params import stock_selection
    from spoc_fleet.core.sonar_catalogue import suggest_part

    return {None: "i2c", **{k: suggest_part(g.sensors[k]).part.interface for k in stock_selection(g)}}


def analog_genome() -> Genome:
    """Wider than any I2C part (70 deg): these need the analog LV-MaxSonar-EZ0 (80 deg)."""
    return Genome(ar_function="I", pa=2, pb=1, sensors=tuple(
        Sensor(yaw_rad=math.radians(a), fov_deg=fov, range_m=5.0) for a, fov in ((0, 75), (90, 30), (180, 78), (270, 20))))


def test_facts_files_name_their_source_and_hold_every_written_name():
    """Each firmware's metadata from a release tag of its own: 4.5 the Copter-4.5.3 pdef, 4.6 and 4.7
    ArduPilot/ParameterRepository's (param_parse.py at the release line's tag) at a named commit; defaults from
    files boards running 4.6.3 / 4.7.1 reported."""
    where = {"copter-4.5": ("Copter-4.5.3", "ArduCopter/Chimera7/00_default.param"),
             "copter-4.6": ("ParameterRepository@7f1915caa09a015c1f7838c68d3e434131c596b4:Copter-4.6/",
                            "ArduCopter 4.6.3"),
             "copter-4.7": ("ParameterRepository@194a9e6548b35dd3cecd8745b4a4f2755109cad6:Copter-4.7/",
                            "ArduCopter 4.7.1")}
    for fw in FIRMWARES:
        facts = load_facts(fw)
        pdef, board = where[fw]
        assert facts["firmware"] == fw and pdef in facts["source"]["pdef"] and board in facts["source"]["defaults"]
        names = set(all_parameter_names(fw))
        assert names == set(facts["params"])  # small: only what the project writes or serves
        for name, f in facts["params"].items():
            assert f["type"] in ("INT8", "INT16", "INT32", "REAL32") and f["default"] is not None, name
            assert f["source"].startswith("apm.pdef.xml (") and pdef in facts["source"]["pdef"], name
    assert "RNGFND2_MIN_CM" in load_facts("copter-4.6")["params"] and "RNGFND2_MIN" in load_facts("copter-4.7")["params"]
    # the evidence recorded with each: what boards running the release reported is declared by its metadata
    # (4.6: all but a Lua script's MAGH_* parameters; a master or other-release pdef misses renamed names)
    for fw in FIRMWARES:
        for c in load_facts(fw)["source"]["board_coverage"]:
            assert c["names"] > 900 and all(m.startswith("MAGH_") for m in c["missing"]), (fw, c["defaults"])
            assert c["in_pdef"] == c["names"] - len(c["missing"])
    # 4.7 renamed the take-off altitude (PILOT_TKO_ALT_M, metres): the name a 4.7.1 board reports
    assert "PILOT_TKO_ALT_M" in load_facts("copter-4.7")["params"] and "PILOT_TKOFF_ALT" in load_facts("copter-4.6")["params"]


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_every_exported_name_and_value_is_in_the_firmware_facts(mission, firmware):
    """Reference + 50 random genomes: each name exists in that firmware, each value in its range/values/bitmask."""
    facts = load_facts(firmware)["params"]
    checked = 0
    for g in genomes(mission):
        pset = build_parameters(g, mission, "ardupilot", firmware, sysid=7, fc=WIDE)
        for p in pset.params:
            f = facts[p.name]  # KeyError = a name the firmware does not declare
            assert {"INT8": 2, "INT16": 4, "INT32": 6, "REAL32": 9}[f["type"]] == p.mav_type, p.name
            if f["range"]:
                assert f["range"][0] <= p.value <= f["range"][1], (p.name, p.value, f["range"])
            elif f["values"]:
                assert str(int(p.value)) in f["values"], (p.name, p.value)
            if f["bitmask"]:
                assert int(p.value) & ~sum(1 << int(b) for b in f["bitmask"]) == 0, p.name
            if p.mav_type != 9:
                assert p.value == int(p.value), p.name
            checked += 1
    assert checked > 53 * 40


def test_several_i2c_sonars_never_share_an_address(mission):
    for g in genomes(mission):
        pset = build_parameters(g, mission, "ardupilot", "copter-4.5", fc=WIDE)
        vals = {p.name: p.value for p in pset.params}
        i2c = [r for r in pset.table if vals[r.prefix + "TYPE"] == 2]
        addrs = [vals[r.prefix + "ADDR"] for r in i2c]
        assert len(addrs) == len(set(addrs)) == len(i2c) >= 1  # the altitude sonar is I2C too
        assert all(1 <= a <= 127 and int(a) not in I2CXL_REFUSED_7BIT and not 0x78 <= a for a in addrs)
        assert vals["RNGFND1_ADDR"] == 0x70  # the factory address stays on the altitude sonar


def test_analog_sonars_always_have_a_pin_and_a_scaling(mission):
    pset = build_parameters(analog_genome(), mission, "ardupilot", "copter-4.6")
    vals = {p.name: p.value for p in pset.params}
    analog = [r for r in pset.table if vals[r.prefix + "TYPE"] == 1]
    assert [r.gene for r in analog] == [0, 2]
    assert [vals[r.prefix + "PIN"] for r in analog] == [13, 14]  # the default board's ADC pins, in order
    assert all(vals[r.prefix + "SCALING"] == pytest.approx(2.601) for r in analog)  # LV-EZ: 512 in per 5 V
    assert all(r.prefix + "ADDR" not in vals for r in analog)
    for g in genomes(mission):
        vals = {p.name: p.value for p in build_parameters(g, mission, "ardupilot", fc=WIDE).params}
        for k in [n for n, v in vals.items() if n.endswith("_TYPE") and n.startswith("RNGFND") and v == 1]:
            pre = k[:-4]
            assert vals[pre + "PIN"] in WIDE.analog_pins and vals[pre + "SCALING"] > 0


def test_too_few_analog_inputs_is_an_error_naming_the_count(mission, tmp_path, capsys):
    fc = FlightController(board="tiny", analog_pins=(14,))
    with pytest.raises(SpocInputError, match=r"flight_controller.analog_pins.*needs 2 analog inputs.*names 1"):
        build_parameters(analog_genome(), mission, "ardupilot", fc=fc)
    fleet = tmp_path / "f.toml"
    fleet.write_text('schema = "spoc.fleet/1"\nname = "t"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n'
                     '[flight_controller]\nboard = "tiny"\nanalog_pins = [14]\n'
                     '[[copter]]\nid = 1\nconnection = "udpin://0.0.0.0:14540"\n')
    g = tmp_path / "g.json"
    g.write_text(analog_genome().to_json())
    code, _, err = run(["params", g, "--flavour", "ardupilot", "--fleet", fleet, "-o", tmp_path / "o.param"], capsys)
    assert code == 2 and "needs 2 analog inputs" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(["bundle", g, "--copter-id", 1, "--fleet", fleet, "-o", tmp_path / "b"], capsys)
    assert code == 2 and "analog" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.toml", "g.json"]  # nothing written


def test_flight_controller_table_is_validated(tmp_path):
    base = {"schema": "spoc.fleet/1", "name": "t", "zenoh": {"connect": ["tcp/127.0.0.1:7447"]},
            "copter": [{"id": 1, "connection": "udpin://0.0.0.0:14540"}]}
    assert parse_fleet(base).flight_controller == FlightController()
    for bad, word in (({"analog_pins": [14, 14]}, "distinct"), ({"analog_pins": [200]}, "0..127"),
                      ({"companion_serial": 9}, "companion_serial"), ({"boardd": "x"}, "unknown")):
        with pytest.raises(SpocInputError, match="flight_controller") as e:
            parse_fleet({**base, "flight_controller": bad})
        assert word in str(e.value)
    assert load_fleet("missions/fleets/finken.toml").flight_controller.companion_serial == 2


def test_46_uses_cm_names_47_the_metre_names_and_both_parse_with_mavparm(tmp_path, mission, ref3):
    back = {}
    for fw in ("copter-4.6", "copter-4.7"):
        pset = build_parameters(ref3, mission, "ardupilot", fw, sysid=4)
        path = tmp_path / f"{fw}.param"
        path.write_text(render(pset, header_lines(ref3, "ardupilot", "t.json", "2026-01-01T00:00:00Z")))
        back[fw] = mavparm_load(path)
        assert back[fw]["FS_GCS_ENABLE"] == 5 and back[fw]["GUID_TIMEOUT"] == 1 and back[fw]["WP_YAW_BEHAVIOR"] == 0
        assert back[fw]["PRX1_TYPE"] == 4 and back[fw]["SERIAL2_PROTOCOL"] == 2 and back[fw]["SERIAL2_BAUD"] == 921
        assert back[fw]["FENCE_RADIUS"] == mission.safety.geofence_radius_m
    old, new = back["copter-4.6"], back["copter-4.7"]
    assert old["RNGFND2_MAX_CM"] == 700 and "RNGFND2_MAX" not in old
    assert new["RNGFND2_MAX"] == pytest.approx(7.0) and "RNGFND2_MAX_CM" not in new
    assert (old["SYSID_THISMAV"], old["SYSID_MYGCS"], old["ANGLE_MAX"]) == (4, 4, 3000)
    assert (new["MAV_SYSID"], new["MAV_GCS_SYSID"], new["ATC_ANGLE_MAX"]) == (4, 4, 30)
    assert not any(k in new for k in ("SYSID_THISMAV", "SYSID_MYGCS", "ANGLE_MAX"))
    # companion stream rates: SR2_* in 4.6, MAV3_* (SERIAL2 = MAVLink channel 2 = MAV3) in 4.7
    assert old["SR2_EXTRA3"] == 10 and new["MAV3_EXTRA3"] == 10 and not any(k.startswith("SR") for k in new)


def test_rangefinder_instance_table(ref3, mission):
    table = rangefinder_instances(ref3, "copter-4.7")
    assert (table[0].instance, table[0].gene, table[0].orient, table[0].mavlink_id) == (1, None, 25, 0)
    assert [r.instance for r in table] == list(range(1, 11)) and table[-1].suffix == "A"
    assert all(r.address is None and r.pin is None for r in table)  # no wiring asked
    stock = stock_parameters(ref3, mission, "copter-4.7", sysid=2)
    assert [(r.instance, r.gene, r.orient) for r in stock.instances] == [(r.instance, r.gene, r.orient) for r in table]
    vals = {p.name: p.value for p in stock.params}
    assert all(vals[r.prefix + "ORIENT"] == r.orient for r in table)
    assert {r.gene for r in table[1:]} | set(stock.not_held) == set(range(16))


def test_qgc_files_carry_the_system_id_and_a_bundle_for_copter_3_agrees(tmp_path, ref3, capsys):
    g = tmp_path / "g.json"
    g.write_text(ref3.to_json())
    fleet = "missions/fleets/finken.toml"
    for flavour in ("qgc", "qgc-ardupilot"):
        code, _, err = run(["params", g, "--flavour", flavour, "--sysid", 3, "--fleet", fleet,
                            "-o", tmp_path / f"{flavour}.params"], capsys)
        assert code == 0, err
        rows = [x.split("\t") for x in (tmp_path / f"{flavour}.params").read_text().splitlines()
                if x and not x.startswith("#")]
        assert rows and {r[0] for r in rows} == {"3"}
    code, _, err = run(["bundle", g, "--copter-id", 3, "-o", tmp_path / "b"], capsys)
    assert code == 0, err
    assert parse_param_text((tmp_path / "b" / "ardupilot.params").read_text()) == \
        parse_param_text((tmp_path / "qgc-ardupilot.params").read_text())
    stock = parse_param_text((tmp_path / "b" / "ardupilot.param").read_text())
    assert stock["MAV_SYSID"][0] == 3 and stock["MAV_GCS_SYSID"][0] == 3
    assert json.loads((tmp_path / "b" / "MANIFEST.json").read_text())["firmware"] == "copter-4.7"
    from spoc_fleet.core.fleet import load_agent_config

    assert load_agent_config(tmp_path / "b" / "agent.toml").firmware == "copter-4.7"  # the agent's instance table


def test_bundle_tomls_round_trip_any_string_and_verify_parses_every_file(tmp_path, ref3, mission, capsys):
    desc = 'line one\nline two\twith a tab, a "quote", a \\ backslash and \u00e9'
    mp = tmp_path / "m.toml"
    mp.write_text(mission.with_changes(description=desc, name='it\'s "quoted"').to_toml())
    g = tmp_path / "g.json"
    g.write_text(ref3.to_json())
    out = tmp_path / "b"
    code, _, err = run(["bundle", g, "--copter-id", 2, "--mission", mp, "-o", out], capsys)
    assert code == 0, err
    for p in out.glob("*.toml"):
        tomllib.loads(p.read_text(encoding="utf-8"))
    assert tomllib.loads((out / "mission.toml").read_text())["description"] == desc
    assert run(["verify", out], capsys)[0] == 0
    # an agent.toml that does not parse, with MANIFEST.json's hash updated to match: verify still fails
    from genome_export.bundle import sha256_file

    (out / "agent.toml").write_text((out / "agent.toml").read_text() + 'fleet = "again"\n[[broken\n')
    manifest = json.loads((out / "MANIFEST.json").read_text())
    manifest["files"]["agent.toml"]["sha256"] = sha256_file(out / "agent.toml")
    (out / "MANIFEST.json").write_text(json.dumps(manifest))
    code, _, err = run(["verify", out], capsys)
    assert code == 1 and "agent.toml: does not load" in err


def test_sheet_prints_the_stock_address_beside_each_sonar(ref3, mission):
    from genome_export.sheet import stock_wiring, table_rows

    wiring = stock_wiring(ref3, mission)
    rows = {r["gene"]: r["stock"] for r in table_rows(ref3, None, wiring)}
    assert rows[0] == "RNGFND2 0x71" and rows[2] == "RNGFND4 0x73" and rows[3] == "not held"
    assert len({v for v in rows.values() if v != "not held"}) == 9


def test_make_facts_reads_pdef_fields_and_source_param_blocks(tmp_path):
    """The generator's two readers on small inputs in ArduPilot's own formats (param_parse.py's apm.pdef.xml,
    the @Param doc blocks + AP_GROUPINFO/GSCALAR defaults of the source)."""
    from genome_export.firmware.make_facts import read_pdef, read_source

    (tmp_path / "apm.pdef.xml").write_text(
        '<?xml version="1.0" encoding="utf-8"?>\n<!-- Generated from git tag Copter-4.5.3 on 2024-05-30 -->\n'
        '<paramfile><vehicles><parameters name="ArduCopter">'
        '<param humanName="x" name="ArduCopter:FS_GCS_ENABLE" documentation="d" user="Standard">'
        '<values><value code="0">Disabled</value><value code="5">Land</value></values></param>'
        '</parameters></vehicles><libraries><parameters name="FENCE_">'
        '<param humanName="t" name="FENCE_TYPE" documentation="d" user="Standard">'
        '<field name="Bitmask">0:Max altitude,1:Circle</field></param>'
        '<param humanName="r" name="FENCE_RADIUS" documentation="d" user="Standard">'
        '<field name="Units">m</field><field name="Range">30 10000</field></param>'
        '</parameters></libraries></paramfile>\n')
    (tmp_path / "00_default.param").write_text("FENCE_RADIUS,300\nFS_GCS_ENABLE,0\n")
    generated, _src, params, defaults, _dsrc = read_pdef(tmp_path / "apm.pdef.xml")
    assert generated.startswith("Generated from git tag Copter-4.5.3")
    assert params["FS_GCS_ENABLE"]["values"] == {"0": "Disabled", "5": "Land"}
    assert params["FENCE_TYPE"]["bitmask"] == {"0": "Max altitude", "1": "Circle"}
    assert params["FENCE_RADIUS"]["range"] == [30.0, 10000.0] and params["FENCE_RADIUS"]["units"] == "m"
    assert defaults == {"FENCE_RADIUS": 300.0, "FS_GCS_ENABLE": 0.0}
    src = tmp_path / "libraries" / "AP_RangeFinder"
    src.mkdir(parents=True)
    (src / "AP_RangeFinder_Params.cpp").write_text(
        "#define AP_RANGEFINDER_DEFAULT_ORIENTATION ROTATION_PITCH_270\n"
        "    // @Param: MAX\n    // @DisplayName: Rangefinder maximum distance\n    // @Units: m\n"
        "    // @Increment: 0.01\n    AP_GROUPINFO(\"MAX\",  7, AP_RangeFinder_Params, max_distance, 7.00),\n\n"
        "    // @Param: ORIENT\n    // @Values: 0:Forward, 1:Forward-Right, 25:Down\n"
        "    AP_GROUPINFO(\"ORIENT\", 53, AP_RangeFinder_Params, orientation, AP_RANGEFINDER_DEFAULT_ORIENTATION),\n")
    facts = read_source(tmp_path, "libraries/AP_RangeFinder/AP_RangeFinder_Params.cpp", {"ROTATION_PITCH_270": "25"})
    assert facts["MAX"]["units"] == "m" and facts["MAX"]["default"] == 7.0 and facts["MAX"]["increment"] == 0.01
    assert facts["ORIENT"]["values"] == {"0": "Forward", "1": "Forward-Right", "25": "Down"}
    assert facts["ORIENT"]["default"] == 25.0  # through the file's #define and the given header macro


def test_make_facts_reads_a_wheels_board_defaults_with_the_firmware_they_came_from(tmp_path):
    """`--defaults WHEEL.whl:MEMBER`: a board's 00_default.param, named with the firmware in the
    vehicle_components.json beside it; a rangefinder instance without its own value takes RNGFND1's (one
    AP_RangeFinder_Params group declares every instance)."""
    import zipfile

    from genome_export.firmware.make_facts import _pdef_default, read_defaults

    whl = tmp_path / "amc-1.0-py3-none-any.whl"
    t = "pkg/vehicle_templates/ArduCopter/Hex"
    with zipfile.ZipFile(whl, "w") as z:
        z.writestr(f"{t}/00_default.param", "RNGFND1_ORIENT,25\nRNGFND1_MIN_CM,20\nFS_GCS_ENABLE,0\n")
        z.writestr(f"{t}/vehicle_components.json",
                   json.dumps({"Components": {"Flight Controller": {"Firmware": {"Type": "ArduCopter",
                                                                                  "Version": "4.6.2 official"}}}}))
    values, src = read_defaults(f"{whl}:{t}/00_default.param")
    assert values == {"RNGFND1_ORIENT": 25.0, "RNGFND1_MIN_CM": 20.0, "FS_GCS_ENABLE": 0.0}
    assert src.startswith(f"{whl.name}:{t}/00_default.param") and "ArduCopter 4.6.2 official" in src
    assert _pdef_default("RNGFND4_ORIENT", [(values, src)], {}) == (25.0, src + " (RNGFND1_ORIENT: the same declaration)")
    assert _pdef_default("FS_GCS_ENABLE", [({}, "a"), (values, src)], {}) == (0.0, src)  # the first that has it
    assert _pdef_default("GUID_TIMEOUT", [(values, src)], {}) == (None, None)
