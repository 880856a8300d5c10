"""Calibrate the batch simulator against the JSBSim FINken, and measure the reality gap between the two backends.

Calibration: one FINken hovers in calm air and follows a program of horizontal acceleration setpoints streamed at
the control rate through the agent's own setpoint law (`spoc_fleet.core.control.setpoint`: speed limit and altitude
hold), exactly as the swarm flies it: small steps (lag, latency, drag) and a saturating step (acceleration and
speed limits). The batch simulator's vehicle model (limit -> latency -> first-order lag -> drag -> speed limit, the
`vehicle_response` of its compiled episode) is fitted to the recorded velocities with scipy: least squares over the
continuous settings for each whole number of latency steps (latency is a whole number of batch physics steps).
The fit error is the RMS velocity difference in m/s over the program.

Reality gap: the same genomes evaluated on both backends (common random numbers); the Spearman rank correlation of
each objective's per-genome mean says how well the fast simulator ranks genomes as the JSBSim model would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spoc_fleet.core.behaviour import AR_FUNCTIONS, limit_norm
from spoc_fleet.core.genome import Genome, random_genome, reference_genome
from spoc_fleet.core.mission import Mission

from sim_bridge.batch.episode import vehicle_response

FIT_FIELDS = ("latency_s", "response_lag_s", "max_accel_mps2", "max_speed_mps", "drag_per_s")
# bounds of the continuous fit: (lag, max accel, max speed, drag)
_LOWER = np.array([1e-3, 0.1, 0.1, 0.0])
_UPPER = np.array([3.0, 20.0, 30.0, 5.0])
MAX_LATENCY_S = 0.5  # latencies tried: 0 .. this, in whole batch physics steps
SETTLE_S = 3.0  # hover before the program starts
OBJECTIVES = ("aggregation", "motion", "cohesion")

# (duration s, north, east) acceleration setpoints in m/s^2: steps both ways on both axes, coasting, then a
# saturating step well past the acceleration limit held until the speed limit, reversed, and a coast.
PROGRAM = (
    (3.0, 1.0, 0.0), (3.0, -1.0, 0.0), (2.0, 0.0, 0.0),
    (2.0, 0.0, 2.0), (2.0, 0.0, -2.0), (2.0, 0.0, 0.0),
    (4.0, 8.0, 0.0), (4.0, -8.0, 0.0), (3.0, 0.0, 0.0),
)


def step_program(mission: Mission, program=PROGRAM) -> np.ndarray:
    """The setpoint program at the control rate: (ticks, 2) north/east m/s^2."""
    rate = mission.simulator.control_rate_hz
    return np.concatenate([np.tile([n, e], (int(round(d * rate)), 1)) for d, n, e in program]).astype(float)


def jsbsim_response(mission: Mission, commands_ne: np.ndarray, genome: Genome | None = None) -> np.ndarray:
    """Fly one hovering FINken through `commands_ne` (ticks, 2); velocities (ticks, 2) north/east at the end of
    each control tick (the times `batch_response` reports, and when the swarm's next reading is taken)."""
    from sim_bridge.jsbsim_backend import physics_rate_hz
    from sim_bridge.world import World
    from spoc_fleet.core.control import setpoint

    sim, alt = mission.simulator, mission.scenario.takeoff_altitude_m
    calm = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})
    rate = physics_rate_hz(mission)
    per_tick = int(round(rate / sim.control_rate_hz))
    world = World(genome or reference_genome("III"), calm, n_copters=1, seed=0, physics_rate_hz=rate,
                  initial_positions_ned=[[0.0, 0.0, -alt]])
    world.run_until(SETTLE_S)
    v = world.vehicles[0]
    yaw = math.radians(mission.scenario.initial_yaw_deg)
    out = np.empty((len(commands_ne), 2))
    for k, a_ne in enumerate(commands_ne):
        pos, vel = world.positions_ned()[0], world.velocities_ned()[0]
        v.set_acceleration_target(setpoint(a_ne, float(pos[2]), vel, mission), yaw)
        world.step(per_tick)
        out[k] = world.velocities_ned()[0, :2]
    return out


def batch_response(commands_ne: np.ndarray, physics_rate_hz: float, substeps: int, latency_steps: int,
                   response_lag_s: float, max_accel_mps2: float, max_speed_mps: float, drag_per_s: float,
                   positions: bool = False):
    """The batch simulator's vehicle model (its compiled step, no gusts) through the same program: velocities
    (ticks, 2) at the end of each tick (and the north/east positions (ticks, 2) with `positions`).

    The command of tick k is limited, delayed by `latency_steps` physics steps (hover before), then followed with
    the lag, drag and speed limit, by the episode's own `vehicle_response`.
    """
    dt = 1.0 / physics_rate_hz
    cmd = np.ascontiguousarray(limit_norm(np.asarray(commands_ne, float), max_accel_mps2))
    alpha = 1.0 - math.exp(-dt / response_lag_s) if response_lag_s > 0 else 1.0
    out, where = vehicle_response(cmd, int(substeps), int(latency_steps), dt, alpha, drag_per_s, max_speed_mps)
    return (out, where) if positions else out


@dataclass(frozen=True)
class Fit:
    """Settings of the batch simulator before (the mission's) and after the fit, and their fit errors."""

    before: dict
    after: dict
    rms_before_mps: float
    rms_after_mps: float
    times_s: np.ndarray = field(repr=False)
    commands_ne: np.ndarray = field(repr=False)
    jsbsim_ne: np.ndarray = field(repr=False)
    before_ne: np.ndarray = field(repr=False)
    after_ne: np.ndarray = field(repr=False)


def _settings(mission: Mission) -> dict:
    return {k: float(getattr(mission.simulator, k)) for k in FIT_FIELDS}


def _response(commands, mission: Mission, s: dict) -> np.ndarray:
    sim = mission.simulator
    return batch_response(commands, sim.physics_rate_hz, sim.substeps, int(round(s["latency_s"] * sim.physics_rate_hz)),
                          s["response_lag_s"], s["max_accel_mps2"], s["max_speed_mps"], s["drag_per_s"])


def rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def calibrate(mission: Mission, genome: Genome | None = None) -> Fit:
    """Fit latency, lag, acceleration and speed limits and drag of the batch simulator to the JSBSim FINken."""
    from scipy.optimize import least_squares

    sim = mission.simulator
    commands = step_program(mission)
    truth = jsbsim_response(mission, commands, genome)
    before = _settings(mission)
    x0 = np.clip([before["response_lag_s"], before["max_accel_mps2"], before["max_speed_mps"], before["drag_per_s"]],
                 _LOWER, _UPPER)
    best = None
    for d in range(int(round(MAX_LATENCY_S * sim.physics_rate_hz)) + 1):
        def resid(x, d=d):
            return (batch_response(commands, sim.physics_rate_hz, sim.substeps, d, *x) - truth).ravel()

        sol = least_squares(resid, x0, bounds=(_LOWER, _UPPER), x_scale=[0.1, 1.0, 1.0, 0.1], diff_step=1e-3)
        if best is None or sol.cost < best[0]:
            best = (sol.cost, d, sol.x)
    _, d, x = best
    after = {"latency_s": round(d / sim.physics_rate_hz, 6), "response_lag_s": round(float(x[0]), 4),
             "max_accel_mps2": round(float(x[1]), 3), "max_speed_mps": round(float(x[2]), 3),
             "drag_per_s": round(float(x[3]), 4)}
    v_before, v_after = _response(commands, mission, before), _response(commands, mission, after)
    times = (np.arange(len(truth)) + 1) / sim.control_rate_hz
    return Fit(before, after, rms(v_before, truth), rms(v_after, truth), times, commands, truth, v_before, v_after)


def calibrated_mission(mission: Mission, fit: Fit, version: str) -> Mission:
    """The mission with the fitted simulator settings; still a valid mission (validated by with_changes)."""
    note = (f"{mission.description} [simulator] calibrated against the JSBSim FINken by spoc-fleet {version} "
            f"calibrate: step-response RMS {fit.rms_before_mps:.3f} -> {fit.rms_after_mps:.3f} m/s.").strip()
    return mission.with_changes(simulator=fit.after, name=f"{mission.name}-calibrated", description=note)


def plot_fit(fit: Fit, path, title: str = "") -> None:
    """Commanded acceleration and the north/east velocity of JSBSim, the batch model before and after the fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True, constrained_layout=True)
    t0 = fit.times_s - (fit.times_s[1] - fit.times_s[0])  # a setpoint holds from its tick to the next
    axes[0].step(t0, fit.commands_ne[:, 0], where="post", label="north")
    axes[0].step(t0, fit.commands_ne[:, 1], where="post", label="east")
    axes[0].set_ylabel("setpoint [m/s²]")
    axes[0].legend(fontsize=8, loc="upper right")
    for ax, i, name in ((axes[1], 0, "north"), (axes[2], 1, "east")):
        ax.plot(fit.times_s, fit.jsbsim_ne[:, i], "k", lw=2, label="JSBSim FINken")
        ax.plot(fit.times_s, fit.before_ne[:, i], "--", color="tab:red",
                label=f"batch, mission values (RMS {fit.rms_before_mps:.3f} m/s)")
        ax.plot(fit.times_s, fit.after_ne[:, i], color="tab:green",
                label=f"batch, calibrated (RMS {fit.rms_after_mps:.3f} m/s)")
        ax.set_ylabel(f"{name} velocity [m/s]")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="lower left")
    axes[0].grid(alpha=0.3)
    axes[-1].set_xlabel("time since the first setpoint [s]")
    fig.suptitle(title or "batch simulator fitted to JSBSim acceleration-setpoint steps", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---- the reality gap ---------------------------------------------------------------------------------------------
def gap_genomes(n: int, mission: Mission, seed: int, wired: bool = False) -> list[Genome]:
    """n random initial individuals (thesis 4.3), AR I, II, III in turn, from one seeded generator.

    `wired`: only genomes whose stock FINken file builds for the mission's flight controller (the simulated
    vehicle serves that file and the real firmware is given it; a genome with more analog sonars than the default
    board, a Pixhawk, has inputs cannot be flown there); the others are drawn past, at most 20 n draws."""
    from spoc_fleet.core.errors import SpocInputError

    rng = np.random.default_rng(seed)
    out: list[Genome] = []
    why = ""
    for _ in range(20 * max(n, 1)):
        if len(out) == n:
            return out
        g = random_genome(rng, mission.sensors, AR_FUNCTIONS[len(out) % len(AR_FUNCTIONS)])
        if wired:
            from genome_export.params import genome_parameters

            try:
                genome_parameters(g, mission, "ardupilot")
            except SpocInputError as exc:
                why = str(exc)
                continue
        out.append(g)
    if len(out) < n:
        raise SpocInputError("--reality-gap", f"only {len(out)} of {20 * n} random genomes can be flown with the stock "
                                              f"FINken file (the last refusal: {why})")
    return out


@dataclass(frozen=True)
class Gap:
    """Per-genome objective means on each backend and the Spearman rank correlation per objective."""

    genomes: list
    means: dict  # backend label -> objective -> (N,) per-genome mean
    collision_rate: dict  # backend label -> (N,)
    spearman: dict  # "before" / "after" -> objective -> rho
    ceiling: dict = field(default_factory=dict)  # objective -> rho of the last batch variant against itself, other seed
    sitl: dict = field(default_factory=dict)  # objective -> {"spearman", "max_rel_diff"} of sitl against JSBSim
    levels: dict = field(default_factory=dict)  # "lower~upper" -> objective -> rho (LEVELS: adjacent and vs batch)
    wall_s: dict = field(default_factory=dict)  # backend label -> wall seconds of its evaluation
    refused: dict = field(default_factory=dict)  # genome sha256 -> why the real firmware did not fly it


# The levels of the reality gap, bottom to top: the batch simulator (calibrated), the JSBSim backend, the
# simulated vehicle behind the whole fleet stack (sitl), the real ArduCopter firmware (ardupilot).
LEVELS = ("after", "jsbsim", "sitl", "ardupilot")
LEVEL_NAMES = {"before": "batch (mission values)", "after": "batch (calibrated)", "jsbsim": "JSBSim backend",
               "sitl": "simulated vehicle (fleet stack)", "ardupilot": "real firmware (ArduCopter SITL)"}


def level_pairs(labels) -> list[tuple[str, str]]:
    """Each level against the next one up that was flown, then every level above the batch against the batch
    (calibrated, and with the mission's values when there is the real firmware)."""
    flown = [x for x in LEVELS if x in labels]
    pairs = list(zip(flown[:-1], flown[1:]))
    for x in flown[2:]:
        pairs.append(("after", x))
    if "ardupilot" in labels and "before" in labels:
        pairs.append(("before", "ardupilot"))
    return pairs


def spearman(x, y) -> float:
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)  # a genome a level could not fly (the firmware refused it) is left out
    x, y = x[ok], y[ok]
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(spearmanr(x, y).statistic)


def reality_gap(genomes, truth: Mission, fast: dict, repeats: int, seed: int, workers: int, sitl: bool = False,
                ardupilot: dict | None = None, progress=None) -> Gap:
    """Evaluate `genomes` on JSBSim (mission `truth`) and on the batch backend with each mission of `fast`
    ({"before": mission, "after": calibrated}); Spearman per objective of each batch variant against JSBSim.

    The ceiling is the same statistic for the last batch variant against itself with independent repeats (another
    seed): with few repeats the per-genome means are noisy, and no backend can rank another better than that.
    With `sitl`, the same runs also fly through the whole fleet stack (`evaluate --backend sitl`): its Spearman
    and largest relative difference of the per-genome means against JSBSim. With `ardupilot` (the backend's
    options: {"arducopter": path, "pdef": path}) they fly on the real firmware too, the top level; `levels` then
    holds the Spearman of adjacent levels and of each level against the batch (`level_pairs`).
    `progress(label, done, total, line)`: after each run of a per-run backend."""
    import time

    from spoc_fleet.evaluation import evaluate

    walls = {}

    def means_at(backend, mission, at_seed, label=None, options=None):
        t0 = time.monotonic()
        said = None if progress is None else (lambda done, total, line: progress(label or backend, done, total, line))
        runs = evaluate(genomes, mission, repeats, at_seed, backend, workers, backend_options=options, progress=said)
        if label is not None:
            walls[label] = round(time.monotonic() - t0, 1)
        return ({o: np.array([float(np.mean(getattr(r, o))) for r in runs]) for o in OBJECTIVES},
                np.array([float(np.mean(r.collided)) for r in runs]))

    def means(backend, mission, label, options=None):
        return means_at(backend, mission, seed, label, options)

    m, c = {}, {}
    m["jsbsim"], c["jsbsim"] = means("jsbsim", truth, "jsbsim")
    for label, mission in fast.items():
        m[label], c[label] = means("batch", mission, label)
    rho = {label: {o: spearman(m[label][o], m["jsbsim"][o]) for o in OBJECTIVES} for label in fast}
    label = list(fast)[-1]
    retest = means_at("batch", fast[label], seed + 1)[0]
    ceiling = {o: spearman(retest[o], m[label][o]) for o in OBJECTIVES}
    sitl_rho = {}
    if sitl:
        m["sitl"], c["sitl"] = means("sitl", truth, "sitl")
        for o in OBJECTIVES:
            a, b = m["sitl"][o], m["jsbsim"][o]
            rel = np.abs(a - b) / np.maximum(np.abs(b), 1e-12)
            sitl_rho[o] = {"spearman": spearman(a, b), "max_rel_diff": float(rel.max())}
    levels, refused = {}, {}
    if ardupilot is not None:
        from spoc_fleet.fly.ardupilot_backend import FirmwareRefused

        t0 = time.monotonic()
        m["ardupilot"] = {o: np.full(len(genomes), np.nan) for o in OBJECTIVES}
        c["ardupilot"] = np.full(len(genomes), np.nan)
        for i, g in enumerate(genomes):  # one genome at a time: the firmware may refuse one and fly the others
            said = None if progress is None else (
                lambda done, total, line, i=i: progress("ardupilot", i * repeats + done, len(genomes) * repeats,
                                                        f"genome {i + 1}/{len(genomes)}, {line}"))
            try:
                (r,) = evaluate([g], truth, repeats, seed, "ardupilot", workers, backend_options=ardupilot,
                                progress=said)
            except (FirmwareRefused, RuntimeError) as exc:  # refused, or a flight that failed twice (said)
                refused[g.sha256()] = str(exc)
                if progress is not None:
                    progress("ardupilot", (i + 1) * repeats, len(genomes) * repeats, f"genome {i + 1}: {exc}")
                continue
            for o in OBJECTIVES:
                m["ardupilot"][o][i] = float(np.mean(getattr(r, o)))
            c["ardupilot"][i] = float(np.mean(r.collided))
        walls["ardupilot"] = round(time.monotonic() - t0, 1)
        levels = {f"{a}~{b}": {o: spearman(m[a][o], m[b][o]) for o in OBJECTIVES} for a, b in level_pairs(m)}
    return Gap(list(genomes), m, c, rho, ceiling, sitl_rho, levels, walls, refused)


def _scatter_axes(ax, o, series, ylabel: str, xlabel: str) -> None:
    """One objective: (x, y, label, style) per series, the diagonal, log axes for positive aggregation/cohesion."""
    from matplotlib.ticker import NullFormatter

    for x, y, label, style in series:
        ax.scatter(x, y, s=28, label=label, **style)
    lo = min(min(np.nanmin(x), np.nanmin(y)) for x, y, _, _ in series)
    hi = max(max(np.nanmax(x), np.nanmax(y)) for x, y, _, _ in series)
    if o != "motion" and lo > 0:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.plot([lo, hi], [lo, hi], "k:", lw=1)
    goal = "maximise" if o == "motion" else "minimise"
    ax.set_title(f"{o} ({goal})", fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3, which="both")


def plot_gap(gap: Gap, path, footer: str = "") -> None:
    """Per objective: batch (x) against JSBSim (y) per genome, before and after calibration, with Spearman's rho;
    with the real firmware a second row: the firmware (y) against each level below it (x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    top = "ardupilot" in gap.means
    fig, axes = plt.subplots(2 if top else 1, 3, figsize=(13, 9.2 if top else 4.6), constrained_layout=True,
                             squeeze=False)
    style = {"before": dict(marker="o", facecolors="none", edgecolors="tab:red"),
             "after": dict(marker="o", color="tab:green"), "jsbsim": dict(marker="s", color="tab:blue"),
             "sitl": dict(marker="x", color="tab:purple")}
    for ax, o in zip(axes[0], OBJECTIVES):
        series = [(gap.means[label][o], gap.means["jsbsim"][o], f"{label} calibration: ρ = "
                   f"{gap.spearman[label][o]:.2f}", style.get(label, {})) for label in gap.spearman]
        _scatter_axes(ax, o, series, "JSBSim FINken (mean over repeats)", "batch simulator (mean over repeats)")
    if top:
        below = [x for x in LEVELS if x in gap.means and x != "ardupilot"]
        for ax, o in zip(axes[1], OBJECTIVES):
            series = [(gap.means[x][o], gap.means["ardupilot"][o],
                       f"{LEVEL_NAMES[x]}: ρ = {spearman(gap.means[x][o], gap.means['ardupilot'][o]):.2f}",
                       style.get(x, {})) for x in below]
            _scatter_axes(ax, o, series, "real firmware (mean over repeats)", "level below (mean over repeats)")
    fig.suptitle(f"reality gap: {len(gap.genomes)} random genomes on "
                 + (", ".join(LEVEL_NAMES[x] for x in LEVELS if x in gap.means) if top else "both backends"),
                 fontsize=11)
    if footer:
        fig.text(0.5, -0.02, footer, ha="center", va="top", fontsize=7, color="0.35")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
