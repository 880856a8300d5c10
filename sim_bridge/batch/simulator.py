"""Batch simulator of the swarm phase, vectorised over runs, copters and sensors.

Each control tick: cone sensing with sonar noise and dropouts -> AR behaviour -> acceleration =
force / mass -> limit -> latency buffer. Each physics step: the delayed command is followed with
a first-order lag, linear drag and an Ornstein-Uhlenbeck gust; speed limit; collisions by centre
distance. `fidelity = "ideal"` is single-integrator kinematics (velocity = summed force) with every
other copter sensed at its true distance and bearing, for analytical checks.

Every run draws its randomness from its own seed, so a batch equals the same runs one by one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from spoc_fleet.core.behaviour import (AR_III, acceleration_command, ar3_repulsion_peak_m, ar_force, limit_norm,
                                  mirrored_forces, swarm_force, world_bearing)
from spoc_fleet.core.genome import Genome, GenomeArrays, genome_arrays
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.objectives import Objectives, score
from spoc_fleet.core.sensing import cone_ranges_axes, sensor_axes, sonar_noise, true_neighbours

from .kernels import physics_substeps

# Random draws per run are made up front; keep a chunk of runs below this many draws per array.
_MAX_DRAWS_PER_CHUNK = 8_000_000


@dataclass(frozen=True)
class BatchResult:
    """Runs of the swarm phase: positions recorded at the record rate, t = 0 .. swarm_phase_s."""

    times_s: np.ndarray  # (T,)
    positions_ned: np.ndarray  # (B, T, C, 3)
    collided: np.ndarray  # (B,) bool
    first_collision_s: np.ndarray  # (B,) nan where none
    objectives: Objectives


def formation(swarm_size: int, mission: Mission) -> np.ndarray:
    """Thesis 6.1: leader (copter 0) at the origin, the others evenly on the formation circle, at take-off altitude."""
    sc = mission.scenario
    pos = np.zeros((swarm_size, 3))
    k = np.arange(swarm_size - 1)
    ang = 2.0 * np.pi * k / max(swarm_size - 1, 1)
    pos[1:, 0] = sc.formation_radius_m * np.cos(ang)
    pos[1:, 1] = sc.formation_radius_m * np.sin(ang)
    pos[:, 2] = -sc.takeoff_altitude_m
    return pos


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
    per_run = _draws_per_run(mission, c)
    chunk = max(1, _MAX_DRAWS_PER_CHUNK // max(per_run, 1))
    parts = [
        _simulate_chunk(genes.take(np.arange(i, min(i + chunk, len(seeds)))), mission, seeds[i : i + chunk], c,
                        initial_positions_ned)
        for i in range(0, len(seeds), chunk)
    ]
    if len(parts) == 1:
        return parts[0]
    return BatchResult(
        times_s=parts[0].times_s,
        positions_ned=np.concatenate([p.positions_ned for p in parts]),
        collided=np.concatenate([p.collided for p in parts]),
        first_collision_s=np.concatenate([p.first_collision_s for p in parts]),
        objectives=Objectives(
            *(np.concatenate([getattr(p.objectives, f) for p in parts]) for f in Objectives.__dataclass_fields__)
        ),
    )


def _ticks(mission: Mission) -> tuple[int, int, int]:
    sim = mission.simulator
    ticks = int(round(mission.scenario.swarm_phase_s * sim.control_rate_hz))
    record_every = int(round(sim.control_rate_hz / mission.scenario.record_rate_hz))
    return ticks, sim.substeps, record_every


def _draws_per_run(mission: Mission, c: int) -> int:
    ticks, substeps, _ = _ticks(mission)
    return max(ticks * c * mission.sensors.max_sensors, ticks * substeps * c * 2)


def _simulate_chunk(genes: GenomeArrays, mission: Mission, seeds: list[int], c: int, init) -> BatchResult:
    sim, sc, cat = mission.simulator, mission.scenario, mission.sensors
    ideal = sim.fidelity == "ideal"
    b, s = genes.size, genes.yaw_rad.shape[1]
    ticks, substeps, record_every = _ticks(mission)
    dt = 1.0 / sim.physics_rate_hz

    pos = np.broadcast_to(formation(c, mission) if init is None else np.asarray(init, float), (b, c, 3)).copy()
    vel = np.zeros((b, c, 2))
    acc = np.zeros((b, c, 2))
    gust = np.zeros((b, c, 2))
    yaw = np.full((b, c), math.radians(sc.initial_yaw_deg))
    leader = np.zeros((b, c, 2))
    leader[:, 0, :] = mission.leader_force_ne
    bearing = world_bearing(yaw, genes.yaw_rad)  # fixed: copters hold their heading
    axes = sensor_axes(bearing)
    half_fov, range_m, enabled = (x[:, None, :] for x in (genes.half_fov_rad, genes.range_m, genes.enabled))

    if not ideal:  # every run's randomness from its own seed, drawn up front
        normal = np.empty((b, ticks, c, s), dtype=np.float32)
        uniform = np.empty((b, ticks, c, s), dtype=np.float32)
        gust_n = np.empty((b, ticks * substeps, c, 2), dtype=np.float32)
        for i, seed in enumerate(seeds):
            rng = np.random.default_rng(seed)
            normal[i] = rng.standard_normal((ticks, c, s), dtype=np.float32)
            uniform[i] = rng.random((ticks, c, s), dtype=np.float32)
            gust_n[i] = rng.standard_normal((ticks * substeps, c, 2), dtype=np.float32)
    alpha = 1.0 - math.exp(-dt / sim.response_lag_s) if sim.response_lag_s > 0 else 1.0
    gust_decay = dt / sim.gust_time_constant_s
    gust_kick = sim.gust_accel_sd_mps2 * math.sqrt(2.0 * dt / sim.gust_time_constant_s)
    delay_steps = int(round(sim.latency_s * sim.physics_rate_hz))
    commands: list[np.ndarray] = []
    # model switches (docs/fidelity.md): velocity control, held AR III repulsion
    vel_tau = sim.velocity_time_constant_s if sim.control == "velocity" else 0.0
    hold_m = (np.where(genes.ar_id == AR_III, ar3_repulsion_peak_m(genes.pa, genes.pb, genes.pc,
                                                                    mission.behaviour.comfort_distance_m), 0.0)
              if sim.ar3_short_range == "held-at-peak" else None)
    hover = np.zeros((b, c, 2))

    n_rec = ticks // record_every + 1
    rec = np.empty((b, n_rec, c, 3))
    collided = np.zeros(b, dtype=bool)
    first_collision = np.full(b, np.nan)
    coll2 = mission.vehicle.collision_distance_m**2
    off_diag = ~np.eye(c, dtype=bool)

    def ideal_velocity(p):
        dist, det, syaw = true_neighbours(p, yaw)
        return swarm_force(genes.ar_id, genes.pa, genes.pb, genes.pc, dist, det, yaw[..., None] + syaw, leader)

    for k in range(ticks):
        if k % record_every == 0:
            rec[:, k // record_every] = pos
        if ideal:
            for sub in range(substeps):  # sensing and behaviour at every physics step: an accurate ODE
                vel = ideal_velocity(pos)
                pos[..., :2] += vel * dt
                _check_collisions(pos, coll2, off_diag, collided, first_collision, (k * substeps + sub + 1) * dt)
            continue
        force = _sensed_force(genes, mission, pos, yaw, axes, half_fov, range_m, enabled, leader, hold_m,
                              normal[:, k], uniform[:, k])
        commands.append(_command(force, genes, sim))
        srcs = [k * substeps + sub - delay_steps for sub in range(substeps)]
        applied = np.stack([commands[src // substeps] if src >= 0 else hover for src in srcs])
        physics_substeps(pos, vel, acc, gust, applied, gust_n, k * substeps, dt, alpha, sim.drag_per_s, gust_decay,
                         gust_kick, sim.max_speed_mps, coll2, collided, first_collision, vel_tau, sim.max_accel_mps2)
    rec[:, -1] = pos
    times = np.arange(n_rec) / sc.record_rate_hz
    return BatchResult(times, rec, collided, first_collision, score(rec, collided, sc))


def _sensed_force(genes, mission, pos, yaw, axes, half_fov, range_m, enabled, leader, hold_m, normal, uniform):
    """One control tick's swarm force (B, C, 2) under the mission's sensing switches.

    "cones" (thesis Alg. 3, sonar noise) or "true-neighbours" (every copter within the genome's longest enabled
    range, true distance and bearing, no noise); reciprocal_sensing adds the reaction of every one-sided detection.
    """
    sim, cat = mission.simulator, mission.sensors
    if sim.sensing == "true-neighbours":
        dist, det, syaw = true_neighbours(pos, yaw)
        reach = np.where(enabled, range_m, 0.0).max(axis=-1)  # (B, 1)
        det = det & (dist < reach[..., None])
        return swarm_force(genes.ar_id, genes.pa, genes.pb, genes.pc, dist, det, yaw[..., None] + syaw, leader,
                           min_reading_m=hold_m)
    readings, det, index = cone_ranges_axes(pos, axes, half_fov, range_m, enabled, mission.vehicle.frame_radius_m,
                                            cat.min_reading_m, return_index=True)
    readings, det = sonar_noise(readings, det, range_m, cat, normal, uniform)
    force = swarm_force(genes.ar_id, genes.pa, genes.pb, genes.pc, readings, det, None, leader, axes,
                        min_reading_m=hold_m)
    if sim.reciprocal_sensing:
        shape = (-1, 1, 1)
        r = readings if hold_m is None else np.maximum(readings, np.reshape(hold_m, shape))
        f = np.where(det, ar_force(np.reshape(genes.ar_id, shape), r, np.reshape(genes.pa, shape),
                                   np.reshape(genes.pb, shape), np.reshape(genes.pc, shape)), 0.0)
        force = force + mirrored_forces(f, det, index, axes)
    return force


def _command(force, genes, sim):
    """The setpoint sent to the flight controller: an acceleration (thesis) or, switched, a velocity."""
    if sim.control == "velocity":
        return limit_norm(force * sim.velocity_gain_mps_per_n, sim.max_speed_mps)
    return acceleration_command(force, genes.mass_kg, sim.max_accel_mps2)


def _check_collisions(pos, coll2, off_diag, collided, first_collision, t_s):
    d = pos[:, :, None, :2] - pos[:, None, :, :2]
    hit = (((d * d).sum(-1) < coll2) & off_diag).any(axis=(1, 2)) & ~collided
    first_collision[hit] = t_s
    collided |= hit
