"""Batch simulator of the swarm phase, vectorised over runs, copters and sensors.

Each control tick: cone sensing with sonar noise and dropouts -> AR behaviour -> acceleration =
force / mass -> limit -> latency buffer. Each physics step: the delayed command is followed with
a first-order lag, linear drag and an Ornstein-Uhlenbeck gust; speed limit; collisions by centre
distance. All of it runs in one compiled call (`episode.run_episodes`). `fidelity = "ideal"` is
single-integrator kinematics (velocity = summed force, over 1 + the damping gene) with every other copter sensed at its true
distance and bearing, for analytical checks (numpy).

Every run's randomness is a function of its own seed and counters (`rng`), so a batch equals the
same runs one by one and nothing is drawn up front.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from spoc_fleet.core.behaviour import AR_III, ar3_repulsion_peak_m, swarm_force
from spoc_fleet.core.genome import Genome, GenomeArrays, genome_arrays
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.backend import BatchResult
from spoc_fleet.core.episode import collisions, formation
from spoc_fleet.core.objectives import score
from spoc_fleet.core.sensing import true_neighbours

from . import episode as ep


def simulate(
    genomes: Sequence[Genome] | GenomeArrays,
    mission: Mission,
    seeds: Sequence[int],
    swarm_size: int | None = None,
    initial_positions_ned: np.ndarray | None = None,
) -> BatchResult:
    """Simulate one run per (genome, seed) pair; `genomes` and `seeds` have the same length."""
    genes = genomes if isinstance(genomes, GenomeArrays) else genome_arrays(list(genomes), mission)
    seeds = [int(s) for s in seeds]
    if genes.size != len(seeds):
        raise ValueError(f"{genes.size} genomes but {len(seeds)} seeds")
    c = swarm_size or mission.scenario.swarm_size
    sc = mission.scenario
    ticks, substeps, record_every = _ticks(mission)
    init = formation(c, mission) if initial_positions_ned is None else np.asarray(initial_positions_ned, float)
    pos = np.array(np.broadcast_to(init, (genes.size, c, 3)), dtype=float)  # a writable copy
    n_rec = ticks // record_every + 1
    if mission.simulator.fidelity == "ideal":
        rec, collided, first_collision = _ideal(genes, mission, pos, ticks, substeps, record_every)
    else:
        rec, collided, first_collision = _episode(genes, mission, seeds, pos, ticks, substeps, record_every, n_rec)
    times = np.arange(n_rec) / sc.record_rate_hz
    return BatchResult(times, rec, collided, first_collision, score(rec, collided, mission))


def _ticks(mission: Mission) -> tuple[int, int, int]:
    sim = mission.simulator
    ticks = int(round(mission.scenario.swarm_phase_s * sim.control_rate_hz))
    record_every = int(round(sim.control_rate_hz / mission.scenario.record_rate_hz))
    return ticks, sim.substeps, record_every


def _episode(genes: GenomeArrays, mission: Mission, seeds: list[int], pos, ticks, substeps, record_every, n_rec):
    """The realistic model and its switches (docs/fidelity.md): the compiled episode, all runs in one call."""
    sim, cat, veh = mission.simulator, mission.sensors, mission.vehicle
    b, c = pos.shape[:2]
    dt = 1.0 / sim.physics_rate_hz
    rec = np.empty((b, n_rec, c, 3))
    collided = np.zeros(b, dtype=np.bool_)
    first_collision = np.full(b, np.nan)
    hold_m = np.zeros(b)
    if sim.ar3_short_range == "held-at-peak":
        hold_m = np.where(genes.ar_id == AR_III, ar3_repulsion_peak_m(genes.pa, genes.pb, genes.pc,
                                                                       mission.behaviour.comfort_distance_m), 0.0)
    fp = np.zeros(19)
    fp[[ep.F_DT, ep.F_ALPHA, ep.F_DRAG, ep.F_GUST_DECAY, ep.F_GUST_KICK, ep.F_MAX_SPEED, ep.F_MAX_ACCEL]] = (
        dt, 1.0 - math.exp(-dt / sim.response_lag_s) if sim.response_lag_s > 0 else 1.0, sim.drag_per_s,
        dt / sim.gust_time_constant_s, sim.gust_accel_sd_mps2 * math.sqrt(2.0 * dt / sim.gust_time_constant_s),
        sim.max_speed_mps, sim.max_accel_mps2)
    fp[[ep.F_COLLISION, ep.F_FRAME, ep.F_MIN_READING, ep.F_NOISE_SD, ep.F_NOISE_FRACTION, ep.F_RESOLUTION,
        ep.F_DROPOUT]] = (veh.collision_distance_m, veh.frame_radius_m, cat.min_reading_m, cat.noise_sd_m,
                          cat.noise_sd_fraction, cat.resolution_m, cat.dropout_probability)
    fp[[ep.F_YAW, ep.F_LEADER_N, ep.F_LEADER_E]] = (math.radians(mission.scenario.initial_yaw_deg),
                                                    *mission.leader_force_ne)
    if sim.control == "velocity":
        fp[[ep.F_VELOCITY_TAU, ep.F_VELOCITY_GAIN]] = sim.velocity_time_constant_s, sim.velocity_gain_mps_per_n
    ip = np.zeros(6, dtype=np.int64)
    ip[[ep.I_TICKS, ep.I_SUBSTEPS, ep.I_RECORD_EVERY, ep.I_DELAY_STEPS, ep.I_TRUE_NEIGHBOURS, ep.I_RECIPROCAL]] = (
        ticks, substeps, record_every, int(round(sim.latency_s * sim.physics_rate_hz)),
        sim.sensing == "true-neighbours", sim.reciprocal_sensing)

    def f64(x):
        return np.ascontiguousarray(x, dtype=np.float64)

    ep.run_episodes(
        pos, np.array([s & (2**64 - 1) for s in seeds], dtype=np.uint64), f64(genes.yaw_rad), f64(genes.half_fov_rad),
        f64(np.cos(genes.half_fov_rad) ** 2), f64(genes.range_m), np.ascontiguousarray(genes.enabled, dtype=np.bool_),
        np.ascontiguousarray(genes.ar_id, dtype=np.int64), f64(genes.pa), f64(genes.pb), f64(genes.pc),
        f64(genes.damping_n_s_per_m), f64(genes.mass_kg), f64(hold_m), fp, ip, rec, collided, first_collision,
    )
    return rec, collided, first_collision


def _ideal(genes: GenomeArrays, mission: Mission, pos, ticks, substeps, record_every):
    """`fidelity = "ideal"`: single-integrator kinematics on true neighbours, sensed at every physics step (numpy)."""
    b, c = pos.shape[:2]
    dt = 1.0 / mission.simulator.physics_rate_hz
    yaw = np.full((b, c), math.radians(mission.scenario.initial_yaw_deg))
    leader = np.zeros((b, c, 2))
    leader[:, 0, :] = mission.leader_force_ne
    rec = np.empty((b, ticks // record_every + 1, c, 3))
    collided = np.zeros(b, dtype=bool)
    first_collision = np.full(b, np.nan)
    for k in range(ticks):
        if k % record_every == 0:
            rec[:, k // record_every] = pos
        for sub in range(substeps):  # an accurate ODE
            dist, det, syaw = true_neighbours(pos, yaw)
            vel = swarm_force(genes.ar_id, genes.pa, genes.pb, genes.pc, dist, det, yaw[..., None] + syaw, leader)
            # the damping gene: velocity = force - c x velocity (1 m/s per N), so velocity = force / (1 + c)
            vel = vel / (1.0 + genes.damping_n_s_per_m)[:, None, None]
            pos[..., :2] += vel * dt
            hit = collisions(pos, mission) & ~collided
            first_collision[hit] = (k * substeps + sub + 1) * dt
            collided |= hit
    rec[:, -1] = pos
    return rec, collided, first_collision


class BatchBackend:
    """The batch simulator as a backend (`core.backend`'s contract): it flies any genome the mission admits."""

    def validate(self, genomes, mission, swarm_size=None) -> None:
        from spoc_fleet.core.constants import MAX_BATCH_SWARM, check_swarm

        check_swarm("swarm_size", swarm_size or mission.scenario.swarm_size, MAX_BATCH_SWARM)

    def simulate(self, genomes, mission, seeds, swarm_size=None) -> BatchResult:
        return simulate(genomes, mission, seeds, swarm_size)


BACKEND = BatchBackend()
