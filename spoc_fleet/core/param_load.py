"""Load a `.param` file into a vehicle over MAVLink the way a user's ground station does, and read it back.

One implementation for everyone who loads a parameter file into a flight controller: the dress rehearsal
(`spoc_fleet.fly`), the JSBSim-in-the-loop world (`sim_bridge`), the tests against the real ArduCopter SITL.
It lives in the core so both layers may import it (docs/architecture.md); pymavlink is a base dependency.

What a ground station does (MAVProxy `param load`, Mission Planner "Load from file"), and so what this does:
- the file's lines **in file order**, each a PARAM_SET to the system id the vehicle had when the load began
  (a GCS does not follow a vehicle that changes its id in the middle: ArduPilot answers as the new
  MAV_SYSID at once, so a GCS loses what follows; the exported file therefore sets the ids last);
- each set is confirmed by the PARAM_VALUE the vehicle sends back (ArduPilot: `GCS_MAVLINK::handle_param_set`
  -> `AP_Param::set_and_notify` -> `GCS::send_parameter_value` to every channel; nothing comes back for a name
  the firmware does not have, libraries/GCS_MAVLink/GCS_Param.cpp), re-sent after `timeout_s`, `retries` times;
- a failure names the parameter, its line and why: no such parameter (not even PARAM_REQUEST_READ finds it),
  the vehicle holds another value (clamped, rounded, refused; with any STATUSTEXT the firmware sent), or the
  vehicle now answers as another system id.

Some parameters take effect only after a reboot (`RebootRequired` in the firmware's apm.pdef.xml, e.g.
SERIALn_PROTOCOL, FRAME_CLASS, PRX1_TYPE; rangefinders are detected at boot): `reboot()` sends
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and reconnects (SITL re-executes itself and drops its TCP links).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from .errors import SpocInputError

REAL32 = 9  # MAV_PARAM_TYPE_REAL32
INTEGER_TYPES = (1, 2, 3, 4, 5, 6, 7, 8)  # MAV_PARAM_TYPE UINT8 .. INT64
GCS_SYSTEM_ID = 255  # what MAVProxy / QGC / Mission Planner speak as
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
# The vehicle's own system id (4.7: MAV_SYSID, before: SYSID_THISMAV). ArduPilot answers as the new id at once,
# the PARAM_VALUE confirming the change included; a GCS keeps talking to the id it connected to.
SYSID_PARAMS = ("MAV_SYSID", "SYSID_THISMAV")


# ---- the file -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamLine:
    """One parameter line of a file: name, value, 1-based line number, MAV_PARAM_TYPE when the file says (QGC)."""

    name: str
    value: float
    line: int
    mav_type: int | None = None


def _qgc_line(line: str):
    parts = line.split("\t")
    if len(parts) == 5 and parts[0].strip().isdigit() and parts[1].strip().isdigit() and parts[4].strip().isdigit():
        return parts[2].strip(), parts[3].strip(), int(parts[4])
    return None


def read_param_lines(text: str, source: str = "(params)") -> list[ParamLine]:
    """`.param` (NAME,VALUE or NAME VALUE, `#` comments) or QGC `.params` text, in file order.

    A line that is neither is a SpocInputError naming the line (pymavlink's mavparm would skip it silently)."""
    out: list[ParamLine] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#")[0].rstrip()
        if not line.strip():
            continue
        q = _qgc_line(line)
        try:
            if q:
                name, value, mav_type = q
                out.append(ParamLine(name, float(value), n, mav_type))
                continue
            parts = line.replace(",", " ").split()
            if len(parts) != 2 or not parts[0].replace("_", "").isalnum():
                raise ValueError
            out.append(ParamLine(parts[0], float(parts[1]), n))
        except ValueError:
            raise SpocInputError(f"line {n}", f"not NAME,VALUE nor a QGC line: {raw!r}", source) from None
    return out


def read_param_path(path: str | Path, option: str = "--params") -> list[ParamLine]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SpocInputError(option, f"cannot read {p}: {getattr(e, 'strerror', None) or e}") from None
    return read_param_lines(text, str(p))


# ---- the outcome --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamFailure:
    name: str
    line: int
    reason: str
    missing: bool = False  # the vehicle has no parameter of that name (a file made for another firmware)

    def __str__(self) -> str:
        return f"{self.name} (line {self.line}): {self.reason}"


@dataclass
class LoadReport:
    """What a load did: the names confirmed, the failures, the system id the vehicle answers as at the end."""

    target_system: int
    confirmed: list[str] = field(default_factory=list)
    failures: list[ParamFailure] = field(default_factory=list)
    answers_as: int | None = None  # the system id the vehicle's heartbeats carried last
    reboot_required: list[str] = field(default_factory=list)  # confirmed names the firmware applies at boot only
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failures

    def summary(self) -> str:
        head = f"{len(self.confirmed)} of {len(self.confirmed) + len(self.failures)} parameters confirmed"
        return head if self.ok else head + "; failed: " + "; ".join(str(f) for f in self.failures)


class ParamLoadError(RuntimeError):
    """A load that did not confirm every parameter; `.report` says which and why."""

    def __init__(self, report: LoadReport):
        self.report = report
        super().__init__(report.summary())


# ---- MAVLink ------------------------------------------------------------------------------------
def _mavlink():
    from pymavlink import mavutil

    return mavutil


def same_value(a: float, b: float, mav_type: int | None) -> bool:
    """Does the vehicle's value `a` equal the file's `b` as the firmware stores it (integers rounded, float32)?"""
    if not (math.isfinite(a) and math.isfinite(b)):
        return False
    if mav_type in INTEGER_TYPES:
        return int(round(a)) == int(round(b))
    return abs(_f32_bits(a) - _f32_bits(b)) <= 1  # within one float32 step (text round trip), no numpy needed


def _f32_bits(x: float) -> int:
    """The float32 nearest x as a monotonic integer (adjacent float32 values differ by 1)."""
    (i,) = struct.unpack("<i", struct.pack("<f", x))
    return i if i >= 0 else -(i & 0x7FFFFFFF)


def connect(url: str, *, timeout_s: float = 60.0, source_system: int = GCS_SYSTEM_ID,
            source_component: int = GCS_COMPONENT_ID):
    """A pymavlink connection (e.g. `tcp:127.0.0.1:5760`) that has seen the autopilot's HEARTBEAT.

    `conn.target_system` is the system id the vehicle answers as. Retries the connection until `timeout_s`
    (a SITL that is rebooting refuses TCP for a moment)."""
    mavutil = _mavlink()
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                              autoreconnect=False)
        except OSError as e:  # not listening (yet)
            last = e
            time.sleep(0.2)
            continue
        hb = _wait_autopilot_heartbeat(conn, max(0.1, deadline - time.monotonic()))
        if hb is not None:
            conn.target_system, conn.target_component = hb.get_srcSystem(), hb.get_srcComponent()
            return conn
        conn.close()
        last = TimeoutError("no HEARTBEAT")
    raise TimeoutError(f"no autopilot HEARTBEAT on {url} within {timeout_s:g} s ({last})")


def _wait_autopilot_heartbeat(conn, timeout_s: float):
    mavutil = _mavlink()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(0.5, max(0.01, end - time.monotonic())))
        except OSError:
            return None
        if m is not None and m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID \
                and m.type != mavutil.mavlink.MAV_TYPE_GCS:
            return m
    return None


def _name(m) -> str:
    pid = m.param_id
    return pid.decode("ascii", "replace").rstrip("\x00") if isinstance(pid, bytes) else str(pid).rstrip("\x00")


class _Watch:
    """Reads the link while waiting for one PARAM_VALUE: remembers STATUSTEXTs and the id heartbeats carry."""

    def __init__(self, conn, target_system: int):
        self.conn, self.target = conn, target_system
        self.texts: list[str] = []
        self.answers_as: int | None = None

    def wait_param(self, name: str, timeout_s: float, also_from: int | None = None):
        """The PARAM_VALUE for `name` from the target system (or from `also_from`), or None after `timeout_s`."""
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(type=["PARAM_VALUE", "STATUSTEXT", "HEARTBEAT"], blocking=True,
                                     timeout=min(0.2, left))
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT":
                if m.get_srcComponent() == AUTOPILOT_COMPONENT_ID and m.type != 6:  # not a GCS's heartbeat
                    self.answers_as = m.get_srcSystem()
            elif t == "STATUSTEXT":  # only what is about this parameter ("Param write denied (NAME)")
                text = str(m.text).rstrip("\x00")
                if name in text or "param" in text.lower():
                    self.texts.append(text)
            elif _name(m) == name and m.get_srcSystem() in (self.target, also_from):
                return m


def set_param(conn, line: ParamLine, *, target_system: int, target_component: int = AUTOPILOT_COMPONENT_ID,
              timeout_s: float = 1.0, retries: int = 3, watch: _Watch | None = None) -> ParamFailure | None:
    """PARAM_SET one parameter and wait for its PARAM_VALUE: None when the vehicle confirms the value, else why not."""
    watch = watch or _Watch(conn, target_system)
    watch.texts.clear()
    send_type = line.mav_type or REAL32
    echo = None
    new_id = int(line.value) if line.name in SYSID_PARAMS and 1 <= line.value <= 255 else None
    for _attempt in range(max(1, retries)):
        conn.mav.param_set_send(target_system, target_component, line.name.encode("ascii"), float(line.value),
                                send_type)
        echo = watch.wait_param(line.name, timeout_s, also_from=new_id)
        if echo is not None:
            break
    texts = f" (the vehicle said: {' | '.join(watch.texts)})" if watch.texts else ""
    if echo is None:
        if watch.answers_as is not None and watch.answers_as != target_system:
            return ParamFailure(line.name, line.line, f"no PARAM_VALUE from system {target_system} after "
                                f"{max(1, retries)} PARAM_SETs of {timeout_s:g} s: the vehicle now answers as system "
                                f"{watch.answers_as} (a system-id parameter set earlier in the file took effect at "
                                f"once){texts}")
        conn.mav.param_request_read_send(target_system, target_component, line.name.encode("ascii"), -1)
        if watch.wait_param(line.name, timeout_s) is None:
            return ParamFailure(line.name, line.line, f"the vehicle has no parameter {line.name} (no PARAM_VALUE for "
                                f"PARAM_SET nor PARAM_REQUEST_READ){texts}", missing=True)
        return ParamFailure(line.name, line.line, f"no PARAM_VALUE after {max(1, retries)} PARAM_SETs of "
                            f"{timeout_s:g} s{texts}")
    if not same_value(float(echo.param_value), line.value, echo.param_type):
        return ParamFailure(line.name, line.line, f"the vehicle holds {echo.param_value:g}, the file says "
                            f"{line.value:g}{texts}")
    return None


def load_params(conn, lines: Sequence[ParamLine], *, target_system: int | None = None,
                target_component: int = AUTOPILOT_COMPONENT_ID, timeout_s: float = 1.0, retries: int = 3,
                reboot_names: Iterable[str] = ()) -> LoadReport:
    """Every line in file order to `target_system` (default: the id the connection saw), each confirmed.

    Never raises for a parameter: the report lists every failure (a GCS shows them all, not the first).
    `reboot_names`: names the firmware applies at boot only (`Pdef.reboot_required`), reported when set."""
    target = int(target_system if target_system is not None else conn.target_system)
    report = LoadReport(target_system=target)
    watch = _Watch(conn, target)
    needs_reboot = set(reboot_names)
    t0 = time.monotonic()
    for line in lines:
        failed = set_param(conn, line, target_system=target, target_component=target_component, timeout_s=timeout_s,
                        retries=retries, watch=watch)
        if failed is None:
            report.confirmed.append(line.name)
            if line.name in SYSID_PARAMS:
                watch.answers_as = int(line.value)
            if line.name in needs_reboot:
                report.reboot_required.append(line.name)
        else:
            report.failures.append(failed)
    report.answers_as = watch.answers_as if watch.answers_as is not None else target
    report.seconds = time.monotonic() - t0
    return report


def fetch_params(conn, *, target_system: int | None = None, target_component: int = AUTOPILOT_COMPONENT_ID,
                 timeout_s: float = 30.0, quiet_s: float = 1.0) -> dict[str, tuple[float, int]]:
    """Every parameter of the vehicle: name -> (value, MAV_PARAM_TYPE). PARAM_REQUEST_LIST, then each index that
    did not arrive by PARAM_REQUEST_READ, as a ground station fetches them. Raises TimeoutError naming how many
    are missing."""
    target = int(target_system if target_system is not None else conn.target_system)
    got: dict[int, tuple[str, float, int]] = {}
    count = None
    conn.mav.param_request_list_send(target, target_component)
    end = time.monotonic() + timeout_s
    last_new = time.monotonic()
    while time.monotonic() < end:
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == target:
            count = m.param_count
            if 0 <= m.param_index < 65535 and m.param_index not in got:
                got[m.param_index] = (_name(m), float(m.param_value), int(m.param_type))
                last_new = time.monotonic()
        if count is not None and len(got) >= count:
            break
        if count is not None and time.monotonic() - last_new > quiet_s:  # the list stream ended: ask for the gaps
            for i in [i for i in range(count) if i not in got][:20]:
                conn.mav.param_request_read_send(target, target_component, b"", i)
            last_new = time.monotonic()
    if count is None or len(got) < count:
        raise TimeoutError(f"fetched {len(got)} of {count if count is not None else '?'} parameters from system "
                           f"{target} within {timeout_s:g} s")
    return {name: (value, t) for name, value, t in got.values()}


def reboot(url: str, conn=None, *, target_system: int | None = None, timeout_s: float = 120.0):
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1: reboot the autopilot), then a new connection that has seen
    the rebooted vehicle's HEARTBEAT (returned; the old one is closed). ArduPilot refuses it while armed."""
    mavutil = _mavlink()
    conn = conn or connect(url, timeout_s=timeout_s)
    target = int(target_system if target_system is not None else conn.target_system)
    conn.mav.command_long_send(target, AUTOPILOT_COMPONENT_ID, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                               0, 1, 0, 0, 0, 0, 0, 0)
    end = time.monotonic() + 5.0
    while time.monotonic() < end:  # the ACK, if it arrives before the link drops
        try:
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        except OSError:
            break
        if m is not None and m.command == mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if m.result != mavutil.mavlink.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"the vehicle refused the reboot (MAV_RESULT {m.result})")
            break
    conn.close()
    time.sleep(1.0)  # let the old process go before reconnecting, or we would see its last heartbeat
    return connect(url, timeout_s=timeout_s)


def load_param_file(url: str, path: str | Path, *, timeout_s: float = 1.0, retries: int = 3,
                    reboot_names: Iterable[str] = (), reboot_after: bool | None = None,
                    connect_timeout_s: float = 60.0) -> LoadReport:
    """Connect, load `path` in file order, and reboot when a confirmed parameter needs it (`reboot_after=None`)
    or always (`True`). Raises ParamLoadError when a parameter failed (after the whole file was tried)."""
    lines = read_param_path(path)
    conn = connect(url, timeout_s=connect_timeout_s)
    try:
        report = load_params(conn, lines, timeout_s=timeout_s, retries=retries, reboot_names=reboot_names)
        if report.ok and (reboot_after or (reboot_after is None and report.reboot_required)):
            conn = reboot(url, conn, target_system=report.answers_as, timeout_s=connect_timeout_s)
            report.answers_as = conn.target_system
    finally:
        conn.close()
    if not report.ok:
        raise ParamLoadError(report)
    return report


__all__ = ["ParamLine", "ParamFailure", "LoadReport", "ParamLoadError", "read_param_lines", "read_param_path",
           "connect", "set_param", "load_params", "fetch_params", "reboot", "load_param_file", "same_value"]
