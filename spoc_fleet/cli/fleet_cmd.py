"""`spoc-fleet fleet check|router-config`: the ground side of a real fleet's Zenoh."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from spoc_fleet.errors import SpocInputError
from spoc_fleet.fileio import check_writable, write_text_atomic

from .common import console, guarded

app = typer.Typer(help="Check a fleet file; render the ground router's Zenoh config (auth + access control).",
                  no_args_is_help=True)


@app.command("check")
@guarded
def check(fleet_file: Path = typer.Argument(..., help="fleet file (spoc.fleet/1)")):
    """Validate a fleet file and print its copters."""
    from spoc_fleet.fleet import load_fleet

    fl = load_fleet(fleet_file)
    t = Table("copter", "MAVLink connection", "ranges", "genome", title=f"fleet {fl.name!r}")
    for c in fl.copter:
        t.add_row(str(c.id), c.connection, c.ranges_source, c.genome or fl.genome or "(from --genome)")
    console.print(t)
    z = fl.zenoh
    console.print(f"zenoh: {z.mode}, connect {z.connect or '-'}, listen {z.listen or '-'}, "
                  f"TLS {'on' if z.tls else 'off'}, auth {'on' if z.auth else 'off'}, "
                  f"ACL {'on' if fl.acl and fl.acl.enabled else 'off'}; leader: copter {fl.copter[0].id} (the first)")


@app.command("router-config")
@guarded
def router_config(
    fleet_file: Path = typer.Argument(..., help="fleet file (spoc.fleet/1)"),
    output: Path = typer.Option(..., "-o", "--output", help="zenohd config to write (JSON5)"),
    listen: list[str] = typer.Option(["tcp/0.0.0.0:7447"], "--listen", help="router endpoint (repeatable)"),
    users: Optional[Path] = typer.Option(None, "--users", help="file of user:password lines the router accepts"),
):
    """Write the config of the ground station's `zenohd`: its endpoints, TLS, auth and the fleet's ACL."""
    from spoc_fleet.fleet import load_fleet
    from sim_bridge.zenoh_bus import check_endpoint

    fl = load_fleet(fleet_file)
    for e in listen:
        check_endpoint(e, "--listen")
    check_writable(output, "--output")
    cfg: dict = {"mode": "router", "listen": {"endpoints": list(listen)},
                 "scouting": {"multicast": {"enabled": fl.zenoh.multicast_scouting}}}
    if fl.zenoh.tls is not None:
        cfg.setdefault("transport", {})["link"] = {"tls": fl.zenoh.tls.model_dump(exclude_none=True)}
    if fl.acl is not None and fl.acl.enabled:
        if users is None:
            raise SpocInputError("--users", "the fleet's [acl] identifies users: give the router's user:password file")
        if not users.exists():
            raise SpocInputError("--users", f"{users} does not exist")
        cfg.setdefault("transport", {})["auth"] = {"usrpwd": {"dictionary_file": str(users.resolve())}}
        cfg["access_control"] = fl.acl.access_control(fl.name, [c.id for c in fl.copter])
    write_text_atomic(output, json.dumps(cfg, indent=2) + "\n", "--output")
    console.print(f"wrote {output}; run on the ground station: zenohd -c {output}")
