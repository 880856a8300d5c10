"""The JSBSim evaluation backend (`spoc-fleet evaluate --backend jsbsim`): the batch simulator's scenario flown by
JSBSim FINkens with their flight controller, in one process, no sockets, deterministic per seed.

One run: every copter stands on the ground under its formation slot (`sim_bridge.batch.formation`), arms and takes
off to the mission altitude; when all are there and still (the ready barrier) the swarm phase of exactly
`swarm_phase_s` sim seconds starts. Each control tick senses from the true poses (`spoc_fleet.core.sensing`, Algorithm 3,
with the sonar noise model drawn from the run's generator), turns the readings into an acceleration setpoint with
the agent's own control law (`spoc_fleet.core.control`: Algorithm 1 batch of one, speed limit, altitude hold) and
streams it with `set_acceleration_target`, as the real agent does over MAVLink. Positions are recorded at the
record rate from the start of the swarm phase, (B, T, C, 3) like the batch backend; a collision is two centres
closer than `vehicle.collision_distance_m` or a copter below `scenario.collision_min_altitude_m` (thesis 6.1),
checked at every physics step; objectives by `spoc_fleet.core.objectives.score`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.control import hold_acceleration, setpoint, swarm_acceleration
from spoc_fleet.core.genome import Genome, copter_genes, genome_arrays
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.modes import FlightMode
from spoc_fleet.core.episode import at_altitude, collided_now, sense
from spoc_fleet.core.constants import GRAVITY_MPS2, MAX_JSBSIM_SWARM, check_swarm

from spoc_fleet.core.backend import PerRunBackend

PHYSICS_RATE_HZ = 200.0  # the world's default and minimum (sim_bridge.world.MIN_PHYSICS_RATE_HZ)
MAX_TAKEOFF_ALTITUDE_M = 100.0  # SimVehicle.takeoff's limit


def physics_rate_hz(mission: Mission) -> float:
    """The world's physics rate: the smallest whole multiple of the control rate that is >= 200 Hz."""
    ctl = mission.simulator.control_rate_hz
    return ctl * max(1, math.ceil(PHYSICS_RATE_HZ / ctl - 1e-9))


def validate(genomes: Sequence[Genome], mission: Mission, swarm_size: int | None = None) -> None:
    """Raise SpocInputError for what the JSBSim FINken cannot fly (checked before any worker starts)."""
    from .jsbsim.params import load_params
    from .jsbsim.xmlgen import SONAR_SLOTS

    for key, value in mission.simulator.model_switches.items():  # docs/fidelity.md: batch-only ablation switches
        raise SpocInputError(f"simulator.{key}", f"the jsbsim backend flies only the thesis model "
                                                 f"(cones, acceleration control, Gazi-Passino AR III; got {value!r})")
    c = int(mission.scenario.swarm_size if swarm_size is None else swarm_size)
    check_swarm("swarm_size", c, MAX_JSBSIM_SWARM, "for the jsbsim backend (evolution belongs to the batch one)")
    params = load_params()
    if mission.vehicle.rotor_count != params.rotor_count:
        raise SpocInputError("vehicle.rotor_count", f"the JSBSim FINken has {params.rotor_count} rotors "
                                                    f"(got {mission.vehicle.rotor_count})")
    alt = mission.scenario.takeoff_altitude_m
    if alt > MAX_TAKEOFF_ALTITUDE_M:
        raise SpocInputError("scenario.takeoff_altitude_m", f"the JSBSim take-off goes up to "
                                                            f"{MAX_TAKEOFF_ALTITUDE_M:g} m (got {alt:g})")
    rate = physics_rate_hz(mission)
    if rate > 5000.0:
        raise SpocInputError("simulator.control_rate_hz", f"at most 5000 Hz on the jsbsim backend "
                                                          f"(got {mission.simulator.control_rate_hz:g})")
    tilt_deg = mission.vehicle.lift_check_tilt_deg
    lift_n = params.rotor_count * params.motors.max_thrust_per_motor_n * math.cos(math.radians(tilt_deg))
    for i, g in enumerate(genomes):
        if len(g.sensors) > SONAR_SLOTS:
            raise SpocInputError(f"genome[{i}].sensors", f"the JSBSim FINken carries at most {SONAR_SLOTS} sonars "
                                                         f"(got {len(g.sensors)})")
        weight_n = g.mass_kg(mission.vehicle, mission.sensors) * GRAVITY_MPS2
        if weight_n > lift_n:
            raise SpocInputError(
                f"genome[{i}]", f"weighs {weight_n / GRAVITY_MPS2:.2f} kg with {g.n_enabled} sonars; the FINken's rotors "
                                f"hold at most {lift_n / GRAVITY_MPS2:.2f} kg at a {tilt_deg:g} deg tilt "
                                f"(vehicle.lift_check_tilt_deg), so it cannot fly")


def take_off(world, mission: Mission) -> float:
    """Arm every copter, climb to the mission altitude, wait for the fleet's ready barrier (every copter holding and
    `at_altitude`, mission [safety]); returns the sim time (bench/jsbsim_rtf.py's take-off time)."""
    start_takeoff(world, mission)
    tick = max(1, int(round(world.physics_rate_hz / mission.simulator.control_rate_hz)))
    while world.time_s < mission.safety.takeoff_timeout_s:
        world.step(tick)
        pos, vel = world.positions_ned(), world.velocities_ned()
        if all(v.mode == FlightMode.HOLD and at_altitude(p[2], w[2], mission) for v, p, w in zip(world.vehicles, pos, vel)):
            world.drain_events()
            return world.time_s
    raise takeoff_timed_out(mission)


def start_takeoff(world, mission: Mission) -> None:
    """Arm every copter and command the climb to the mission altitude (GUIDED take-off, as the agent does)."""
    alt = mission.scenario.takeoff_altitude_m
    for i, v in enumerate(world.vehicles):
        for action in (v.arm, lambda: v.takeoff(alt)):
            ok, why = action()
            if not ok:
                raise RuntimeError(f"copter {i} could not take off: {why}")


def takeoff_timed_out(mission: Mission) -> RuntimeError:
    return RuntimeError(f"the copters were not all at {mission.scenario.takeoff_altitude_m:g} m after "
                        f"{mission.safety.takeoff_timeout_s:g} s of take-off (safety.takeoff_timeout_s)")


def quantise(accel_ned) -> np.ndarray:
    """A setpoint as the MAVLink wire carries it (SET_POSITION_TARGET_LOCAL_NED: float32)."""
    return np.asarray(accel_ned, np.float32).astype(float)


def fly_run(genome: Genome, mission: Mission, seed: int, swarm_size: int | None = None):
    """One run on the fleet's timeline, tick by tick, as `fly --sim` flies it in lockstep (docs/fly.md).

    t = 0: every copter arms and takes off. At each control tick (sensing drawn at every tick from t = 0):
    a copter at the altitude (`core.episode.at_altitude`, the mission's ready barrier) switches to offboard acceleration with a hold
    setpoint (the flight controller brakes out of its take-off) and is ready; it then holds the position of
    its next tick until the start. The start is decided at the first tick that sees every copter ready at the
    previous one and acts one tick later. Swarm phase: the agent's control law, setpoints quantised to
    float32. Returns (positions (T, C, 3), collided, first_collision_s from the start of the swarm phase).
    """
    from .world import World  # late: keeps jsbsim out of importing this module's names

    sc, sim, cat = mission.scenario, mission.simulator, mission.sensors
    c = int(sc.swarm_size if swarm_size is None else swarm_size)
    rng = np.random.default_rng(int(seed))  # the run's generator: the world's gust seed, then the sonar noise
    world = World(genome, mission, n_copters=c, seed=int(rng.integers(2**63)), physics_rate_hz=physics_rate_hz(mission))
    start_takeoff(world, mission)

    genes = genome_arrays([genome], mission)
    own = copter_genes(genome, mission)  # the agent's form of the same genes, for its control law
    s = genes.yaw_rad.shape[1]
    ticks = int(round(sc.swarm_phase_s * sim.control_rate_hz))
    per_tick = int(round(world.physics_rate_hz / cat.update_rate_hz))
    record_every = int(round(sim.control_rate_hz / sc.record_rate_hz))
    rec = np.empty((ticks // record_every + 1, c, 3))
    collided, first = False, math.nan
    phase = ["takeoff"] * c
    anchor = [None] * c
    all_ready_before = False  # every copter was ready after the previous tick (what the coordinator sees)
    start_tick = None  # the tick at which the swarm phase starts (one after the start command)
    k = 0
    while True:
        pos, vel, yaw = world.positions_ned(), world.velocities_ned(), world.yaws_rad()
        readings, det, _ = sense(pos[None], yaw[None], genes, mission,  # from the true poses and headings
                                 rng.standard_normal((1, c, s)), rng.random((1, c, s)))
        if start_tick is None and all_ready_before:
            start_tick = k + 1  # the coordinator sends the start now; the agents act on it at the next tick
        swarming = start_tick is not None and k >= start_tick
        if swarming:
            j = k - start_tick
            if j % record_every == 0:
                rec[j // record_every] = pos
            if j == ticks:
                break
        for i, v in enumerate(world.vehicles):
            if phase[i] == "takeoff":
                if at_altitude(pos[i, 2], vel[i, 2], mission):
                    a_ne = hold_acceleration(pos[i, :2], vel[i, :2], pos[i, :2], mission)
                    v.hold()  # offboard start: GUIDED without a target brakes out of the take-off
                    v.set_acceleration_target(quantise(setpoint(a_ne, float(pos[i, 2]), vel[i], mission)))
                    phase[i] = "ready"
                continue
            if swarming:
                a_ne = swarm_acceleration(own, readings[0, i], det[0, i], float(yaw[i]), i == 0, mission, vel[i, :2])
            else:
                if anchor[i] is None:
                    anchor[i] = pos[i, :2].copy()
                a_ne = hold_acceleration(pos[i, :2], vel[i, :2], anchor[i], mission)
            v.set_acceleration_target(quantise(setpoint(a_ne, float(pos[i, 2]), vel[i], mission)))
        all_ready_before = all(p == "ready" for p in phase)
        if start_tick is None and world.time_s > mission.safety.takeoff_timeout_s:
            raise takeoff_timed_out(mission)
        for step in range(per_tick):
            world.step(1)
            if swarming and not collided and collided_now(world.positions_ned(), mission):
                collided, first = True, ((k - start_tick) * per_tick + step + 1) * world.dt_s
        k += 1
    return rec, collided, first


# core.backend's contract: one JSBSim run per (genome, seed) pair, the input checked in the calling process
BACKEND = PerRunBackend(fly_run, validate)
