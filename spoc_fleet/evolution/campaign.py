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
from spoc_fleet.errors import SpocInputError
from spoc_fleet.fileio import write_json_atomic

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


__all__ = ["open_campaign", "run_campaign", "experiment_folders", "Experiment"]
