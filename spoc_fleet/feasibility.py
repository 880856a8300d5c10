"""Can any genome fly *cohesive flight* in the thesis model? The feasibility study of docs/evolution.md, regenerated.

`python -m spoc_fleet.feasibility [--repeats 8] [--docs docs]` measures, on the batch backend and the shipped
mission with the leader force set to 1 N (shipped), 0.3 N and 0.2 N (the thesis's aggregation scale,
docs/fidelity.md): the success rate of SPOC's random initial genomes and of a grid of hand-structured genomes
(evenly spaced sensors x AR function x gains), the best of them again over 31 fresh runs, an ablation of the
model elements on one genome, and the stability bound of the delayed acceleration loop. It writes the tables
between the markers in docs/evolution.md, a flight-path figure and docs/figures/cohesive-feasibility.json.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from .core.behaviour import AR_FUNCTIONS
from .core.genome import Genome, Sensor, random_genome, reference_genome
from .core.mission import Mission, apply_settings, load_mission
from .evaluation import run_seed
from .fidelity import CALM, write_between_markers

LEADER_FORCES_N = (1.0, 0.3, 0.2)
VALIDATION_REPEATS = 31
# the genome of the ablation: AR I, 16 evenly spaced 45 deg sensors of 7.65 m, Pa 0.2, equilibrium 2.5 m
ABLATION_GENOME = ("I", 16, 45.0, 7.65, 0.2, 2.5)
# the clean model of docs/fidelity.md, but with the thesis's acceleration control kept
CLEAN_ACCEL = ["simulator.sensing=true-neighbours", "simulator.latency_s=0", "simulator.response_lag_s=0", *CALM]


def stability_bound_n_per_m(latency_s: float, lag_s: float, drag_per_s: float, mass_kg: float,
                            damping_n_s_per_m: float = 0.0) -> float:
    """The largest total stiffness k [N/m] (sum of dF/dr over a copter's readings) for which one copter held by
    a spring is stable in the thesis model: force/mass is an acceleration command, delayed by `latency_s`,
    followed through a first-order lag `lag_s`, with linear drag; the genome's damping c subtracts c x velocity
    from the force. Open loop L(s) = (k + c s) e^(-s latency) / (m (1 + s lag) s (s + drag)); k_max is the
    largest k whose gain margin exceeds 1 (the loop's phase falls through -180 deg once). Without damping that is
    |1/L| at the phase crossover; with it, a bisection on k. inf when the loop has no delay; 0 when the damping
    alone is unstable."""
    from scipy.optimize import brentq

    if latency_s <= 0 and lag_s <= 0:
        return math.inf
    c, m = damping_n_s_per_m, mass_kg

    def crossover(k):  # the phase crossover of L for stiffness k (the phase of k + c s depends on k)
        def phase_excess(w):
            return w * latency_s + math.atan(w * lag_s) + math.atan(w / drag_per_s) - math.pi / 2 - math.atan2(c * w, k)
        return brentq(phase_excess, 1e-9, 1e4)

    def gain_margin(k):
        w = crossover(k)
        return m * math.sqrt(1 + (w * lag_s) ** 2) * w * math.sqrt(w * w + drag_per_s ** 2) / math.hypot(k, c * w)

    if c == 0:
        return gain_margin(1.0)  # |L| is linear in k at a k-independent crossover
    if gain_margin(1e-9) <= 1:
        return 0.0
    lo, hi = 1e-9, 1.0
    while gain_margin(hi) > 1:
        lo, hi = hi, 2 * hi
    return brentq(lambda k: gain_margin(k) - 1, lo, hi)


def uniform_genome(ar: str, n: int, fov_deg: float, range_m: float, pa: float, shape: float) -> Genome:
    """n evenly spaced sensors; `shape` is the pair equilibrium in metres for AR I (Pb = Pa d^2) and II (Pb = Pa d),
    the ratio Pb/Pa for AR III (whose equilibrium is the mission's comfort distance)."""
    pb = pa * shape * shape if ar == "I" else pa * shape
    sensors = tuple(Sensor(yaw_rad=2 * math.pi * (i + 0.01) / n, fov_deg=fov_deg, range_m=range_m) for i in range(n))
    return Genome(ar_function=ar, pa=pa, pb=pb, sensors=sensors,
                  meta={"origin": f"uniform AR{ar} n={n} fov={fov_deg:g} range={range_m:g} pa={pa:g} shape={shape:g}",
                        "family": {"ar": ar, "n": n, "fov_deg": fov_deg, "range_m": range_m, "pa": pa, "shape": shape}})


def structured_genomes(mission: Mission) -> list[Genome]:
    cat = mission.sensors
    out = []
    for n in (6, 8, 12, 16):
        for fov in (22.5, 45.0, min(80.0, cat.fov_deg_max)):
            for rng_m in (5.0, cat.range_m_max):
                for pa in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0):
                    for ar, shapes in (("I", (1.5, 2.5, 3.5)), ("II", (1.5, 2.5, 3.5)), ("III", (1.5, 3.0, 10.0))):
                        out += [uniform_genome(ar, n, fov, rng_m, pa, s) for s in shapes]
    return out


def random_genomes(mission: Mission, count: int, seed: int = 1) -> list[Genome]:
    """SPOC's initial individuals (all 16 sensors, genes uniform), AR genes in [0, 10] and [0, 1]."""
    rng = np.random.default_rng(seed)
    return [random_genome(rng, mission.sensors, AR_FUNCTIONS[i % 3], (10.0, 1.0)[(i // 3) % 2]) for i in range(count)]


def success_rates(genomes: list[Genome], mission: Mission, repeats: int, seed: int = 0, chunk: int = 400):
    """(G, repeats) success and collision flags, common seeds; in chunks so memory stays small."""
    from sim_bridge.batch.simulator import simulate

    seeds = [run_seed(seed, r) for r in range(repeats)]
    ok = np.zeros((len(genomes), repeats), bool)
    col = np.zeros((len(genomes), repeats), bool)
    for a in range(0, len(genomes), chunk):
        part = genomes[a:a + chunk]
        res = simulate([g for g in part for _ in range(repeats)], mission, seeds * len(part))
        ok[a:a + len(part)] = res.objectives.success.reshape(len(part), repeats)
        col[a:a + len(part)] = res.collided.reshape(len(part), repeats)
    return ok, col


def survey(mission: Mission, genomes: list[Genome], repeats: int) -> dict:
    ok, col = success_rates(genomes, mission, repeats)
    rate = ok.mean(axis=1)
    order = np.argsort(-(rate + 1e-3 * (1 - col.mean(axis=1))), kind="stable")
    best = [genomes[i] for i in order[:5]]
    vok, vcol = success_rates(best, mission, VALIDATION_REPEATS, seed=999)
    return {"genomes": len(genomes), "runs": int(ok.size), "with_any_success": int((rate > 0).sum()),
            "best_rate": float(rate.max()), "collision_rate": float(col.mean()),
            "best": [{"origin": g.meta.get("origin", ""), "screen_rate": float(rate[i]),
                      "rate_31": float(vok[k].mean()), "collision_rate_31": float(vcol[k].mean()),
                      "genome": json.loads(g.to_json())}
                     for k, (g, i) in enumerate(zip(best, order[:5]))]}


def race(mission: Mission, start: dict, rounds: int, seed: int = 1, candidates: int = 300) -> list[dict]:
    """A local racing search over the structured family around `start` (uniform_genome's arguments): per
    round `candidates` neighbours screened over 8 runs, the best 30 raced over 16 more, the best 6 over 31 fresh
    runs; the next round is centred on the best of those. Returns each round's best and its 31-run rate."""
    rng = np.random.default_rng(seed)
    centre, out = dict(start), []
    for rnd in range(rounds):
        cands = [centre]
        for _ in range(candidates - 1):
            c = dict(centre, pa=float(centre["pa"] * math.exp(rng.normal(0, 0.5))),
                     shape=float(max(0.8, centre["shape"] + rng.normal(0, 0.5))),
                     fov_deg=float(np.clip(centre["fov_deg"] + rng.normal(0, 15), mission.sensors.fov_deg_min,
                                           mission.sensors.fov_deg_max)),
                     range_m=float(np.clip(centre["range_m"] + rng.normal(0, 1), mission.sensors.range_m_min,
                                           mission.sensors.range_m_max)),
                     n=int(np.clip(centre["n"] + rng.integers(-2, 3), 4, mission.sensors.max_sensors)))
            if rng.random() < 0.1:
                c["ar"] = str(rng.choice(AR_FUNCTIONS))
            cands.append(c)
        gs = [uniform_genome(**c) for c in cands]
        ok, _ = success_rates(gs, mission, 8, seed=1000 + rnd)
        top = np.argsort(-ok.mean(axis=1), kind="stable")[:30]
        ok2, _ = success_rates([gs[i] for i in top], mission, 16, seed=2000 + rnd)
        top2 = top[np.argsort(-(ok[top].sum(axis=1) + ok2.sum(axis=1)), kind="stable")[:6]]
        ok3, _ = success_rates([gs[i] for i in top2], mission, VALIDATION_REPEATS, seed=999)
        b = int(np.argmax(ok3.mean(axis=1)))
        centre = cands[top2[b]]
        out.append({"round": rnd, "best": dict(centre), "rate_31": float(ok3[b].mean()),
                    "runs": int(ok.size + ok2.size + ok3.size)})
        print(f"race round {rnd}: {out[-1]}", flush=True)
    return out


ABLATION = [
    ("clean model with acceleration control (true neighbours, no latency, lag, noise, gusts)", CLEAN_ACCEL),
    ("+ latency 0.1 s", [s for s in CLEAN_ACCEL if s != "simulator.latency_s=0"]),
    ("+ response lag 0.3 s", [s for s in CLEAN_ACCEL if s != "simulator.response_lag_s=0"]),
    ("+ cone sensing", [s for s in CLEAN_ACCEL if s != "simulator.sensing=true-neighbours"]),
    ("+ sonar noise, dropouts and gusts", [s for s in CLEAN_ACCEL if s not in CALM]),
    ("thesis model (the shipped mission)", []),
    ("thesis model, velocity instead of acceleration control", ["simulator.control=velocity"]),
]


def ablation(mission: Mission, force_n: float, repeats: int) -> list[dict]:
    g = uniform_genome(*ABLATION_GENOME)
    rows = []
    for label, settings in ABLATION:
        m = apply_settings(mission, [f"scenario.leader_force_n={force_n}", *settings])
        ok, col = success_rates([g], m, repeats, seed=999)
        rows.append({"label": label, "set": settings, "success_rate": float(ok.mean()),
                     "collision_rate": float(col.mean())})
    return rows


def paths_figure(mission: Mission, path: Path) -> None:
    from sim_bridge.batch.simulator import simulate

    from .plots import plot_paths

    g = uniform_genome(*ABLATION_GENOME)
    cases = [("AR III reference, thesis model, 1 N", reference_genome("III"), mission.model_copy()),
             ("AR I uniform (ablation genome), thesis model, 0.3 N", g,
              apply_settings(mission, ["scenario.leader_force_n=0.3"])),
             ("same genome, no latency or lag, 0.3 N", g,
              apply_settings(mission, ["scenario.leader_force_n=0.3", "simulator.latency_s=0",
                                       "simulator.response_lag_s=0"]))]
    runs, titles = [], []
    for title, genome, m in cases:
        r = simulate([genome], m, [run_seed(999, 0)])
        runs.append(r.positions_ned[0])
        titles.append(f"{title}: {'cohesive' if r.objectives.success[0] else 'not cohesive'}"
                      + (" (collision)" if r.collided[0] else ""))
    plot_paths(runs, path, titles, suptitle="cohesive flight: before / after the delays")


# ---- the damping gene (issue 24): what it buys -----------------------------------------------------------------
COHESIVE_GENOME = "cohesive-ARI"  # missions/genomes/, the genome fly --sim flies by default
DAMPING_GRID_N_S_PER_M = (0.0, 0.3, 1.0, 2.0, 4.0)


def damping_grid(mission: Mission, repeats: int) -> list[dict]:
    """The structured family (AR I, II, III x 8/16 sensors x 45/80 deg x 7.65 m x Pa x shape) x each damping value
    of DAMPING_GRID_N_S_PER_M, `repeats` runs each: per damping, how many genomes fly any / all runs cohesively."""
    base = [uniform_genome(ar, n, fov, mission.sensors.range_m_max, pa, sh)
            for ar, shapes in (("I", (1.5, 2.5, 3.5)), ("II", (1.5, 2.5, 3.5)), ("III", (1.5, 3.0, 10.0)))
            for n in (8, 16) for fov in (45.0, min(80.0, mission.sensors.fov_deg_max))
            for pa in (0.02, 0.05, 0.1, 0.2, 0.5) for sh in shapes]
    rows = []
    for c in DAMPING_GRID_N_S_PER_M:
        ok, col = success_rates([g.model_copy(update={"damping_n_s_per_m": c}) for g in base], mission, repeats)
        rate = ok.mean(axis=1)
        rows.append({"damping_n_s_per_m": c, "genomes": len(base), "with_any_success": int((rate > 0).sum()),
                     "all_cohesive": int((rate == 1).sum()), "best_rate": float(rate.max()),
                     "collision_rate": float(col.mean())})
    return rows


def damping_ablation(mission: Mission, repeats: int = VALIDATION_REPEATS) -> list[dict]:
    """One behaviour term or setting at a time on the shipped cohesive genome (1 N, the shipped mission), `repeats`
    runs each (seeds run_seed(999, k)): success rate, collision rate, and the margins of the criterion (the
    largest distance to the centre in the window against the radius, the least centre travel against its minimum)."""
    from sim_bridge.batch.simulator import simulate

    from .core.genome import default_genome_path, load_genome

    g = load_genome(default_genome_path())
    ref = reference_genome("III")
    c = g.damping_n_s_per_m
    cases = [(f"shipped cohesive genome (damping {c:g} N s/m)", g, []),
             ("the same without damping (the thesis's pure AR behaviour)", g.model_copy(update={"damping_n_s_per_m": 0.0}), []),
             *[(f"the same, damping {d:g} N s/m", g.model_copy(update={"damping_n_s_per_m": d}), [])
               for d in (0.3, 0.6, 0.8, 1.2, 2.0)],
             ("without damping, latency and lag removed", g.model_copy(update={"damping_n_s_per_m": 0.0}),
              ["simulator.latency_s=0", "simulator.response_lag_s=0"]),
             ("its genes and damping on the reference's sensors (16 x 22.5 deg, 7 m)",
              g.model_copy(update={"sensors": reference_genome("I").sensors}), []),
             (f"the AR III reference with damping {c:g} N s/m", ref.model_copy(update={"damping_n_s_per_m": c}), []),
             ("the AR III reference (thesis)", ref, [])]
    heading = np.array([math.cos(math.radians(mission.scenario.leader_heading_deg)),
                        math.sin(math.radians(mission.scenario.leader_heading_deg))])
    w = mission.scenario.objective_window
    rows = []
    for label, genome, settings in cases:
        m = apply_settings(mission, settings)
        r = simulate([genome] * repeats, m, [run_seed(999, k) for k in range(repeats)])
        pos = r.positions_ned[..., :2]
        centre = pos.mean(axis=2)
        spread = np.linalg.norm(pos[:, -w:] - centre[:, -w:, None], axis=-1).max(axis=(1, 2))
        travel = (centre[:, -1] - centre[:, 0]) @ heading
        rows.append({"label": label, "set": settings, "success_rate": float(r.objectives.success.mean()),
                     "collision_rate": float(r.collided.mean()), "spread_max_m": float(np.median(spread)),
                     "travel_min_m": float(np.median(travel))})
    return rows


def damping_paths_figure(mission: Mission, path: Path) -> None:
    """Before / after: the thesis's reference, the cohesive genome without its damping, the cohesive genome (1 N)."""
    from sim_bridge.batch.simulator import simulate

    from .core.genome import default_genome_path, load_genome
    from .plots import plot_paths

    g = load_genome(default_genome_path())
    cases = [("AR III reference (thesis), 1 N", reference_genome("III")),
             ("cohesive genome without damping, 1 N", g.model_copy(update={"damping_n_s_per_m": 0.0})),
             (f"cohesive genome, damping {g.damping_n_s_per_m:g} N s/m, 1 N", g)]
    runs, titles = [], []
    for title, genome in cases:
        r = simulate([genome], mission, [run_seed(999, 0)])
        runs.append(r.positions_ned[0])
        titles.append(f"{title}: {'cohesive' if r.objectives.success[0] else 'not cohesive'}"
                      + (" (collision)" if r.collided[0] else ""))
    plot_paths(runs, path, titles, suptitle="cohesive flight: before / after the damping gene (batch, seed 0)")


def damping_markdown(result: dict) -> str:
    sb = result["stability_bound_by_damping"]
    lines = ["Stability bound of the delayed loop (the model of the table above) by damping: total stiffness k < "
             + ", ".join(f"**{r['k_max_n_per_m']:.2f}** N/m at {r['damping_n_s_per_m']:g}" for r in sb) + " N s/m.",
             "", f"The structured family x damping, leader 1 N, {result['grid_repeats']} runs per genome:", "",
             "| damping [N s/m] | genomes | with any cohesive run | cohesive in every run | best rate | collision rate |",
             "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['damping_n_s_per_m']:g} | {r['genomes']} | {r['with_any_success']} | {r['all_cohesive']} | "
              f"{100 * r['best_rate']:.0f} % | {100 * r['collision_rate']:.0f} % |" for r in result["grid"]]
    lines += ["", f"Ablation on the shipped genome, leader 1 N, {VALIDATION_REPEATS} runs each (median of the runs: the "
                  "largest distance to the centre in the window, radius 7 m; the centre's travel, at least 7 m):", "",
              "| genome / model | success rate | collision rate | spread [m] | centre travel [m] |",
              "| --- | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['label']}{' (' + ', '.join(r['set']) + ')' if r['set'] else ''} | {100 * r['success_rate']:.0f} % | "
              f"{100 * r['collision_rate']:.0f} % | {r['spread_max_m']:.1f} | {r['travel_min_m']:.1f} |"
              for r in result["ablation"]]
    return "\n".join(lines) + "\n"


def damping_study(mission: Mission, docs: Path, repeats: int) -> dict:
    """The damping part of the study: bound, grid, ablation, figure; tables into docs/evolution.md."""
    sim = mission.simulator
    mass = reference_genome("I").mass_kg(mission.vehicle, mission.sensors)
    result = {"grid_repeats": repeats,
              "stability_bound_by_damping": [
                  {"damping_n_s_per_m": c, "k_max_n_per_m": stability_bound_n_per_m(
                      sim.latency_s, sim.response_lag_s, sim.drag_per_s, mass, c)} for c in (0.0, 0.3, 1.0, 2.0)],
              "grid": damping_grid(mission, repeats), "ablation": damping_ablation(mission)}
    damping_paths_figure(mission, docs / "figures" / "cohesive-damping-paths.png")
    write_between_markers(docs / "evolution.md", "cohesive-damping", damping_markdown(result))
    (docs / "figures" / "cohesive-damping.json").write_text(json.dumps(result), encoding="utf-8")
    return result


def tables_markdown(result: dict) -> str:
    lines = ["| leader force | genomes (runs each) | with any cohesive run | best screen rate | best of 5 over 31 "
             "fresh runs | collision rate (all runs) |", "| --- | --- | ---: | ---: | ---: | ---: |"]
    for f in LEADER_FORCES_N:
        for kind in ("random", "structured"):
            s = result["survey"][f"{f:g}"][kind]
            b31 = max(b["rate_31"] for b in s["best"])
            lines.append(f"| {f:g} N | {s['genomes']} {kind} ({result['repeats']}) | {s['with_any_success']} | "
                         f"{100 * s['best_rate']:.0f} % | {100 * b31:.0f} % | {100 * s['collision_rate']:.0f} % |")
    lines += ["", f"Ablation, one genome ({result['ablation_genome']}), {VALIDATION_REPEATS} runs, leader 0.3 N:", "",
              "| model | success rate | collision rate |", "| --- | ---: | ---: |"]
    lines += [f"| {r['label']} | {100 * r['success_rate']:.0f} % | "
              f"{100 * r['collision_rate']:.0f} % |" for r in result["ablation"]]
    if result.get("race", {}).get("rounds"):
        rr = result["race"]["rounds"]
        lines += ["", f"Local racing search at 0.2 N from the best structured genome ({len(rr)} rounds, "
                      f"{sum(r['runs'] for r in rr)} runs): best over 31 fresh runs per round "
                      + ", ".join(f"{100 * r['rate_31']:.0f} %" for r in rr) + "."]
    sb = result["stability_bound"]
    lines += ["", f"Stability bound of the delayed acceleration loop (latency {sb['latency_s']} s, lag "
                  f"{sb['lag_s']} s, drag {sb['drag_per_s']} /s, {sb['mass_kg']:.3f} kg): total stiffness "
                  f"k < **{sb['k_max_n_per_m']:.2f} N/m** per copter (without latency {sb['no_latency']:.2f}, "
                  f"without lag {sb['no_lag']:.2f} N/m)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=8, help="screening runs per genome (the best 5 get 31 more)")
    ap.add_argument("--random", type=int, default=300, help="random genomes per leader force")
    ap.add_argument("--race", type=int, default=4, help="rounds of the local racing search at 0.2 N (0: none)")
    ap.add_argument("--docs", type=Path, default=Path(__file__).resolve().parent.parent / "docs")
    ap.add_argument("--mission", type=Path, default=None, help="mission file (default: the shipped thesis mission)")
    ap.add_argument("--damping-only", action="store_true", help="only the damping gene's part (about a minute)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.random < 1:
        raise SystemExit("--repeats and --random must be at least 1")
    doc = args.docs / "evolution.md"
    if not doc.exists():
        raise SystemExit(f"{doc} does not exist")
    mission = load_mission(args.mission)
    t0 = time.perf_counter()
    damping_study(mission, args.docs, args.repeats)
    print(f"wrote the damping tables of {doc} and {args.docs / 'figures' / 'cohesive-damping-paths.png'}", flush=True)
    if args.damping_only:
        return
    sim = mission.simulator
    mass = reference_genome("I").mass_kg(mission.vehicle, mission.sensors)
    result = {"schema": "spoc.cohesive-feasibility/1", "repeats": args.repeats,
              "mission": str(args.mission or "thesis-aggregation"), "cohesive_radius_m": mission.cohesive_radius_m,
              "ablation_genome": uniform_genome(*ABLATION_GENOME).meta["origin"],
              "stability_bound": {"latency_s": sim.latency_s, "lag_s": sim.response_lag_s,
                                  "drag_per_s": sim.drag_per_s, "mass_kg": mass,
                                  "k_max_n_per_m": stability_bound_n_per_m(sim.latency_s, sim.response_lag_s,
                                                                           sim.drag_per_s, mass),
                                  "no_latency": stability_bound_n_per_m(0, sim.response_lag_s, sim.drag_per_s, mass),
                                  "no_lag": stability_bound_n_per_m(sim.latency_s, 0, sim.drag_per_s, mass)},
              "survey": {}}
    structured = structured_genomes(mission)
    randoms = random_genomes(mission, args.random)
    for f in LEADER_FORCES_N:
        m = apply_settings(mission, [f"scenario.leader_force_n={f}"])
        result["survey"][f"{f:g}"] = {"random": survey(m, randoms, args.repeats),
                                      "structured": survey(m, structured, args.repeats)}
        print(f"{f:g} N: " + json.dumps({k: {x: v[x] for x in ("with_any_success", "best_rate")}
                                          for k, v in result["survey"][f"{f:g}"].items()}), flush=True)
    result["ablation"] = ablation(mission, 0.3, VALIDATION_REPEATS)
    best02 = max(result["survey"]["0.2"]["structured"]["best"], key=lambda b: b["rate_31"])
    start = best02["genome"]["meta"]["family"]
    result["race"] = {"leader_force_n": 0.2, "start": start,
                      "rounds": race(apply_settings(mission, ["scenario.leader_force_n=0.2"]), start, args.race)}
    figs = args.docs / "figures"
    paths_figure(mission, figs / "cohesive-paths.png")
    write_between_markers(doc, "cohesive-feasibility", tables_markdown(result))
    result["machine"] = f"{platform.machine()}, Python {platform.python_version()}"
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    (figs / "cohesive-feasibility.json").write_text(json.dumps(result), encoding="utf-8")
    print(f"wrote {doc}, {figs / 'cohesive-paths.png'}, {figs / 'cohesive-feasibility.json'} "
          f"in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
