"""The embedded flight controller on the JSBSim FINken: take-off, hold, guidance modes, limits, land, arming."""

import math

import numpy as np
import pytest

from spoc_fleet.core.genome import reference_genome
from sim_bridge.control import ControllerGains
from sim_bridge.control.stepresponse import step_metrics
from sim_bridge.world import World

ALT = 5.0


@pytest.fixture(scope="module")
def calm(mission):
    return mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0})


def hovering(calm, **gains):
    """One copter hovering at 5 m (started in the air, armed, holding), settled."""
    g = ControllerGains.for_mission(calm, **gains)
    w = World(reference_genome(), calm, n_copters=1, initial_positions_ned=[[0.0, 0.0, -ALT]], gains=g)
    w.run_until(2.0)
    return w, w.vehicles[0]


def record(w, seconds, pick):
    out = []
    for _ in range(int(round(seconds / (2 * w.dt_s)))):
        w.step(2)
        out.append((w.time_s, pick(w.vehicles[0].state())))
    t, y = (np.array(x) for x in zip(*out))
    return t - t[0], y


def test_takeoff_to_altitude_then_hold(calm):
    w = World(reference_genome(), calm, n_copters=1)
    v = w.vehicles[0]
    assert v.arm() == (True, "armed")
    ok, msg = v.takeoff(ALT)
    assert ok, msg
    assert v.state().mode == "takeoff"
    w.run_until(12.0)
    s = v.state()
    assert s.mode == "hold" and s.armed and not s.on_ground
    assert (0, "takeoff complete") in w.drain_events()
    t, z = record(w, 3.0, lambda s: s.position_ned.copy())
    assert np.all(np.abs(z[:, 2] + ALT) < 0.15)
    assert np.all(np.hypot(z[:, 0], z[:, 1]) < 0.1)


def test_acceleration_target_produces_that_acceleration(calm):
    w, v = hovering(calm)
    assert v.set_acceleration_target([1.0, 0.0, 0.0])
    assert v.state().mode == "guided"
    t, a = record(w, 2.0, lambda s: s.accel_ned.copy())
    after_lag = t >= 0.5
    np.testing.assert_allclose(a[after_lag].mean(axis=0), [1.0, 0.0, 0.0], atol=0.08)
    assert np.all(np.abs(a[after_lag, 0] - 1.0) < 0.2)
    assert step_metrics(t, a[:, 0], 0.0, 1.0).rise_s < 0.4


def test_acceleration_target_east_with_yaw(calm):
    """The acceleration is in NED whatever the heading: face east (90 deg), accelerate south-west."""
    w, v = hovering(calm)
    v.set_acceleration_target([-0.7, -0.7, 0.0], yaw_rad=math.pi / 2)
    t, a = record(w, 3.0, lambda s: s.accel_ned.copy())
    np.testing.assert_allclose(a[t >= 1.0].mean(axis=0), [-0.7, -0.7, 0.0], atol=0.1)
    assert v.state().attitude_rpy_rad[2] == pytest.approx(math.pi / 2, abs=0.05)


def test_velocity_step_settles(calm):
    w, v = hovering(calm)
    v.set_velocity_target([0.0, 2.0, 0.0])
    t, y = record(w, 5.0, lambda s: s.velocity_ned.copy())
    m = step_metrics(t, y[:, 1], 0.0, 2.0)
    assert m.overshoot_pct < 10 and m.settling_s < 2.5 and m.final_error < 0.05
    assert np.all(np.abs(y[:, 2]) < 0.15)  # altitude held meanwhile


def test_position_step_settles(calm):
    w, v = hovering(calm)
    v.set_position_target([3.0, -1.0, -ALT - 1.0])
    t, y = record(w, 8.0, lambda s: s.position_ned.copy())
    m = step_metrics(t, y[:, 0], 0.0, 3.0)
    assert m.overshoot_pct < 10 and m.settling_s < 4.0
    np.testing.assert_allclose(y[-1], [3.0, -1.0, -ALT - 1.0], atol=0.05)


def test_tilt_and_acceleration_limits_hold(calm):
    w, v = hovering(calm)
    v.set_acceleration_target([30.0, 0.0, 0.0])  # far beyond every limit
    t, s = record(w, 1.5, lambda s: (s.accel_ned.copy(), s.attitude_rpy_rad.copy()))
    acc = np.array([x[0] for x in s])
    att = np.array([x[1] for x in s])
    tilt = np.degrees(np.arccos(np.cos(att[:, 0]) * np.cos(att[:, 1])))
    assert tilt.max() <= 30.0 + 1.0
    # the limit is on the command (mission max_accel_mps2 = 3): drag takes its share of it, as in the batch simulator
    assert np.hypot(acc[:, 0], acc[:, 1]).max() <= 3.0 * 1.1
    assert np.hypot(*w.controller.accel_cmd[0, :2]) == pytest.approx(3.0, abs=1e-9)
    assert 2.0 < acc[t > 0.5, 0].mean() < 3.0


def test_steep_tilt_limit_from_gains(calm):
    w, v = hovering(calm, tilt_max_deg=10.0, max_accel_xy_mps2=8.0)
    v.set_acceleration_target([8.0, 0.0, 0.0])
    t, att = record(w, 1.5, lambda s: s.attitude_rpy_rad.copy())
    tilt = np.degrees(np.arccos(np.cos(att[:, 0]) * np.cos(att[:, 1])))
    assert tilt.max() <= 11.0
    assert tilt[t > 0.5].mean() > 9.0


def test_speed_limit_holds(calm):
    w, v = hovering(calm)
    v.set_acceleration_target([3.0, 0.0, 0.0])
    t, vel = record(w, 5.0, lambda s: s.velocity_ned.copy())
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() <= 5.0 + 0.15  # mission max_speed_mps = 5
    assert speed[-20:].mean() == pytest.approx(5.0, abs=0.15)
    v.set_velocity_target([0.0, 20.0, -9.0])
    t, vel = record(w, 6.0, lambda s: s.velocity_ned.copy())
    assert np.hypot(vel[:, 0], vel[:, 1]).max() <= 5.15
    assert -vel[:, 2].max() <= 2.5 + 0.15  # climb limit


def test_hold_brakes_then_holds_position(calm):
    w, v = hovering(calm)
    v.set_velocity_target([4.0, 0.0, 0.0])
    w.run_until(w.time_s + 4.0)
    assert v.state().velocity_ned[0] > 3.8
    v.hold()
    assert v.state().mode == "hold"
    t, y = record(w, 8.0, lambda s: (s.position_ned.copy(), s.velocity_ned.copy()))
    pos = np.array([x[0] for x in y])
    vel = np.array([x[1] for x in y])
    stopped = np.flatnonzero(np.linalg.norm(vel[:, :2], axis=1) < 0.2)[0]
    assert t[stopped] < 2.5  # 4 m/s at ~3 m/s^2
    # it holds where it stopped (not where hold() was called), within tolerance
    assert np.linalg.norm(pos[-1, :2] - pos[stopped, :2]) < 0.3
    assert pos[-1, 0] > pos[0, 0] + 1.5
    assert abs(pos[-1, 2] + ALT) < 0.15


def test_land_and_disarm_on_touchdown(calm):
    w, v = hovering(calm)
    v.land()
    assert v.state().mode == "land"
    t, y = record(w, 16.0, lambda s: (s.velocity_ned[2], s.armed, s.on_ground, s.position_ned[2]))
    vz = np.array([x[0] for x in y])
    armed = np.array([x[1] for x in y], dtype=bool)
    on_ground = np.array([x[2] for x in y], dtype=bool)
    z = np.array([x[3] for x in y])
    descending = (z < -1.0) & (t > 2.0)
    assert vz[descending].mean() == pytest.approx(0.5, abs=0.05)  # LAND_SPEED
    touchdown = np.flatnonzero(on_ground)[0]
    disarmed = np.flatnonzero(~armed)[0]
    assert 0.5 <= t[disarmed] - t[touchdown] <= 2.0
    s = v.state()
    assert not s.armed and s.on_ground and s.mode == "idle" and s.throttle == 0.0
    assert (0, "landed, disarmed") in w.drain_events()


def test_arm_refuses_with_a_reason(calm):
    w = World(reference_genome(), calm, n_copters=1)
    v = w.vehicles[0]
    assert v.arm()[0]
    ok, why = v.arm()
    assert not ok and "already armed" in why
    assert v.takeoff(3.0)[0]
    w.run_until(5.0)
    ok, why = v.disarm()
    assert not ok and "flying" in why
    assert v.disarm(force=True)[0]
    ok, why = v.arm()  # disarmed in the air, falling
    assert not ok and "flying" in why
    w.run_until(9.0)  # it has fallen and lies on its feet
    assert v.state().on_ground


def test_arm_refuses_when_not_level(calm):
    """The leaning check with a strict tolerance: the copter on its feet is a few thousandths of a degree off."""
    g = ControllerGains.for_mission(calm, arm_max_tilt_deg=0.0)
    w = World(reference_genome(), calm, n_copters=1, gains=g)
    w.step(50)
    ok, why = w.vehicles[0].arm()
    assert not ok and "not level" in why
    assert not w.vehicles[0].state().armed


def test_takeoff_and_targets_refused_when_disarmed(calm):
    w = World(reference_genome(), calm, n_copters=1)
    v = w.vehicles[0]
    ok, why = v.takeoff(5.0)
    assert not ok and "not armed" in why
    assert v.set_acceleration_target([1.0, 0.0, 0.0]) is False
    assert v.set_position_target([1.0, 0.0, -2.0]) is False
    v.arm()
    for bad in (0.0, -1.0, float("nan"), 1000.0, "x"):
        assert not v.takeoff(bad)[0]
    w.run_until(1.0)
    assert v.state().on_ground and v.state().throttle == pytest.approx(0.1)  # MOT_SPIN_ARM


def test_auto_disarm_when_idle_on_the_ground(calm):
    w = World(reference_genome(), calm, n_copters=1, gains=ControllerGains.for_mission(calm, auto_disarm_s=2.0))
    v = w.vehicles[0]
    v.arm()
    w.run_until(2.5)
    assert not v.state().armed
    assert w.drain_events() == [(0, "auto-disarm: idle on the ground")]


def test_guided_position_target_from_the_ground_takes_off(calm):
    """PX4-offboard style: armed on the ground, a position target above flies there."""
    w = World(reference_genome(), calm, n_copters=1)
    v = w.vehicles[0]
    v.arm()
    v.set_position_target([1.0, 1.0, -2.0])
    w.run_until(8.0)
    np.testing.assert_allclose(v.state().position_ned, [1.0, 1.0, -2.0], atol=0.1)


def test_limits_come_from_the_mission(calm):
    slow = calm.with_changes(simulator={"max_speed_mps": 2.0, "max_accel_mps2": 1.0})
    w = World(reference_genome(), slow, n_copters=1, initial_positions_ned=[[0.0, 0.0, -ALT]])
    w.run_until(2.0)
    v = w.vehicles[0]
    v.set_acceleration_target([0.0, 3.0, 0.0])
    t, vel = record(w, 6.0, lambda s: s.velocity_ned.copy())
    assert np.abs(np.diff(vel[:, 1])).max() / (2 * w.dt_s) <= 1.1  # 1 m/s^2
    assert vel[:, 1].max() <= 2.1 and vel[-1, 1] == pytest.approx(2.0, abs=0.1)


def test_gains_live_in_their_data_file_and_bad_files_are_named(tmp_path):
    """The shipped gains file holds every gain once; a missing, unknown or non-numeric gain is one clear error."""
    import pytest

    from sim_bridge.control.controller import _default_gains_path
    from spoc_fleet.core.errors import SpocInputError

    g = ControllerGains.load()
    text = _default_gains_path().read_text()
    for name in ControllerGains._fields:
        assert sum(line.split("=")[0].strip() == name for line in text.splitlines()) == 1, name
    assert g.tilt_max_deg == 30.0 and g.land_speed_mps == 0.5
    bad = tmp_path / "gains.toml"
    for change, field in ((("tilt_max_deg = 30.0", "tilt_max_deg = \"steep\""), "tilt_max_deg"),
                          (("land_speed_mps = 0.5", "land_speed_mps = 0.5\nwarp_factor = 9.0"), "warp_factor"),
                          (('schema = "spoc.gains/1"', 'schema = "spoc.gains/9"'), "schema")):
        bad.write_text(text.replace(*change))
        with pytest.raises(SpocInputError, match=field):
            ControllerGains.load(bad)
    bad.write_text("\n".join(line for line in text.splitlines() if not line.startswith("yaw_p ")))
    with pytest.raises(SpocInputError, match="yaw_p"):
        ControllerGains.load(bad)
