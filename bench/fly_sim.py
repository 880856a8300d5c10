"""The main job's wall time: `spoc-fleet fly --sim` with the defaults (7 copters, 60 s swarm phase, speed 1).

Prints `fly_sim_wall_s=<value> s`, the agents' range-to-setpoint latency p50/p99 in ms, and whether
`--speed 4` keeps the objectives inside the spread of speed-1 runs (same seeds).
Usage: python bench/fly_sim.py [--runs N] [--quick]   (--quick: 3 copters, 10 s)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def fly(out: Path, speed: float, seed: int, extra: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--speed", str(speed), "--seed", str(seed),
                        "--out", str(out), *extra], capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        raise SystemExit(f"fly failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return wall, json.loads((out / "summary.json").read_text())


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3, help="runs per speed for the spread")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    extra = ["--copters", "3", "--duration", "10"] if args.quick else []
    tmp = Path(tempfile.mkdtemp(prefix="bench-fly-"))
    res = {1.0: [], 4.0: []}
    walls = {1.0: [], 4.0: []}
    for speed in (1.0, 4.0):
        for seed in range(args.runs):
            wall, s = fly(tmp / f"s{speed:g}-{seed}", speed, seed, extra)
            walls[speed].append(wall)
            res[speed].append(s)
    first = res[1.0][0]
    print(f"fly_sim_wall_s={walls[1.0][0]:.1f} s  (spoc-fleet fly --sim {' '.join(extra) or 'defaults: 7 copters, 60 s'}"
          f", speed 1; {platform.machine()}, {os.cpu_count()} cores; target <= 150 s)")
    p50 = max(s["latency"]["p50_ms"] for s in res[1.0])
    p99 = max(s["latency"]["p99_ms"] for s in res[1.0])
    print(f"agent_latency_p50_ms={p50:.2f} ms  agent_latency_p99_ms={p99:.2f} ms  (worst of {args.runs} runs; "
          f"target p99 <= 20 ms)")
    print(f"speed_4_wall_s={walls[4.0][0]:.1f} s  ratio={walls[1.0][0] / walls[4.0][0]:.2f}x faster than speed 1")
    for key in ("aggregation", "motion", "cohesion"):
        one = [s["objectives"][key] for s in res[1.0]]
        four = [s["objectives"][key] for s in res[4.0]]
        lo, hi = min(one), max(one)
        inside = all(lo - 1e-9 <= v <= hi + 1e-9 for v in four)
        m4 = sum(four) / len(four)
        print(f"  {key}: speed 1 in [{lo:.3f}, {hi:.3f}], speed 4 {[round(v, 3) for v in four]} (mean {m4:.3f}) "
              f"{'inside' if lo <= m4 <= hi else 'OUTSIDE'} the speed-1 spread (every run inside: {inside})")
    print(f"collisions: speed 1 {[s['objectives']['collided'] for s in res[1.0]]}, "
          f"speed 4 {[s['objectives']['collided'] for s in res[4.0]]}; first run's folder {tmp / 's1-0'}")
    _ = first


if __name__ == "__main__":
    main()
