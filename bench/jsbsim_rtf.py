"""How fast the JSBSim world runs in-process: simulated seconds per wall second.

The thesis scenario (section 6.1) on the JSBSim world: 7 FINkens start in the batch simulator's formation at the
take-off altitude, and for 60 s of sim time every 0.1 s each copter senses (spoc_fleet.core.sensing, with the sonar
noise), computes its AR force (spoc_fleet.core.behaviour) and gets that acceleration as its guided target; the world
runs at 200 Hz. Prints `jsbsim_loop_rtf=<value> x` (7 copters), the same for one copter, and the batch simulator's
figure for one run of the same scenario beside it (`batch_rtf`).

The headline `jsbsim_rtf=<value> x` is the evaluate path (issue 7): `spoc_fleet.evaluation.evaluate(...,
backend="jsbsim")` of one run, i.e. world construction, take-off to the ready barrier, the swarm phase flown with
the agent's control law and collision checks at every physics step, and the scoring; swarm-phase sim seconds per
wall second of the whole call, with `batch_eval_rtf` (the batch backend through the same call) beside it.
`controller_update_us=<value> us` is the flight controller's compiled step alone (`FlightController.update`, 7
copters hovering), with the shared yardstick run before and after it (`ratio_to_yardstick=`, updates/s against it).
Usage: python bench/jsbsim_rtf.py [--quick] [--controller-only]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import sys
from pathlib import Path

import numpy as np

from sim_bridge.batch import formation, simulate
from sim_bridge.world import World
from spoc_fleet.core.behaviour import acceleration_command, swarm_force, world_bearing
from spoc_fleet.core.genome import genome_arrays, reference_genome
from spoc_fleet.core.mission import load_mission
from spoc_fleet.core.sensing import cone_ranges, sonar_noise

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ratio_line, yardstick_evals_per_s  # noqa: E402


def swarm_phase(genome, mission, copters: int, seconds: float, seed: int = 0) -> tuple[float, World]:
    """Fly the swarm phase on a JSBSim world; returns (wall seconds, world). World construction is not timed."""
    g = genome_arrays([genome], mission)
    w = World(genome, mission, n_copters=copters, seed=seed, initial_positions_ned=formation(copters, mission))
    w.run_until(1.0)  # let the motors spin up from the airborne start; warms up the compiled code
    rng = np.random.default_rng(seed)
    cat, sim = mission.sensors, mission.simulator
    leader = np.zeros((1, copters, 2))
    leader[0, 0] = mission.leader_force_ne
    ticks = int(round(seconds * sim.control_rate_hz))
    per_tick = int(round(w.physics_rate_hz / sim.control_rate_hz))
    t0 = time.perf_counter()
    for _ in range(ticks):
        pos = w.positions_ned()[None]
        bearing = world_bearing(w.yaws_rad()[None], g.yaw_rad)
        readings, det = cone_ranges(pos, bearing, g.half_fov_rad[:, None], g.range_m[:, None], g.enabled[:, None],
                                    mission.vehicle.frame_radius_m, cat.min_reading_m)
        shape = readings.shape
        readings, det = sonar_noise(readings, det, g.range_m[:, None], cat, rng.standard_normal(shape),
                                    rng.random(shape))
        force = swarm_force(g.ar_id, g.pa, g.pb, g.pc, readings, det, bearing, leader)
        accel = acceleration_command(force, g.mass_kg, sim.max_accel_mps2)[0]
        for v, a in zip(w.vehicles, accel):
            v.set_acceleration_target((a[0], a[1], 0.0))
        w.step(per_tick)
    return time.perf_counter() - t0, w


def evaluate_path(genome, mission, backend: str) -> float:
    """Wall seconds of `evaluate` for one run of the scenario on `backend` (one process)."""
    from spoc_fleet.evaluation import evaluate

    t0 = time.perf_counter()
    evaluate([genome], mission, repeats=1, seed=0, backend=backend, workers=1)
    return time.perf_counter() - t0


def controller_update_s(genome, mission, copters: int, updates: int = 20000) -> float:
    """Wall seconds per `FlightController.update` of `copters` hovering copters (the compiled step alone)."""
    w = World(genome, mission, n_copters=copters, seed=0, initial_positions_ned=formation(copters, mission))
    w.run_until(0.5)
    ctl, args = w.controller, (w._pos.copy(), w._vel.copy(), w._att.copy(), w._rates.copy(), w._feet.copy(), w.dt_s)
    best = float("inf")
    for _ in range(5):  # best of 5: the machine is shared
        t0 = time.perf_counter()
        for _ in range(updates // 5):
            ctl.update(*args)
        best = min(best, (time.perf_counter() - t0) / (updates // 5))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s of sim time instead of 60 s")
    ap.add_argument("--controller-only", action="store_true", help="only controller_update_us (and the yardstick)")
    args = ap.parse_args()
    mission = load_mission()
    genome = reference_genome("III")
    y0 = yardstick_evals_per_s()
    per_update_s = controller_update_s(genome, mission, mission.scenario.swarm_size)
    y1 = yardstick_evals_per_s()
    print(f"controller_update_us={per_update_s * 1e6:.2f} us  ({mission.scenario.swarm_size} copters, "
          f"FlightController.update, best of 5)")
    print(ratio_line(y0, y1, 1.0 / per_update_s, "controller updates/s"))
    if args.controller_only:
        return
    seconds = 10.0 if args.quick else mission.scenario.swarm_phase_s
    c = mission.scenario.swarm_size

    wall1, _ = swarm_phase(genome, mission, 1, seconds)
    wall7, w7 = swarm_phase(genome, mission, c, seconds)
    # the world's own cost: physics + controller only (no sensing/behaviour), 7 copters
    t0 = time.perf_counter()
    w7.step(int(round(seconds / w7.dt_s)))
    wall_world = time.perf_counter() - t0

    scenario = mission.with_changes(scenario={"swarm_phase_s": seconds})
    simulate([genome], scenario, [0])  # compile / warm up
    t0 = time.perf_counter()
    simulate([genome], scenario, [0])
    wall_batch = time.perf_counter() - t0

    print(f"# machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"python {platform.python_version()}; {seconds:g} s swarm phase, 200 Hz JSBSim world, 10 Hz sensing")
    print(f"jsbsim_rtf_1={seconds / wall1:.1f} x  (1 copter)")
    print(f"jsbsim_world_only_rtf={seconds / wall_world:.1f} x  ({c} copters, physics + controller only)")
    print(f"batch_rtf={seconds / wall_batch:.1f} x  (batch simulator, one run of {c} copters, same scenario)")
    print(f"jsbsim_loop_rtf={seconds / wall7:.1f} x  ({c} copters, World.step loop; batch simulator "
          f"{seconds / wall_batch:.0f} x beside it)")

    from sim_bridge.jsbsim_backend import take_off

    takeoff_s = take_off(World(genome, mission, n_copters=c, seed=0), mission)  # sim time to the ready barrier
    evaluate_path(genome, scenario.with_changes(scenario={"swarm_phase_s": 3.0}), "jsbsim")  # warm up
    wall_eval = evaluate_path(genome, scenario, "jsbsim")
    evaluate_path(genome, scenario, "batch")  # warm up
    wall_beval = evaluate_path(genome, scenario, "batch")
    print(f"jsbsim_eval_total_rtf={(seconds + takeoff_s) / wall_eval:.1f} x  (take-off {takeoff_s:g} s + swarm phase "
          f"{seconds:g} s of sim time in {wall_eval:.2f} s wall)")
    print(f"batch_eval_rtf={seconds / wall_beval:.1f} x  (batch backend through evaluate, one run, same scenario)")
    print(f"jsbsim_rtf={seconds / wall_eval:.1f} x  ({c} copters, evaluate --backend jsbsim path, swarm-phase sim s "
          f"per wall s of the whole run incl. take-off; target >= 10; batch backend {seconds / wall_beval:.0f} x "
          f"beside it)")


if __name__ == "__main__":
    main()
