"""Step responses of the flight controller on the JSBSim FINken: position, velocity, acceleration, attitude (roll), yaw, altitude.

Each experiment starts one copter hovering at 5 m in calm air, lets it settle, then steps one target and records
the response. `step_metrics` gives rise time (10 -> 90 %), overshoot and settling time (inside a band of the step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission

START_ALT_M = 5.0
SETTLE_S = 3.0
RECORD_EVERY = 2  # physics steps between samples (100 Hz at 200 Hz physics)


@dataclass(frozen=True)
class StepMetrics:
    rise_s: float  # 10 % -> 90 % of the step (nan if never reached)
    overshoot_pct: float  # beyond the final value, in % of the step
    settling_s: float  # last entry into the +-band around the final value (nan if it never settles)
    final_error: float  # |mean of the last 10 % of the window - final value| in the signal's units


@dataclass(frozen=True)
class StepResponse:
    name: str
    signal: str  # what is plotted, with its unit
    t_s: np.ndarray  # time since the step
    target: np.ndarray
    response: np.ndarray
    step: float
    metrics: StepMetrics


def step_metrics(t_s, y, y0: float, y1: float, band: float = 0.05) -> StepMetrics:
    """Metrics of the response y(t) (t from the step) of a step from y0 to y1."""
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    size = y1 - y0
    x = (y - y0) / size  # normalised: 0 before, 1 at the target
    i10 = np.flatnonzero(x >= 0.1)
    i90 = np.flatnonzero(x >= 0.9)
    rise = float(t[i90[0]] - t[i10[0]]) if len(i10) and len(i90) else math.nan
    overshoot = float(max(0.0, x.max() - 1.0) * 100.0)
    outside = np.flatnonzero(np.abs(x - 1.0) > band)
    if len(outside) == 0:
        settle = 0.0
    elif outside[-1] == len(x) - 1:
        settle = math.nan
    else:
        settle = float(t[outside[-1] + 1])
    tail = y[int(len(y) * 0.9):]
    return StepMetrics(rise, overshoot, settle, float(abs(tail.mean() - y1)))


def _hovering_world(genome: Genome, mission: Mission, physics_rate_hz: float):
    from sim_bridge.world import World  # late: world imports this package

    calm = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})
    w = World(genome, calm, n_copters=1, seed=0, physics_rate_hz=physics_rate_hz,
              initial_positions_ned=[[0.0, 0.0, -START_ALT_M]])
    w.run_until(SETTLE_S)
    return w, w.vehicles[0]


def _record(w, duration_s: float, pick):
    n = int(round(duration_s / (w.dt_s * RECORD_EVERY)))
    t0 = w.time_s
    ts, ys = np.empty(n), np.empty(n)
    for k in range(n):
        w.step(RECORD_EVERY)
        ts[k] = w.time_s - t0
        ys[k] = pick(w.vehicles[0].state())
    return ts, ys


def run_all(genome: Genome, mission: Mission, physics_rate_hz: float = 200.0) -> list[StepResponse]:
    """The six standard steps; every run starts from a fresh hovering world (deterministic)."""
    out = []

    def experiment(name, signal, y0, y1, duration_s, command, pick, band=0.05, release=None):
        w, v = _hovering_world(genome, mission, physics_rate_hz)
        command(v)
        t, y = _record(w, duration_s, pick)
        if release is not None:
            release(v)
        out.append(StepResponse(name, signal, t, np.full_like(t, y1), y, y1 - y0, step_metrics(t, y, y0, y1, band)))

    experiment("position", "north position [m]", 0.0, 2.0, 8.0,
               lambda v: v.set_position_target([2.0, 0.0, -START_ALT_M]), lambda s: s.position_ned[0])
    experiment("velocity", "east velocity [m/s]", 0.0, 1.0, 5.0,
               lambda v: v.set_velocity_target([0.0, 1.0, 0.0]), lambda s: s.velocity_ned[1])
    experiment("acceleration", "north acceleration [m/s^2]", 0.0, 1.0, 2.0,
               lambda v: v.set_acceleration_target([1.0, 0.0, 0.0]), lambda s: s.accel_ned[0], band=0.15)
    experiment("attitude", "roll [deg]", 0.0, 10.0, 1.5,
               lambda v: v.set_attitude_target(math.radians(10.0), 0.0), lambda s: math.degrees(s.attitude_rpy_rad[0]))
    experiment("yaw", "yaw [deg]", 0.0, 45.0, 3.0,
               lambda v: v.set_position_target([0.0, 0.0, -START_ALT_M], yaw_rad=math.radians(45.0)),
               lambda s: math.degrees(s.attitude_rpy_rad[2]))
    experiment("altitude", "altitude [m]", START_ALT_M, START_ALT_M + 1.0, 6.0,
               lambda v: v.set_position_target([0.0, 0.0, -START_ALT_M - 1.0]), lambda s: -s.position_ned[2])
    return out


def plot(responses: list[StepResponse], path) -> None:
    """One panel per step: target and response, with the metrics in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(responses), 1, figsize=(7.5, 2.3 * len(responses)), constrained_layout=True)
    for ax, r in zip(np.atleast_1d(axes), responses):
        m = r.metrics
        ax.plot(r.t_s, r.target, "k--", lw=1, label="target")
        ax.plot(r.t_s, r.response, lw=1.5, label="JSBSim FINken")
        ax.set_ylabel(r.signal)
        ax.set_title(f"{r.name} step: rise {m.rise_s:.2f} s, overshoot {m.overshoot_pct:.1f} %, "
                     f"settling {m.settling_s:.2f} s", fontsize=9)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("time since the step [s]")
    np.atleast_1d(axes)[0].legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
