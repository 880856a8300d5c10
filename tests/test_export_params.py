"""Parameter files: genome -> each flavour -> parsed back (pymavlink's mavparm, QGC parser) -> the genome's values."""

from __future__ import annotations

import io
import math
from contextlib import redirect_stdout

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavparm

from genome_export.params import (
    INT8,
    INT16,
    REAL32,
    build_parameters,
    compare_parameters,
    format_value,
    genome_parameters,
    header_lines,
    instance_suffix,
    orientation,
    parse_param_text,
    render,
)
from spoc_fleet.core.behaviour import ar_force
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome, Sensor, random_genome, reference_genome

F32_EPS = float(np.finfo(np.float32).eps)


def mixed_genome() -> Genome:
    """Five sensors, two disabled (yaw -0.5 rad and 6.5 rad), distinctive genes."""
    return Genome(ar_function="III", pa=1.37, pb=4.91, sensors=(
        Sensor(yaw_rad=0.3, fov_deg=20.0, range_m=6.83),
        Sensor(yaw_rad=-0.5, fov_deg=33.3, range_m=3.21),
        Sensor(yaw_rad=2.2, fov_deg=45.5, range_m=5.55),
        Sensor(yaw_rad=6.5, fov_deg=33.3, range_m=3.21),
        Sensor(yaw_rad=4.0, fov_deg=12.0, range_m=7.65),
    ))


def write(tmp_path, genome, mission, flavour, firmware="copter-4.7", name=None, sysid=1):
    pset = build_parameters(genome, mission, flavour, firmware, sysid=sysid)
    path = tmp_path / (name or f"{flavour}-{firmware}.param")
    path.write_text(render(pset, header_lines(genome, flavour, "test.json", "2026-01-01T00:00:00Z")))
    return pset, path


def mavparm_load(path) -> dict[str, float]:
    """pymavlink's own parser; it prints 'Invalid line' for what it cannot read, which must never happen."""
    d = mavparm.MAVParmDict()
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert d.load(str(path))
    assert "Invalid line" not in buf.getvalue(), buf.getvalue()
    return dict(d)


GENOMES = [reference_genome("III"), reference_genome("I"), mixed_genome()]


@pytest.mark.parametrize("genome", GENOMES + [None], ids=["ref3", "ref1", "mixed", "random"])
def test_spoc_fork_round_trip_through_mavparm(tmp_path, mission, genome):
    if genome is None:
        genome = random_genome(np.random.default_rng(7), mission.sensors, "III")
    pset, path = write(tmp_path, genome, mission, "spoc-fork")
    back = mavparm_load(path)
    assert math.isclose(back["SWARM_AP_PRM_A"], genome.pa, rel_tol=F32_EPS)
    assert math.isclose(back["SWARM_AP_PRM_B"], genome.pb, rel_tol=F32_EPS)
    assert back["SWARM_AP_FUNC"] == {"I": 0, "II": 1, "III": 2}[genome.ar_function]
    assert back["SWARM_N_SENSORS"] == genome.n_enabled
    if genome.ar_function == "III":
        pc = back["SWARM_AP_PRM_C"]
        assert math.isclose(pc, genome.pc(mission.behaviour), rel_tol=F32_EPS)
        # the file's own values put the AR III zero at the comfort distance
        f_d = ar_force(2, mission.behaviour.comfort_distance_m, back["SWARM_AP_PRM_A"], back["SWARM_AP_PRM_B"], pc)
        assert abs(f_d) < 1e-5
    enabled = [s for s in genome.sensors if s.enabled]
    for k, s in enumerate(enabled):
        sfx = instance_suffix(k + 2)
        assert abs(back[f"RNGFND{sfx}_YAW"] - s.yaw_rad) <= 2 * F32_EPS * 2 * math.pi  # float32 of [0, 2pi)
        assert abs(back[f"RNGFND{sfx}_MAX_CM"] / 100 - s.range_m) <= 0.005  # integer cm
        assert back[f"RNGFND{sfx}_TYPE"] in (1, 2)
    rng_names = {k.split("_")[0] for k in back if k.startswith("RNGFND")}
    assert rng_names == {f"RNGFND{instance_suffix(k + 2)}" for k in range(len(enabled))}
    assert "RNGFND1" not in rng_names  # the altitude rangefinder stays untouched
    # what mavparm read is exactly what the contract function says, within float32
    assert compare_parameters(genome_parameters(genome, mission), back) == []


def test_header_carries_provenance(tmp_path, mission, ref3):
    _, path = write(tmp_path, ref3, mission, "spoc-fork")
    head = [line for line in path.read_text().splitlines() if line.startswith("#")]
    text = "\n".join(head)
    assert ref3.sha256() in text and "source: test.json" in text
    assert "tool: spoc-export" in text and "date: 2026-01-01T00:00:00Z" in text


def test_sixteen_sensors_are_named_2_to_9_then_A_to_H(mission, ref3):
    names = [p.name for p in genome_parameters(ref3, mission) if p.name.endswith("_YAW")]
    assert names == [f"RNGFND{c}_YAW" for c in "23456789ABCDEFGH"]
    assert [instance_suffix(i) for i in (1, 9, 10, 11, 17)] == ["1", "9", "A", "B", "H"]


def test_types_match_the_firmware(mission, ref3):
    types = {p.name: p.mav_type for p in genome_parameters(ref3, mission)}
    assert types["SWARM_AP_PRM_A"] == REAL32 and types["SWARM_AP_FUNC"] == INT8
    assert types["RNGFND2_YAW"] == REAL32 and types["RNGFND2_TYPE"] == INT8 and types["RNGFND2_MAX_CM"] == INT16


@pytest.mark.parametrize("version", ["copter-4.5", "copter-4.6", "copter-4.7"])
def test_stock_round_trip_and_ten_instance_limit(tmp_path, mission, ref3, version):
    pset, path = write(tmp_path, ref3, mission, "ardupilot", version)
    back = mavparm_load(path)
    # 10 instances, RNGFND1 is altitude: 9 of the 16 sensors fit, 7 are reported
    assert len(pset.instances) == 9 and len(pset.not_held) == 7
    assert any("cannot be held" in n and "7 sensor(s)" in n for n in pset.notes)
    assert any("agent" in n and "genome" in n for n in pset.notes)  # where the behaviour goes instead
    assert not any(k.startswith(("SWARM_", "RNGFNDB", "RNGFNDC")) for k in back)
    assert back["RNGFND1_ORIENT"] == 25  # RNGFND1 is the downward altitude sonar
    assert back["PRX1_TYPE"] == 4
    # kept sensors look all round: all 8 orientations are covered
    orients = {int(back[f"RNGFND{sfx}_ORIENT"]) for sfx in pset.instances.values()}
    assert orients == set(range(8))
    for gene, sfx in pset.instances.items():
        s = ref3.sensors[gene]
        assert back[f"RNGFND{sfx}_ORIENT"] == orientation(s.yaw_rad)[0]
        if version == "copter-4.7":
            assert f"RNGFND{sfx}_MAX_CM" not in back
            assert abs(back[f"RNGFND{sfx}_MAX"] - s.range_m) <= F32_EPS * 8
        else:
            assert f"RNGFND{sfx}_MAX" not in back
            assert abs(back[f"RNGFND{sfx}_MAX_CM"] / 100 - s.range_m) <= 0.005


def test_stock_keeps_all_when_nine_or_fewer(mission):
    g = mixed_genome()
    pset = build_parameters(g, mission, "ardupilot")
    assert pset.not_held == () and list(pset.instances.values()) == ["2", "3", "4"]
    assert [r.gene for r in pset.table] == [None, 0, 2, 4]
    assert [q.gene for q in pset.quantisation] == [0, 2, 4]


@pytest.mark.parametrize(
    "yaw_deg, orient, err",
    [(0.0, 0, 0.0), (22.49, 0, 22.49), (22.5, 1, -22.5), (22.51, 1, -22.49), (67.49, 1, 22.49), (67.51, 2, -22.49),
     (180.0, 4, 0.0), (337.49, 7, 22.49), (337.51, 0, -22.49), (359.99, 0, -0.01)],
)
def test_orientation_quantisation_at_the_boundaries(yaw_deg, orient, err):
    o, o_deg, e = orientation(math.radians(yaw_deg))
    assert o == orient and o_deg == 45.0 * orient
    assert e == pytest.approx(err, abs=1e-9)


def test_quantisation_error_is_reported_per_sensor(mission):
    g = Genome(ar_function="I", pa=2, pb=1, sensors=(Sensor(yaw_rad=math.radians(100.0), fov_deg=20, range_m=5),))
    pset = build_parameters(g, mission, "ardupilot")
    (q,) = pset.quantisation
    assert (q.orient, round(q.error_deg, 6)) == (2, 10.0)
    assert "+10.0 deg off" in next(p for p in pset.params if p.name == "RNGFND2_TYPE").comment


def test_qgc_round_trip(tmp_path, mission):
    g = mixed_genome()
    pset, path = write(tmp_path, g, mission, "qgc", name="x.params", sysid=3)
    lines = [x for x in path.read_text().splitlines() if x and not x.startswith("#")]
    assert all(len(x.split("\t")) == 5 for x in lines)
    back = parse_param_text(path.read_text())
    fork = genome_parameters(g, mission, "spoc-fork")
    assert [p.name for p in fork] == list(back)
    for p in fork:
        value, mav_type = back[p.name]
        assert mav_type == p.mav_type
    assert compare_parameters(fork, {k: v for k, (v, _t) in back.items()}) == []
    assert {tuple(x.split("\t")[:2]) for x in lines} == {("3", "1")}  # every row for vehicle 3


def test_disabled_sensor_appears_in_no_flavour(tmp_path, mission):
    g = mixed_genome()  # genes 1 and 3 are disabled: yaw -0.5 / 6.5 rad, range 3.21 m, FOV 33.3 deg
    for flavour in ("spoc-fork", "ardupilot", "qgc"):
        pset, path = write(tmp_path, g, mission, flavour, name=f"{flavour}.txt")
        values = {k: v for k, (v, _t) in parse_param_text(path.read_text()).items()}
        assert not any(abs(v - 321) < 1e-9 or abs(v - 3.21) < 1e-6 for v in values.values())
        assert not any(abs(v - (-0.5)) < 1e-6 or abs(v - 6.5) < 1e-6 for v in values.values())
        assert set(pset.instances) == {0, 2, 4}
        assert not any(p.name.startswith("RNGFND5") for p in pset.params)
        text = path.read_text()
        assert "gene 1 " not in text and "gene 3 " not in text and "33.3" not in text


def test_compare_parameters_finds_real_mismatches(mission, ref3):
    exp = genome_parameters(ref3, mission)
    actual = {p.name: float(np.float32(p.value)) for p in exp}
    assert compare_parameters(exp, actual) == []
    # a value that went through text at float32 precision still matches
    actual["RNGFND3_YAW"] = float(format_value(next(p for p in exp if p.name == "RNGFND3_YAW")))
    assert compare_parameters(exp, actual) == []
    bad = dict(actual, RNGFND3_YAW=actual["RNGFND3_YAW"] + 1e-3, RNGFND4_MAX_CM=701.0)
    del bad["SWARM_AP_PRM_B"]
    problems = compare_parameters(exp, bad)
    assert len(problems) == 3
    assert any(p.startswith("RNGFND3_YAW: copter has") for p in problems)
    assert any(p.startswith("RNGFND4_MAX_CM: copter has 701") for p in problems)
    assert any(p.startswith("SWARM_AP_PRM_B: missing") for p in problems)
    # one float32 step away is what the firmware could store: accepted; three steps are not
    y = np.float32(actual["RNGFND5_YAW"])
    assert compare_parameters(exp, dict(actual, RNGFND5_YAW=float(np.nextafter(y, np.float32(9))))) == []
    y3 = y
    for _ in range(3):
        y3 = np.nextafter(y3, np.float32(9))
    assert compare_parameters(exp, dict(actual, RNGFND5_YAW=float(y3))) != []


def test_sitl_type_and_bad_choices(mission, ref3):
    pset = build_parameters(ref3, mission, rangefinder_type=100)
    assert {p.value for p in pset.params if p.name.endswith("_TYPE")} == {100}
    with pytest.raises(SpocInputError, match="flavour"):
        genome_parameters(ref3, mission, "px4")
    with pytest.raises(SpocInputError, match="firmware"):
        genome_parameters(ref3, mission, "ardupilot", "4.6")
    with pytest.raises(SpocInputError, match="sysid"):
        genome_parameters(ref3, mission, "ardupilot", sysid=256)


def test_ar3_with_equal_genes_has_no_pc(mission):
    g = Genome(ar_function="III", pa=2, pb=2, sensors=(Sensor(yaw_rad=0, fov_deg=20, range_m=5),))
    with pytest.raises(SpocInputError, match="pb"):
        genome_parameters(g, mission)


def test_names_fit_mavlink_param_id(mission, ref3):
    """PARAM_VALUE.param_id holds 16 characters: every name of every flavour must fit."""
    for flavour in ("spoc-fork", "ardupilot"):
        for version in ("copter-4.5", "copter-4.6", "copter-4.7"):
            assert max(len(p.name) for p in genome_parameters(ref3, mission, flavour, version)) <= 16


sensor_st = st.builds(
    Sensor,
    yaw_rad=st.floats(-1.0, 7.0),
    fov_deg=st.floats(10.0, 90.0),
    range_m=st.floats(0.5, 7.65),
)


@settings(max_examples=40, deadline=None)
@given(sensors=st.lists(sensor_st, min_size=1, max_size=16), pa=st.floats(0.01, 10), dpb=st.floats(0.01, 15))
def test_any_genome_round_trips_through_mavparm(mission, sensors, pa, dpb):
    import tempfile
    from pathlib import Path

    g = Genome(ar_function="III", pa=pa, pb=pa + dpb, sensors=tuple(sensors))
    with tempfile.TemporaryDirectory() as d:
        _, path = write(Path(d), g, mission, "spoc-fork")
        back = mavparm_load(path)
    assert compare_parameters(genome_parameters(g, mission), back) == []
    enabled = [s for s in sensors if s.enabled]
    assert back["SWARM_N_SENSORS"] == len(enabled)
    for k, s in enumerate(enabled):
        assert abs(back[f"RNGFND{instance_suffix(k + 2)}_YAW"] - s.yaw_rad) <= 4e-7 * 2 * math.pi
        assert abs(back[f"RNGFND{instance_suffix(k + 2)}_MAX_CM"] / 100 - s.range_m) <= 0.005
    assert len([k for k in back if k.endswith("_YAW")]) == len(enabled)


# ArduPilot's quad motor matrices (libraries/AP_Motors/AP_MotorsMatrix.cpp, setup_quad_matrix at ArduPilot 90700977):
# FRAME_TYPE -> each motor's (azimuth deg clockwise from the nose, spins counter-clockwise), motor 1 first
ARDUPILOT_QUAD = {0: ((90, -90, 0, 180), (True, True, False, False)),  # MOTOR_FRAME_TYPE_PLUS
                  1: ((45, -135, -45, 135), (True, True, False, False))}  # MOTOR_FRAME_TYPE_X


@pytest.mark.parametrize("firmware", ["copter-4.5", "copter-4.6", "copter-4.7"])
def test_the_exported_airframe_is_the_jsbsim_finkens_rotor_layout(mission, ref3, firmware):
    """FRAME_CLASS 1 (quad) and FRAME_TYPE are what the FINken's rotors are (sim_bridge/jsbsim/finken.toml, the layout
    the JSBSim world flies and the JSON world's motor order assumes): the ArduPilot matrix whose motor n sits at the
    same azimuth with the same spin. copter.parm (SITL's defaults) says FRAME_TYPE 0: the file must say it."""
    from sim_bridge.jsbsim.params import load_params

    motors = load_params().motors
    layout = (tuple(round(a) % 360 for a in motors.rotor_azimuth_deg), tuple(motors.rotor_spin_ccw))
    matching = [t for t, (az, spin) in ARDUPILOT_QUAD.items() if (tuple(a % 360 for a in az), spin) == layout]
    by = {p.name: p.value for p in build_parameters(ref3, mission, "ardupilot", firmware, sysid=2).params}
    assert mission.vehicle.rotor_count == len(motors.rotor_azimuth_deg) == 4 and by["FRAME_CLASS"] == 1
    assert matching == [1] and by["FRAME_TYPE"] == matching[0]
