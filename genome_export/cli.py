"""`spoc-export`: parameter files, mounting sheets and deployment bundles from a genome.

Bad input (genome, mission, fleet, option values, output paths) exits with status 2 and one message naming
what is wrong, before any output file exists; every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from spoc_fleet.core.cli import choice, console, err_console, guarded, new_app, run_app
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.choices import PAPERS_MM
from spoc_fleet.core.firmware import FLAVOUR, FLAVOURS, STOCK_FLAVOURS
from spoc_fleet.core.fileio import atomic_path, check_writable, write_text_atomic
from spoc_fleet.core.genome import load_genome
from spoc_fleet.core.mission import Mission, load_mission

from .params import DEFAULT_FIRMWARE, FIRMWARES, RNGFND_TYPE_SITL, build_parameters, header_lines, render

app = new_app("spoc-export", "Export a SPOC genome to hardware: ArduPilot parameters, a printable mounting sheet, "
              "a deployment bundle.")

Flavour, Firmware, Paper = choice(*FLAVOURS), choice(*FIRMWARES), choice(*PAPERS_MM)  # option types
MISSION_HELP = "mission file (comfort distance, frame radius, sensor bounds); default: the thesis mission"


def now_utc() -> str:
    """ISO date-time in UTC; SOURCE_DATE_EPOCH (reproducible builds) overrides the clock."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    t = _dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc) if epoch else _dt.datetime.now(_dt.timezone.utc)
    return t.replace(microsecond=0).isoformat().replace("+00:00", "Z")


def check_output(path: Path, name: str) -> Path:
    """check_writable, and the parent must be a folder (root may write anywhere, but not under a file)."""
    check_writable(path, name)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SpocInputError(name, f"{parent} is not a folder")
    return path


def os_errors(fn):
    """An OSError while writing (disk full, permissions) becomes bad-output input: exit 2, no traceback."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except OSError as exc:
            raise SpocInputError("output", f"cannot write {exc.filename or ''}: {exc.strerror or exc}") from None

    return wrapper


def _inputs(genome: Path, mission: Optional[Path]):
    m = load_mission(mission)
    return load_genome(genome, m.sensors), m


def _check_sysid(sysid: int) -> None:
    if not 1 <= sysid <= 255:
        raise SpocInputError("--sysid", f"must be a MAVLink system id in 1..255 (got {sysid})")


def _fleet_fc(fleet: Optional[Path]):
    """The fleet file's [flight_controller] (board, analog pins, companion port); None = the default board."""
    if fleet is None:
        return None
    from spoc_fleet.core.fleet import load_fleet

    return load_fleet(fleet).flight_controller


def _notes(notes) -> None:
    from rich.markup import escape  # a note may name a TOML table such as [zenoh.auth]: text, not markup

    for n in notes:
        err_console.print(f"[yellow]note:[/] {escape(n)}", highlight=False, soft_wrap=True)


@app.command("params")
@guarded
@os_errors
def params_cmd(
    genome: Path = typer.Argument(..., help="genome file (spoc.genome/2; /1 read as damping 0)"),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="parameter file to write; default: stdout"),
    flavour: Flavour = typer.Option("spoc-fork", "--flavour", help="parameter file flavour"),
    firmware: Optional[Firmware] = typer.Option(None, "--firmware", help=f"stock firmware release (default "
                                                 f"{DEFAULT_FIRMWARE})"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="the stock firmware's own parameter metadata "
                                        "(apm.pdef.xml[.gz]): the file for exactly that firmware"),
    sysid: int = typer.Option(1, "--sysid", help="the copter's MAVLink system id, 1..255 (QGC VEHICLE_ID)"),
    fleet: Optional[Path] = typer.Option(None, "--fleet", help="fleet file whose [flight_controller] names the board"),
    sitl: bool = typer.Option(False, "--sitl", help="a file for ArduPilot SITL: spoc-fork RNGFNDx_TYPE = 100 as "
                              "thesis listing 5.1; stock: the sonars SITL cannot simulate become TYPE 100"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help=MISSION_HELP),
):
    """ArduPilot parameters: the swarm fork's set (listing 5.1) or the whole stock-firmware FINken file, as .param or QGC."""
    from spoc_fleet.core.pdef import load_pdef

    _check_sysid(sysid)
    stock = FLAVOUR[flavour].stock
    if pdef is not None and firmware is not None:
        raise SpocInputError("--pdef", "give --pdef (any firmware, by its metadata) or --firmware (a release), not both")
    if pdef is not None and not stock:
        raise SpocInputError("--pdef", f"is for the stock flavours ({', '.join(STOCK_FLAVOURS)}), not {flavour}")
    if output is not None:
        check_output(output, "--output")
    meta = load_pdef(pdef) if pdef is not None else None
    firmware = firmware or DEFAULT_FIRMWARE
    fc = _fleet_fc(fleet)
    g, m = _inputs(genome, mission)
    pset = build_parameters(g, m, flavour, firmware, sysid=sysid, fc=fc,
                            rangefinder_type=RNGFND_TYPE_SITL if sitl and not stock else None, pdef=meta,
                            sitl=sitl and stock)
    fw = f"firmware {meta.describe()}" if meta is not None else f"firmware {firmware}"
    extra = [f"{fw}, system id {sysid}"] + (["SITL FILE: for ArduPilot SITL, not a real copter (see the NOTE)"]
                                            if sitl and stock else []) if stock else []
    text = render(pset, header_lines(g, flavour, str(genome), now_utc(), extra))
    if output is None:
        sys.stdout.write(text)
    else:
        write_text_atomic(output, text, "--output")
        console.print(f"wrote {output}  ({flavour}, {len(pset.params)} parameters, genome {g.sha256()[:12]})")
    for q in pset.quantisation:
        err_console.print(f"RNGFND{q.instance} (gene {q.gene}): yaw {q.yaw_deg:.1f} deg -> ORIENT {q.orient} "
                          f"({q.orient_deg:.0f} deg), error {q.error_deg:+.1f} deg", highlight=False)
    _notes(pset.notes)


@app.command("sheet")
@guarded
@os_errors
def sheet_cmd(
    genome: Path = typer.Argument(..., help="genome file (spoc.genome/2; /1 read as damping 0)"),
    output: Path = typer.Option(..., "-o", "--output", help="PDF to write"),
    svg: Optional[Path] = typer.Option(None, "--svg", help="also the whole template at 1:1 as SVG"),
    png: Optional[Path] = typer.Option(None, "--png", help="also a PNG preview of the template"),
    paper: Paper = typer.Option("a4", "--paper", help="paper size"),
    max_thrust_n: Optional[float] = typer.Option(None, "--max-thrust-n", help="total max thrust for the mass budget"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help=MISSION_HELP),
):
    """The printable mounting sheet: 1:1 template (tiled when the frame is larger than the paper), table, AR plot."""
    from .sheet import write_sheet

    if max_thrust_n is not None and not max_thrust_n > 0:
        raise SpocInputError("--max-thrust-n", f"must be > 0 (got {max_thrust_n})")
    outs = [(output, "--output", ".pdf"), (svg, "--svg", ".svg"), (png, "--png", ".png")]
    for path, name, suffix in outs:
        if path is not None:
            check_output(path, name)
            if path.suffix.lower() != suffix:
                raise SpocInputError(name, f"file name must end in {suffix} (got {path.name})")
    given = [p.resolve() for p, _n, _s in outs if p is not None]
    if len(set(given)) != len(given):
        raise SpocInputError("--output/--svg/--png", "give three different files")
    g, m = _inputs(genome, mission)
    with contextlib.ExitStack() as stack:
        tmp = {name: (stack.enter_context(atomic_path(p, name)) if p is not None else None) for p, name, _s in outs}
        pages = write_sheet(g, m, tmp["--output"], paper=paper, source=str(genome), date=now_utc(),
                            svg_path=tmp["--svg"], png_path=tmp["--png"], max_thrust_n=max_thrust_n)
    console.print(f"wrote {output} ({pages} pages, {paper})" + "".join(f", {p}" for p in (svg, png) if p))


def _bundle_mission(mission: Optional[Path], fleet_path: Path, fleet) -> Mission:
    if mission is not None or fleet.mission is None:
        return load_mission(mission)
    return load_mission(fleet_path.resolve().parent / fleet.mission)


@app.command("bundle")
@guarded
@os_errors
def bundle_cmd(
    genome: Path = typer.Argument(..., help="genome file (spoc.genome/2; /1 read as damping 0)"),
    copter_id: int = typer.Option(..., "--copter-id", help="the copter's id in the fleet file"),
    fleet: Optional[Path] = typer.Option(None, "--fleet", help="fleet file (spoc.fleet/1); default missions/fleets/finken.toml"),
    output: Path = typer.Option(..., "-o", "--output", help="bundle folder to create (must not exist or be empty)"),
    install_dir: str = typer.Option("/opt/spoc-fleet/bundle", "--install-dir", help="where the bundle lives on the companion"),
    spoc_fleet_bin: str = typer.Option("/opt/spoc-fleet/venv/bin/spoc-fleet", "--spoc-fleet-bin",
                                       help="spoc-fleet executable on the companion"),
    mission: Optional[Path] = typer.Option(None, "--mission", "-m", help=MISSION_HELP + " (or the fleet's)"),
    firmware: Optional[Firmware] = typer.Option(None, "--firmware", help=f"stock firmware release (default "
                                                 f"{DEFAULT_FIRMWARE})"),
    pdef: Optional[Path] = typer.Option(None, "--pdef", help="the stock firmware's own parameter metadata "
                                        "(apm.pdef.xml[.gz]): the stock files for exactly that firmware"),
):
    """One copter's deployment bundle: params, agent config, systemd unit, sheet, genome, mission, MANIFEST.json."""
    from importlib import resources

    from spoc_fleet.core.fleet import load_fleet
    from spoc_fleet.core.pdef import load_pdef

    if pdef is not None and firmware is not None:
        raise SpocInputError("--pdef", "give --pdef (any firmware, by its metadata) or --firmware (a release), not both")
    meta = load_pdef(pdef) if pdef is not None else None
    firmware = firmware or DEFAULT_FIRMWARE

    from .bundle import check_bundle_target, write_bundle

    for value, name in ((install_dir, "--install-dir"), (spoc_fleet_bin, "--spoc-fleet-bin")):
        if not value.startswith("/") or any(c.isspace() or c in "\"'\\%$" for c in value):
            raise SpocInputError(name, f"must be an absolute path without spaces, quotes, % or $ (it goes into a "
                                       f"systemd ExecStart line; got {value!r})")
    check_bundle_target(output)
    fleet_path = fleet or Path(str(resources.files("missions").joinpath("fleets/finken.toml")))
    f = load_fleet(fleet_path)
    f.copter_by_id(copter_id)
    m = _bundle_mission(mission, fleet_path, f)
    g = load_genome(genome, m.sensors)
    res = write_bundle(g, m, f, copter_id, output, source=str(genome), date=now_utc(), install_dir=install_dir,
                       spoc_fleet_bin=spoc_fleet_bin, fleet_base=fleet_path.resolve().parent, firmware=firmware,
                       pdef=meta)
    console.print(f"wrote bundle {res.path} for copter {copter_id} of fleet {f.name}: {len(res.files)} files + MANIFEST.json")
    _notes(res.notes)


@app.command("verify")
@guarded
def verify_cmd(bundle: Path = typer.Argument(..., metavar="DIR", help="bundle folder"),
               fleet: Optional[Path] = typer.Option(None, "--fleet", help="fleet file: check the copter's certificate "
                                                    "against this fleet's CA (default: the CA the bundle carries)")):
    """Check a bundle against its MANIFEST.json and its credentials against the fleet's CA: exit 1 when a file
    changed or is missing, or the certificate is not the fleet's, not valid now, or not this copter's."""
    from .bundle import verify_bundle

    fleet_ca = None
    if fleet is not None:
        from spoc_fleet.core.fleet import load_fleet

        fl = load_fleet(fleet)
        if fl.zenoh.tls is None:
            raise SpocInputError("--fleet", f"fleet {fl.name!r} has no [zenoh.tls] root_ca_certificate to check against")
        fleet_ca = fleet.resolve().parent / fl.zenoh.tls.root_ca_certificate
    v = verify_bundle(bundle, fleet_ca)
    for w in v.warnings:
        err_console.print(f"[yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
    if not v.ok:
        for p in v.problems:
            err_console.print(f"[bold red]FAIL:[/] {p}", highlight=False, soft_wrap=True)
        err_console.print(f"bundle {bundle} does not match its manifest ({len(v.problems)} of {v.checked} files)")
        raise typer.Exit(1)
    creds = " and its certificate is the copter's own, signed by the fleet's CA" if (bundle / "copter.pem").exists() \
        else ""
    console.print(f"bundle {bundle} OK: {v.checked} files match MANIFEST.json{creds}")


def main(argv: list[str] | None = None) -> None:
    run_app(app, argv)


if __name__ == "__main__":
    main()
