"""`spoc-fleet rehearse --fleet F`: a dress rehearsal of a real, secure fleet on this machine (launcher.rehearse)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from spoc_fleet.core.behaviour import parse_ar_function
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE
from spoc_fleet.core.firmware import AUTOPILOTS, FIRMWARES
from spoc_fleet.core.mission import load_mission

from ..core.cli import choice, console, guarded

Autopilot, Firmware = choice(*AUTOPILOTS), choice(*FIRMWARES)


def register(app: typer.Typer) -> None:
    @app.command("rehearse")
    @guarded
    def rehearse(
        fleet_file: Path = typer.Option(..., "--fleet", help="fleet file (spoc.fleet/1), secure (spoc-fleet fleet init)"),
        genome: Optional[Path] = typer.Option(None, "--genome", "-g", help="genome file (default: the fleet's, "
                                              "else the reference individual)"),
        reference: bool = typer.Option(False, "--reference", help="fly the thesis's reference individual"),
        ar: str = typer.Option("III", "--ar", help="AR function of --reference"),
        mission: Optional[Path] = typer.Option(None, "--mission", "-m", help="mission file; default the fleet's, "
                                               "else the thesis's"),
        duration: Optional[float] = typer.Option(None, "--duration", help="swarm phase in s (default: the mission's)"),
        seed: int = typer.Option(0, "--seed", help="seed of the simulated world"),
        autopilot: Autopilot = typer.Option("ardupilot", "--autopilot", help="simulated identity"),
        firmware: Firmware = typer.Option(DEFAULT_FIRMWARE, "--firmware", help="the flight controllers' firmware "
                                          "(what the world serves and the bundles are made for)"),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="run folder (default runs/rehearse-<time>)"),
        fault: list[str] = typer.Option([], "--fault", help="kill-agent:ID@T or garbage:ID@T, ID the fleet's copter "
                                        "id, T in s after the start (repeatable)"),
        param_override: list[str] = typer.Option([], "--param-override", help="give copter ID's flight controller "
                                                 "another value, ID:NAME=VALUE (repeatable)"),
        rerun: bool = typer.Option(False, "--rerun", help="watch it live in the rerun viewer (needs a display)"),
        logs: bool = typer.Option(False, "--logs", help="keep the router's, world's and agents' logs in the run folder"),
    ):
        """Fly a real fleet's whole stack on this machine: its router, a simulated world over serial links, one
        agent per copter from its own bundle (as its systemd unit starts it) and the coordinator, all over mutual
        TLS with authentication and the ACL.

        Same run folder as `fly --sim`; wall time (speed 1, as on hardware)."""
        from spoc_fleet.core.fleet import fleet_security_gaps, load_fleet
        from spoc_fleet.fly.launcher import Rehearsal, parse_fault, rehearse as run_rehearsal

        from .fly_cmd import _progress, flight_run_folder

        fl = load_fleet(fleet_file)
        gaps = fleet_security_gaps(fl)
        if gaps:
            raise SpocInputError("--fleet", f"a rehearsal flies the fleet as deployed, over mutual TLS, auth and the "
                                            f"ACL; this fleet lacks {'; '.join(gaps)} (make one: spoc-fleet fleet init)")
        if fl.router is None or not fl.router.certificate:
            raise SpocInputError("--fleet", "the fleet has no [router] certificate (spoc-fleet fleet init writes one)")
        if genome is not None and reference:
            raise SpocInputError("--genome/--reference", "give one of them")
        parse_ar_function(ar, "--ar")
        base = fleet_file.resolve().parent
        if mission is None and fl.mission:
            mission = base / fl.mission
        if genome is None and not reference and fl.genome:
            genome = base / fl.genome
        m = load_mission(mission)
        ids = [c.id for c in fl.copter]
        if duration is not None and not duration > 0:
            raise SpocInputError("--duration", f"must be > 0 (got {duration})")
        if duration and duration * m.scenario.record_rate_hz + 1 < m.scenario.objective_window:
            raise SpocInputError("--duration", f"must cover the {m.scenario.objective_window}-sample objective window "
                                 f"({(m.scenario.objective_window - 1) / m.scenario.record_rate_hz:g} s at least)")
        faults = [parse_fault(f, len(ids), ids) for f in fault]
        if any(f.kind == "mute-ranges" for f in faults):
            raise SpocInputError("--fault", "mute-ranges needs the world on Zenoh; in a rehearsal the copters read "
                                            "their ranges from their flight controllers (use fly --sim)")
        if any(f.kind == "freeze-agent" for f in faults):
            raise SpocInputError("--fault", "freeze-agent needs the agents' test hook; a rehearsal starts them as "
                                            "their systemd units do (use fly --sim)")
        for o in param_override:
            cid, _, rest = o.partition(":")
            if "=" not in rest or not cid.isdigit() or int(cid) not in ids:
                raise SpocInputError("--param-override", f"must look like {ids[0]}:SWARM_AP_PRM_A=3.5 with a copter "
                                                         f"id of the fleet {ids} (got {o!r})")
        m = m.with_changes(scenario={"swarm_size": len(ids)})

        def run(g, gpath, mpath, log_dir, on_pose):
            console.print(f"rehearsing fleet {fl.name!r}: {len(ids)} copters, AR {g.ar_function}, genome "
                          f"{g.sha256()[:12]}; router, world, agents and coordinator on this machine (wall time)")
            return run_rehearsal(Rehearsal(fleet_path=fleet_file, genome=g, genome_path=gpath, mission=m,
                                           mission_path=mpath, duration_s=duration or None, seed=seed,
                                           autopilot=autopilot, faults=faults, param_overrides=list(param_override),
                                           firmware=firmware),
                                 progress=_progress, log_dir=log_dir, on_pose=on_pose)

        flight_run_folder(out, "rehearse", genome, ar, m, mission, len(ids), logs, rerun, run,
                          {"speed": 1.0, "seed": seed, "autopilot": autopilot, "firmware": firmware, "sim": True,
                           "rehearsal": True,
                           "fleet": fl.name, "copter_ids": ids, "faults": [f.__dict__ for f in faults],
                           "security": "mutual TLS, user/password, ACL"})
