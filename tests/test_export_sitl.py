"""The stock FINken file as `spoc-export params --flavour ardupilot` writes it, against the real ArduCopter SITL:
written for exactly this firmware (`--pdef` its own apm.pdef.xml.gz), loaded the way a ground station loads it
(file order, at the firmware's own system id 1 first), the vehicle boots with it (no PANIC from an I2C address
ArduPilot itself uses), reads back value for value at the new system id, and the `--sitl` file arms in GUIDED."""

import time

import pytest
from pymavlink import mavutil

from genome_export.cli import main as export_main
from spoc_fleet.core import param_load as pl
from spoc_fleet.core.pdef import load_pdef
from spoc_fleet.core.rangefinders import ardupilot_i2c_devices
from spoc_fleet.fly.arducopter import ArduCopterSitl

from pathlib import Path

MAXIMAL = Path(__file__).resolve().parents[1] / "missions" / "genomes" / "reference-ARIII.json"  # 16 enabled sonars: all 10 instances used


def export(tmp_path, name, *args) -> list[pl.ParamLine]:
    out = tmp_path / name
    with pytest.raises(SystemExit) as e:
        export_main(["params", str(MAXIMAL), "--flavour", "ardupilot", "-o", str(out), *args])
    assert e.value.code in (0, None)
    return pl.read_param_path(out)


def sitl_log(sitl) -> str:
    return sitl.log_path.read_text(errors="replace")


def test_the_exported_file_loads_whole_in_file_order_into_system_1_and_boots(arducopter, arducopter_defaults,
                                                                              arducopter_pdef, tmp_path):
    pdef = load_pdef(arducopter_pdef)
    lines = export(tmp_path, "copter-2.param", "--pdef", str(arducopter_pdef), "--sysid", "2")
    names = [p.name for p in lines]
    assert names[-1] == "MAV_SYSID" and "ANGLE_MAX" in names and "PILOT_TKOFF_ALT" in names  # this build's names
    addresses = {p.value for p in lines if p.name.endswith("_ADDR")}
    assert len(addresses) == 10 and not addresses & set(ardupilot_i2c_devices())
    with ArduCopterSitl(arducopter, tmp_path / "fc", defaults=[arducopter_defaults]) as sitl:
        conn = pl.connect(sitl.pymavlink_url(0))  # boot: untimed
        assert conn.target_system == 1
        report = pl.load_params(conn, lines, timeout_s=1.0, retries=3, reboot_names=pdef.reboot_required())
        assert report.ok, report.summary()
        assert report.confirmed == names and report.answers_as == 2
        assert {"PRX1_TYPE", "SERIAL2_PROTOCOL"} <= set(report.reboot_required)
        conn = pl.reboot(sitl.pymavlink_url(0), conn, target_system=2)  # the rangefinders are probed at boot
        try:
            assert conn.target_system == 2 and sitl.running
            got = pl.fetch_params(conn)
            wrong = [f"{p.name}: {got.get(p.name)} vs {p.value}" for p in lines
                     if p.name not in got or not pl.same_value(got[p.name][0], p.value, got[p.name][1])]
            assert wrong == []
            time.sleep(2.0)  # the rangefinder drivers run; a panic ends the process
            assert sitl.running and "PANIC" not in sitl_log(sitl)
        finally:
            conn.close()

        # the cause, shown: a system id in the middle makes a ground station lose the lines after it
        conn = pl.connect(sitl.pymavlink_url(0))
        try:
            middle = pl.read_param_lines("GUID_TIMEOUT,2\nMAV_SYSID,3\nFENCE_RADIUS,77\nWP_YAW_BEHAVIOR,0\n")
            bad = pl.load_params(conn, middle, timeout_s=0.5, retries=2)
            assert [f.name for f in bad.failures] == ["FENCE_RADIUS", "WP_YAW_BEHAVIOR"]
            assert all("now answers as system 3" in f.reason for f in bad.failures)
        finally:
            conn.close()


def test_an_address_arducopter_drives_itself_panics_it(arducopter, arducopter_defaults, tmp_path):
    """Why the address plan avoids ardupilot_i2c.toml: the stock file's old RNGFNDA_ADDR 0x67 is SITL's LM2755."""
    assert "LM2755" in ardupilot_i2c_devices()[0x67]["name"]
    with ArduCopterSitl(arducopter, tmp_path / "fc", defaults=[arducopter_defaults]) as sitl:
        conn = pl.connect(sitl.pymavlink_url(0))
        try:
            pl.load_params(conn, pl.read_param_lines("RNGFND2_TYPE,2\nRNGFND2_ADDR,103\n"))
            conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
        finally:
            conn.close()
        deadline = time.monotonic() + 60
        while "PANIC" not in sitl_log(sitl) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert "PANIC" in sitl_log(sitl)


def _wait_ready_and_arm(conn, arm_timeout_s: float, ready_timeout_s: float = 300.0) -> tuple[bool, list[str]]:
    """Wait (untimed but for a hang) until the EKF uses GPS, then GUIDED + arm; (armed, the refusal texts)."""
    conn.mav.request_data_stream_send(conn.target_system, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    want = (mavutil.mavlink.EKF_POS_HORIZ_ABS | mavutil.mavlink.EKF_PRED_POS_HORIZ_ABS)
    end = time.monotonic() + ready_timeout_s
    fix = ekf = False
    while not (fix and ekf):
        assert time.monotonic() < end, "SITL never got a GPS fix and an EKF position"
        m = conn.recv_match(type=["GPS_RAW_INT", "EKF_STATUS_REPORT"], blocking=True, timeout=1)
        if m is not None and m.get_type() == "GPS_RAW_INT":
            fix = m.fix_type >= 3
        elif m is not None:
            ekf = (m.flags & want) == want
    texts: list[str] = []
    conn.set_mode("GUIDED")
    end = time.monotonic() + arm_timeout_s  # timed from readiness
    next_try = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_try:
            conn.mav.command_long_send(conn.target_system, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       1, 0, 0, 0, 0, 0, 0)
            next_try = time.monotonic() + 2.0
        m = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
            if "Rangefinder" in m.text and m.text.startswith(("Arm", "PreArm")):
                return False, texts  # a sonar the vehicle cannot see: no retry will help
        elif m.get_srcComponent() == 1 and m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            return True, texts
    return False, texts


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_sitl_file_arms_in_guided_and_differs_only_in_the_sonar_types(arducopter, arducopter_defaults,
                                                                          arducopter_pdef, tmp_path):
    pdef = load_pdef(arducopter_pdef)
    real = export(tmp_path, "real.param", "--pdef", str(arducopter_pdef))
    sim = export(tmp_path, "sitl.param", "--pdef", str(arducopter_pdef), "--sitl")
    assert [p.name for p in real] == [p.name for p in sim]
    differ = {p.name: (p.value, q.value) for p, q in zip(real, sim) if p.value != q.value}
    assert differ and all(n.startswith("RNGFND") and n.endswith("_TYPE") and v[1] == 100 for n, v in differ.items())
    kept = {p.name[:7] for p, q in zip(real, sim) if p.name.endswith("_TYPE") and p.name.startswith("RNGFND")
            and q.value == 2}
    assert kept == {"RNGFND1", "RNGFND2"}  # the two MaxSonars SITL simulates, at 0x70 and 0x71
    text = (tmp_path / "sitl.param").read_text()
    assert "SITL FILE" in text and "SIM_I2C.cpp" in text
    with ArduCopterSitl(arducopter, tmp_path / "fc", defaults=[arducopter_defaults]) as sitl:
        report = pl.load_param_file(sitl.pymavlink_url(0), tmp_path / "sitl.param", reboot_names=pdef.reboot_required())
        assert report.ok and report.reboot_required
        conn = pl.connect(sitl.pymavlink_url(0))
        try:
            armed, texts = _wait_ready_and_arm(conn, arm_timeout_s=60.0)
            assert armed, texts
        finally:
            conn.close()


@pytest.mark.slow
@pytest.mark.timeout(1800)  # the firmwares' and agents' start-up is inside it: room for a slower machine
def test_the_real_file_does_not_arm_in_sitl(arducopter, arducopter_defaults, arducopter_pdef, tmp_path):
    """Why --sitl exists: SITL cannot simulate the real file's third and later MaxBotix sonars."""
    export(tmp_path, "real.param", "--pdef", str(arducopter_pdef))
    with ArduCopterSitl(arducopter, tmp_path / "fc", defaults=[arducopter_defaults]) as sitl:
        pl.load_param_file(sitl.pymavlink_url(0), tmp_path / "real.param", reboot_after=True)
        conn = pl.connect(sitl.pymavlink_url(0))
        try:
            armed, texts = _wait_ready_and_arm(conn, arm_timeout_s=60.0)
        finally:
            conn.close()
    assert not armed and any("Rangefinder 3: Not Detected" in t for t in texts), texts
