"""The run folder of a flight: trajectory CSV, summary.json, flight-path PNG, rerun recording, inputs.

The folder is built beside its destination and renamed into place, so it is whole or absent.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

import spoc_fleet
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.objectives import score
from spoc_fleet.core.schema import schema_name

FLIGHT_SCHEMA = schema_name("spoc.flight")


def check_out_dir(out: Path) -> Path:
    """The run folder must not exist yet (or be empty), and its parent must be writable."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SpocInputError("--out", f"{out} exists and is not an empty folder; give a new folder")
    parent = out.resolve().parent
    if not parent.exists():
        raise SpocInputError("--out", f"folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise SpocInputError("--out", f"folder {parent} is not writable")
    return out


def versions() -> dict:
    out = {"spoc_fleet": spoc_fleet.__version__}
    for dist in ("mavsdk", "eclipse-zenoh", "jsbsim", "pymavlink", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def objectives_of(record, mission: Mission) -> dict:
    """The same objectives as evaluation, on the recorded swarm phase."""
    pos = np.nan_to_num(record.positions_ned)[None]
    o = score(pos, [record.collided], mission)
    return {"aggregation": float(o.aggregation[0]), "motion": float(o.motion[0]), "cohesion": float(o.cohesion[0]),
            "collided": bool(record.collided), "first_collision_s": record.first_collision_s,
            "success": bool(o.success[0]), "cohesive_radius_m": mission.cohesive_radius_m}


def latency_summary(statuses: dict) -> dict:
    per = {str(i): st["latency_ms"] for i, st in statuses.items() if st and st.get("latency_ms")}
    if not per:
        return {"per_copter_p50_p99_ms": {}, "p50_ms": None, "p99_ms": None}
    return {"per_copter_p50_p99_ms": per, "p50_ms": float(np.median([v[0] for v in per.values()])),
            "p99_ms": float(max(v[1] for v in per.values()))}


def heading_drift_deg(record) -> dict:
    """Per copter, the largest heading change over the swarm phase (deg): the genome's sonars are body-fixed, so a
    flight controller that yaws the copter (ArduPilot's WP_YAW_BEHAVIOR != 0) turns every sensor with it."""
    yaw = np.asarray(record.yaws_rad, float)
    drift = np.degrees(np.max(np.abs(yaw - yaw[:1]), axis=0)) if yaw.size else np.zeros(0)
    return {str(i): float(d) for i, d in zip(record.statuses, drift)}


def write_run_folder(out: Path, record, genome: Genome, mission: Mission, *, genome_path: str | None,
                     mission_path: str | None, extra: dict | None = None, rerun: bool = True) -> dict:
    """Write the folder; returns the summary."""
    from spoc_fleet.plots import plot_paths
    from spoc_fleet.recording import write_rerun, write_trajectory_csv

    out = Path(out)
    objectives = objectives_of(record, mission)
    summary = {
        "schema": FLIGHT_SCHEMA,
        "objectives": objectives,
        "success_rate": float(objectives["success"]),  # one run: 1.0 when it was cohesive flight, else 0.0
        "genome_sha256": genome.sha256(),
        "genome": genome_path,
        "mission": mission_path or mission.name,
        "copters": len(record.statuses),
        "swarm_phase_s": float(record.times_s[-1]),
        "start_sim_time_s": record.start_sim_s,
        "samples": int(record.times_s.shape[0]),
        "latency": latency_summary(record.statuses),
        "heading_drift_deg": heading_drift_deg(record),
        "events": record.events,
        "copter_status": record.statuses,
        # what each copter's flight controller said it runs (AUTOPILOT_VERSION, read by its agent)
        "firmware_reported": {str(i): (st or {}).get("firmware", "") for i, st in record.statuses.items()},
        "dropped_messages": record.dropped,
        "versions": versions(),
        **(extra or {}),
    }
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.resolve().parent))
    try:
        write_trajectory_csv(tmp / "trajectory.csv", record.times_s, np.nan_to_num(record.positions_ned))
        (tmp / "genome.json").write_text(genome.to_json())
        (tmp / "mission.toml").write_text(mission.to_toml())
        title = (f"flight: AR {genome.ar_function}, {summary['copters']} copters, agg {objectives['aggregation']:.2f}, "
                 f"motion {objectives['motion']:.2f}" + (" (collision)" if record.collided else ""))
        plot_paths([np.nan_to_num(record.positions_ned)], tmp / "paths.png", [title])
        if rerun:
            write_rerun(tmp / "run.rrd", record.times_s, np.nan_to_num(record.positions_ned), genome, mission,
                        yaws_rad=record.yaws_rad, readings_m=record.readings_m, detected=record.detected,
                        application_id="spoc_fleet_fly")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
        os.chmod(tmp, 0o755)
        if out.exists():
            out.rmdir()  # empty, checked before the flight
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
