"""Why the reference swarm collides: the ablation table and figures of docs/fidelity.md, regenerated.

`python -m spoc_fleet.fidelity [--repeats 31] [--docs docs]` simulates the thesis's reference individuals
(AR I, II, III; 5, 6, 7 copters) on the batch backend with each model element switched off or replaced
(the mission's model switches, `evaluate --set` spells them the same way), writes the table between the
markers in docs/fidelity.md, the figures to docs/figures/ and the numbers to docs/figures/fidelity.json.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .evaluation import run_seed
from .core.behaviour import AR_FUNCTIONS
from .core.genome import reference_genome
from .core.mission import Mission, apply_settings, load_mission

SIZES = (5, 6, 7)
ARS = AR_FUNCTIONS
CALM = ["sensors.noise_sd_m=0", "sensors.noise_sd_fraction=0", "sensors.dropout_probability=0",
        "simulator.gust_accel_sd_mps2=0"]
# the "clean" model: every element that could make copters overshoot or miss each other switched off
CLEAN = ["simulator.sensing=true-neighbours", "simulator.control=velocity", "simulator.latency_s=0",
         "simulator.response_lag_s=0", *CALM]


@dataclass(frozen=True)
class Variant:
    group: str
    label: str
    settings: tuple[str, ...]


VARIANTS = [
    Variant("off", "thesis model (the shipped mission)", ()),
    Variant("off", "true neighbours instead of cones (exact distance and bearing, no sonar noise)",
            ("simulator.sensing=true-neighbours",)),
    Variant("off", "reciprocal instead of one-directional cone sensing", ("simulator.reciprocal_sensing=true",)),
    Variant("off", "velocity instead of acceleration control", ("simulator.control=velocity",)),
    Variant("off", "no drag", ("simulator.drag_per_s=0",)),
    Variant("off", "no latency", ("simulator.latency_s=0",)),
    Variant("off", "no response lag", ("simulator.response_lag_s=0",)),
    Variant("off", "no sonar noise, dropouts or gusts", tuple(CALM)),
    Variant("off", "AR III repulsion held at its peak below it", ("simulator.ar3_short_range=held-at-peak",)),
    Variant("off", "no leader force", ("scenario.leader_force_n=0",)),
    Variant("off", "collision at 0.36 m (frames touch) instead of 0.45 m", ("vehicle.collision_distance_m=0.36",)),
    Variant("back", "analytical model: every copter sensed, velocity = force, no delays or noise",
            ("simulator.fidelity=ideal",)),
    Variant("back", "clean model: true neighbours, velocity control, no latency, lag, noise or gusts", tuple(CLEAN)),
    Variant("back", "+ cone sensing (one-directional, noise still off)", (*CLEAN, "simulator.sensing=cones")),
    Variant("back", "+ cone sensing, reciprocal", (*CLEAN, "simulator.sensing=cones",
                                                    "simulator.reciprocal_sensing=true")),
    Variant("back", "+ acceleration control (drag 0.25 /s)", (*CLEAN, "simulator.control=acceleration")),
    Variant("back", "+ acceleration control, drag 1 /s", (*CLEAN, "simulator.control=acceleration",
                                                          "simulator.drag_per_s=1")),
    Variant("back", "+ latency 0.1 s", (*CLEAN, "simulator.latency_s=0.1")),
    Variant("back", "+ response lag 0.3 s", (*CLEAN, "simulator.response_lag_s=0.3")),
    Variant("back", "+ sonar noise, dropouts and gusts", tuple(s for s in CLEAN if s not in CALM)),
    Variant("back", "+ leader force 0 (clean, no leader)", (*CLEAN, "scenario.leader_force_n=0")),
]
LEADER_FORCES_N = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
THESIS_AGGREGATION_OUTLIER = 800.0  # thesis 6.2, fig. 6.2 text: an outlier "with an aggregation quality of over 800"


def pair_distances(positions_ned: np.ndarray) -> np.ndarray:
    """(B, T, C, 3) -> (B, T, C, C) horizontal centre distances, inf on the diagonal."""
    p = positions_ned[..., :2]
    d = np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)
    c = d.shape[-1]
    d[..., np.arange(c), np.arange(c)] = np.inf
    return d


def measure(mission: Mission, settings, repeats: int) -> dict:
    """Collision rate, median first-collision time and closest approach of every reference at every size."""
    from sim_bridge.batch import simulate

    seeds = [run_seed(0, k) for k in range(repeats)]
    out = {}
    for c in SIZES:
        m = apply_settings(mission, [*settings, f"scenario.swarm_size={c}"])
        for ar in ARS:
            r = simulate([reference_genome(ar)] * repeats, m, seeds)
            dmin = pair_distances(r.positions_ned).min(axis=(1, 2, 3))
            t1 = r.first_collision_s[r.collided]
            out[f"AR{ar} {c}"] = {"collision_rate": float(r.collided.mean()),
                                  "first_collision_s": float(np.median(t1)) if t1.size else None,
                                  "closest_m": float(np.median(dmin)),
                                  "aggregation_median": float(np.median(r.objectives.aggregation))}
    return out


def _cell(res: dict, ar: str) -> str:
    rates = "/".join(f"{100 * res[f'AR{ar} {c}']['collision_rate']:.0f}" for c in SIZES)
    r7 = res[f"AR{ar} 7"]
    t1 = f"{r7['first_collision_s']:.1f} s" if r7["first_collision_s"] is not None else "–"
    return f"{rates} % · {t1} · {r7['closest_m']:.2f} m"


def table_markdown(rows: list[tuple[Variant, dict]], repeats: int) -> str:
    head = ("| model | AR I | AR II | AR III |\n| --- | --- | --- | --- |\n")
    lines = []
    for group, title in (("off", "**one element switched off or replaced** (from the thesis model)"),
                         ("back", "**one element added back** (to the clean model)")):
        lines.append(f"| {title} | | | |")
        for v, res in rows:
            if v.group == group:
                sets = " ".join(f"`{s}`" for s in v.settings if s not in (CLEAN if group == "back" else ())) \
                    or ("–" if group == "off" else "")
                lines.append(f"| {v.label} {sets} | " + " | ".join(_cell(res, ar) for ar in ARS) + " |")
    note = (f"\nEach cell: collision rate at 5/6/7 copters · median first collision at 7 copters (of the runs that "
            f"collide) · median closest approach of two centres at 7 copters; {repeats} runs each (seeds "
            f"`run_seed(0, k)`), 60 s, batch backend.\n")
    return head + "\n".join(lines) + "\n" + note


def pair_trace(mission: Mission, ar: str = "III", swarm_size: int = 7, seed_index: int = 0):
    """The first colliding pair of one reference run: times, centre distance, and the swarm force each of the two
    copters would sense along the line to the other (noise-free readings at the recorded positions, no leader force)."""
    from sim_bridge.batch import simulate
    from .core.behaviour import swarm_force
    from .core.episode import collisions, sense
    from .core.genome import genome_arrays
    from .core.sensing import true_neighbours

    m = mission.with_changes(scenario={"swarm_size": swarm_size})
    g = reference_genome(ar)
    r = simulate([g], m, [run_seed(0, seed_index)])
    pos = r.positions_ned[0]
    d = pair_distances(pos)
    hit = collisions(pos, m)
    k = int(np.argmax(hit)) if hit.any() else int(np.argmin(d.min(axis=(1, 2))))
    i, j = np.unravel_index(np.argmin(d[k]), d[k].shape)
    ga = genome_arrays([g], m)
    yaw = np.full((pos.shape[0], swarm_size), math.radians(m.scenario.initial_yaw_deg))
    if m.simulator.sensing == "true-neighbours":  # as the batch simulator senses in that model
        rd, det, syaw = true_neighbours(pos, yaw)
        det = det & (rd < np.where(ga.enabled, ga.range_m, 0.0).max())
        bearing = yaw[..., None] + syaw
    else:
        rd, det, bearing = sense(pos, yaw, ga, m)  # noise-free, at the recorded positions
    t = pos.shape[0]
    rep = lambda x: np.repeat(x, t)  # noqa: E731 - one genome, every sample
    force = swarm_force(rep(ga.ar_id), rep(ga.pa), rep(ga.pb), rep(ga.pc), rd, det, bearing)  # (T, C, 2), no leader
    u = pos[:, j, :2] - pos[:, i, :2]
    u /= np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
    toward_i = (force[:, i] * u).sum(-1)  # + pulls i towards j
    toward_j = (force[:, j] * -u).sum(-1)
    return {"times_s": r.times_s, "distance_m": d[:, i, j], "force_i_n": toward_i, "force_j_n": toward_j,
            "pair": (int(i), int(j)), "first_collision_s": float(r.first_collision_s[0]),
            "collision_distance_m": m.vehicle.collision_distance_m, "mass_kg": g.mass_kg(m.vehicle, m.sensors)}


def plot_pair(traces: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(traces), figsize=(5.5 * len(traces), 6.5), sharex=True, squeeze=False)
    for col, (title, tr) in enumerate(traces.items()):
        end = tr["first_collision_s"] + 3 if math.isfinite(tr["first_collision_s"]) else 12.0
        sel = tr["times_s"] <= end
        t = tr["times_s"][sel]
        ax = axes[0, col]
        ax.plot(t, tr["distance_m"][sel], color="k", label=f"copters {tr['pair'][0]} and {tr['pair'][1]}")
        ax.axhline(tr["collision_distance_m"], color="r", ls="--", lw=1, label="collision distance")
        ax.axhline(3.5, color="g", ls=":", lw=1, label="comfort distance (AR III)")
        if math.isfinite(tr["first_collision_s"]):
            for a in axes[:, col]:
                a.axvline(tr["first_collision_s"], color="r", lw=0.8, alpha=0.6)
        ax.set_ylabel("centre distance [m]")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=8)
        ax = axes[1, col]
        ax.plot(t, tr["force_i_n"][sel], label=f"on copter {tr['pair'][0]}")
        ax.plot(t, tr["force_j_n"][sel], label=f"on copter {tr['pair'][1]}")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel("swarm force towards the other [N]\n(+ attracts, − repels)")
        ax.set_xlabel("swarm phase [s]")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def leader_scale(mission: Mission, repeats: int) -> dict:
    """Aggregation of the references (6 and 7 copters) for each leader force, with the thesis's scale beside it."""
    from sim_bridge.batch import simulate

    seeds = [run_seed(0, k) for k in range(repeats)]
    out = {}
    for f in LEADER_FORCES_N:
        for c in (6, 7):
            m = apply_settings(mission, [f"scenario.leader_force_n={f}", f"scenario.swarm_size={c}"])
            for ar in ARS:
                r = simulate([reference_genome(ar)] * repeats, m, seeds)
                lead = np.linalg.norm(r.positions_ned[:, -1, 0, :2] - r.positions_ned[:, -1, 1:, :2].mean(1), axis=-1)
                out[f"{f} AR{ar} {c}"] = {"aggregation": [round(float(x), 2) for x in r.objectives.aggregation],
                                          "leader_gap_m": float(np.median(lead)),
                                          "collision_rate": float(r.collided.mean())}
    return out


def plot_leader_scale(scale: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    data, labels, pos = [], [], []
    for k, f in enumerate(LEADER_FORCES_N):
        vals = np.concatenate([scale[f"{f} AR{ar} {c}"]["aggregation"] for ar in ARS for c in (6, 7)])
        data.append(np.maximum(vals, 1e-3))
        labels.append(f"{f:g} N")
        pos.append(k)
    ax.boxplot(data, positions=pos, widths=0.6, showfliers=True)
    ax.set_xticks(pos, labels)
    ax.set_yscale("log")
    ax.axhline(THESIS_AGGREGATION_OUTLIER, color="r", ls="--", lw=1, label="thesis fig. 6.2: an outlier \"of over 800\"")
    ax.set_xlabel("leader force (shipped mission: 1 N)")
    ax.set_ylabel("aggregation quality [m²] (log)")
    ax.set_title("References AR I-III, 6 and 7 copters, every run (collision penalty ×1.8 included)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_between_markers(doc: Path, name: str, text: str) -> None:
    """Replace what lies between `<!-- name -->` and `<!-- /name -->` in doc (the markers stay)."""
    src = doc.read_text(encoding="utf-8")
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if start not in src or end not in src:
        raise SystemExit(f"{doc}: markers {start} ... {end} not found")
    a, b = src.index(start) + len(start), src.index(end)
    doc.write_text(src[:a] + "\n" + text.strip() + "\n" + src[b:], encoding="utf-8")


def scale_markdown(scale: dict) -> str:
    lines = ["| leader force | median aggregation, AR I / II / III, 7 copters [m²] | share of runs ≤ 800 m² "
             "(6 and 7 copters) | leader's gap to the followers' centre at 60 s, AR III 7 |",
             "| --- | --- | --- | --- |"]
    for f in LEADER_FORCES_N:
        med = " / ".join(f"{np.median(scale[f'{f} AR{ar} 7']['aggregation']):.0f}" for ar in ARS)
        allv = np.concatenate([scale[f"{f} AR{ar} {c}"]["aggregation"] for ar in ARS for c in (6, 7)])
        lines.append(f"| {f:g} N | {med} | {100 * np.mean(allv <= THESIS_AGGREGATION_OUTLIER):.0f} % | "
                     f"{scale[f'{f} ARIII 7']['leader_gap_m']:.0f} m |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=31, help="runs per reference and model variant (thesis: 31)")
    ap.add_argument("--docs", type=Path, default=Path(__file__).resolve().parent.parent / "docs",
                    help="the docs folder holding fidelity.md (the table goes between its markers)")
    ap.add_argument("--mission", type=Path, default=None, help="mission file (default: the shipped thesis mission)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        raise SystemExit("--repeats must be at least 1")
    doc = args.docs / "fidelity.md"
    if not doc.exists():
        raise SystemExit(f"{doc} does not exist")
    figs = args.docs / "figures"
    mission = load_mission(args.mission)
    t0 = time.perf_counter()
    rows = []
    for v in VARIANTS:
        rows.append((v, measure(mission, v.settings, args.repeats)))
        print(f"{v.label}: " + "; ".join(_cell(rows[-1][1], ar) for ar in ARS), flush=True)
    traces = {"thesis model, AR III reference, 7 copters, run 0": pair_trace(mission),
              "clean model (true neighbours, velocity control, no delays/noise)": pair_trace(apply_settings(mission,
                                                                                                           CLEAN))}
    plot_pair(traces, figs / "fidelity-pair.png")
    scale = leader_scale(mission, args.repeats)
    plot_leader_scale(scale, figs / "leader-scale.png")
    write_between_markers(doc, "ablation-table", table_markdown(rows, args.repeats))
    write_between_markers(doc, "leader-scale-table", scale_markdown(scale))
    (figs / "fidelity.json").write_text(json.dumps({
        "schema": "spoc.fidelity/1", "repeats": args.repeats, "mission": str(args.mission or "thesis-aggregation"),
        "variants": [{"group": v.group, "label": v.label, "set": list(v.settings), "results": res} for v, res in rows],
        "leader_scale": scale, "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "wall_s": round(time.perf_counter() - t0, 1)}), encoding="utf-8")
    print(f"wrote {doc}, {figs / 'fidelity-pair.png'}, {figs / 'leader-scale.png'}, {figs / 'fidelity.json'} "
          f"in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
