"""Batch simulator throughput on the thesis scenario, against a plain per-copter Python loop.

Prints `batch_evals_per_s=<value> evals/s` (7 copters, 16 sensors, 60 s swarm phase, 10 Hz sensing
and control, 50 Hz physics, random genomes, all cores) and `ratio_to_yardstick=` against the shared
yardstick run before and after in the same process tree, then the plain-loop baseline ratio, the time
per evaluation at 7..200 copters and its fitted growth exponent. Usage: python bench/batch_throughput.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sim_bridge.batch import formation, simulate
from sim_bridge.batch.rng import STREAM_GUST, STREAM_SONAR, gust_draws, sonar_draws, stream_key
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.core.genome import genome_arrays, random_genome
from spoc_fleet.core.mission import load_mission
from spoc_fleet.core.objectives import score


def genomes(n, mission, seed=0):
    rng = np.random.default_rng(seed)
    return [random_genome(rng, mission.sensors, ("I", "II", "III")[i % 3], 10.0) for i in range(n)]


def plain_loop_run(genome, mission, seed):
    """The same model written the obvious way: loops over copters, sensors and other copters (thesis style)."""
    sim, sc, cat, veh = mission.simulator, mission.scenario, mission.sensors, mission.vehicle
    g = genome_arrays([genome], mission)
    c, s = sc.swarm_size, g.yaw_rad.shape[1]
    ticks = int(round(sc.swarm_phase_s * sim.control_rate_hz))
    sub = sim.substeps
    dt = 1.0 / sim.physics_rate_hz
    sonar_key, gust_key = (stream_key(np.uint64(seed), st) for st in (STREAM_SONAR, STREAM_GUST))  # same draws
    pos = [list(p) for p in formation(c, mission)]
    vel = [[0.0, 0.0] for _ in range(c)]
    acc = [[0.0, 0.0] for _ in range(c)]
    gust = [[0.0, 0.0] for _ in range(c)]
    yaw = math.radians(sc.initial_yaw_deg)
    lf = mission.leader_force_ne
    alpha = 1.0 - math.exp(-dt / sim.response_lag_s)
    delay = int(round(sim.latency_s * sim.physics_rate_hz))
    kick = sim.gust_accel_sd_mps2 * math.sqrt(2 * dt / sim.gust_time_constant_s)
    pa, pb, pc, ar, mass = g.pa[0], g.pb[0], g.pc[0], g.ar_id[0], g.mass_kg[0]
    commands, rec, collided = [], [], False
    record_every = int(round(sim.control_rate_hz / sc.record_rate_hz))
    for k in range(ticks):
        if k % record_every == 0:
            rec.append([p[:] for p in pos])
        cmd = []
        for i in range(c):
            fx, fy = (lf if i == 0 else (0.0, 0.0))
            for j in range(s):
                if not g.enabled[0, j]:
                    continue
                b = yaw + g.yaw_rad[0, j]
                ax, ay = math.cos(b), math.sin(b)
                mx, my = pos[i][0] + veh.frame_radius_m * ax, pos[i][1] + veh.frame_radius_m * ay
                best = g.range_m[0, j]
                for o in range(c):
                    if o == i:
                        continue
                    vx, vy, vz = pos[o][0] - mx, pos[o][1] - my, pos[o][2] - pos[i][2]
                    d = math.sqrt(vx * vx + vy * vy + vz * vz)
                    if d > 0 and math.acos(max(-1.0, min(1.0, (vx * ax + vy * ay) / d))) < g.half_fov_rad[0, j] \
                            and d < best:
                        best = d
                if best >= g.range_m[0, j]:
                    continue
                r = max(best, cat.min_reading_m)
                normal, uniform = sonar_draws(sonar_key, k, i, j)
                r = max(round((r + normal * (cat.noise_sd_m + cat.noise_sd_fraction * r)) / cat.resolution_m)
                        * cat.resolution_m, cat.min_reading_m)
                if uniform < cat.dropout_probability or r >= g.range_m[0, j]:
                    continue
                f = (pa * r - pb / r, pa - pb / r, r * (pa - pb * math.exp(-r * r / pc)))[ar]
                fx, fy = fx + f * ax, fy + f * ay
            a = math.hypot(fx, fy) / mass
            scale = min(1.0, sim.max_accel_mps2 / a) if a > 0 else 1.0
            cmd.append((fx / mass * scale, fy / mass * scale))
        commands.append(cmd)
        for u in range(sub):
            step = k * sub + u
            src = step - delay
            applied = commands[src // sub] if src >= 0 else [(0.0, 0.0)] * c
            for i in range(c):
                gust_n = gust_draws(gust_key, step, i)
                for a in range(2):
                    acc[i][a] += (applied[i][a] - acc[i][a]) * alpha
                    gust[i][a] += -gust[i][a] * dt / sim.gust_time_constant_s + kick * gust_n[a]
                    vel[i][a] += (acc[i][a] - sim.drag_per_s * vel[i][a] + gust[i][a]) * dt
                sp = math.hypot(*vel[i])
                if sp > sim.max_speed_mps:
                    vel[i] = [v * sim.max_speed_mps / sp for v in vel[i]]
                pos[i][0] += vel[i][0] * dt
                pos[i][1] += vel[i][1] * dt
            for i in range(c):
                for j in range(i + 1, c):
                    if math.hypot(pos[i][0] - pos[j][0], pos[i][1] - pos[j][1]) < veh.collision_distance_m:
                        collided = True
    rec.append([p[:] for p in pos])
    return score(np.array(rec)[None], [collided], mission)


def timed_batch(mission, c, runs, spread=False):
    """Seconds per evaluation of the swarm phase with c copters, one process (compiled before timing).

    spread: the formation circle grows with the swarm so neighbours keep the 7-copter spacing (2.6 m); else the
    thesis circle of 2.5 m, where at 50+ copters every copter is within sonar range of every other one."""
    radius = mission.scenario.formation_radius_m * (max(c - 1, 6) / 6 if spread else 1.0)
    m = mission.with_changes(scenario={"swarm_size": c, "formation_radius_m": radius})
    g = genomes(runs, m, seed=c)
    simulate(g[:1], m, [0])
    t0 = time.perf_counter()
    simulate(g, m, list(range(runs)))
    return (time.perf_counter() - t0) / runs


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller runs (CI smoke)")
    args = ap.parse_args()
    mission = load_mission()
    workers = os.cpu_count() or 1
    n = 256 if args.quick else 1024
    gs = genomes(n, mission)
    seeds = list(range(n))
    ref_before = yardstick_evals_per_s()
    simulate(gs[:1], mission, [0])  # compiled (or loaded from the cache) here, so the forked workers have it
    reqs = [SimpleNamespace(backend="batch", mission=mission, genome=g, seed=s) for g, s in zip(gs, seeds)]
    with Evaluator(workers=workers) as ev:  # evolution's own persistent pool, as `evolve` runs it
        ev.evaluate(reqs[:16], lambda chunk, res: None)  # warm: every worker has evaluated a chunk
        cpu0, t0 = os.times(), time.perf_counter()
        ev.evaluate(reqs, lambda chunk, res: None)
        wall = time.perf_counter() - t0
    cpu1 = os.times()
    cpu = (cpu1.children_user + cpu1.children_system + cpu1.user + cpu1.system
           - cpu0.children_user - cpu0.children_system - cpu0.user - cpu0.system)
    rate = n / wall
    ref_after = yardstick_evals_per_s()
    ref = (ref_before + ref_after) / 2
    print(f"batch_evals_per_s={rate:.1f} evals/s  ({n} runs of the thesis scenario: 7 copters, 16 sensors, 60 s, "
          f"10 Hz control, {mission.simulator.physics_rate_hz:.0f} Hz physics; {workers} processes; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})")
    print(f"ratio_to_yardstick={rate / ref:.1f}  (yardstick ref_evals_per_s={ref_before:.2f} before, "
          f"{ref_after:.2f} after, one process, plain numpy; ours {workers} processes)")
    ref_cpu = yardstick_cpu_ms_per_eval()
    print(f"batch_cpu_ms_per_eval={1e3 * cpu / n:.2f} ms  (CPU time of the pool per evaluation, whatever the load; "
          f"yardstick {ref_cpu:.1f} ms)  ratio_to_yardstick_cpu={workers * ref_cpu / (1e3 * cpu / n):.1f}  "
          f"(the ratio on {workers} free cores)")

    nb = 2
    t0 = time.perf_counter()
    for i in range(nb):
        plain_loop_run(gs[i], mission, seeds[i])
    base_rate = nb / (time.perf_counter() - t0)
    # the swarm is chaotic: float summation order differs, so compare the two models over 3 s only
    short = mission.with_changes(scenario={"swarm_phase_s": 3.0})
    ref3 = simulate(gs[:nb], short, seeds[:nb]).objectives.aggregation
    agree = all(abs(plain_loop_run(gs[i], short, seeds[i]).aggregation[0] - ref3[i]) <= 1e-6 * max(1.0, ref3[i])
                for i in range(nb))
    print(f"baseline_plain_loop_evals_per_s={base_rate:.3f} evals/s (one process)  ratio={rate / base_rate:.0f}x  "
          f"per-core ratio={rate / workers / base_rate:.0f}x  same 3 s objectives: {agree}")

    sizes = (7, 20, 50, 100, 200)
    for spread in (False, True):
        per = [timed_batch(mission, c, 32 if c <= 20 else 8 if c <= 100 else 4, spread) for c in sizes]
        where = "formation spacing kept (2.6 m)" if spread else "thesis 2.5 m formation circle"
        tag = "_spread" if spread else ""
        print("  ".join(f"swarm{tag}_{c}_s_per_eval={t:.5f}" for c, t in zip(sizes, per)) + f"  ({where}; one process)")
        slope = np.polyfit(np.log(sizes[1:]), np.log(per[1:]), 1)[0]
        print(f"swarm{tag}_growth_exponent={slope:.2f}  (time per evaluation ~ copters^k fitted over 20..200; {where})")


def _yardstick_script() -> Path:
    path = os.environ.get("SPOC_YARDSTICK")
    root = Path(__file__).resolve().parents[1]
    candidates = [Path(path)] if path else [p / "shared" / "bench" / "yardstick.py" for p in root.parents]
    script = next((p for p in candidates if p.exists()), None)
    if script is None:
        raise SystemExit("yardstick not found: put it at ../shared/bench/yardstick.py or set SPOC_YARDSTICK")
    return script


def _run_yardstick(reps: int) -> tuple[float, float]:
    """(its ref_evals_per_s, CPU seconds it used)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run([sys.executable, str(_yardstick_script()), str(reps)], capture_output=True, text=True,
                         check=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return float(out.strip().rsplit("ref_evals_per_s=", 1)[1].split()[0]), cpu


def yardstick_evals_per_s(reps: int = 3) -> float:
    """The shared yardstick (../shared/bench/yardstick.py from the repository, or SPOC_YARDSTICK), run now."""
    return _run_yardstick(reps)[0]


def yardstick_cpu_ms_per_eval() -> float:
    """The yardstick's CPU time per evaluation, start-up excluded (two runs of 1 and 4 batches of 16, differenced)."""
    return 1e3 * (_run_yardstick(4)[1] - _run_yardstick(1)[1]) / (16 * 3)


if __name__ == "__main__":
    main()
