"""Wall time of the SPOC thesis main campaign (section 6.3) on this machine, batch backend.

18 experiments x 150 generations x population 10 (27,000 evaluations of 5-7 copters, 60 s of
sim time each), stepped in lockstep so each generation step is one vectorised batch per swarm
size, spread over all cores. Prints `campaign_wall_s=<value> s` (target: <= 900 s).

With `--generations G` it runs only G generations per experiment and prints the measured
`campaign_wall_s_partial` and the linear extrapolation `campaign_wall_s_extrapolated`, labelled.
Usage: python bench/campaign.py [--generations G] [--workers W] [--out DIR (kept for compare/report)]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from spoc_fleet.evolution.campaign import open_campaign, run_campaign
from spoc_fleet.evolution.distributed import Evaluator
from spoc_fleet.evolution.experiment import load_campaign

CAMPAIGN = Path(__file__).resolve().parent.parent / "missions" / "experiments" / "thesis-main.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=None, help="generations per experiment (default: the file's 150)")
    ap.add_argument("--workers", type=int, default=0, help="processes (0 = one per core)")
    ap.add_argument("--out", type=Path, default=None, help="keep the campaign folder here (must not exist)")
    args = ap.parse_args()
    camp = load_campaign(CAMPAIGN)
    full = camp.evolution.generations
    gens = args.generations or full
    tmp = None
    out = args.out
    if out is None:
        tmp = tempfile.mkdtemp(prefix="spoc-campaign-")
        out = Path(tmp) / "campaign"
    t0 = time.perf_counter()
    with Evaluator(workers=args.workers) as ev:
        runs = open_campaign(camp, out, resume=False, generations=gens)
        rows = run_campaign(runs, ev)
        where = ev.where
    wall = time.perf_counter() - t0
    for r in runs:
        r.archive.close()
    evals = sum(r["evaluations"] for r in rows)
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores ({where}), "
          f"Python {platform.python_version()}")
    print(f"# {len(rows)} experiments x {gens} generations x population {camp.evolution.population}: "
          f"{evals} evaluations, {evals / wall:.0f} evals/s")
    if gens == full:
        print(f"campaign_wall_s={wall:.1f} s")
    else:
        print(f"campaign_wall_s_partial={wall:.1f} s  (MEASURED, {gens} of {full} generations)")
        print(f"campaign_wall_s_extrapolated={wall * full / gens:.1f} s  (EXTRAPOLATED linearly to {full} generations)")
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        print(f"# campaign kept in {out}")


if __name__ == "__main__":
    main()
