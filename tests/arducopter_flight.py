"""Flying the real ArduCopter SITL with the project's own agent and coordinator (tests only).

One Zenoh router on a free loopback port, `spoc-fleet agent` processes on the SITL instances' TELEM2 (MAVSDK, as on
a FINken's companion computer) and the real `Coordinator` in this process. pymavlink on SERIAL0 plays the pilot or
ground station that leaves the copter in some mode. Every process started here is stopped on exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path

from pymavlink import mavutil

from spoc_fleet.core.bus import open_router, open_session
from spoc_fleet.fly.coordinator import Coordinator
from spoc_fleet.fly.launcher import Children, _spoc, free_tcp_port

# ArduCopter's mode numbers (ArduCopter/mode.h, enum class Number)
COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "GUIDED": 4, "LOITER": 5, "LAND": 9, "BRAKE": 17}
GPS_READY_S = 300.0  # a cold SITL on a loaded machine: the EKF takes tens of seconds before it uses GPS


def flight_mission(mission):
    """The thesis mission, lower (3 m) so a take-off and a landing take seconds."""
    return mission.with_changes(scenario={"takeoff_altitude_m": 3.0, "collision_min_altitude_m": 1.0},
                                safety={"geofence_min_altitude_m": 1.0})


def write_defaults(path: Path, values: dict[str, float]) -> Path:
    """A SITL defaults file (`NAME VALUE` lines), loaded after ArduPilot's copter.parm."""
    path.write_text("".join(f"{k} {v:g}\n" for k, v in values.items()))
    return path


class Pilot:
    """pymavlink on SERIAL0 as a ground station (system 255): modes, parameters, what the firmware says."""

    def __init__(self, sitl, sysid: int = 1):
        self.sysid = sysid
        self.m = mavutil.mavlink_connection(sitl.pymavlink_url(0), source_system=255, source_component=190)
        if self.m.wait_heartbeat(timeout=60) is None:  # boot only
            raise AssertionError(f"no HEARTBEAT from {sitl.pymavlink_url(0)}: {sitl.tail()}")
        self.texts: list[str] = []
        self.m.mav.request_data_stream_send(sysid, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)

    def close(self) -> None:
        self.m.close()

    def pump(self, seconds: float = 0.0, types=None):
        """Read what arrives for `seconds`; return the last message of `types` (None: none seen)."""
        end, last = time.monotonic() + seconds, None
        while True:
            msg = self.m.recv_match(blocking=True, timeout=max(0.0, min(0.1, end - time.monotonic())))
            if msg is not None:
                if msg.get_type() == "STATUSTEXT":
                    self.texts.append(msg.text)
                if types is not None and msg.get_type() in types:
                    last = msg
            if time.monotonic() >= end:
                return last

    def drain(self) -> None:
        """Read what has queued up unread (a mission's worth of streams), so the next messages are current."""
        while (msg := self.m.recv_match(blocking=False)) is not None:
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)

    def wait(self, cond, timeout_s: float, what: str):
        """Read messages until cond(msg) holds for one; raise naming `what` after `timeout_s`."""
        self.drain()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if cond(msg):
                return msg
        raise AssertionError(f"{what}: not within {timeout_s:g} s (texts: {self.texts[-8:]})")

    def wait_gps(self, timeout_s: float = GPS_READY_S) -> None:
        """Until the EKF uses GPS (EKF_STATUS_REPORT with an absolute horizontal position): flight readiness."""
        const = mavutil.mavlink.EKF_PRED_POS_HORIZ_ABS | mavutil.mavlink.EKF_POS_HORIZ_ABS

        self.wait(lambda m: m.get_type() == "EKF_STATUS_REPORT" and (m.flags & const) == const, timeout_s,
                  "EKF using GPS")

    def mode(self) -> int:
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.sysid
                         and m.get_srcComponent() == 1, 5.0, "a HEARTBEAT").custom_mode

    def set_mode(self, name: str, timeout_s: float = 10.0) -> None:
        """Leave the copter in mode `name`, as a pilot or a previous flight can (SET_MODE, then HEARTBEAT says so)."""
        want = COPTER_MODES[name]
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.m.mav.set_mode_send(self.sysid, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, want)
            try:
                self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.sysid
                          and m.get_srcComponent() == 1 and m.custom_mode == want, 1.5, f"mode {name}")
                return
            except AssertionError:
                continue
        raise AssertionError(f"the copter did not enter {name} within {timeout_s:g} s (texts: {self.texts[-8:]})")

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.m.mav.param_set_send(self.sysid, 1, name.encode(), float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
                          and abs(m.param_value - value) < 1e-3, 1.0, f"{name} = {value}")
                return
            except AssertionError:
                continue
        raise AssertionError(f"{name} not set to {value} within {timeout_s:g} s")


@contextlib.contextmanager
def ready_sitl(binary, copter_parm: Path, workdir: Path, values: dict[str, float]):
    """A fresh real ArduCopter (SITL physics) with ArduPilot's copter.parm and `values` on top, its EKF on GPS;
    yields (instance, Pilot). Stopped on exit."""
    from spoc_fleet.fly.arducopter import ArduCopterSitl

    workdir.mkdir(parents=True, exist_ok=True)
    extra = write_defaults(workdir / "spoc.parm", values)
    with ArduCopterSitl(binary, workdir / "sitl", defaults=[copter_parm, extra], wipe=True) as s:
        pilot = Pilot(s)
        try:
            pilot.wait_gps()
            yield s, pilot
        finally:
            pilot.close()


@contextlib.contextmanager
def fleet_bus():
    """A Zenoh router on a free loopback port: the ground station's hub; yields its endpoint."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_router([ep])
    try:
        yield ep
    finally:
        router.close()


def agent_argv(connection: str, genome_path: Path, copter_id: int, ep: str, fleet: str, mission_path: Path | None,
               sysid: int | None = None) -> list[str]:
    """`spoc-fleet agent` for one copter (a SITL's TELEM2: `sitl.url(2)`), as a real copter's companion runs it."""
    argv = ["agent", "--connection", connection, "--copter-id", copter_id, "--sysid", sysid or copter_id,
            "--genome", genome_path, "--fleet", fleet, "--zenoh-connect", ep, "--publish-pose",
            "--firmware", "copter-4.7", "--ranges", "zenoh", "--verbose"]
    if mission_path is not None:
        argv += ["--mission", mission_path]
    return _spoc(*argv)


def write_mission(mission, path: Path) -> Path:
    path.write_text(mission.to_toml())
    return path


def fly(ep: str, fleet: str, agents: dict[int, list[str]], genome, mission, log_dir: Path, *, duration_s: float = 3.0,
        expected=None, ready_timeout_s: float = 300.0, progress=None):
    """One mission: start each copter's agent, run the coordinator; returns (coordinator, record or the exception,
    each agent's exit status). The agents are stopped at the end whatever happened."""
    log_dir.mkdir(parents=True, exist_ok=True)
    kids = Children(log_dir)
    session = open_session((), (ep,))
    lines: list[str] = []
    coord = Coordinator(session, fleet, sorted(agents), genome, mission, speed=1.0, duration_s=duration_s,
                        expected_params=expected, progress=progress or lines.append)
    try:
        for cid, argv in agents.items():
            kids.start(f"agent-{cid}", argv)

        async def run():
            try:
                return await coord.fly(ready_timeout_s=ready_timeout_s)
            except Exception as exc:  # noqa: BLE001 - the test inspects it
                return exc
        outcome = asyncio.run(run())
        end = time.monotonic() + 60.0  # the agents land/disarm and exit by themselves
        while len(kids.exited()) < len(agents) and time.monotonic() < end:
            time.sleep(0.2)
        codes = {int(n.split("-")[1]): c for n, c in kids.exited().items()}
    finally:
        session.close()
        kids.stop()
    coord.progress_lines = lines
    return coord, outcome, codes


def agent_log(log_dir: Path, copter_id: int) -> str:
    p = log_dir / f"agent-{copter_id}.log"
    return p.read_text(errors="replace") if p.exists() else ""
