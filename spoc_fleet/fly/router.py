"""`spoc-fleet router`: the fleet's ground router in-process (Zenoh in router mode), so a ground station needs
nothing beyond this package. Its config is `spoc_fleet.core.fleet.router_config`, the one `fleet router-config`
writes for `zenohd -c`.

Zenoh enforces TLS, user/password and the ACL itself and reports refusals in its (Rust) log: TLS refusals
as warnings, wrong passwords at debug level in the transport's accept code, ACL denials at trace level in
`zenoh::net::routing::interceptor::access_control` (zenoh 1.x source). `RefusalLog` turns that log into
one line per refusal naming who tried what, and drops the rest (allowed traffic, permission caching).
"""

from __future__ import annotations

import json
import os
import re
import sys
import threading
import time

import zenoh

from spoc_fleet.core.errors import SpocInputError

# what zenoh must log for the router to name refusals (RUST_LOG syntax); everything else stays at warn
ZENOH_LOG = ("warn,zenoh::net::routing::interceptor::access_control=trace,"
             "zenoh_transport::unicast::establishment::accept=debug")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_ZENOH_LINE = re.compile(r"^\d{4}-\d\d-\d\dT\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR) ")
_DENIED = re.compile(r"^(?P<zid>[0-9a-f]+) on (?P<subject>\S+) is unauthorized to (?P<action>.+?) \((?P<flow>ingress|egress)\)"
                     r" on (?P<key>\S+)")
_ALLOWED = re.compile(r"^(?P<zid>[0-9a-f]+) on (?P<subject>\S+) is authorized to (?P<action>.+?) \((?P<flow>ingress|egress)\)"
                      r" on (?P<key>\S+)")
_ACTIONS = ("Put", "Delete", "Declare Subscriber", "Declare/Undeclare Subscriber")


def _subject(text: str) -> str:
    user = re.search(r"Username\(([^)]*)\)", text)
    cn = re.search(r"CertCommonName\(([^)]*)\)", text)
    who = f"user {user.group(1)!r}" if user else "a session without a user name"
    return who + (f" (certificate {cn.group(1)!r})" if cn else "")


class RefusalFilter:
    """Zenoh log lines -> refusal messages. ACL decisions computed to fill zenoh's per-key permission cache (the
    batch after "caching permissions for `K`", every action type on K) are not attempts and are not reported;
    they teach the filter which session (zid) is which subject, so later cached refusals can be named."""

    def __init__(self):
        self._caching: dict[str, str] = {}  # thread -> key whose cache is being computed
        self._who: dict[str, str] = {}  # zid -> "user 'x' (certificate 'y')"

    def __call__(self, raw: str) -> str | None:
        line = _ANSI.sub("", raw).rstrip()
        thread = re.search(r"ThreadId\((\d+)\)", line)
        thread = thread.group(1) if thread else ""
        body = line.split(": ", 1)[1] if ": " in line else line
        m = re.search(r"caching permissions for `([^`]*)`", line)
        if m:
            self._caching[thread] = m.group(1)
            return None
        cached = re.search(r"Using cached result: ([0-9a-f]+) is (un)?authorized to (.+?) \((ingress|egress)\) on (\S+)",
                           line)
        if cached:
            self._caching.pop(thread, None)
            zid, denied, action, flow, key = cached.groups()
            if denied and flow == "ingress" and action in _ACTIONS:
                return self._refused(self._who.get(zid, f"session {zid}"), action, key)
            return None
        m = _DENIED.search(body) or _ALLOWED.search(body)
        if m:
            self._who[m.group("zid")] = _subject(m.group("subject"))
            if self._caching.get(thread) == m.group("key") or " is authorized to " in body:
                return None
            self._caching.pop(thread, None)
            if m.group("flow") != "ingress" or m.group("action") not in _ACTIONS:
                return None
            return self._refused(_subject(m.group("subject")), m.group("action"), m.group("key"))
        self._caching.pop(thread, None)
        if "did not match any configured ACL subject" in line:
            zid = body.split()[0]
            self._who[zid] = f"session {zid} (no ACL subject)"
            return f"ACL: session {zid} matches no subject of the fleet: everything it sends is dropped"
        if "Invalid password" in line or "Invalid user" in line:
            return "authentication refused: " + ("wrong password" if "password" in line else "unknown user") + \
                   f" ({body[:200]})"
        if re.match(r"^\S+\s+(WARN|ERROR) ", line):
            if "zenoh_link_tls" in line:
                return "TLS refused: " + body.replace(" Hint: increase the system open file limit.", "")
            return body
        return None

    @staticmethod
    def _refused(who: str, action: str, key: str) -> str:
        return f"ACL refused: {who} may not {action.lower().replace('declare/undeclare ', 'declare ')} on {key}"


class RefusalLog:
    """Route this process's fd 1 (where zenoh's Rust log goes) through a pipe: refusals (deduplicated per
    second) go to stderr, the router's log; our own stdout lines pass through to the original stdout."""

    def __init__(self):
        sys.stdout.flush()
        self._stdout = os.fdopen(os.dup(1), "w", buffering=1)
        self._out = sys.stderr
        r, w = os.pipe()
        os.dup2(w, 1)
        os.close(w)
        self._r = os.fdopen(r, "r", errors="replace")
        self._seen: dict[str, float] = {}
        self._filter = RefusalFilter()
        self.refusals = 0
        self._thread = threading.Thread(target=self._run, name="router-log", daemon=True)
        self._thread.start()

    def write(self, text: str) -> None:
        self._out.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} router: {text}\n")
        self._out.flush()

    def _run(self) -> None:
        for raw in self._r:
            if not _ZENOH_LINE.match(_ANSI.sub("", raw)):
                self._stdout.write(raw)  # our own stdout lines (the ready line) pass through
                continue
            msg = self._filter(raw)
            if msg is None:
                continue
            now = time.monotonic()
            if now - self._seen.get(msg, -10.0) >= 1.0:
                self._seen[msg] = now
                self.refusals += 1
                self.write(msg)


def open_fleet_router(config: dict) -> zenoh.Session:
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as exc:
        raise SpocInputError("router", f"cannot open the Zenoh router on {config['listen']['endpoints']}: {exc}") \
            from None


def describe(config: dict) -> str:
    tls = config.get("transport", {}).get("link", {}).get("tls")
    acl = config.get("access_control")
    auth = config.get("transport", {}).get("auth")
    return (f"listening on {', '.join(config['listen']['endpoints'])}; TLS "
            f"{'mutual' if tls and tls.get('enable_mtls') else ('on' if tls else 'OFF')}, "
            f"auth {'on' if auth else 'OFF'}, ACL {'on' if acl and acl.get('enabled') else 'OFF'}")


def serve(config: dict, stop: threading.Event, ready=print) -> int:
    """Open the router, say so (one line on stdout, after which it accepts connections), wait for `stop`."""
    log = RefusalLog()
    zenoh.init_log_from_env_or(ZENOH_LOG)
    session = open_fleet_router(config)
    try:
        ready(f"router {describe(config)}")
        sys.stdout.flush()
        stop.wait()
    finally:
        session.close()
        log.write(f"stopped ({log.refusals} refusal(s) logged)")
    return 0
