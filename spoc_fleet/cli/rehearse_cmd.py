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


@guarded
def rehearse(
    fleet_file: Path = typer.Option(..., "--fleet", help="fleet file (spoc.fleet/1), secure (spoc-fleet fleet init)"),
    genome: Optional[Path] = typer.Option(None, "--genome", "-g", help="genome file (default: the fleet's, "
                                          "else the shipped cohesive genome)"),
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
    arducopter: Optional[Path] = typer.Option(None, "--arducopter", help="fly real ArduCopter SITL instances "
                                              "(this build/sitl/bin/arducopter, their own physics) in place of "
                                              "the simulated world, each loaded with its bundle's file"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="--arducopter's own parameter metadata "
                                        "(apm.pdef.xml[.gz]): the files are made for exactly that firmware"),
    sitl_defaults: Optional[Path] = typer.Option(None, "--sitl-defaults", help="ArduPilot's SITL defaults the "
                                                 "instances boot with (default: copter.parm beside the binary or "
                                                 "Tools/autotest/default_params/copter.parm of its source tree)"),
    sitl_dir: Optional[Path] = typer.Option(None, "--sitl-dir", help="keep the SITL instances' working folders "
                                            "(eeprom.bin, logs) here; given again, the copters boot as they "
                                            "were left (default: a temporary folder)"),
    missions: int = typer.Option(1, "--missions", help="fly this many missions in a row on the same SITL "
                                 "instances (each arms from where the last left it); run folders OUT/mission-K"),
    origin: Optional[str] = typer.Option(None, "--origin", help="LAT,LON,ALT of the fleet frame's origin for "
                                         "--arducopter (default ArduPilot's SITL site CMAC)"),
):
    """Fly a real fleet's whole stack on this machine: its router, a simulated world over serial links, one
    agent per copter from its own bundle (as its systemd unit starts it) and the coordinator, all over mutual
    TLS with authentication and the ACL.

    Same run folder as `fly --sim`; wall time (speed 1, as on hardware)."""
    from spoc_fleet.core.fleet import fleet_security_gaps, load_fleet
    from spoc_fleet.fly.launcher import Rehearsal, parse_fault, rehearse as run_rehearsal

    from .fly_cmd import FlightOutput, FlightSource, _progress, flight_run_folder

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
    if missions < 1:
        raise SpocInputError("--missions", f"must be at least 1 (got {missions})")
    real = None
    if arducopter is None:
        for name, given in (("--pdef", pdef), ("--missions", missions > 1 or None),
                            ("--sitl-defaults", sitl_defaults), ("--sitl-dir", sitl_dir), ("--origin", origin)):
            if given is not None:
                raise SpocInputError(name, "is for real ArduCopter SITL instances: give --arducopter PATH too")
    else:
        if param_override:
            raise SpocInputError("--param-override", "changes the simulated vehicles; with --arducopter each "
                                                     "copter holds what its bundle's file says")
        real = RealFirmware.check(arducopter, pdef, sitl_defaults, sitl_dir, origin, firmware, fl, m)
        firmware = real.firmware
    if missions > 1:
        from spoc_fleet.fly.run_folder import check_out_dir

        out = out or Path("runs") / f"rehearse-{_stamp()}"
        check_out_dir(out)  # every mission's folder goes in it
    extra = {"speed": 1.0, "seed": seed, "autopilot": autopilot, "firmware": firmware, "sim": real is None,
             "rehearsal": True, "fleet": fl.name, "copter_ids": ids, "faults": [f.__dict__ for f in faults],
             "security": "mutual TLS, user/password, ACL"}

    def flight(sitls, k: int):
        def run(g, gpath, mpath, log_dir, on_pose):
            where = "the simulated world" if sitls is None else f"{len(ids)} ArduCopter SITL instances"
            console.print(f"rehearsing fleet {fl.name!r}" + (f", mission {k} of {missions}" if missions > 1 else "")
                          + f": {len(ids)} copters, AR {g.ar_function}, genome {g.sha256()[:12]}; router, {where}, "
                          "agents and coordinator on this machine (wall time)")
            return run_rehearsal(Rehearsal(fleet_path=fleet_file, genome=g, genome_path=gpath, mission=m,
                                           mission_path=mpath, duration_s=duration or None, seed=seed,
                                           autopilot=autopilot, faults=faults,
                                           param_overrides=list(param_override), firmware=firmware, sitl=sitls,
                                           reboot_names=real.reboot_names if real else frozenset(),
                                           pdef=real.pdef if real else None),
                                 progress=_progress, log_dir=log_dir, on_pose=on_pose)

        folder = out if missions == 1 else out / f"mission-{k}"
        if missions > 1:
            folder.parent.mkdir(parents=True, exist_ok=True)
        info = {**extra, **({"mission_of": [k, missions]} if missions > 1 else {}),
                **(real.summary(sitls) if real else {})}
        src = FlightSource(False, fleet_file, mission, genome, reference, ar, duration, firmware)
        flight_run_folder(src, FlightOutput(folder, rerun, logs), "rehearse", m, len(ids), run, info)

    if real is None:
        flight(None, 1)
        return
    with real.instances(ids, _progress) as sitls:
        for k in range(1, missions + 1):
            flight(sitls, k)


def register(app: typer.Typer) -> None:
    app.command("rehearse")(rehearse)


def _stamp() -> str:
    from datetime import datetime

    return datetime.now().strftime("%Y%m%d-%H%M%S")


class RealFirmware:
    """`rehearse --arducopter`: the checked binary, its defaults and metadata, where the instances stand."""

    def __init__(self, binary, parm, pdef, firmware: str, reboot_names, sitl_dir, origin, homes):
        self.binary, self.parm, self.pdef, self.firmware = binary, parm, pdef, firmware
        self.reboot_names, self.sitl_dir, self.origin, self.homes = frozenset(reboot_names), sitl_dir, origin, homes

    @classmethod
    def check(cls, arducopter: Path, pdef: Optional[Path], sitl_defaults: Optional[Path], sitl_dir: Optional[Path],
              origin: Optional[str], firmware: str, fleet, mission) -> "RealFirmware":
        """Every input checked before anything starts (bad input: one line, exit 2, nothing started or written)."""
        from spoc_fleet.core.fileio import check_empty_folder
        from spoc_fleet.fly.arducopter import check_arducopter
        from spoc_fleet.fly.sitl_fleet import DEFAULT_ORIGIN, check_sitl_parm

        binary = check_arducopter(arducopter)
        parm = check_sitl_parm(sitl_defaults, binary.path)
        meta, reboot = None, ()
        if pdef is not None:
            from spoc_fleet.core.pdef import load_pdef

            meta = load_pdef(pdef)
            reboot = meta.reboot_required()
        firmware = firmware_for(binary, meta, firmware)
        if sitl_dir is not None and sitl_dir.exists() and not sitl_dir.is_dir():
            raise SpocInputError("--sitl-dir", f"{sitl_dir} is not a folder")
        if sitl_dir is not None and sitl_dir.is_dir() and any(sitl_dir.iterdir()) and not any(
                (sitl_dir / f"copter-{c.id}").is_dir() for c in fleet.copter):
            check_empty_folder(sitl_dir, "--sitl-dir")  # a folder of something else: refuse it
        lla = DEFAULT_ORIGIN
        if origin is not None:
            try:
                lla = tuple(float(v) for v in origin.split(","))
            except ValueError:
                lla = ()
            if len(lla) != 3 or not (-90 <= lla[0] <= 90 and -180 <= lla[1] <= 180):
                raise SpocInputError("--origin", f"must be LAT,LON,ALT in degrees and metres (got {origin!r})")
        return cls(binary, parm, meta, firmware, reboot, sitl_dir, lla, fleet_homes(fleet, mission))

    def instances(self, ids, progress):
        """The SITL instances, started (a context manager: stopped at the end, also on Ctrl-C)."""
        import contextlib
        import shutil
        import tempfile

        from spoc_fleet.fly.sitl_fleet import SitlFleet

        @contextlib.contextmanager
        def managed():
            work = self.sitl_dir or Path(tempfile.mkdtemp(prefix="spoc-sitl-"))
            fleet = SitlFleet(self.binary, ids, self.homes, work, defaults=[self.parm], origin=self.origin)
            try:
                with fleet:
                    progress(f"{len(ids)} ArduCopter SITL instances (V{self.binary.version}, --model quad) at their "
                             f"places around {self.origin[0]:.6f}, {self.origin[1]:.6f}; working folders in {work}")
                    yield fleet
            finally:
                if self.sitl_dir is None:
                    shutil.rmtree(work, ignore_errors=True)

        return managed()

    def summary(self, sitls) -> dict:
        return {"arducopter": {"binary": str(self.binary.path), "version": self.binary.version,
                               "git_hash": self.binary.git_hash, "defaults": str(self.parm),
                               "pdef": self.pdef.path if self.pdef else None, "origin": list(self.origin),
                               "homes_ne_m": {str(c.copter_id): list(c.home_ne_m) for c in sitls.copters.values()}}}


def firmware_for(binary, pdef, firmware: str) -> str:
    """Which firmware the bundles are made for: the --pdef's, else the release whose facts the project holds when
    the binary's banner names exactly it, else bad input asking for --pdef (a dev build, a point release, a fork)."""
    from spoc_fleet.core.firmware import FIRMWARE

    if pdef is not None:
        return firmware  # the export resolves names, units and ranges from the metadata
    known = {f.release: f.name for f in FIRMWARE.values() if f.stock and f.release}
    release = tuple(int(v) for v in binary.release.split("."))
    if binary.is_release and release in known:
        return known[release]
    raise SpocInputError("--pdef", f"{binary.path} is ArduCopter V{binary.version}, not a release the project knows "
                                   f"({', '.join('%d.%d.%d' % r for r in sorted(known))}); give its own "
                                   "apm.pdef.xml (ArduPilot's Tools/autotest/param_metadata/param_parse.py --vehicle "
                                   "ArduCopter --format xml, in the source it was built from)")


def fleet_homes(fleet, mission):
    """Where each copter stands in the fleet's frame: the fleet file's `home_ne_m`, or, when it gives none (all at
    the origin), the mission's formation. Two copters closer than the collision distance are bad input."""
    import numpy as np

    from spoc_fleet.core.episode import formation
    from spoc_fleet.core.fleet import check_homes

    homes = np.array([c.home_ne_m for c in fleet.copter], float)
    if not homes.any():
        homes = formation(len(fleet.copter), mission)[:, :2]
    check_homes([c.id for c in fleet.copter], homes, mission)
    return homes
