"""Same seed, same flight? `fly --sim --arducopter` twice (3 copters, 15 s, --speed 0, --logs), compared frame state
by frame state from the world's own trace (sim_bridge.json_world --json-trace: 10 Hz from the first frame, boot
included), and with --busy once more at speed 1 under two busy loops against the first run.

Prints
  realfw_first_divergence_s=<s> s    first sim instant where any copter's state differs between the two runs
  realfw_motors_s=<a>/<b>            each run's sim time of the first motor output (the arming)
  realfw_swarm_s=<a>/<b>             each run's swarm phase start (summary.json start_sim_time_s)
  realfw_determinism_max_m=<m> m     max position difference of any copter over the swarm phase (same sim instants)
  busy_realfw_determinism_max_m=     the same, speed 1 under two busy loops against the first run (--busy)
  ratio_to_yardstick=                the flights' sim_per_wall against the shared yardstick (run before and after):
                                     how much machine the runs had
Usage: python bench/realfw_determinism.py [--busy] [--arducopter PATH] [--copters N] [--duration S] [--seed S]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ROOT, ratio_line, yardstick_evals_per_s  # noqa: E402

BIN = ROOT.parent / "shared" / "ardupilot" / "arducopter"
STATE = ("north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "roll_rad", "pitch_rad", "yaw_rad", "pwm_max_us")


def busy_loops(n: int = 2) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def fly(out: Path, speed: float, binary: Path, copters: int, duration: float, seed: int, busy: bool = False) -> Path:
    """One flight with --logs; returns its run folder. With `busy`, two busy loops run beside it (killed by PID)."""
    genome = ROOT / "missions" / "genomes" / "reference-ARIII.json"
    hogs = busy_loops() if busy else []
    try:
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--arducopter", str(binary),
                            "--genome", str(genome), "--copters", str(copters), "--duration", str(duration),
                            "--speed", str(speed), "--seed", str(seed), "--logs", "--out", str(out)],
                           capture_output=True, text=True, timeout=3600)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    if r.returncode != 0:
        raise SystemExit(f"fly failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    print(f"# {out.name}: speed {speed:g}{' + 2 busy loops' if busy else ''}, {time.monotonic() - t0:.0f} s wall, "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    return out


def trace(run: Path) -> dict:
    """{time_s: {copter: row}} of the run's world trace."""
    by_time = defaultdict(dict)
    for r in csv.DictReader((run / "logs" / "world-trace.csv").open()):
        by_time[r["time_s"]][int(r["copter"])] = r
    return by_time


def compare(a: Path, b: Path) -> dict:
    """First divergence (exact states, boot included), first motor output, swarm phase starts, and the largest
    position difference over run a's swarm phase at the same sim instants (both runs' traces)."""
    ta, tb = trace(a), trace(b)
    sa, sb = (json.loads((r / "summary.json").read_text()) for r in (a, b))
    times = sorted(set(ta) & set(tb), key=float)
    first = next(((float(t), c) for t in times for c in ta[t] if tb[t].get(c) is None
                  or any(ta[t][c][k] != tb[t][c][k] for k in STATE)), None)
    motors = [min((float(t) for t, rows in tr.items() for r in rows.values() if int(r["pwm_max_us"]) > 1100),
                  default=float("nan")) for tr in (ta, tb)]
    start, length = sa["start_sim_time_s"], sa["swarm_phase_s"]
    window = [t for t in times if start - 1e-6 <= float(t) <= start + length + 1e-6]
    diff = max((abs(float(ta[t][c][k]) - float(tb[t][c][k])) for t in window for c in ta[t] if c in tb[t]
                for k in ("north_m", "east_m", "down_m")), default=float("nan"))
    return {"first": first, "motors": motors, "swarm": (start, sb["start_sim_time_s"]), "max_m": diff,
            "samples": len(window), "sim_per_wall": (sa["clock"]["sim_per_wall"], sb["clock"]["sim_per_wall"])}


def report(c: dict, label: str = "") -> None:
    f = c["first"]
    print(f"{label}realfw_first_divergence_s={f[0] if f else float('nan'):.1f} s  (copter {f[1] if f else '-'}; "
          "nan = identical to the last sample)")
    print(f"{label}realfw_motors_s={c['motors'][0]:.3f}/{c['motors'][1]:.3f}")
    print(f"{label}realfw_swarm_s={c['swarm'][0]:.2f}/{c['swarm'][1]:.2f}")
    print(f"{label}realfw_determinism_max_m={c['max_m']:.4g} m  (every copter's position over the swarm phase, "
          f"{c['samples']} instants at 10 Hz; target <= 0.01 m)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--busy", action="store_true", help="also speed 1 under two busy loops against the first run")
    ap.add_argument("--arducopter", type=Path, default=Path(os.environ.get("SPOC_ARDUCOPTER", BIN)))
    ap.add_argument("--copters", type=int, default=3)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-realfw-det-"))
    load0 = os.getloadavg()[0]
    y0 = yardstick_evals_per_s()
    runs = [fly(tmp / "a", 0.0, args.arducopter, args.copters, args.duration, args.seed),
            fly(tmp / "b", 0.0, args.arducopter, args.copters, args.duration, args.seed)]
    if args.busy:
        runs.append(fly(tmp / "c", 1.0, args.arducopter, args.copters, args.duration, args.seed, busy=True))
    y1 = yardstick_evals_per_s()
    c = compare(runs[0], runs[1])
    report(c)
    rates = list(c["sim_per_wall"])
    if args.busy:
        cb = compare(runs[0], runs[2])
        report(cb, "busy_")
        rates.append(cb["sim_per_wall"][1])
    print(f"load={load0:.1f} before, {os.getloadavg()[0]:.1f} after (2 cores: {os.cpu_count()})")
    print(ratio_line(y0, y1, min(rates), "the slowest flight's sim_per_wall"))
    print(f"# runs: {tmp}")


if __name__ == "__main__":
    main()
