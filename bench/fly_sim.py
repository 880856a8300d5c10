"""`spoc-fleet fly --sim` in lockstep: how fast speed 0 runs, and that one seed flies one flight under load.

Prints
  fly_sim_speed0_sim_per_wall=<x> x  sim seconds per wall second at --speed 0 (7 copters, 60 s phase; from the
                                     first tick to the record: take-off, swarm phase, landing)
  fly_sim_speed0_wall_s=<s> s        the whole command's wall time, process start-up included
  fly_sim_determinism_max_m=<m> m    max position difference of two runs of one seed (3 copters, 10 s, seed 5):
                                     speed 1 with two busy-loop processes hogging the CPU, and speed 0
  fly_sim_wall_s=<s> s               the main job (`fly --sim` defaults: 7 copters, 60 s, speed 1), with the
                                     agents' range-to-setpoint latency p50/p99
  ratio_to_yardstick=                the speed-0 ratio against the shared yardstick, run before and after
Usage: python bench/fly_sim.py [--quick]   (--quick: 3 copters, 10 s for the speed-0 figure too)
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ratio_line, yardstick_evals_per_s  # noqa: E402


def fly(out: Path, speed: float, seed: int, extra: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--speed", str(speed), "--seed", str(seed),
                        "--out", str(out), *extra], capture_output=True, text=True, timeout=1800)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        raise SystemExit(f"fly failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return wall, json.loads((out / "summary.json").read_text())


def positions(out: Path) -> list[tuple[float, float, float]]:
    return [(float(r["north_m"]), float(r["east_m"]), float(r["down_m"])) for r in csv.DictReader(
        (out / "trajectory.csv").open())]


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-fly-"))
    y0 = yardstick_evals_per_s()
    big = ["--copters", "3", "--duration", "10"] if args.quick else []
    wall0, s0 = fly(tmp / "speed0", 0.0, 0, big)
    clock = s0["clock"]
    y1 = yardstick_evals_per_s()
    wall1, s1 = fly(tmp / "speed1", 1.0, 0, big)
    small = ["--copters", "3", "--duration", "10"]
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        wall_loaded, _ = fly(tmp / "loaded", 1.0, 5, small)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    wall_quiet, _ = fly(tmp / "quiet", 0.0, 5, small)
    a, b = positions(tmp / "loaded"), positions(tmp / "quiet")
    diff = max(max(abs(x - y) for x, y in zip(p, q)) for p, q in zip(a, b)) if len(a) == len(b) else float("inf")
    what = " ".join(big) or "defaults: 7 copters, 60 s"
    ctx = f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    print(f"fly_sim_speed0_sim_per_wall={clock['sim_per_wall']:.2f} x  (fly --sim --speed 0, {what}: {clock['sim_s']:.1f} "
          f"s of sim time in {clock['wall_s']:.1f} s wall from the first tick; {ctx})")
    print(f"fly_sim_speed0_wall_s={wall0:.1f} s  (the whole command, process start-up included)")
    lat = s1["latency"]
    print(f"fly_sim_wall_s={wall1:.1f} s  (fly --sim {what}, speed 1; target <= 150 s)  agent_latency_p50_ms="
          f"{lat['p50_ms']:.2f} ms  agent_latency_p99_ms={lat['p99_ms']:.2f} ms")
    print(f"fly_sim_determinism_max_m={diff:.3g} m  (3 copters, 10 s, seed 5: speed 1 under two busy loops "
          f"{wall_loaded:.1f} s wall vs speed 0 {wall_quiet:.1f} s wall; {len(a)} samples; target <= 0.01 m)")
    print(ratio_line(y0, y1, clock["sim_per_wall"], "speed-0 sim s per wall s"))


if __name__ == "__main__":
    main()
