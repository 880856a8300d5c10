"""Step responses, real firmware against the simulated vehicle, on the same JSBSim FINken: a yaw step and a
lateral-acceleration step (the lean that makes it is the roll response), flown by one script over MAVLink.

- real: ArduCopter SITL V4.7.0-dev (`--model JSON`) on the JSON world (`sim_bridge.json_world`, one FINken), its
  genome's stock FINken file as `fly --sim --arducopter` builds it (quad-X by the file's own FRAME_CLASS/FRAME_TYPE);
- sim: the project's simulated ArduPilot (`sim_bridge.mavlink`, the stock copter-4.7 file) on `sim_bridge.world`.

Both in calm air at speed 1, driven by pymavlink on the companion link as the copter's agent (system id 1, component
191: the GCS failsafe watches it). The responses are read from each world's own physics (the JSBSim state), not from
what the vehicle reports. Slow: the real case boots a SITL and waits for its EKF (not timed)."""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass, replace

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim_bridge.control.stepresponse import step_metrics
from spoc_fleet.core.fc_params import agent_system_id
from spoc_fleet.core.genome import reference_genome

SYSID = 1
AGENT = agent_system_id(SYSID)
ALT_M = 5.0
YAW_STEP_DEG = 45.0
ACCEL_STEP_MPS2 = 1.0
MASK_POS_YAW = 0b0000_1001_1111_1000  # position + yaw (velocity, acceleration, yaw rate ignored)
MASK_ACCEL = 3135  # acceleration only (MAVSDK's set_acceleration_ned)
READY_WALL_S = 900.0  # boot, EKF on GPS, arming: waited for, never part of a measured time


@dataclass
class Flown:
    """One vehicle under the script: its MAVLink link and its world's truth (sim time, roll, yaw, east accel)."""

    kind: str
    conn: object
    truth: object  # () -> (time_s, roll_rad, yaw_rad, accel_east_mps2)


def _calm(mission):
    return mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0}, scenario={"swarm_size": 1})


@contextlib.contextmanager
def real_vehicle(arducopter, pdef, mission, genome, tmp_path, extra: dict | None = None):
    from sim_bridge.json_world import JsonWorld, JsonWorldRuntime, rangefinder_genes
    from spoc_fleet.fly.arducopter import ArduCopterSitl, SitlPorts
    from spoc_fleet.fly.realfw import (FIRMWARE_SPEEDUP, finken_params, home_of_site, param_file_text,
                                       resolve_firmware)

    fw = resolve_firmware(arducopter.path, pdef)
    params, _, _ = finken_params(genome, mission, fw, SYSID)
    pfile = tmp_path / "finken.param"
    pfile.write_text(param_file_text(params) + "".join(f"{k},{v:g}\n" for k, v in (extra or {}).items()))
    world = JsonWorld(genome, mission, 1, speed=1.0, rangefinder_genes=rangefinder_genes(genome, fw.facts))
    rt = JsonWorldRuntime(world, None)
    th = threading.Thread(target=rt.run, daemon=True)
    th.start()
    sitl = ArduCopterSitl(fw.binary, tmp_path / "fw", model="JSON:127.0.0.1", defaults=[fw.sitl_defaults, pfile],
                          speedup=FIRMWARE_SPEEDUP, home=home_of_site(), wipe=True,
                          ports=replace(SitlPorts.free(), sim_out=world.ports[0]))
    conn = None
    try:
        sitl.launch().wait_ports(READY_WALL_S)
        conn = mavutil.mavlink_connection(sitl.pymavlink_url(2), source_system=AGENT, source_component=191,
                                          dialect="ardupilotmega")

        def truth():
            r, a = world._rows[0], world._acc_rows[0]
            return world.time_s, r[6], r[8], a[1]
        yield Flown("real", conn, truth)
    finally:
        if conn is not None:
            conn.close()
        sitl.stop()
        rt.stop()
        th.join(10)
        rt.close()


@contextlib.contextmanager
def sim_vehicle(mission, genome):
    from sim_helpers import vehicles

    with vehicles(genome, mission, AGENT, streams_hz=None) as make:
        rt, (conn,) = make("ardupilot", n=1, speed=1.0, firmware="copter-4.7")
        v = rt.world.vehicles[0]

        def truth():
            s = v.state()
            return s.time_s, float(s.attitude_rpy_rad[0]), float(s.attitude_rpy_rad[2]), float(s.accel_ned[1])
        yield Flown("sim", conn, truth)


class Recorder(threading.Thread):
    """The world's truth at every new sim instant it can see (about every 2 ms of wall time)."""

    def __init__(self, truth):
        super().__init__(daemon=True)
        self.truth, self.rows, self.stop = truth, [], threading.Event()

    def run(self):
        last = None
        while not self.stop.is_set():
            row = self.truth()
            if row[0] != last:
                self.rows.append(row)
                last = row[0]
            time.sleep(0.002)

    def window(self, t0: float, seconds: float) -> np.ndarray:
        a = np.array(self.rows)
        return a[(a[:, 0] >= t0) & (a[:, 0] <= t0 + seconds)]


def _heartbeats(conn, stop: threading.Event):
    while not stop.is_set():
        conn.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        stop.wait(0.5)


def _recv(conn, types, timeout_s, cond=lambda m: True):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {types} within {timeout_s:g} s")


def _command(conn, cmd, *p, timeout_s=5.0):
    p = list(p) + [0.0] * (7 - len(p))
    conn.mav.command_long_send(SYSID, 1, cmd, 0, *p)
    try:
        return _recv(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd).result
    except AssertionError:
        return None


def _hover(v: Flown) -> None:
    """GUIDED, arm (retried until the firmware's pre-arm checks pass: EKF, GPS), take off to ALT_M, hover still."""
    c = v.conn
    for mid in (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE):
        _command(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 5e4)
    end = time.monotonic() + READY_WALL_S
    while True:
        c.mav.set_mode_send(SYSID, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)  # GUIDED
        if _command(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED:
            break
        assert time.monotonic() < end, f"{v.kind}: never armable"
        time.sleep(2.0)
    assert _command(c, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M, timeout_s=10.0) == mav.MAV_RESULT_ACCEPTED
    _recv(c, "LOCAL_POSITION_NED", 120.0, lambda m: abs(m.z + ALT_M) < 0.15 and abs(m.vz) < 0.1
          and math.hypot(m.vx, m.vy) < 0.1)


def _stream(conn, seconds: float, every_s: float, send) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        send()
        time.sleep(every_s)


def fly_steps(v: Flown) -> dict:
    """Hover, then a yaw step of YAW_STEP_DEG (position held), then an east acceleration step; returns each step's
    metrics (rise 10-90 %, overshoot %, settling inside the band, from the step) and the roll the lean settled at."""
    stop = threading.Event()
    hb = threading.Thread(target=_heartbeats, args=(v.conn, stop), daemon=True)
    hb.start()
    rec = Recorder(v.truth)
    rec.start()
    c = v.conn
    try:
        _hover(v)
        _stream(c, 3.0, 0.1, lambda: None)
        p = _recv(c, "LOCAL_POSITION_NED", 5.0)
        t_yaw, _roll, yaw0, _a = v.truth()
        target = yaw0 + math.radians(YAW_STEP_DEG)
        _stream(c, 5.0, 0.1, lambda: c.mav.set_position_target_local_ned_send(
            0, SYSID, 1, mav.MAV_FRAME_LOCAL_NED, MASK_POS_YAW, p.x, p.y, p.z, 0, 0, 0, 0, 0, 0, target, 0))
        t_acc = v.truth()[0]
        _stream(c, 3.0, 0.05, lambda: c.mav.set_position_target_local_ned_send(
            0, SYSID, 1, mav.MAV_FRAME_LOCAL_NED, MASK_ACCEL, 0, 0, 0, 0, 0, 0, 0.0, ACCEL_STEP_MPS2, 0.0, 0, 0))
        _command(c, mav.MAV_CMD_NAV_LAND)
    finally:
        rec.stop.set()
        stop.set()
        rec.join(2)
    yaw = rec.window(t_yaw, 3.0)
    yaw_deg = np.degrees(np.unwrap(yaw[:, 2]) - yaw0)
    acc = rec.window(t_acc, 2.5)
    t, a = _smooth(acc[:, 0] - t_acc, acc[:, 3], 0.04)
    roll_deg = np.degrees(acc[:, 1])
    return {"yaw": step_metrics(yaw[:, 0] - t_yaw, yaw_deg, 0.0, YAW_STEP_DEG),
            "accel": step_metrics(t, a, 0.0, ACCEL_STEP_MPS2, band=0.15),
            "roll_final_deg": float(np.mean(roll_deg[int(len(roll_deg) * 0.8):])),
            "roll_peak_deg": float(np.max(np.abs(roll_deg)))}


def _smooth(t, y, width_s: float):
    """Means over bins of `width_s` (each world's acceleration is a finite difference of its velocity)."""
    bins = np.floor(t / width_s).astype(int)
    keep = np.unique(bins)
    return (np.array([t[bins == b].mean() for b in keep]), np.array([y[bins == b].mean() for b in keep]))


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.2f}"
    return f"rise {x.rise_s:.3f} s, overshoot {x.overshoot_pct:.1f} %, settling {x.settling_s:.3f} s"


# Stated before the comparison (docs/fly.md, "Step responses: real firmware against the simulated vehicle"):
# where the two agree, how closely they must ...
AGREE = {("yaw", "rise_s"): 0.15, ("accel", "rise_s"): 0.06}  # s
ROLL_AGREE_DEG = 0.6  # the lean that makes 1 m/s^2 (atan(1/g) = 5.8 deg, plus the drag of the growing speed)
# ... and where they differ beyond any tolerance, the difference as measured (real minus simulated, at least): the
# real firmware flies its stock gains (ATC_RAT_*, PSC_*: the FINken file sets none, nobody has tuned a FINken),
# the simulated vehicle the project's tuned controller. Measured: yaw overshoot 42 % vs 4 %, settling 3.0 vs
# 0.7 s; acceleration overshoot 31 % vs 4 %, settling 0.78 vs 0.22 s. A higher ATC_RAT_YAW_P (0.5) lowers the
# yaw overshoot to 33 %, a lower ATC_ACCEL_Y_MAX does not: the firmware's tune, not the FINken's yaw authority.
GAPS = {("yaw", "overshoot_pct"): 20.0, ("accel", "overshoot_pct"): 15.0, ("yaw", "settling_s"): 1.0,
        ("accel", "settling_s"): 0.3}


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_yaw_and_lateral_acceleration_steps_real_firmware_against_the_simulated_vehicle(tmp_path, arducopter,
                                                                                        arducopter_pdef, mission):
    genome = reference_genome()
    calm = _calm(mission)
    with sim_vehicle(calm, genome) as v:
        sim = fly_steps(v)
    with real_vehicle(arducopter, arducopter_pdef, calm, genome, tmp_path) as v:
        real = fly_steps(v)
    report = "; ".join(f"{k}: real {_fmt(real[k])}, sim {_fmt(sim[k])}" for k in real)
    print(report)
    for (step, field), tol in AGREE.items():
        r, s = getattr(real[step], field), getattr(sim[step], field)
        assert math.isfinite(r) and math.isfinite(s) and abs(r - s) <= tol, (step, field, report)
    for key in ("roll_final_deg", "roll_peak_deg"):
        assert abs(real[key] - sim[key]) <= ROLL_AGREE_DEG, (key, report)
    for (step, field), gap in GAPS.items():
        r, s = getattr(real[step], field), getattr(sim[step], field)
        assert math.isfinite(s) and not r - s < gap, (step, field, report)  # a nan (never settled) is a gap too
    for step, (rise, over, settle) in {"yaw": (1.0, 5.0, 1.5), "accel": (0.3, 10.0, 0.5)}.items():
        m = sim[step]  # the simulated vehicle keeps its tuning budget (tests/test_jsbsim_stepresponse.py)
        assert m.rise_s <= rise and m.overshoot_pct <= over and m.settling_s <= settle, (step, report)
