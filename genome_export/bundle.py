"""Deployment bundle: everything one copter's companion computer needs, with a SHA-256 manifest.

A bundle folder holds the spoc-fork and stock parameter files, the agent config (`spoc.agent/1`), a systemd
unit that runs `spoc-fleet agent --config agent.toml` and restarts it on failure, the mounting sheet, the
genome, the mission and `MANIFEST.json` (`spoc.bundle/1`, SHA-256 and size per file). It is built in a
temporary folder beside the target and renamed into place, so it appears whole or not at all.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from spoc_fleet.core import __version__
from spoc_fleet.core.fileio import check_empty_folder
from spoc_fleet.core.credentials import write_secret
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import AgentConfig, Fleet
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission

from spoc_fleet.core.fc_params import DEFAULT_FIRMWARE

from .params import build_parameters, header_lines, render

MANIFEST = "MANIFEST.json"
BUNDLE_SCHEMA = "spoc.bundle/1"
FILES = {
    "params": "spoc-fork.param",
    "stock_params": "ardupilot.param",
    "stock_qgc": "ardupilot.params",
    "agent": "agent.toml",
    "unit": "spoc-agent.service",
    "sheet": "sheet.pdf",
    "genome": "genome.json",
    "mission": "mission.toml",
}
DEFAULT_INSTALL_DIR = "/opt/spoc-fleet/bundle"
DEFAULT_SPOC_FLEET_BIN = "/opt/spoc-fleet/venv/bin/spoc-fleet"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def systemd_unit(copter_id: int, fleet: str, install_dir: str, spoc_fleet_bin: str) -> str:
    return f"""# systemd unit written by spoc-export {__version__} ({BUNDLE_SCHEMA})
# Install: copy the bundle to {install_dir}, then
#   sudo cp {install_dir}/{FILES['unit']} /etc/systemd/system/ && sudo systemctl enable --now spoc-agent
[Unit]
Description=SPOC fleet agent for copter {copter_id} of fleet {fleet}
Wants=network-online.target
After=network-online.target

[Service]
Type=simple
WorkingDirectory={install_dir}
ExecStart={spoc_fleet_bin} agent --config {install_dir}/{FILES['agent']}
Restart=on-failure
RestartSec=2s
# exit 2 is bad input (an insecure bus, a broken agent.toml): restarting cannot mend it
RestartPreventExitStatus=2
# the flight controller's serial port
SupplementaryGroups=dialout

[Install]
WantedBy=multi-user.target
"""


# the copter's own credentials in its bundle: bundle name -> (the [zenoh] field that names it, secret?)
CREDENTIALS = {"ca.pem": ("tls.root_ca_certificate", False), "copter.pem": ("tls.connect_certificate", False),
               "copter.key": ("tls.connect_private_key", True), "zenoh.password": ("auth.password_file", True)}


def copter_credentials(fleet: Fleet, copter_id: int, fleet_base: Path | None) -> dict[str, Path]:
    """Bundle name -> the fleet's file for this copter: exactly its own certificate, key and password, and the CA
    certificate (never the CA key, the router's or another copter's files). Missing files are named."""
    z = fleet.copter_zenoh(copter_id)
    out = {}
    for name, (field, _secret) in CREDENTIALS.items():
        section, attr = field.split(".")
        obj = getattr(z, section)
        rel = getattr(obj, attr) if obj is not None else None
        if rel is None:
            continue
        src = Path(rel) if Path(rel).is_absolute() or fleet_base is None else Path(fleet_base) / rel
        if not src.is_file():
            raise SpocInputError(f"zenoh.{field}", f"copter {copter_id}'s file {src} does not exist "
                                               "(spoc-fleet fleet init writes it)")
        out[name] = src
    return out


def agent_config(genome: Genome, fleet: Fleet, copter_id: int, date: str, carried: dict | None = None,
                 firmware: str = DEFAULT_FIRMWARE) -> AgentConfig:
    """The copter's agent.toml; the credential files it names are the bundle's own copies (`carried`)."""
    copter = fleet.copter_by_id(copter_id)
    zenoh = fleet.copter_zenoh(copter_id)
    for name in carried or {}:
        section, attr = CREDENTIALS[name][0].split(".")
        part = getattr(zenoh, section).model_copy(update={attr: name})
        zenoh = zenoh.model_copy(update={section: part})
    return AgentConfig(
        copter_id=copter.id, fleet=fleet.name, connection=copter.connection, genome=FILES["genome"],
        mission=FILES["mission"], ranges_source=copter.ranges_source, params=FILES["params"], zenoh=zenoh,
        home_ne_m=copter.home_ne_m,
        firmware=firmware, provenance={"genome_sha256": genome.sha256(), "tool": f"spoc-export {__version__}", "date": date},
    )


@dataclass(frozen=True)
class BundleResult:
    path: Path
    files: dict  # name -> sha256
    notes: tuple[str, ...]


def check_bundle_target(out_dir: Path) -> Path:
    """A bundle goes into a new or empty folder (checked before any work)."""
    return check_empty_folder(out_dir)


def write_bundle(genome: Genome, mission: Mission, fleet: Fleet, copter_id: int, out_dir: Path, *, source: str,
                 date: str, install_dir: str = DEFAULT_INSTALL_DIR,
                 spoc_fleet_bin: str = DEFAULT_SPOC_FLEET_BIN, fleet_base: Path | None = None,
                 firmware: str = DEFAULT_FIRMWARE, pdef=None, sitl: bool = False) -> BundleResult:
    """`fleet_base`: the fleet file's folder (its credential paths are relative to it). `pdef`
    (`spoc_fleet.core.pdef.Pdef`): the stock files for exactly the firmware whose metadata it is. `sitl`: the stock
    files a SITL copter arms with (`spoc-export params --sitl`; the rehearsal on real ArduCopter SITL instances)."""
    from spoc_fleet.core.fleet import security_gaps

    from .sheet import write_sheet

    out_dir = check_bundle_target(out_dir)
    copter = fleet.copter_by_id(copter_id)  # raises on an unknown copter before any work
    carried = copter_credentials(fleet, copter_id, fleet_base)
    cfg = agent_config(genome, fleet, copter_id, date, carried, firmware)
    fc = fleet.flight_controller
    fork = build_parameters(genome, mission, "spoc-fork", sysid=copter.id)
    stock = build_parameters(genome, mission, "ardupilot", firmware, sysid=copter.id, fc=fc, pdef=pdef, sitl=sitl)
    stock_qgc = build_parameters(genome, mission, "qgc-ardupilot", firmware, sysid=copter.id, fc=fc, pdef=pdef,
                                 sitl=sitl)
    notes = list(stock.notes)
    gaps = security_gaps(cfg.zenoh, bool(fleet.acl and fleet.acl.enabled))
    if gaps:
        notes.append(f"fleet {fleet.name}'s bus is not secure (missing {'; '.join(gaps)}): the agent refuses it "
                     "unless started with --insecure; `spoc-fleet fleet init` makes a secure fleet")
    if copter.genome is not None:
        notes.append(f"fleet file names genome {copter.genome!r} for copter {copter_id}; the bundle carries {source}")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        extra = [f"fleet {fleet.name}, copter {copter_id}"]
        fw = firmware if pdef is None else pdef.describe()
        stock_extra = extra + [f"firmware {fw}, system id {copter.id}, board {fc.board}"]
        (tmp / FILES["params"]).write_text(render(fork, header_lines(genome, "spoc-fork", source, date, extra)))
        (tmp / FILES["stock_params"]).write_text(render(stock, header_lines(genome, "ardupilot", source, date,
                                                                            stock_extra)))
        (tmp / FILES["stock_qgc"]).write_text(render(stock_qgc, header_lines(genome, "qgc-ardupilot", source, date,
                                                                             stock_extra)))
        (tmp / FILES["agent"]).write_text(
            f"# {cfg.schema_} for copter {copter_id} of fleet {fleet.name}, written by spoc-export "
            f"{__version__} on {date}; paths are relative to this file\n" + cfg.to_toml())
        (tmp / FILES["unit"]).write_text(systemd_unit(copter_id, fleet.name, install_dir, spoc_fleet_bin))
        (tmp / FILES["genome"]).write_text(genome.to_json())
        (tmp / FILES["mission"]).write_text(mission.to_toml())
        write_sheet(genome, mission, tmp / FILES["sheet"], source=source, date=date, fc=fc)
        for name, src in carried.items():
            if CREDENTIALS[name][1]:
                write_secret(tmp / name, src.read_bytes())
            else:
                (tmp / name).write_bytes(src.read_bytes())
        files = {name: sha256_file(tmp / name) for name in sorted([*FILES.values(), *carried])}
        manifest = {
            "schema": BUNDLE_SCHEMA, "fleet": fleet.name, "copter_id": copter_id, "firmware": firmware,
            **({"firmware_metadata": pdef.describe()} if pdef is not None else {}), "genome_sha256": genome.sha256(),
            "source": source, "mission": mission.name, "tool": f"spoc-export {__version__}", "date": date,
            "files": {name: {"sha256": h, "bytes": (tmp / name).stat().st_size} for name, h in files.items()},
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        if out_dir.exists():
            out_dir.rmdir()  # empty (checked above)
        os.replace(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return BundleResult(out_dir, files, tuple(notes))


def load_problem(path: Path) -> str | None:
    """Load one bundle file with the loader the agent (or the flight controller's tools) uses; None when it loads.

    agent.toml -> spoc_fleet.core.fleet.load_agent_config, mission.toml -> load_mission, genome.json -> load_genome
    (with that mission's sensor bounds when it loads), other .toml/.json -> tomllib/json, .param/.params ->
    the parameter-file parser, .pdf -> the PDF header; other files only by hash.
    """
    import tomllib

    from spoc_fleet.core.fleet import load_agent_config
    from spoc_fleet.core.genome import load_genome
    from spoc_fleet.core.mission import load_mission

    from .params import parse_param_text

    name = path.name
    try:
        if name == FILES["agent"]:
            load_agent_config(path)
        elif name == FILES["mission"]:
            load_mission(path)
        elif name == FILES["genome"]:
            mp = path.parent / FILES["mission"]
            try:
                sensors = load_mission(mp).sensors if mp.exists() else None
            except (SpocInputError, OSError):
                sensors = None
            load_genome(path, sensors)
        elif path.suffix == ".toml":
            tomllib.loads(path.read_text(encoding="utf-8"))
        elif path.suffix == ".json":
            json.loads(path.read_text(encoding="utf-8"))
        elif path.suffix in (".param", ".params"):
            parse_param_text(path.read_text(encoding="utf-8"), str(path))
        elif path.suffix == ".pdf":
            if not path.read_bytes()[:5] == b"%PDF-":
                return "not a PDF"
    except SpocInputError as exc:
        return str(exc)
    except (ValueError, UnicodeDecodeError, OSError) as exc:  # tomllib/json decode errors are ValueErrors
        return f"{type(exc).__name__}: {exc}"
    return None


@dataclass(frozen=True)
class Verification:
    ok: bool
    problems: tuple[str, ...]  # changed or missing files: the bundle is not what was exported
    warnings: tuple[str, ...]  # files the manifest does not list
    checked: int


def verify_bundle(bundle_dir: Path, fleet_ca: Path | None = None) -> Verification:
    """Check every file against MANIFEST.json, and the copter's credentials against the fleet's CA.
    Raises SpocInputError when there is no readable manifest."""
    bundle_dir = Path(bundle_dir)
    if not bundle_dir.is_dir():
        raise SpocInputError("DIR", f"{bundle_dir} is not a folder")
    mpath = bundle_dir / MANIFEST
    if not mpath.exists():
        raise SpocInputError("DIR", f"{bundle_dir} has no {MANIFEST}; it is not a spoc-export bundle")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
        if manifest.get("schema") != BUNDLE_SCHEMA:
            raise SpocInputError("schema", f"must be {BUNDLE_SCHEMA!r} (got {manifest.get('schema')!r})", str(mpath))
        entries = manifest["files"]
        if not isinstance(entries, dict):
            raise TypeError
        expected = {name: str(e["sha256"]) for name, e in entries.items()}
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError):
        raise SpocInputError("files", "manifest is not valid JSON with a files table of sha256 values", str(mpath)) from None
    problems = []
    for name, want in sorted(expected.items()):
        p = bundle_dir / name
        if Path(name).is_absolute() or ".." in Path(name).parts:
            problems.append(f"{name}: manifest entry points outside the bundle")
        elif not p.is_file():
            problems.append(f"{name}: missing")
        elif (got := sha256_file(p)) != want:
            problems.append(f"{name}: changed (sha256 {got[:16]}..., manifest {want[:16]}...)")
        elif (why := load_problem(p)) is not None:
            problems.append(f"{name}: does not load: {why}")
    listed = set(expected) | {MANIFEST}
    warnings = [f"{p.name}: not in the manifest" for p in sorted(bundle_dir.iterdir()) if p.name not in listed]
    if not problems:
        problems += credential_problems(bundle_dir, manifest, fleet_ca)
    return Verification(not problems, tuple(problems), tuple(warnings), len(expected))


def credential_problems(bundle_dir: Path, manifest: dict, fleet_ca: Path | None = None) -> list[str]:
    """The copter's certificate must be signed by the fleet's CA (`fleet_ca`, else the CA certificate the
    bundle carries), valid now, name this copter, match its key; keys and passwords must be mode 0600."""
    from spoc_fleet.core.credentials import check_certificate

    problems = []
    files = manifest.get("files", {})
    for name, (_field, secret) in CREDENTIALS.items():
        p = bundle_dir / name
        if secret and name in files and p.is_file() and p.stat().st_mode & 0o077:
            problems.append(f"{name}: readable by others (mode {p.stat().st_mode & 0o777:o}; chmod 600)")
    if "copter.pem" not in files:
        return problems
    ca = Path(fleet_ca) if fleet_ca is not None else bundle_dir / "ca.pem"
    if fleet_ca is not None and (bundle_dir / "ca.pem").is_file() and \
            (bundle_dir / "ca.pem").read_bytes().strip() != Path(fleet_ca).read_bytes().strip():
        problems.append(f"ca.pem: not the fleet's CA certificate {fleet_ca}")
    try:
        check_certificate(bundle_dir / "copter.pem", ca, bundle_dir / "copter.key",
                          f"copter-{manifest.get('copter_id')}", field="copter.pem")
    except SpocInputError as exc:
        problems.append(f"copter.pem: {exc.problem}")
    return problems
