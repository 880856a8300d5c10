"""`spoc-fleet fleet init|check|router-config` and `spoc-fleet router`: the ground side of a real fleet's Zenoh."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape
from rich.table import Table

from spoc_fleet.core.constants import MAX_MAVLINK_COPTERS, check_swarm
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fileio import check_writable, write_text_atomic

from ..core.cli import console, guarded, warn_insecure

app = typer.Typer(help="Make a secure fleet (init), check a fleet file, render the ground router's Zenoh config (TLS + auth + ACL).",
                  no_args_is_help=True)


@app.command("init")
@guarded
def init(
    name: str = typer.Option(..., "--name", help="fleet name (lower-case; part of every Zenoh key)"),
    copters: int = typer.Option(..., "--copters", "-k", help="number of copters (ids 1..K)"),
    output: Path = typer.Option(..., "-o", "--output", help="folder to create (must not exist or be empty)"),
    router_host: list[str] = typer.Option(["192.168.42.1"], "--router-host", help="address or name the copters reach "
                                          "the ground station's router at (repeatable; the first is connected to)"),
    port: int = typer.Option(7447, "--port", help="the router's TLS port"),
    connection: str = typer.Option("serial:///dev/ttyAMA0:921600", "--connection",
                                   help="every copter's MAVLink connection to its flight controller"),
    days: int = typer.Option(825, "--days", help="certificate validity in days"),
):
    """Make a secure fleet: fleet.toml with TLS (mutual), auth and ACL on, a CA, certificates, keys, passwords."""
    from spoc_fleet.core.credentials import init_fleet
    from spoc_fleet.core.fleet import _NAME, _connection

    if not _NAME.match(name):
        raise SpocInputError("--name", f"{name!r}: lower-case letters, digits, '-' and '_' (it is part of Zenoh keys)")
    check_swarm("--copters", copters, MAX_MAVLINK_COPTERS, "(one MAVLink system id each)")
    if not 1 <= port <= 65535:
        raise SpocInputError("--port", f"must lie in [1, 65535] (got {port})")
    if not 1 <= days <= 3650:
        raise SpocInputError("--days", f"must lie in [1, 3650] (got {days})")
    for h in router_host:
        if not h or any(c.isspace() or c in "/:[]" for c in h):
            raise SpocInputError("--router-host", f"must be an IPv4 address or host name (got {h!r})")
    try:
        _connection(connection)
    except ValueError as exc:
        raise SpocInputError("--connection", str(exc)) from None
    path = init_fleet(output, name, list(range(1, copters + 1)), router_host, port, connection, days)
    console.print(f"wrote {path} and the credentials of fleet {name!r} ({copters} copters) under {output}/\n"
                  f"  check it:      spoc-fleet fleet check {path}\n"
                  f"  ground router: spoc-fleet router --fleet {path}\n"
                  f"  each copter:   spoc-export bundle GENOME --fleet {path} --copter-id ID -o bundle-ID\n"
                  f"  keep {output}/ca/ca.key offline; every key and password file is mode 0600", highlight=False)


@app.command("check")
@guarded
def check(fleet_file: Path = typer.Argument(..., help="fleet file (spoc.fleet/1)")):
    """Validate a fleet file, print its copters and its security: TLS, auth, ACL, and every credential file."""
    from spoc_fleet.core.fleet import fleet_security_gaps, load_fleet

    fl = load_fleet(fleet_file)
    base = fleet_file.resolve().parent
    t = Table("copter", "MAVLink connection", "ranges", "genome", "credentials", title=f"fleet {fl.name!r}")
    problems = _credential_problems(fl, base)
    for c in fl.copter:
        cred = problems.get(c.id, "ok" if fl.zenoh.tls and fl.zenoh.tls.connect_certificate else "-")
        t.add_row(str(c.id), c.connection, c.ranges_source, c.genome or fl.genome or "(from --genome)", cred)
    console.print(t)
    z = fl.zenoh
    tls = "off" if z.tls is None else ("on (mutual)" if z.tls.enable_mtls else "on (server only)")
    console.print(f"zenoh: {z.mode}, connect {z.connect or '-'}, listen {z.listen or '-'}; "
                  f"TLS {tls}, auth {'on' if z.auth else 'off'}, ACL {'on' if fl.acl and fl.acl.enabled else 'off'}; "
                  f"leader: copter {fl.copter[0].id} (the first)", highlight=False)
    for who in ("coordinator", "router"):
        if who in problems:
            console.print(f"{who} credentials: {problems[who]}", highlight=False)
    gaps = fleet_security_gaps(fl)
    if gaps:
        console.print(f"[bold yellow]INSECURE:[/] missing {escape('; '.join(gaps))}. `fly --fleet` and `agent` refuse this "
                      "fleet unless --insecure; `spoc-fleet fleet init` makes a secure one.", highlight=False)
    else:
        console.print("secure: mutual TLS, user/password authentication and the ACL are on", highlight=False)
    bad = [v for v in problems.values() if v != "ok"]
    if bad:
        raise typer.Exit(1)


def _credential_problems(fl, base: Path) -> dict:
    """Per copter id (and "coordinator", "router"): "ok" or what is wrong with its certificate/key/password."""
    from spoc_fleet.core.credentials import check_certificate

    out: dict = {}
    tls = fl.zenoh.tls
    if tls is None or not tls.connect_certificate:
        return out

    def one(cert, key, cn, pw) -> str:
        try:
            check_certificate(base / cert, base / tls.root_ca_certificate, base / key if key else None, cn)
            if pw is not None and not (base / pw).is_file():
                return f"password file {pw} is missing"
            return "ok"
        except SpocInputError as exc:
            return exc.problem

    for c in fl.copter:
        z = fl.copter_zenoh(c.id)
        out[c.id] = one(z.tls.connect_certificate, z.tls.connect_private_key, z.auth.user if z.auth else None,
                        z.auth.password_file if z.auth else None)
    if fl.coordinator is not None and fl.coordinator.certificate:
        co = fl.coordinator
        out["coordinator"] = one(co.certificate, co.private_key, co.user, co.password_file)
    if fl.router is not None and fl.router.certificate:
        out["router"] = one(fl.router.certificate, fl.router.private_key, "router", fl.router.users_file)
    return out


@app.command("router-config")
@guarded
def router_config(
    fleet_file: Path = typer.Argument(..., help="fleet file (spoc.fleet/1)"),
    output: Path = typer.Option(..., "-o", "--output", help="zenohd config to write (JSON5)"),
    listen: list[str] = typer.Option([], "--listen", help="router endpoint (repeatable; default: the fleet's "
                                     "[router] listen, else tcp/0.0.0.0:7447)"),
    users: Optional[Path] = typer.Option(None, "--users", help="file of user:password lines the router accepts "
                                         "(default: the fleet's [router] users_file)"),
):
    """Write the config of the ground station's `zenohd`: its endpoints, TLS, auth and the fleet's ACL."""
    from spoc_fleet.core.fleet import load_fleet, router_config as make_config
    from spoc_fleet.core.bus import check_endpoint

    fl = load_fleet(fleet_file)
    for e in listen:
        check_endpoint(e, "--listen")
    check_writable(output, "--output")
    cfg = make_config(fl, fleet_file.resolve().parent, list(listen) or None, users)
    write_text_atomic(output, json.dumps(cfg, indent=2) + "\n", "--output")
    console.print(f"wrote {output}; run on the ground station: zenohd -c {output}  (or: spoc-fleet router "
                  f"--fleet {fleet_file})")


@guarded
def router(
    fleet_file: Path = typer.Option(..., "--fleet", help="fleet file (spoc.fleet/1)"),
    listen: list[str] = typer.Option([], "--listen", help="endpoint (repeatable; default: the fleet's [router])"),
    insecure: bool = typer.Option(False, "--insecure", help="run a router without mutual TLS/auth/ACL"),
):
    """Run the fleet's ground router (Zenoh router mode, TLS + auth + ACL) until Ctrl-C / SIGTERM."""
    import signal
    import threading

    from spoc_fleet.core.fleet import fleet_security_gaps, load_fleet, router_config as make_config
    from spoc_fleet.fly.router import serve
    from spoc_fleet.core.bus import check_endpoint

    fl = load_fleet(fleet_file)
    for e in listen:
        check_endpoint(e, "--listen")
    cfg = make_config(fl, fleet_file.resolve().parent, list(listen) or None)
    gaps = fleet_security_gaps(fl)
    if not all(e.startswith(("tls/", "quic/")) for e in cfg["listen"]["endpoints"]):
        gaps.append("TLS on every --listen endpoint")
    warn_insecure(gaps, insecure, "router")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    raise typer.Exit(serve(cfg, stop, ready=lambda s: print(s, flush=True)))


def register(root: typer.Typer) -> None:
    """`spoc-fleet router --fleet F`: the ground router in-process."""
    root.command("router")(router)
