"""Objectives (thesis 4.2) on recorded positions, batch first: positions (B, T, C, 2 or 3).

Only the last `window` samples count (thesis: 25 at 10 Hz). The same code scores the batch
simulator, the JSBSim backend and a real or simulated flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _window(positions, window):
    pos = np.asarray(positions, dtype=float)[..., -window:, :, :2]
    if pos.shape[-3] < window:
        raise ValueError(f"need {window} samples for the objectives, got {pos.shape[-3]}")
    return pos


def aggregation_quality(positions, window=25):
    """Minimise: variance of the copters' distances to the swarm centre, per sample, averaged over the window."""
    pos = _window(positions, window)
    centre = pos.mean(axis=-2, keepdims=True)
    dist = np.linalg.norm(pos - centre, axis=-1)  # (B, W, C)
    return dist.var(axis=-1).mean(axis=-1)


def cohesion(positions, window=25):
    """Minimise (beyond the thesis, its proposed fix): mean distance to the swarm centre over the window."""
    pos = _window(positions, window)
    centre = pos.mean(axis=-2, keepdims=True)
    return np.linalg.norm(pos - centre, axis=-1).mean(axis=(-1, -2))


def motion_quality(positions, window=25):
    """Maximise, 0..1: per copter the sum of the angles at the middle of consecutive position triples
    (pi for a straight line) over (window - 2) pi, averaged over copters. A copter that did not move
    between two samples has no direction there and scores 0 for that triple."""
    pos = _window(positions, window)
    a = pos[..., :-2, :, :] - pos[..., 1:-1, :, :]
    b = pos[..., 2:, :, :] - pos[..., 1:-1, :, :]
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    ok = (na > 1e-12) & (nb > 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.where(ok, (a * b).sum(axis=-1) / (na * nb), 1.0)
    angle = np.where(ok, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)  # (B, W-2, C)
    per_copter = angle.sum(axis=-2) / ((window - 2) * np.pi)
    return per_copter.mean(axis=-1)


def _flight(positions, collided, heading_rad, radius_m, follow_fraction, min_travel_m, window):
    """(score, success) of each run: `flight_score` and `cohesive_flight` from one pass."""
    pos = np.asarray(positions, dtype=float)[..., :2]
    win = _window(pos, window)
    centre_w = win.mean(axis=-2, keepdims=True)
    spread_m = np.linalg.norm(win - centre_w, axis=-1).max(axis=(-1, -2))  # (B,)
    heading = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    centre = pos.mean(axis=-2)  # (B, T, 2)
    centre_travel_m = (centre[..., -1, :] - centre[..., 0, :]) @ heading
    leader_travel_m = (pos[..., -1, 0, :] - pos[..., 0, 0, :]) @ heading
    need_m = np.maximum(follow_fraction * leader_travel_m, min_travel_m)
    collided = np.asarray(collided, dtype=bool)
    ok = ~collided & (spread_m <= radius_m) & (centre_travel_m >= need_m)
    near = np.minimum(1.0, radius_m / np.maximum(spread_m, 1e-12))
    travel = np.clip(centre_travel_m / np.where(need_m > 0, need_m, 1.0), 0.0, 1.0)
    partial = np.where(collided, 0.0, np.minimum(near * travel, np.nextafter(1.0, 0.0)))
    return np.where(ok, 1.0, partial), ok


def flight_score(positions, collided, heading_rad, radius_m, follow_fraction=0.5, min_travel_m=0.0, window=25):
    """How close each run (B,) came to *cohesive flight*, in [0, 1]: exactly 1 for cohesive flight
    (`cohesive_flight`), 0 after a collision, else (radius / spread, at most 1) x (the centre's travel along the
    leader's heading over the travel required, clipped to [0, 1]). A graded signal for a search that has not yet
    seen a cohesive run (docs/evolution.md, "The flight score"): a wider swarm, or one that lags, scores less."""
    return _flight(positions, collided, heading_rad, radius_m, follow_fraction, min_travel_m, window)[0]


def cohesive_flight(positions, collided, heading_rad, radius_m, follow_fraction=0.5, min_travel_m=0.0, window=25):
    """Success of each run (B,) bool, *cohesive flight* (docs/evolution.md): no collision; over the last `window`
    samples every copter within `radius_m` of the swarm centre; and the centre's displacement over the whole run
    along the leader's heading at least `follow_fraction` x the leader's own (copter 0) and at least
    `min_travel_m`, so the swarm moves with the leader instead of letting it leave or holding it back."""
    return _flight(positions, collided, heading_rad, radius_m, follow_fraction, min_travel_m, window)[1]


@dataclass(frozen=True)
class Objectives:
    """Objective values per run (B,), with the collision penalty already applied."""

    aggregation: np.ndarray  # minimise
    motion: np.ndarray  # maximise
    cohesion: np.ndarray  # minimise
    collided: np.ndarray  # bool
    success: np.ndarray  # bool, cohesive flight (`cohesive_flight`)
    score: np.ndarray  # in [0, 1], how close to cohesive flight (`flight_score`; 1 = success)

    def row(self, i: int) -> dict:
        return {
            "aggregation": float(self.aggregation[i]),
            "motion": float(self.motion[i]),
            "cohesion": float(self.cohesion[i]),
            "collided": bool(self.collided[i]),
            "success": bool(self.success[i]),
            "score": float(self.score[i]),
        }


def score(positions, collided, mission) -> Objectives:
    """All objectives of a batch of runs of `mission` with the thesis's collision penalty (maximised x 0.2,
    minimised x 1.8), and the cohesive-flight success of each run."""
    scenario = mission.scenario
    w = scenario.objective_window
    collided = np.asarray(collided, dtype=bool)
    pen_min = np.where(collided, scenario.penalty_minimised, 1.0)
    pen_max = np.where(collided, scenario.penalty_maximised, 1.0)
    flight, ok = _flight(positions, collided, math.radians(scenario.leader_heading_deg), mission.cohesive_radius_m,
                         mission.success.follow_fraction, mission.cohesive_min_travel_m, w)
    return Objectives(
        aggregation=aggregation_quality(positions, w) * pen_min,
        motion=motion_quality(positions, w) * pen_max,
        cohesion=cohesion(positions, w) * pen_min,
        collided=collided,
        success=ok,
        score=flight,
    )
