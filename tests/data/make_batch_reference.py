"""Write tests/data/batch_reference.json: the batch simulator's objectives over 200 seeds for four genomes,
and calm (noise-free) 3 s trajectories, as a fixed reference for tests/test_batch_reference.py.

It was run once at commit e1a239a, on the per-tick simulator (numpy orchestration, up-front
`numpy.random.Generator` draws) that the compiled episode replaced; the test checks that the compiled
episode's objectives agree with these in distribution (two-sample KS) and its calm trajectories match.
Run from the repository root: python tests/data/make_batch_reference.py
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np

from sim_bridge.batch import simulate
from spoc_fleet.evaluation import run_seed
from spoc_fleet.core.genome import random_genome, reference_genome
from spoc_fleet.core.mission import load_mission

OUT = Path(__file__).with_name("batch_reference.json")
SEEDS = 200
REFERENCE_SEED = 12345


def reference_genomes(mission):
    """Four kinds of swarm: always colliding (reference III), half colliding (random III), tight and colliding
    (random I, aggregation ~16), never colliding (random II)."""
    def rand(seed, ar, init):
        return random_genome(np.random.default_rng(seed), mission.sensors, ar, init)

    return {"reference_III": reference_genome("III"), "random_III": rand(5, "III", 25.0),
            "random_I": rand(12, "I", 10.0), "random_II": rand(1, "II", 25.0)}


CALM = {"simulator": {"gust_accel_sd_mps2": 0.0}, "scenario": {"swarm_phase_s": 3.0},
        "sensors": {"noise_sd_m": 0.0, "noise_sd_fraction": 0.0, "dropout_probability": 0.0}}


def main():
    mission = load_mission()
    seeds = [run_seed(REFERENCE_SEED, r) for r in range(SEEDS)]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"schema": "spoc.test-batch-reference/1", "commit": commit, "seed": REFERENCE_SEED, "runs": SEEDS,
           "calm_changes": CALM, "genomes": {}}
    for name, g in reference_genomes(mission).items():
        o = simulate([g] * SEEDS, mission, seeds).objectives
        c = simulate([g], mission.with_changes(**CALM), [0])
        out["genomes"][name] = {
            "genome": json.loads(g.to_json()),
            "aggregation": o.aggregation.tolist(), "motion": o.motion.tolist(), "cohesion": o.cohesion.tolist(),
            "collided": o.collided.astype(int).tolist(),
            "calm_3s_positions_ne": c.positions_ned[0, :, :, :2].round(9).tolist(),
        }
        print(name, "collision rate", o.collided.mean(), "mean aggregation", o.aggregation.mean())
    OUT.write_text(json.dumps(out, separators=(",", ":")) + "\n")
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
