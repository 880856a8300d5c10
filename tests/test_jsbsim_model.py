"""The JSBSim FINken: generated XML, masses per genome at their places, hover at ~50 % throttle, ground, rotor signs."""

import math

import jsbsim
import numpy as np
import pytest

from spoc_fleet.core.genome import Genome, Sensor, reference_genome
from sim_bridge.jsbsim import xmlgen
from sim_bridge.jsbsim.fdm import ROOT_DIR, FinkenFDM
from sim_bridge.jsbsim.params import load_params
from spoc_fleet.core.constants import GRAVITY_MPS2
from sim_bridge.world import World

DT = 1.0 / 200.0


def _genome(yaws):
    sensors = tuple(Sensor(yaw_rad=y, fov_deg=22.5, range_m=7.0) for y in yaws)
    return Genome(ar_function="III", pa=1.0, pb=2.0, sensors=sensors)


@pytest.fixture(scope="module")
def calm(mission):
    return mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})


def test_shipped_xml_is_generated_from_finken_toml():
    assert xmlgen.xml_path().read_text(encoding="utf-8") == xmlgen.render(load_params())


def test_plain_jsbsim_loads_the_package_model():
    fdm = jsbsim.FGFDMExec(ROOT_DIR)
    fdm.set_debug_level(0)
    assert fdm.load_model("finken")
    fdm.run_ic()
    # the XML alone is a bare FINken (no sonar): table 2.1 = 168 + 190 + 54 + 4 x 10 g
    assert fdm["inertia/mass-slugs"] * 14.5939029 == pytest.approx(0.452, abs=1e-6)


@pytest.mark.parametrize("yaws, n_enabled", [
    ([2 * math.pi * i / 16 for i in range(16)], 16),
    ([0.1, 1.0, -1.0, 7.0, 2.0, 3.0, 6.5, 4.0], 5),  # yaws outside [0, 2 pi) are disabled sensors
    ([-0.5, 6.3], 0),
])
def test_mass_per_genome(mission, yaws, n_enabled):
    g = _genome(yaws)
    assert g.n_enabled == n_enabled
    fdm = FinkenFDM(mission, g, DT)
    assert fdm.mass_kg == pytest.approx(0.452 + 0.006 * n_enabled, abs=1e-6)
    assert fdm.mass_kg == pytest.approx(g.mass_kg(mission.vehicle, mission.sensors), abs=1e-6)


def test_point_masses_sit_at_their_places(mission):
    """CG and inertia from JSBSim equal an independent sum over the table 2.1 point masses."""
    p, v, r = load_params(), mission.vehicle, mission.vehicle.frame_radius_m
    yaws = [0.0, 0.3, 0.6]  # three sonars, all forward-right: the CG moves that way
    fdm = FinkenFDM(mission, _genome(yaws), DT)
    pts = [(v.centre_frame_kg, (0, 0, 0)), (v.battery_kg, (0, 0, p.geometry.battery_below_m))]
    pts += [(v.rotor_kg, xyz) for xyz in p.rotor_positions_body_m()]
    k = p.geometry.outer_frame_points
    pts += [(v.outer_frame_kg / k, (r * math.cos(2 * math.pi * i / k), r * math.sin(2 * math.pi * i / k), 0))
            for i in range(k)]
    pts += [(mission.sensors.sensor_kg, (r * math.cos(y), r * math.sin(y), 0)) for y in yaws]
    m = np.array([w for w, _ in pts])
    xyz = np.array([q for _, q in pts], dtype=float)
    cg = (m[:, None] * xyz).sum(0) / m.sum()
    np.testing.assert_allclose(fdm.cg_body_m, cg, atol=1e-6)
    assert fdm.cg_body_m[0] > 0 and fdm.cg_body_m[1] > 0 and fdm.cg_body_m[2] > 0  # forward, right, down
    d = xyz - cg
    own = np.array(xmlgen.self_inertia_kg_m2(p, v))
    ixx = own[0] + (m * (d[:, 1] ** 2 + d[:, 2] ** 2)).sum()
    iyy = own[1] + (m * (d[:, 0] ** 2 + d[:, 2] ** 2)).sum()
    izz = own[2] + (m * (d[:, 0] ** 2 + d[:, 1] ** 2)).sum()
    np.testing.assert_allclose(fdm.inertia_kg_m2, [ixx, iyy, izz], rtol=1e-4)


def _hover_throttle(genome, mission, n=1):
    w = World(genome, mission, n_copters=n, seed=0)
    for veh in w.vehicles:
        assert veh.arm()[0]
        assert veh.takeoff(3.0)[0]
    w.run_until(12.0)
    samples = []
    for _ in range(100):
        w.step(4)
        samples.append([veh.state().throttle for veh in w.vehicles])
    return np.mean(samples, axis=0), w


def test_hover_needs_about_half_throttle(calm):
    thr, w = _hover_throttle(reference_genome(), calm)
    assert thr[0] == pytest.approx(0.50, abs=0.015)
    assert abs(w.vehicles[0].state().position_ned[2] + 3.0) < 0.1


def test_lighter_genome_hovers_lower_as_the_thrust_curve_predicts(calm):
    """0 sonars: 0.452 kg. Hover command from the model's thrust curve: T = m g / 4 = Tmax f(u)."""
    m = load_params().motors
    light = _genome([-1.0] * 16)
    thr, w = _hover_throttle(light, calm)
    expected = m.command_for_fraction(0.452 * GRAVITY_MPS2 / 4 / m.max_thrust_per_motor_n)
    assert thr[0] == pytest.approx(expected, abs=0.01)
    assert thr[0] < 0.48


def test_open_loop_hover_command_balances_gravity(mission):
    """Without the controller: all motors at the curve's hover command -> no vertical acceleration."""
    m = load_params().motors
    g = reference_genome()
    u = m.command_for_fraction(g.mass_kg(mission.vehicle, mission.sensors) * GRAVITY_MPS2 / 4 / m.max_thrust_per_motor_n)
    assert u == pytest.approx(0.5, abs=1e-3)
    fdm = FinkenFDM(mission, g, DT, initial_ned=(0, 0, -10.0))
    for _ in range(200):  # motor lag settles (30 ms time constant)
        s = fdm.step([u] * 4)
    vz0 = s[5]
    for _ in range(200):
        s = fdm.step([u] * 4)
    assert abs((s[5] - vz0) / 1.0) < 0.05  # vertical acceleration < 0.05 m/s^2


def test_sits_on_the_ground_disarmed(calm):
    w = World(reference_genome(), calm, n_copters=1)
    w.run_until(2.0)
    s = w.vehicles[0].state()
    assert s.on_ground and not s.armed and s.throttle == 0.0
    assert abs(s.position_ned[2]) < 0.005 and np.linalg.norm(s.velocity_ned) < 1e-3
    np.testing.assert_allclose(s.specific_force_body, [0, 0, -GRAVITY_MPS2], atol=0.02)


def test_rotor_layout_signs(mission):
    """Quad-X in ArduPilot order: more thrust on the CCW pair yaws clockwise (+); more in front pitches up (+)."""
    base = 0.5
    fdm = FinkenFDM(mission, reference_genome(), DT, initial_ned=(0, 0, -20.0))
    for _ in range(40):
        s = fdm.step([base + 0.05, base + 0.05, base - 0.05, base - 0.05])  # rotors 1, 2 CCW
    assert s[11] > 0.05  # yaw rate r > 0
    fdm = FinkenFDM(mission, reference_genome(), DT, initial_ned=(0, 0, -20.0))
    for _ in range(20):
        s = fdm.step([base + 0.03, base - 0.03, base + 0.03, base - 0.03])  # 1 FR, 3 FL front; 2 BL, 4 BR back
    assert s[7] > 0.005 and s[10] > 0.05  # pitch up, q > 0
    fdm = FinkenFDM(mission, reference_genome(), DT, initial_ned=(0, 0, -20.0))
    for _ in range(20):
        s = fdm.step([base - 0.03, base + 0.03, base + 0.03, base - 0.03])  # left side (2 BL, 3 FL) stronger
    assert s[6] > 0.005 and s[9] > 0.05  # roll right


def test_drag_slows_a_coasting_copter(mission):
    """Rotor drag ~0.25 1/s at hover thrust: level flight at 3 m/s with hover thrust decelerates ~0.75 m/s^2."""
    m = load_params().motors
    fdm = FinkenFDM(mission, reference_genome(), DT, initial_ned=(0, 0, -20.0))
    fdm.fdm["ic/u-fps"] = 3.0 / 0.3048
    fdm.fdm.run_ic()
    u = m.command_for_fraction(0.548 * GRAVITY_MPS2 / 4 / m.max_thrust_per_motor_n)
    for _ in range(20):  # motors spin up (the lag starts at 0)
        s = fdm.step([u] * 4)
    v0 = s[3]
    for _ in range(40):
        s = fdm.step([u] * 4)
    decel = (v0 - s[3]) / 0.2
    expected = 0.25 * v0 + 0.5 * 1.2 * 0.015 * v0 * v0 / 0.548  # rotor drag + parasitic drag
    assert decel == pytest.approx(expected, rel=0.15)


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace('schema = "spoc.finken/1"', 'schema = "spoc.finken/9"'), "schema"),
    (lambda t: t.replace("thrust_expo = 0.65", "thrust_expo = 1.5"), "motors.thrust_expo"),
    (lambda t: t.replace("[aero]", "[aero]\nwing_area_m2 = 1.0"), "aero.wing_area_m2"),
    (lambda t: t.replace("rotor_spin_ccw = [true, true, false, false]", "rotor_spin_ccw = [true]"), "motors"),
    (lambda t: t + "\n[[[", "(file)"),
])
def test_bad_finken_toml_names_the_field(tmp_path, edit, field):
    from spoc_fleet.core.errors import SpocInputError
    from sim_bridge.jsbsim.params import default_params_path

    p = tmp_path / "finken.toml"
    p.write_text(edit(default_params_path().read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(SpocInputError) as exc:
        load_params(p)
    assert exc.value.field == field


def test_a_mission_with_another_rotor_count_is_refused(mission):
    from spoc_fleet.core.errors import SpocInputError

    hexa = mission.with_changes(vehicle={"rotor_count": 6})
    with pytest.raises(SpocInputError) as exc:
        FinkenFDM(hexa, reference_genome(), DT)
    assert exc.value.field == "vehicle.rotor_count"
