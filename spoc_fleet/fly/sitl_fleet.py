"""Real ArduCopter SITL instances standing in for a fleet's flight controllers (`spoc-fleet rehearse --arducopter`).

One instance per copter, each in its own working directory (its `eeprom.bin` holds the parameters), each with
ArduPilot's own physics (`--model quad`) and its own world. So that their separate worlds make one fleet frame,
each starts at its place in the formation: `--home` is the fleet's origin offset by the copter's `home_ne_m`
(`spoc_fleet.core.geo`, ArduPilot's own arithmetic), heading north. A flight controller's local position is
measured from its EKF origin, where it stood when GPS came up, so the agent's pose (local position + `home_ne_m`)
is its place in the fleet's frame, and copters that never meet in their own worlds never collide on the record.

A fresh instance is a copter as it comes from the bench: system id 1 and the SITL's calibration defaults
(ArduPilot's `Tools/autotest/default_params/copter.parm`, what `sim_vehicle.py` loads). The rehearsal then loads
the copter's bundle file into it the way a user does with a ground station (in file order, to system id 1,
over SERIAL0; `spoc_fleet.core.param_load`), reboots it when a parameter needs it, and waits until the firmware
has started (its EKF uses GPS: an absolute horizontal position, a 3D fix; ~40 s) before any agent starts:
start-up is waited for, not timed. Whether it may arm is the agent's business (the firmware's pre-arm checks
depend on it: a copter whose GCS failsafe fired when the last mission's agent left refuses until one speaks). The instances outlive a mission (`SitlFleet` is a context manager around
several): the next mission's agents find the copters as the last one left them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from spoc_fleet.core.errors import SpocInputError

from .arducopter import ArduCopterBinary, ArduCopterSitl

# ArduPilot's own SITL site "CMAC" (Tools/autotest/locations.txt), its default home; altitude AMSL in m
DEFAULT_ORIGIN = (-35.363261, 149.165230, 584.0)
READY_TIMEOUT_S = 600.0  # a start-up wait, not a test of speed: the EKF takes ~40 s on an idle machine
EKF_POS_HORIZ_ABS = 16  # EKF_STATUS_FLAGS: a good absolute horizontal position


def default_sitl_parm(binary: Path) -> Path | None:
    """ArduPilot's SITL defaults for copter beside the binary (a kit) or in the source tree it was built in
    (`build/sitl/bin/arducopter` -> `Tools/autotest/default_params/copter.parm`)."""
    b = Path(binary).resolve()
    for p in (b.parent / "copter.parm", b.parents[3] / "Tools/autotest/default_params/copter.parm"
              if len(b.parents) > 3 else None):
        if p is not None and p.is_file():
            return p
    return None


def check_sitl_parm(path: Path | None, binary: Path, option: str = "--sitl-defaults") -> Path:
    p = default_sitl_parm(binary) if path is None else Path(path)
    if p is None:
        raise SpocInputError(option, f"no copter.parm beside {binary} nor in its source tree "
                                     "(Tools/autotest/default_params/copter.parm); give ArduPilot's copter.parm")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SpocInputError(option, f"cannot read {p}: {getattr(e, 'strerror', None) or e}") from None
    if not any(line.split("#")[0].strip() for line in text.splitlines()):
        raise SpocInputError(option, f"{p} holds no parameters")
    return p.resolve()


@dataclass
class SitlCopter:
    copter_id: int
    sitl: ArduCopterSitl
    home_ne_m: tuple[float, float]  # where the firmware really stands: the resolved place, in the fleet's frame
    loaded: tuple | None = None  # the (name, value) lines of the parameter file loaded into it, when one was
    log_from: int = 0  # where this run's output starts in its (appended) log


@dataclass
class SitlFleet:
    """Several ArduCopter SITL instances, one per fleet copter, started together and stopped together."""

    binary: ArduCopterBinary
    ids: Sequence[int]
    homes_ne_m: np.ndarray  # (N, 2) each copter's place in the fleet's frame
    workdir: Path
    defaults: Sequence[Path] = ()
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    copters: dict[int, SitlCopter] = field(default_factory=dict, init=False)

    def __post_init__(self):
        from spoc_fleet.core.geo import distance_ne_m, place

        lat0, lon0, alt0 = self.origin
        ll = place(lat0, lon0, self.homes_ne_m)
        lat_e7, lon_e7 = np.round(ll[:, 0] * 1e7), np.round(ll[:, 1] * 1e7)
        real = distance_ne_m(round(lat0 * 1e7), round(lon0 * 1e7), lat_e7, lon_e7)
        for cid, (lat, lon), ne in zip(self.ids, ll, real):
            d = Path(self.workdir) / f"copter-{cid}"
            fresh = not (d / "eeprom.bin").exists()
            sitl = ArduCopterSitl(self.binary, d, model="quad", defaults=list(self.defaults),
                                  home=(float(lat), float(lon), float(alt0), 0.0), wipe=fresh)
            self.copters[cid] = SitlCopter(cid, sitl, (float(ne[0]), float(ne[1])))

    def start(self) -> "SitlFleet":
        try:
            for c in self.copters.values():
                c.log_from = c.sitl.log_path.stat().st_size if c.sitl.log_path.exists() else 0
                c.sitl.start()
                c.sitl.wipe = False  # a restart (reboot) keeps what was loaded
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for c in self.copters.values():
            c.sitl.stop()

    def __enter__(self) -> "SitlFleet":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def url(self, copter_id: int) -> str:
        """The companion's MAVSDK URL: SERIAL2 (TELEM2), as the agent on a FINken opens its serial port."""
        return self.copters[copter_id].sitl.url(2)

    def load(self, copter_id: int, param_file: Path, reboot_names=(), progress=print) -> None:
        """Load the copter's parameter file as a ground station does (file order, the id it answers as: 1 when
        fresh), over SERIAL0; reboot when a loaded parameter needs it. Skipped when this file is loaded already."""
        from spoc_fleet.core.param_load import load_param_file, read_param_path

        c = self.copters[copter_id]
        digest = tuple((p.name, p.value) for p in read_param_path(param_file))  # the parameters, not the comments
        if c.loaded == digest:
            return
        t0 = time.monotonic()
        report = load_param_file(c.sitl.pymavlink_url(0), param_file, reboot_names=reboot_names)
        c.loaded = digest
        progress(f"copter {copter_id}: {len(report.confirmed)} parameters of {param_file.name} loaded in file order "
                 f"into the SITL as system {report.target_system} ({time.monotonic() - t0:.1f} s"
                 + (f", rebooted for {', '.join(report.reboot_required[:4])}"
                    + ("…" if len(report.reboot_required) > 4 else "") if report.reboot_required else "")
                 + f"); it answers as system {report.answers_as}")

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, progress=print) -> None:
        """Until every instance has started: its EKF on GPS (start-up, not a timed part of a flight)."""
        t0 = time.monotonic()
        for cid, c in self.copters.items():
            wait_started(c.sitl, max(1.0, timeout_s - (time.monotonic() - t0)), c.log_from)
        progress(f"{len(self.copters)} ArduCopter SITL instances started (EKF on GPS, 3D fix) "
                 f"after {time.monotonic() - t0:.0f} s")


def wait_started(sitl: ArduCopterSitl, timeout_s: float, log_from: int = 0) -> None:
    """The EKF has an absolute horizontal position (EKF_STATUS_REPORT) and GPS a 3D fix (GPS_RAW_INT); asked for on
    SERIAL0 (streams are off until asked) as a ground station would."""
    from pymavlink import mavutil

    from spoc_fleet.core.param_load import connect

    mav = mavutil.mavlink
    end = time.monotonic() + timeout_s
    while True:  # a firmware that died (a PANIC at boot) is named at once, not waited for
        _alive(sitl, log_from)
        try:
            conn = connect(sitl.pymavlink_url(0), timeout_s=5.0)
            break
        except TimeoutError:
            if time.monotonic() > end:
                raise TimeoutError(f"ArduCopter SITL on TCP {sitl.ports.base} sent no HEARTBEAT within "
                                   f"{timeout_s:.0f} s: {sitl.tail(3)}") from None
    seen = {"ekf": False, "gps": False}
    last_ask = -1.0
    try:
        while not all(seen.values()):
            if time.monotonic() > end:
                missing = ", ".join(k for k, v in seen.items() if not v)
                raise TimeoutError(f"ArduCopter SITL on TCP {sitl.ports.base} not started after {timeout_s:.0f} s "
                                   f"(still waiting for: {missing}): {sitl.tail(3)}")
            _alive(sitl, log_from)
            if time.monotonic() - last_ask > 5.0:  # again after a while: a rebooted vehicle forgets the intervals
                for msg_id in (mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT, mav.MAVLINK_MSG_ID_GPS_RAW_INT):
                    conn.mav.command_long_send(conn.target_system, conn.target_component,
                                               mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 500_000, 0, 0, 0, 0, 0)
                last_ask = time.monotonic()
            m = conn.recv_match(type=["EKF_STATUS_REPORT", "GPS_RAW_INT"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != conn.target_system:
                continue
            if m.get_type() == "EKF_STATUS_REPORT":
                seen["ekf"] = bool(m.flags & EKF_POS_HORIZ_ABS)
            else:
                seen["gps"] = m.fix_type >= 3
    finally:
        conn.close()


def _alive(sitl: ArduCopterSitl, log_from: int = 0) -> None:
    """Raise naming the firmware's last words when the instance has exited or panicked (SITL prints `PANIC: ...`
    and then waits for a debugger; it does not exit)."""
    if not sitl.running:
        raise RuntimeError(f"arducopter exited with status {sitl.proc.returncode}: {sitl.tail()}")
    try:
        with sitl.log_path.open("rb") as f:
            f.seek(log_from)
            log = f.read().decode(errors="replace")
    except OSError:
        return
    panic = [line for line in log.splitlines() if line.startswith("PANIC")]
    if panic:
        raise RuntimeError(f"arducopter stopped: {panic[-1]} ({sitl.workdir})")
