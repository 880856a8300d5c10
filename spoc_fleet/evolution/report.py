"""`spoc-fleet report`: the thesis's figures from a campaign folder (or one run), as PNG + one HTML page.

fig 6.3 median population fitness over generations with tercile bands; 6.4 final-generation
fitness by experiment parameter; 6.5 box plots per configuration; 6.6 evolved vs reference
scatter (needs `compare`); hypervolume per generation; 6.10-6.15 flight paths and sensor
layout + AR plot of chosen individuals.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.core.behaviour import AR
from spoc_fleet.core.fileio import write_text_atomic
from spoc_fleet.core.genome import parse_genome

from spoc_fleet.plots import _plt, _save, plot_genome, plot_paths

from .archive import Archive, archive_path
from .baselines import configurations
from .campaign import experiment_folders
from .experiment import Experiment

OBJ = (("aggregation", "aggregation quality (variance, m², ↓)", True), ("motion", "motion quality (↑)", False),
       ("age", "age (evaluations, ↑)", False))


def load_runs(folder: Path) -> list[dict]:
    out = []
    for label, f in experiment_folders(folder):
        a = Archive.open(archive_path(f), readonly=True)
        meta = a.meta()
        exp = Experiment.model_validate(meta["experiment"])
        per_gen = a.con.execute(
            "SELECT generation, AVG(fit_aggregation), AVG(fit_motion), AVG(age) FROM population "
            "WHERE age IS NOT NULL GROUP BY generation ORDER BY generation").fetchall()
        last = a.closed_generations() - 1
        final = np.array(a.con.execute("SELECT fit_aggregation, fit_motion, age FROM population WHERE generation = ?",
                                       (last,)).fetchall(), float).reshape(-1, 3)
        hv = [r[0] for r in a.con.execute("SELECT hypervolume FROM generations ORDER BY generation")]
        out.append({"label": label, "folder": f, "experiment": exp, "per_gen": np.array(per_gen, float).reshape(-1, 4),
                    "final": final, "hypervolume": hv, "mission": a.mission(),
                    "archive": a})
    return out


def fig_over_generations(runs, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    n = min(len(r["per_gen"]) for r in runs)
    for k, (ax, (name, title, log)) in enumerate(zip(axes, OBJ)):
        y = np.array([r["per_gen"][:n, k + 1] for r in runs])
        gens = np.arange(1, n + 1)
        med = np.median(y, axis=0)
        lo, hi = np.quantile(y, 1 / 3, axis=0), np.quantile(y, 2 / 3, axis=0)
        ax.fill_between(gens, lo, hi, alpha=0.3, label="terciles")
        ax.plot(gens, med, lw=1.8, label=f"median of {len(runs)} experiment(s)")
        if n > 6:
            coef = np.polyfit(gens, med, min(5, n - 1))
            ax.plot(gens, np.polyval(coef, gens), ":", color="k", lw=1, label="5th-degree fit")
        ax.set_xlabel("generation")
        ax.set_title(title, fontsize=10)
        if log and np.all(y > 0):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Average fitness of the population per generation (thesis fig. 6.3)")
    fig.tight_layout()
    _save(fig, path)


def _boxes(ax, data, labels, title, log):
    ax.boxplot(data, tick_labels=labels)
    if log and all(np.all(d > 0) for d in data):
        ax.set_yscale("log")
    ax.set_ylabel(title, fontsize=8)
    ax.grid(alpha=0.3)


def fig_by_parameter(runs, path):
    plt = _plt()
    params = (("swarm size", lambda e: e.evolution.swarm_size), ("AR function", lambda e: e.evolution.ar_function),
              ("AR init range", lambda e: f"[0, {e.evolution.init_range:g}]"))
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    for col, (pname, key) in enumerate(params):
        groups: dict = {}
        for r in runs:
            groups.setdefault(key(r["experiment"]), []).append(r["final"])
        names = sorted(groups, key=str)
        for row, (k, (_, title, log)) in enumerate(zip((0, 1), OBJ[:2])):
            _boxes(axes[row, col], [np.concatenate(groups[g])[:, k] for g in names], [str(g) for g in names],
                   title, log)
            axes[row, col].set_xlabel(pname)
    fig.suptitle("Final generation by experiment parameter (thesis fig. 6.4)")
    fig.tight_layout()
    _save(fig, path)


def fig_configurations(runs, path):
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 0.6 * len(runs) + 3), 8))
    order = sorted(runs, key=lambda r: (r["experiment"].evolution.swarm_size, r["experiment"].evolution.ar_function,
                                        r["experiment"].evolution.init_range))
    for k, (ax, (_, title, log)) in enumerate(zip(axes, OBJ[:2])):
        _boxes(ax, [r["final"][:, k] for r in order], [r["label"] for r in order], title, log)
        ax.tick_params(axis="x", rotation=60, labelsize=8)
    fig.suptitle("Final generation per configuration (thesis fig. 6.5)")
    fig.tight_layout()
    _save(fig, path)


def fig_hypervolume(runs, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in runs:
        ax.plot(np.arange(1, len(r["hypervolume"]) + 1), r["hypervolume"], lw=1, label=r["label"])
    ev = runs[0]["experiment"].evolution
    ax.set_title("Hypervolume of the archive's front on " + _hv_space(ev.hypervolume_objectives, ev.hypervolume_point))
    ax.set_xlabel("generation")
    ax.set_ylabel("hypervolume")
    ax.grid(alpha=0.3)
    if len(runs) <= 18:
        ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    _save(fig, path)


def fig_compare(res, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 6.5))
    refs = [e for e in res["entries"] if e["kind"] == "reference"]
    evo = [e for e in res["entries"] if e["kind"] == "evolved"]
    markers = {name: f.marker for name, f in AR.items()}
    for i, e in enumerate(refs):
        c = f"C{i % 10}"
        ax.scatter(e["runs"]["aggregation"], e["runs"]["motion"], s=6, color=c, alpha=0.35)
        ax.scatter([e["mean"]["aggregation"]], [e["mean"]["motion"]], s=90, marker=markers[e["ar_function"]],
                   color=c, edgecolor="k", label=e["label"])
    for e in evo:
        dom = e["dominates_all_references_all"]
        c = "darkgreen" if dom else "lightgreen"
        ax.scatter(e["runs"]["aggregation"], e["runs"]["motion"], s=5, color=c, alpha=0.3)
        ax.scatter([e["mean"]["aggregation"]], [e["mean"]["motion"]], s=70, color=c, edgecolor="k", marker="o")
    ax.scatter([], [], s=70, color="darkgreen", edgecolor="k", label="evolved, dominates all references")
    ax.scatter([], [], s=70, color="lightgreen", edgecolor="k", label="evolved, does not")
    if all(x > 0 for e in res["entries"] for x in e["runs"]["aggregation"]):
        ax.set_xscale("log")
    ax.set_xlabel("aggregation quality (↓)")
    ax.set_ylabel("motion quality (↑)")
    ax.set_title(f"Pareto-optimal evolved individuals vs references, {res['repeats']} runs each (thesis fig. 6.6)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


POP_COLOURS = {10: "C0", 16: "C1", 22: "C2"}  # the thesis grid's population sizes


def fig_explore(res, path):
    plt = _plt()
    rounds = res["rounds"]
    fig, axes = plt.subplots(1, len(rounds), figsize=(4 * len(rounds), 4), squeeze=False)
    for ax, rd in zip(axes[0], rounds):
        for s in rd["sets"]:
            c = POP_COLOURS.get(s["population"], "C3")
            ax.scatter([s["mean"]["aggregation"]], [s["mean"]["motion"]], s=40, facecolors=c if s["kept"] else "none",
                       edgecolors=c)
            if len(rd["sets"]) <= 13:
                ax.annotate(s["set"].replace("set ", ""), (s["mean"]["aggregation"], s["mean"]["motion"]), fontsize=7)
        ax.set_title(f"generation {rd['generations'].split('-')[1]}: {sum(s['kept'] for s in rd['sets'])} of "
                     f"{len(rd['sets'])} kept", fontsize=9)
        ax.set_xlabel("mean aggregation (↓)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("mean motion (↑)")
    for n, c in POP_COLOURS.items():
        axes[0][0].scatter([], [], color=c, label=f"population {n}")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Successive halving (thesis fig. 6.2); winner {res['winner']['set']}")
    fig.tight_layout()
    _save(fig, path)


def chosen_individuals(runs, res, n: int = 3) -> list[tuple[dict, int]]:
    """(run, individual id): the best-aggregation dominating individuals from compare, else each front's best."""
    by_label = {r["label"]: r for r in runs}
    picks = []
    if res:
        evo = sorted([e for e in res["entries"] if e["kind"] == "evolved"],
                     key=lambda e: (not e["dominates_all_references_all"], not e["dominates_own_reference_all"],
                                    e["mean"]["aggregation"]))
        picks = [(by_label[e["experiment"]], e["id"]) for e in evo if e["experiment"] in by_label][:n]
    if not picks:
        for r in runs[:n]:
            row = r["archive"].con.execute("SELECT id FROM individuals WHERE age > 0 ORDER BY fit_aggregation "
                                           "LIMIT 1").fetchone()
            picks.append((r, row[0]))
    return picks


def report(folder: Path, evaluator=None, repeats: int = 6, seed: int = 0, baselines: list[Path] | None = None) -> Path:
    folder = Path(folder)
    from .baselines import is_study, paired_results, study_results

    if is_study(folder) or baselines:  # SPOC beside its baselines
        res_path = folder / "compare-methods.json"
        res = json.loads(res_path.read_text()) if res_path.exists() else None
        results = study_results(folder) if is_study(folder) else paired_results(folder, baselines)
        return report_methods(folder, results, res)
    out = folder / "report"
    out.mkdir(exist_ok=True)
    runs = load_runs(folder)
    for old in out.glob("*.png"):  # the folder is the report's own: no figures of an earlier report linger
        old.unlink()
    figs = []
    fig_over_generations(runs, out / "fig6_3_objectives.png")
    figs.append(("fig6_3_objectives.png", "Median (over experiments) of the population's average effective fitness "
                 "per generation, terciles shaded, 5th-degree fit dotted."))
    fig_by_parameter(runs, out / "fig6_4_by_parameter.png")
    figs.append(("fig6_4_by_parameter.png", "Effective fitness of the final generation grouped by experiment parameter."))
    fig_configurations(runs, out / "fig6_5_configurations.png")
    figs.append(("fig6_5_configurations.png", "Final generation per experiment configuration."))
    fig_hypervolume(runs, out / "hypervolume.png")
    figs.append(("hypervolume.png", "Hypervolume of the non-dominated set per generation (beyond the thesis)."))
    if (folder / "explore.json").exists():
        fig_explore(json.loads((folder / "explore.json").read_text()), out / "fig6_2_explore.png")
        figs.insert(0, ("fig6_2_explore.png", "Mean fitness of the parameter sets at each cut-off point; filled: "
                        "kept for the next round, open: discarded (thesis fig. 6.2)."))
    res = None
    cmp_path = folder / "compare.json"
    if cmp_path.exists():
        res = json.loads(cmp_path.read_text())
        fig_compare(res, out / "fig6_6_compare.png")
        figs.append(("fig6_6_compare.png", "Each large marker is one individual's mean over its runs (small markers). "
                     f"Dark green: dominates every reference by {res['test']} (p < {res['alpha']}, "
                     f"{res.get('seed_scheme', 'common')} seeds)."))
    from spoc_fleet.evaluation import evaluate

    for r, iid in chosen_individuals(runs, res):
        g = parse_genome(json.loads(r["archive"].genome_json(iid)))
        m = r["mission"]
        (rs,) = evaluate([g], m, repeats=repeats, seed=seed, workers=1, keep_trajectories=True)
        stem = f"{r['experiment'].slug}_ind{iid}"
        titles = [f"run {i}: agg {rs.aggregation[i]:.2f}, motion {rs.motion[i]:.2f}"
                  + (" (collision)" if rs.collided[i] else "") for i in range(repeats)]
        plot_paths([rs.positions_ned[i] for i in range(repeats)], out / f"{stem}_paths.png", titles,
                   suptitle=f"{r['label']} individual {iid}: flight paths")
        plot_genome(g, m, out / f"{stem}_layout.png")
        figs.append((f"{stem}_paths.png", f"{r['label']}, individual {iid}: example flight paths (thesis figs. "
                     "6.10, 6.12, 6.14), top-down, north up."))
        figs.append((f"{stem}_layout.png", f"{r['label']}, individual {iid}: sensor layout (cones to scale) and AR "
                     "function (thesis figs. 6.11, 6.13, 6.15)."))
    for r in runs:
        r["archive"].close()
    write_text_atomic(out / "index.html", _html(folder, runs, figs, res))
    return out


def _html(folder, runs, figs, res) -> str:
    rows = "".join(f"<tr><td>{html.escape(r['label'])}</td><td>{len(r['per_gen'])}</td>"
                   f"<td>{np.median(r['final'][:, 0]):.3f}</td><td>{np.median(r['final'][:, 1]):.4f}</td></tr>"
                   for r in runs)
    cmp = ""
    if res:
        body = ""
        for e in res["entries"]:
            m = e["mean"]
            name = f"{e['experiment']} #{e['id']}" if e["kind"] == "evolved" else e["label"]
            dom = (("yes" if e["dominates_all_references_all"] else "no") if e["kind"] == "evolved" else "")
            body += (f"<tr><td>{html.escape(name)}</td><td>{m['aggregation']:.3f}</td><td>{m['motion']:.4f}</td>"
                     f"<td>{m['cohesion']:.2f}</td><td>{m['collided']:.2f}</td>"
                     f"<td>{m['success']:.2f}</td><td>{dom}</td></tr>" if "success" in m else
                     f"<td>{m['cohesion']:.2f}</td><td>{m['collided']:.2f}</td><td></td><td>{dom}</td></tr>")
        cmp = (f"<h2>RQ4: evolved vs reference</h2><p>{res['dominating_all_references']['all']} of "
               f"{res['candidates']} Pareto-optimal individuals (of {res['archive_size']} evaluated) dominate all "
               f"{res['references']} references ({res['repeats']} runs each, {html.escape(res['test'])}, "
               f"p &lt; {res['alpha']}, better in every objective).</p><table><tr><th>individual</th>"
               "<th>aggregation ↓</th><th>motion ↑</th><th>cohesion [m]</th><th>collision rate</th>"
               "<th>success rate (cohesive flight)</th>"
               f"<th>dominates all references</th></tr>{body}</table>")
    imgs = "".join(f'<figure><img src="{f}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}</figcaption></figure>'
                   for f, c in figs)
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>SPOC report: {html.escape(str(folder))}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}}img{{max-width:100%}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}
figure{{margin:1.5em 0}}figcaption{{color:#444}}</style></head><body>
<h1>SPOC report</h1><p>{html.escape(str(folder))} &middot; {len(runs)} experiment(s) &middot;
spoc_fleet {spoc_fleet.__version__} &middot; schema spoc.report/1</p>
<h2>Experiments</h2><table><tr><th>experiment</th><th>generations</th><th>median final aggregation</th>
<th>median final motion</th></tr>{rows}</table>{cmp}<h2>Figures</h2>{imgs}</body></html>
"""


# ---- SPOC beside its baselines (a `baseline study` folder, or `report RUN --baseline B`) ---------------
METHOD_STYLE = {"spoc": ("C0", "SPOC"), "random": ("C3", "random search"),
                "nsga2": ("C2", "plain NSGA-II")}


def _panels(n: int):
    plt = _plt()
    cols = min(6, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows + 0.6), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def _finish_panels(fig, axes, titles, path, xlabel, ylabel, title):
    for ax, t in zip(axes, titles):
        ax.set_title(t, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.supxlabel(xlabel, fontsize=9)
    fig.supylabel(ylabel, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def fig_methods_hypervolume(results, path):
    """Hypervolume over evaluations per experiment: median over each method's runs, terciles shaded."""
    configs = configurations(results)
    fig, axes = _panels(len(configs))
    axes = list(axes)
    for ax, c in zip(axes, configs):
        for m, (colour, name) in METHOD_STYLE.items():
            rs = [r for r in results if r["configuration"] == c and r["method"] == m and len(r["evaluations"])]
            if not rs:
                continue
            n = min(len(r["evaluations"]) for r in rs)
            x = np.asarray(rs[0]["evaluations"][:n], float)
            y = np.array([r["hypervolume"][:n] for r in rs], float)
            ax.plot(x, np.median(y, axis=0), color=colour, lw=1.4, label=f"{name} ({len(rs)} runs)")
            if len(rs) > 2:
                ax.fill_between(x, np.quantile(y, 1 / 3, axis=0), np.quantile(y, 2 / 3, axis=0), color=colour,
                                alpha=0.2, lw=0)
    _finish_panels(fig, axes, configs, path, "evaluations (simulator runs, re-evaluations included)",
                   "hypervolume of the archive's front",
                   f"Hypervolume over evaluations on {_methods_hv_space(results)}; median, terciles shaded")


def _methods_hv_space(results) -> str:
    return _hv_space(results[0]["hypervolume_objectives"], results[0]["hypervolume_point"])


def _hv_space(objs, point: dict) -> str:
    """'(aggregation ↓, motion ↑, success ↑) against (10000 m², 0, 0)': the objectives a hypervolume spans."""
    from .selection import GOALS

    names = ", ".join(f"{o} {'↓' if GOALS[o] < 0 else '↑'}" for o in objs)
    values = ", ".join(f"{point[o]:g}{' m²' if o == 'aggregation' else ''}" for o in objs)
    return f"({names}) against ({values})"


def fig_methods_fronts(results, path):
    """Final fronts of every run of every method in one plot per experiment (re-evaluated means when known)."""
    configs = configurations(results)
    fig, axes = _panels(len(configs))
    axes = list(axes)
    fresh = all("mean" in m for r in results for m in r["front"])
    for ax, c in zip(axes, configs):
        for m, (colour, name) in METHOD_STYLE.items():
            for k, r in enumerate(r for r in results if r["configuration"] == c and r["method"] == m):
                pts = sorted((mm["mean"]["aggregation"], mm["mean"]["motion"]) if fresh else
                             (mm["aggregation"], mm["motion"]) for mm in r["front"])
                if not pts:
                    continue
                a, mo = np.array(pts).T
                ax.step(a, np.maximum.accumulate(mo), where="post", color=colour, alpha=0.35, lw=0.8)
                ax.scatter(a, mo, s=6, color=colour, alpha=0.6, label=name if k == 0 else None)
    what = "each member's mean over fresh runs (compare)" if fresh else "effective fitness in the archive"
    _finish_panels(fig, axes, configs, path, "aggregation quality (m², ↓)", "motion quality (↑)",
                   f"Final fronts of every run, {what}")


def fig_methods_by_ar(res, path):
    """Final (re-evaluated) hypervolume per AR function and method, every run of every experiment."""
    plt = _plt()
    ars = list(res["by_ar_function"])
    fig, axes = plt.subplots(1, len(ars), figsize=(4.2 * len(ars), 4), squeeze=False)
    for ax, ar in zip(axes[0], ars):
        data = [[h for e in res["experiments"] if e["ar_function"] == ar for h in e["methods"][m]["final_hypervolume"]]
                for m in res["methods"]]
        ax.boxplot(data, tick_labels=[METHOD_STYLE[m][1].split(" (")[0] for m in res["methods"]])
        lines = [f"vs {b}: ratio {d['median_ratio']:.2f}, better/worse in {d['spoc_better']}/{d['spoc_worse']} "
                 f"of {d['experiments']}" for b, d in res["by_ar_function"][ar].items()]
        ax.set_title(f"AR {ar}\n" + "\n".join(lines), fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("final hypervolume (re-evaluated front)")
    fig.suptitle(f"SPOC against its baselines at equal budget ({res['repeats']} fresh runs per front member)",
                 fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def report_methods(folder: Path, results: list[dict], res: dict | None, out: Path | None = None) -> Path:
    """Figures + index.html of SPOC beside its baselines; `res` is compare's spoc.compare-methods/1 (or None)."""
    out = out or Path(folder) / "report"
    out.mkdir(exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    if res:  # the fronts as compare re-evaluated them
        fresh = {(r["folder"], m["id"]): m["mean"] for r in res["runs"] for m in r["front"]}
        for r in results:
            for m in r["front"]:
                if (r["folder"], m["id"]) in fresh:
                    m["mean"] = fresh[(r["folder"], m["id"])]
    figs = [("methods_hypervolume.png", f"Hypervolume of each method's front over the evaluations it spent, on "
             f"{_methods_hv_space(results)}; median over runs, terciles shaded."),
            ("methods_fronts.png", "Final non-dominated sets of every run, SPOC beside random search and plain "
             "NSGA-II.")]
    fig_methods_hypervolume(results, out / figs[0][0])
    fig_methods_fronts(results, out / figs[1][0])
    table = ""
    if res:
        fig_methods_by_ar(res, out / "methods_by_ar.png")
        figs.append(("methods_by_ar.png", "Final hypervolume of the re-evaluated fronts per AR function."))
        head = "".join(f"<th>{m}</th>" + (f"<th>p vs {m}</th><th>A12</th>" if m != "spoc" else "")
                       for m in res["methods"])
        body = ""
        for e in res["experiments"]:
            cells = ""
            for m in res["methods"]:
                d = e["methods"][m]
                cells += f"<td>{d['median']:.0f} [{d['q1']:.0f}–{d['q3']:.0f}]</td>"
                if m != "spoc":
                    cells += f"<td>{e['tests'][m]['p']:.3g}</td><td>{e['tests'][m]['a12']:.2f}</td>"
            body += f"<tr><td>{html.escape(e['configuration'])}</td>{cells}</tr>"
        table = (f"<h2>Final hypervolume per experiment</h2><p>{html.escape(res['test'])}; fronts re-evaluated "
                 f"{res['repeats']} times.</p><table><tr><th>experiment</th>{head}</tr>{body}</table>")
    imgs = "".join(f'<figure><img src="{f}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}</figcaption></figure>'
                   for f, c in figs)
    write_text_atomic(out / "index.html", f"""<!doctype html>
<html><head><meta charset="utf-8"><title>SPOC vs baselines: {html.escape(str(folder))}</title>
<style>body{{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}}img{{max-width:100%}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}</style></head><body>
<h1>SPOC against its baselines at equal budget</h1><p>{html.escape(str(folder))} &middot; {len(results)} runs &middot;
spoc_fleet {spoc_fleet.__version__}</p>{table}<h2>Figures</h2>{imgs}</body></html>
""")
    return out
