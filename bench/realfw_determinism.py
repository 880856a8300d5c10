"""Same seed, same flight? `fly --sim --arducopter` twice (3 copters, 15 s, --speed 0, --logs), compared frame state
by frame state from the world's own trace (sim_bridge.json_world --json-trace: 10 Hz from the first frame, boot
included), and once at speed 1 under two busy loops.

Prints
  realfw_first_divergence_s=<s> s    first sim instant where any copter's state differs between the two runs
  realfw_restart_s=<a>/<b>           each run's sim time of the firmwares' reboot (after the file's load)
  realfw_motors_s=<a>/<b>            each run's sim time of the first motor output (the arming)
  realfw_tick0_s=<a>/<b>             each run's sim time of lockstep tick 0 (every agent ready)
  realfw_spread_tick0_mm=<mm> mm     max position difference at the first lockstep tick (aligned by tick number)
  realfw_spread_max_m=<m> m          max position difference over the swarm phase (aligned by tick)
Usage: python bench/realfw_determinism.py [--busy] [--arducopter PATH]
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT.parent / "shared" / "ardupilot" / "arducopter"


def fly(out: Path, speed: float, binary: Path, busy: bool = False) -> Path:
    genome = ROOT / "missions" / "genomes" / "reference-ARIII.json"
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)] if busy else []
    try:
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "spoc_fleet", "fly", "--sim", "--arducopter", str(binary),
                            "--genome", str(genome), "--copters", "3", "--duration", "15", "--speed", str(speed),
                            "--seed", "5", "--logs", "--out", str(out)], capture_output=True, text=True, timeout=3600)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    if r.returncode != 0:
        raise SystemExit(f"fly failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    print(f"# {out.name}: {time.monotonic() - t0:.0f} s wall, load {os.getloadavg()[0]:.1f}", flush=True)
    return next(out.rglob("world-trace.csv"))


def load(path: Path):
    rows = list(csv.DictReader(path.open()))
    by_time = defaultdict(dict)
    for r in rows:
        by_time[r["time_s"]][int(r["copter"])] = r
    return rows, by_time


def events(rows) -> dict:
    restart = min((float(r["time_s"]) for r in rows if int(r["restarts"]) > 0), default=float("nan"))
    motors = min((float(r["time_s"]) for r in rows if int(r["pwm_max_us"]) > 1100), default=float("nan"))
    tick0 = min((float(r["time_s"]) for r in rows if int(r["tick"]) >= 0), default=float("nan"))
    return {"restart": restart, "motors": motors, "tick0": tick0}


def pos(r) -> tuple[float, float, float]:
    return float(r["north_m"]), float(r["east_m"]), float(r["down_m"])


def compare(a: Path, b: Path, label: str) -> None:
    ra, ta = load(a)
    rb, tb = load(b)
    first = None
    for t in sorted(set(ta) & set(tb), key=float):
        for c in ta[t]:
            x, y = ta[t][c], tb[t].get(c)
            if y is None or any(x[k] != y[k] for k in ("north_m", "east_m", "down_m", "yaw_rad", "pwm_max_us")):
                first = (float(t), c)
                break
        if first:
            break
    ea, eb = events(ra), events(rb)
    by_tick = lambda rows: {(int(r["tick"]), int(r["copter"])): pos(r) for r in rows if int(r["tick"]) >= 0}
    ka, kb = by_tick(ra), by_tick(rb)
    common = sorted(set(ka) & set(kb))
    d = {k: max(abs(p - q) for p, q in zip(ka[k], kb[k])) for k in common}
    first_tick = min((tick for tick, _c in d), default=None)  # the first lockstep sample (tick 0's own is boot's)
    at0 = max((v for (tick, _c), v in d.items() if tick == first_tick), default=float("nan"))
    mx = max(d.values(), default=float("nan"))
    print(f"{label}realfw_first_divergence_s={first[0] if first else float('nan'):.1f} s  (copter "
          f"{first[1] if first else '-'}; none = identical)")
    for k in ("restart", "motors", "tick0"):
        print(f"{label}realfw_{k}_s={ea[k]:.3f}/{eb[k]:.3f}")
    print(f"{label}realfw_spread_tick0_mm={at0 * 1000:.2f} mm  {label}realfw_spread_max_m={mx:.4g} m  "
          f"({len(common)} copter-ticks; target <= 0.01 m)")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--busy", action="store_true", help="also speed 1 under two busy loops against the first run")
    ap.add_argument("--arducopter", type=Path, default=Path(os.environ.get("SPOC_ARDUCOPTER", BIN)))
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-realfw-det-"))
    a = fly(tmp / "a", 0.0, args.arducopter)
    b = fly(tmp / "b", 0.0, args.arducopter)
    compare(a, b, "")
    if args.busy:
        c = fly(tmp / "c", 1.0, args.arducopter, busy=True)
        compare(a, c, "busy_")
    print(f"# traces: {tmp}")


if __name__ == "__main__":
    main()
