"""How fast the command lines start: `spoc-fleet --help` and friends against a bare `python -c 'import typer'`.

Each command runs as a fresh process (best of N wall times, as a user's shell starts it); the baseline is
the same interpreter importing only typer, measured in the same run, so the ratio carries over between
machines and loads. Prints, first: cli_help_ratio_to_typer=<x>  (target: <= 2)
Usage: python bench/cli_startup.py [--runs 9]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from yardstick_ref import ratio_line, yardstick_evals_per_s  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def best_wall_s(argv: list[str], runs: int) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        r = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
        best = min(best, time.perf_counter() - t0)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} failed: {r.stderr.decode()[-1000:]}")
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args()
    py = sys.executable
    tmp = Path(tempfile.mkdtemp(prefix="bench-cli-"))
    cases = {  # name -> argv of run i (genome new refuses to overwrite: a fresh output file each run)
        "spoc-fleet --help": lambda i: ["-m", "spoc_fleet", "--help"],
        "spoc-fleet agent --help": lambda i: ["-m", "spoc_fleet", "agent", "--help"],
        "spoc-fleet genome new --reference": lambda i: ["-m", "spoc_fleet", "genome", "new", "--reference", "-o",
                                                        str(tmp / f"g{i}.json")],
        "spoc-fleet fleet check": lambda i: ["-m", "spoc_fleet", "fleet", "check", "missions/fleets/finken.toml"],
        "spoc-export --help": lambda i: ["-c", "from genome_export.cli import main; main(['--help'])"],
    }
    y0 = yardstick_evals_per_s()
    typer_s = best_wall_s([py, "-c", "import typer"], args.runs)
    results = {name: min(best_wall_s([py, *argv(i)], 1) for i in range(args.runs)) for name, argv in cases.items()}
    pass_s = best_wall_s([py, "-c", "pass"], args.runs)
    y1 = yardstick_evals_per_s()
    help_s = results["spoc-fleet --help"]
    print(f"cli_help_ratio_to_typer={help_s / typer_s:.2f}  (spoc-fleet --help {help_s * 1e3:.0f} ms, python -c "
          f"'import typer' {typer_s * 1e3:.0f} ms, best of {args.runs}; target <= 2)")
    for name, s in results.items():
        if name != "spoc-fleet --help":
            print(f"  {name}: {s * 1e3:.0f} ms = {s / typer_s:.2f} x import typer")
    print(f"  python -c pass: {pass_s * 1e3:.0f} ms; {platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(ratio_line(y0, y1, 1.0 / help_s, "spoc-fleet --help start-ups per s"))


if __name__ == "__main__":
    main()
