"""Campaigns (thesis 6.3): many experiments, one archive each, stepped in lockstep as one batch.

Lockstep = every generation step evaluates the pending runs of *all* experiments in one call of
the evaluator (one vectorised batch per mission), which is how 18 x 150 generations fit in
minutes on a laptop. The campaign folder holds `campaign.json` and one folder per experiment;
re-running with `--resume` continues every experiment from its own archive.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import write_json_atomic

from .ea import EvolutionRun, run_lockstep
from .experiment import Campaign, Experiment

CAMPAIGN_RUN_SCHEMA = "spoc.campaign-run/1"
CAMPAIGN_FILE = "campaign.json"


def open_campaign(campaign: Campaign, out_dir: Path, resume: bool,
                  generations: int | None = None) -> list[EvolutionRun]:
    """Create or resume every experiment's run under out_dir/<slug>/."""
    out_dir = Path(out_dir)
    exps = campaign.experiments()
    if generations is not None:
        exps = [e.with_evolution(generations=generations) for e in exps]
    manifest = out_dir / CAMPAIGN_FILE
    if manifest.exists() and not resume:
        raise SpocInputError("--out", f"{out_dir} already holds a campaign; add --resume to continue it")
    if manifest.exists():
        stored = json.loads(manifest.read_text())
        if [x["label"] for x in stored["experiments"]] != [e.label for e in exps]:
            raise SpocInputError("campaign", f"{out_dir} holds another campaign ({stored.get('name')!r}); "
                                 "resume it with the same file")
    if not out_dir.exists():
        if not out_dir.parent.exists():
            raise SpocInputError("--out", f"folder {out_dir.parent} does not exist")
        out_dir.mkdir()
    write_json_atomic(manifest, {
        "schema": CAMPAIGN_RUN_SCHEMA, "name": campaign.name, "version": spoc_fleet.__version__,
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "campaign": json.loads(campaign.model_dump_json(by_alias=True)),
        "experiments": [{"label": e.label, "folder": e.slug, "seed": e.evolution.seed} for e in exps]})
    return [EvolutionRun.start(out_dir / e.slug, e, resume=resume and (out_dir / e.slug).exists()) for e in exps]


def experiment_folders(campaign_dir: Path) -> list[tuple[str, Path]]:
    """(label, folder) of each experiment of a campaign folder; a single run folder counts as one."""
    campaign_dir = Path(campaign_dir)
    manifest = campaign_dir / CAMPAIGN_FILE
    if manifest.exists():
        data = json.loads(manifest.read_text())
        if data.get("schema") != CAMPAIGN_RUN_SCHEMA:
            raise SpocInputError("campaign", f"{manifest}: schema must be {CAMPAIGN_RUN_SCHEMA!r}")
        return [(x["label"], campaign_dir / x["folder"]) for x in data["experiments"]]
    if (campaign_dir / "explore.json").exists():  # an exploration: every parameter set's archive
        sets = json.loads((campaign_dir / "explore.json").read_text())["rounds"][0]["sets"]
        return [(x["set"], campaign_dir / x["set"].replace(" ", "-")) for x in sets]
    if (campaign_dir / "archive.sqlite").exists():
        from .archive import Archive

        a = Archive.open(campaign_dir / "archive.sqlite", readonly=True)
        label = a.meta().get("label", campaign_dir.name)
        a.close()
        return [(label, campaign_dir)]
    raise SpocInputError("DIR", f"{campaign_dir} holds neither a campaign ({CAMPAIGN_FILE}) nor an archive")


def run_campaign(runs: list[EvolutionRun], evaluator, on_generation=None, on_chunk=None) -> list[dict]:
    """Run all experiments to their last generation; write their fronts; return one summary row each."""
    run_lockstep(runs, evaluator, on_generation=on_generation, on_chunk=on_chunk)
    rows = []
    for r in runs:
        _, front = r.write_front()
        c = r.archive.counts()
        rows.append({"label": r.experiment.label, "generations": r.generation, "evaluations": c["evaluations"],
                     "individuals": c["evaluated"], "front": len(front),
                     "best_aggregation": min(d["aggregation"] for d in front),
                     "best_motion": max(d["motion"] for d in front), "folder": str(r.out_dir)})
    return rows


def run_experiment_task(out_dir: str, experiment_json: str, resume: bool) -> dict:
    """One whole experiment, run where this is called (a Dask worker): its own archive, in-process evaluation."""
    from .distributed import Evaluator

    exp = Experiment.model_validate_json(experiment_json)
    run = EvolutionRun.start(Path(out_dir), exp, resume=resume and archive_exists(Path(out_dir)))
    with Evaluator(workers=1) as ev:
        (row,) = run_campaign([run], ev)
    run.archive.close()
    return row


def archive_exists(folder: Path) -> bool:
    return (Path(folder) / "archive.sqlite").exists()


def run_campaign_per_experiment(campaign: Campaign, out_dir: Path, client, resume: bool,
                                generations: int | None = None, on_done=None) -> list[dict]:
    """Whole experiments as Dask tasks, each worker owning one archive (out_dir must be on a filesystem the
    workers share). The manifest is written here; each experiment resumes from its own archive."""
    from distributed import as_completed

    runs = open_campaign(campaign, out_dir, resume, generations)
    jobs = [(str(r.out_dir.resolve()), r.experiment.model_dump_json(by_alias=True)) for r in runs]
    for r in runs:
        r.archive.close()
    futs = [client.submit(run_experiment_task, d, e, True, pure=False) for d, e in jobs]
    rows = {}
    for fut in as_completed(futs):
        row = fut.result()
        rows[row["label"]] = row
        if on_done:
            on_done(row)
    return [rows[r.experiment.label] for r in runs]


__all__ = ["open_campaign", "run_campaign", "run_campaign_per_experiment", "experiment_folders", "Experiment"]
