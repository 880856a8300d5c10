"""Successive-halving schedule (thesis 6.2), Mann-Whitney dominance (6.4), campaign and explore runs."""

import json
import subprocess
import sys

import numpy as np
import pytest
from evolution_helpers import campaign_file

from spoc_fleet.evolution.experiment import EXPLORE_SCHEMA, load_campaign
from spoc_fleet.evolution.explore import parameter_sets, schedule
from spoc_fleet.evolution.selection import mw_better, mw_dominates, select_mann_whitney
from spoc_fleet.core.mission import default_mission_path

EXPERIMENTS = default_mission_path().parent / "experiments"


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_thesis_schedule_counts():
    rounds = schedule(54, 10)
    assert [r.sets for r in rounds] == [54, 27, 13, 6, 3]
    assert sum(r.total for r in rounds) == 1030  # instead of 54 x 50 = 2700
    assert rounds[-1].until_generation == 50
    assert [r.sets for r in schedule(7, 10)] == [7, 3]


def test_thesis_grid_is_table_a1():
    camp = load_campaign(EXPERIMENTS / "thesis-explore.toml", schema=EXPLORE_SCHEMA)
    sets = parameter_sets(camp)
    assert len(sets) == 54
    s5 = sets[4].evolution  # table A.1 set 5: the thesis's choice
    assert (s5.population, s5.parents, s5.mutation_rate, s5.mutation_scale) == (10, 3, 0.3, 0.25)
    assert [s.evolution.parents for s in sets[::9]] == [3, 5, 5, 8, 7, 11]  # RER column of table A.1
    assert {(s.evolution.swarm_size, s.evolution.ar_function, s.evolution.init_range) for s in sets} == {(6, "III", 10)}


def test_explore_dry_run_prints_1030():
    r = cli("explore", "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "total_generations=1030" in r.stdout
    for n in ("54", "27", "13", "6", "3"):
        assert n in r.stdout


def test_thesis_main_campaign_has_18_named_experiments():
    camp = load_campaign(EXPERIMENTS / "thesis-main.toml")
    labels = [e.label for e in camp.experiments()]
    assert len(labels) == 18 and len(set(labels)) == 18
    assert "ARIII 7 10" in labels and "ARI 5 25" in labels
    e = camp.experiments()[0].evolution
    assert (e.population, e.parents, e.mutation_rate, e.mutation_scale, e.cycle, e.generations) == (10, 3, 0.3, 0.25,
                                                                                                     5, 150)
    coh = load_campaign(EXPERIMENTS / "thesis-main-cohesion.toml").experiments()
    assert [e.label for e in coh] == labels and all(e.evolution.cohesion_objective for e in coh)
    assert [e.evolution.seed for e in coh] == [e.evolution.seed for e in camp.experiments()]


def test_mann_whitney_on_constructed_samples():
    rng = np.random.default_rng(0)
    low, high = rng.normal(0, 1, 31), rng.normal(3, 1, 31)
    assert mw_better(low, high, goal=-1)  # minimised: lower is better
    assert not mw_better(high, low, goal=-1)
    assert mw_better(high, low, goal=+1)
    same = rng.normal(0, 1, 31)
    assert not mw_better(low, same, -1) and not mw_better(same, low, -1)
    # a few samples cannot reach p < 0.05 (exact test, 2 vs 2)
    assert not mw_better([0.0, 0.1], [5.0, 6.0], -1)
    good = {"aggregation": low, "motion": high}
    bad = {"aggregation": high, "motion": low}
    mixed = {"aggregation": low, "motion": low}  # better in aggregation, worse in motion
    tie_motion = {"aggregation": low, "motion": same + 3}
    objs = ("aggregation", "motion")
    assert mw_dominates(good, bad, objs) and not mw_dominates(bad, good, objs)
    assert not mw_dominates(mixed, bad, objs, rule="all") and not mw_dominates(mixed, good, objs, rule="pareto")
    assert mw_dominates(tie_motion, bad, objs, rule="all")
    assert mw_dominates(good, {"aggregation": high, "motion": high}, objs, rule="pareto")
    assert not mw_dominates(good, {"aggregation": high, "motion": high}, objs, rule="all")


def test_paired_test_sees_a_small_shift_that_the_seed_noise_hides_from_mann_whitney():
    """Common random numbers: x[k] = y[k] - 0.3 under a seed effect of sd 3. Paired, the shift is plain;
    unpaired, it is lost in the spread. And the other way round the paired test finds nothing."""
    from spoc_fleet.evolution.selection import significantly_better

    rng = np.random.default_rng(2)
    seed_effect = rng.normal(0, 3, 31)
    y = seed_effect + rng.normal(0, 0.1, 31)
    x = y - 0.3
    assert significantly_better(x, y, -1, paired=True) and not significantly_better(x, y, -1, paired=False)
    assert not significantly_better(y, x, -1, paired=True)
    assert not significantly_better(x, x, -1, paired=True)  # all differences zero: no evidence
    with pytest.raises(ValueError, match="equal lengths"):
        significantly_better(x, y[:5], -1, paired=True)
    a, b = {"aggregation": x, "motion": -x}, {"aggregation": y, "motion": -y}
    assert mw_dominates(a, b, ("aggregation", "motion"), paired=True)
    assert not mw_dominates(a, b, ("aggregation", "motion"), paired=False)


def test_independent_seeds_differ_per_entry_and_common_seeds_do_not():
    from spoc_fleet.evaluation import run_seed

    common = {run_seed(0, k) for k in range(31)}
    own = [{run_seed(0, k, unit=i) for k in range(31)} for i in range(5)]
    assert len(common) == 31 and all(len(o) == 31 for o in own)
    assert all(not (o & common) for o in own) and all(not (own[i] & own[j]) for i in range(5) for j in range(i))


def test_mann_whitney_selection_prefers_significantly_better_histories():
    rng = np.random.default_rng(1)
    motion = rng.normal(0.5, 0.01, 12)  # the same in all: only aggregation decides
    hist = [{"aggregation": rng.normal(mu, 0.2, 12), "motion": motion} for mu in (5, 1, 3, 2, 4)]
    means = np.array([[h["aggregation"].mean(), h["motion"].mean()] for h in hist])
    assert select_mann_whitney(hist, means, 2, ("aggregation", "motion")) == [1, 3]


def test_compare_in_process(tmp_path, short_mission):
    from spoc_fleet.evolution.campaign import open_campaign, run_campaign
    from spoc_fleet.evolution.compare import compare
    from spoc_fleet.evolution.distributed import Evaluator
    from spoc_fleet.evolution.experiment import Campaign

    mfile = tmp_path / "short.toml"
    mfile.write_text(short_mission.to_toml())
    camp = Campaign(mission=str(mfile), evolution={"generations": 2, "population": 4, "swarm_size": 3},
                    grid={"ar_function": ["I", "II"]})
    with Evaluator(workers=1) as ev:
        runs = open_campaign(camp, tmp_path / "c", resume=False)
        rows = run_campaign(runs, ev)
        assert [r["label"] for r in rows] == ["ARI 3 10", "ARII 3 10"]
        res = compare(tmp_path / "c", ev, repeats=4, seeds="common")
    refs = [e for e in res["entries"] if e["kind"] == "reference"]
    assert [e["label"] for e in refs] == ["reference ARI 3", "reference ARII 3", "reference ARIII 3"]
    evolved = [e for e in res["entries"] if e["kind"] == "evolved"]
    assert res["candidates"] == len(evolved) >= 1
    # the candidates are exactly the non-dominated individuals over both archives
    for e in evolved:
        assert not any(o["aggregation"] <= e["aggregation"] and o["motion"] >= e["motion"]
                       and (o["aggregation"] < e["aggregation"] or o["motion"] > e["motion"]) for o in evolved)
    # common random numbers: every entry met the same seeds, so the reference of AR I equals a fresh evaluation
    from spoc_fleet.evaluation import evaluate
    from spoc_fleet.core.genome import reference_genome

    (rs,) = evaluate([reference_genome("I")], short_mission.with_changes(scenario={"swarm_size": 3}), repeats=4,
                     seed=0, workers=1)
    assert np.allclose(refs[0]["runs"]["aggregation"], rs.aggregation)
    assert (res["seed_scheme"], res["test_id"]) == ("common", "wilcoxon-signed-rank")
    for e in evolved:  # the stored claim is the paired test on the stored samples
        n = sum(mw_dominates(e["runs"], x["runs"], ("aggregation", "motion"), paired=True) for x in refs)
        assert len(e["dominates_all"]) == n
    with Evaluator(workers=1) as ev:
        ind = compare(tmp_path / "c", ev, repeats=4)  # the default: independent seeds
    assert (ind["seed_scheme"], ind["test_id"]) == ("independent", "mann-whitney-u")
    ind_refs = [e for e in ind["entries"] if e["kind"] == "reference"]
    assert not np.allclose(ind_refs[0]["runs"]["aggregation"], rs.aggregation)  # its own seeds
    assert len({tuple(e["runs"]["aggregation"]) for e in ind_refs}) == 3
    for e in [x for x in ind["entries"] if x["kind"] == "evolved"]:  # the claim is Mann-Whitney on the samples
        assert len(e["dominates_all"]) == sum(mw_dominates(e["runs"], x["runs"], ("aggregation", "motion"))
                                              for x in ind_refs)
    for bad, needle in ((["--seeds", "sometimes"], "--seeds"), (["--repeats", "4"], "--repeats")):
        r = cli("compare", tmp_path / "c", *bad)
        assert r.returncode == 2 and needle in r.stderr and not (tmp_path / "c" / "compare.json").exists()


@pytest.mark.slow
def test_campaign_resume_and_compare_and_report(tmp_path, short_mission):
    camp = campaign_file(tmp_path, short_mission, 'generations = 3\npopulation = 6\nreevaluation_rate = "1/3"',
                         'ar_function = ["I", "III"]\nswarm_size = [3, 4]')
    out = tmp_path / "c"
    r = cli("campaign", camp, "--out", out, "--generations", "2", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "ARIII 4 10" in r.stdout
    assert cli("campaign", camp, "--out", out).returncode == 2  # exists: needs --resume
    r = cli("campaign", camp, "--out", out, "--resume", "--workers", "1")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "campaign.json").read_text())
    assert manifest["schema"] == "spoc.campaign-run/1" and len(manifest["experiments"]) == 4
    import sqlite3

    for x in manifest["experiments"]:
        con = sqlite3.connect(out / x["folder"] / "archive.sqlite")
        assert con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0] == 3 * 6
        con.close()
    r = cli("compare", out, "--repeats", "5", "--workers", "1")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "compare.json").read_text())
    assert res["schema"] == "spoc.compare/1" and res["references"] == 2 * 3  # 2 swarm sizes x AR I, II, III
    evolved = [e for e in res["entries"] if e["kind"] == "evolved"]
    assert evolved and all(len(e["runs"]["aggregation"]) == 5 for e in res["entries"])
    for e in evolved:  # the table's claim agrees with the stored samples
        refs = [x for x in res["entries"] if x["kind"] == "reference"]
        n = sum(mw_dominates(e["runs"], x["runs"], ("aggregation", "motion")) for x in refs)
        assert len(e["dominates_all"]) == n
    assert res["test_id"] == "mann-whitney-u" and res["seed_scheme"] == "independent"
    r = cli("report", out)
    assert r.returncode == 0, r.stderr
    html = (out / "report" / "index.html").read_text()
    pngs = sorted((out / "report").glob("*.png"))
    assert len(pngs) >= 5
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.name in html


def test_explore_runs_successive_halving(tmp_path, short_mission):
    mfile = tmp_path / "short.toml"
    mfile.write_text(short_mission.with_changes(scenario={"swarm_size": 3}).to_toml())
    f = tmp_path / "explore.toml"
    f.write_text(f'schema = "spoc.explore/1"\nmission = "{mfile}"\n[evolution]\nswarm_size = 3\ncycle = 1\n'
                 '[grid]\npopulation = [6, 8]\nmutation_rate = [0.2, 0.4]\n')
    r = cli("explore", f, "--out", tmp_path / "x", "--workers", "1")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "x" / "explore.json").read_text())
    assert [len(rd["sets"]) for rd in res["rounds"]] == [4, 2]
    assert res["total_generations"] == 4 * 2 + 2 * 2
    assert sum(s["kept"] for s in res["rounds"][0]["sets"]) == 2
    survivors = [s["set"] for s in res["rounds"][0]["sets"] if s["kept"]]
    assert [s["set"] for s in res["rounds"][1]["sets"]] == survivors
    assert res["winner"]["set"] in survivors and "winner" in r.stdout
    assert cli("explore", f, "--out", tmp_path / "x", "--workers", "1").returncode == 2  # not empty: needs --resume
    r = cli("explore", f, "--out", tmp_path / "x", "--workers", "1", "--resume")  # all done: same answer, no new runs
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / "x" / "explore.json").read_text())
    assert again["rounds"] == res["rounds"] and again["winner"] == res["winner"]
    from spoc_fleet.evolution.report import report

    rep = report(tmp_path / "x", repeats=1)  # an exploration folder: fig 6.2 plus the per-set figures
    assert (rep / "fig6_2_explore.png").read_bytes()[:4] == b"\x89PNG"
    assert "fig6_2_explore.png" in (rep / "index.html").read_text()
