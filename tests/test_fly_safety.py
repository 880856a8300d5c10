"""The agent's control law and safety layer, pure: every transition of the state machine."""

import math

import numpy as np
import pytest

from spoc_fleet.core.control import altitude_acceleration, hold_acceleration, readings_vector, setpoint, swarm_acceleration
from spoc_fleet.fly.safety import Inputs, SafetyLayer
from spoc_fleet.core.genome import copter_genes, genome_arrays, random_genome, reference_genome


def inp(t, pos=(0.0, 0.0, -5.0), ranges_age=0.0, coord_age=0.0, link=True, cmd=None):
    return Inputs(t, pos, ranges_age, coord_age, link, cmd)


def started(mission):
    s = SafetyLayer(mission)
    s.step(inp(0.0))
    d = s.step(inp(0.1, cmd="start"))
    assert d.mode == "swarm" and d.action == "swarm" and d.events
    return s


def test_wait_until_the_synchronised_start(mission):
    s = SafetyLayer(mission)
    for t in np.arange(0, 3, 0.1):
        assert s.step(inp(t)).action == "hold"
    assert s.step(inp(3.0, cmd="start")).mode == "swarm"


def test_stale_ranges_hold_and_resume(mission):
    s = started(mission)
    stale = 3.0 / mission.sensors.update_rate_hz
    assert s.step(inp(1.0, ranges_age=stale * 0.9)).mode == "swarm"
    d = s.step(inp(1.1, pos=(1.0, 2.0, -5.0), ranges_age=stale * 1.1))
    assert d.mode == "hold" and d.action == "hold" and "stale" in d.events[0].why and d.events[0].to_mode == "hold"
    np.testing.assert_allclose(d.anchor_ne, [1.0, 2.0])
    back = s.step(inp(1.5, ranges_age=0.05))
    assert back.mode == "swarm"
    assert d.events[0].level == "warning" and back.events[0].level == "info"
    assert str(d.events[0]).startswith("swarm -> hold: ")  # how it reads in the run folder


def test_coordinator_lost_holds_then_lands(mission):
    s = started(mission)
    d = s.step(inp(2.0, coord_age=2.5))
    assert d.mode == "failsafe_hold" and d.action == "hold"
    assert s.step(inp(2.0 + mission.safety.hold_before_land_s - 0.1, coord_age=5)).mode == "failsafe_hold"
    d = s.step(inp(2.0 + mission.safety.hold_before_land_s + 0.01, coord_age=8))
    assert d.mode == "land" and d.action == "land"
    assert s.step(inp(20.0, cmd="start")).mode == "land"  # landing is final


def test_coordinator_back_in_time_resumes(mission):
    s = started(mission)
    s.step(inp(2.0, coord_age=2.5))
    assert s.step(inp(3.0, coord_age=0.1)).mode == "swarm"


def test_geofence_breach_brakes_holds_lands(mission):
    s = started(mission)
    r = mission.safety.geofence_radius_m
    d = s.step(inp(5.0, pos=(r + 1, 0.0, -5.0)))
    assert d.mode == "geofence" and d.events[0].to_mode == "geofence"
    np.testing.assert_allclose(d.anchor_ne, [r + 1, 0.0])  # brake where it is, not fly back through the swarm
    assert s.step(inp(5.0 + mission.safety.hold_before_land_s + 0.1, pos=(r + 1, 0, -5))).mode == "land"
    s2 = started(mission)
    assert s2.step(inp(1.0, pos=(0, 0, -(mission.safety.geofence_max_altitude_m + 0.5)))).mode == "geofence"
    s3 = started(mission)
    assert s3.step(inp(1.0, pos=(0, 0, -(mission.safety.geofence_min_altitude_m - 0.5)))).mode == "geofence"


def test_commands_and_link_loss(mission):
    s = started(mission)
    assert s.step(inp(1.0, cmd="land")).action == "land"
    s = started(mission)
    assert s.step(inp(1.0, cmd="kill")).action == "kill"
    s = started(mission)
    d = s.step(inp(1.0, link=False))
    assert d.mode == "link_lost" and d.action == "stop"
    assert s.step(inp(2.0, cmd="start")).action == "stop"


def test_swarm_acceleration_is_the_behaviour_over_mass(mission):
    g = reference_genome("I")
    genes = copter_genes(g, mission)
    readings, det = readings_vector(genes, [4], [2.0])  # sensor 4 at 90 deg sees a copter 2 m east
    a = swarm_acceleration(genes, readings, det, 0.0, False, mission, (0.0, 0.0))
    f = 2.0 * 2.0 - 1.0 / 2.0  # AR I: Pa r - Pb / r
    assert a[1] == pytest.approx(min(f / g.mass_kg(mission.vehicle, mission.sensors), mission.simulator.max_accel_mps2))
    assert abs(a[0]) < 1e-9
    # the leader adds its force; a copter facing east sees the same copter with the sensor pointing south
    a_l = swarm_acceleration(genes, *readings_vector(genes, [], []), 0.0, True, mission, (0.0, 0.0))
    assert math.degrees(math.atan2(a_l[1], a_l[0])) == pytest.approx(mission.scenario.leader_heading_deg)
    a_e = swarm_acceleration(genes, readings, det, math.pi / 2, False, mission, (0.0, 0.0))
    assert a_e[0] < 0 and abs(a_e[1]) < 1e-9


@pytest.mark.parametrize("ar", ["I", "II", "III"])
def test_the_agents_law_is_the_batched_algorithm_1(mission, ar):
    """The agent's plain-Python law (scalar kernels, no numpy) and the simulators' batched numpy Algorithm 1 give
    the same acceleration: random genomes and readings, the leader, AR III's Pc limits (Pa = 0, Pa = Pb)."""
    from spoc_fleet.core.behaviour import acceleration_command, swarm_force, world_bearing

    rng = np.random.default_rng(7)
    genomes = [random_genome(rng, mission.sensors, ar) for _ in range(20)]
    genomes = [g.model_copy(update={"damping_n_s_per_m": float(rng.uniform(0, 2))}) if k % 2 else g
               for k, g in enumerate(genomes)]  # the damping gene (issue 24) on half of them
    if ar == "III":
        genomes += [genomes[0].model_copy(update={"pa": 0.0}), genomes[1].model_copy(update={"pa": genomes[1].pb})]
    for k, g in enumerate(genomes):
        own, batch = copter_genes(g, mission), genome_arrays([g], mission)
        assert own.pc == batch.pc[0] or math.isinf(own.pc) and math.isinf(batch.pc[0])
        readings = rng.uniform(0.2, 8.0, len(own.range_m))
        detected = (readings < np.asarray(own.range_m)) & np.asarray(own.enabled)
        yaw, leader = rng.uniform(-math.pi, math.pi), k % 3 == 0
        velocity_ne = rng.uniform(-3, 3, 2)
        a = swarm_acceleration(own, readings.tolist(), detected.tolist(), yaw, leader, mission, velocity_ne)
        force = swarm_force(batch.ar_id, batch.pa, batch.pb, batch.pc, readings[None, None], detected[None, None],
                            world_bearing(np.array([[yaw]]), batch.yaw_rad),
                            np.array(mission.leader_force_ne if leader else (0.0, 0.0))[None, None],
                            velocity_ne=velocity_ne[None, None], damping_n_s_per_m=batch.damping_n_s_per_m)
        want = acceleration_command(force, batch.mass_kg, mission.simulator.max_accel_mps2)[0, 0]
        np.testing.assert_allclose(a, want, rtol=1e-12, atol=1e-12)


def test_readings_vector_ignores_unknown_and_disabled_sensors(mission):
    g = reference_genome("III")
    s = list(g.sensors)
    s[2] = s[2].model_copy(update={"yaw_rad": -1.0})
    genes = copter_genes(g.model_copy(update={"sensors": tuple(s)}), mission)
    r, d = readings_vector(genes, [2, 3, 99, 5], [1.0, 2.0, 3.0, 7.0])
    assert d.count(True) == 1 and d[3] and r[3] == 2.0
    assert not d[5]  # reads its max range: nothing


def test_altitude_and_hold_terms(mission):
    alt = mission.scenario.takeoff_altitude_m
    assert altitude_acceleration(-alt, 0.0, mission) == 0.0
    assert altitude_acceleration(-alt + 1.0, 0.0, mission) < 0  # too low: accelerate up (negative down)
    assert altitude_acceleration(-alt, 1.0, mission) < 0  # sinking: brake
    a = hold_acceleration(np.array([1.0, 0.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0]), mission)
    assert a[0] < 0 and a[1] == 0
    a = setpoint(np.array([2.0, 0.0]), -alt, np.array([mission.simulator.max_speed_mps, 0.0, 0.0]), mission)
    assert a[0] == pytest.approx(0.0)  # at the speed limit no further push along the velocity
