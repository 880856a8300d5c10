"""Rerun recordings: the run recording and the live stream both make files rerun itself accepts."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from sim_bridge.batch import simulate
from spoc_fleet.recording import LiveRecording, write_rerun, write_trajectory_csv


def verify(path):
    exe = Path(sys.executable).parent / "rerun"
    return subprocess.run([str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)


def test_run_recording_with_given_readings(tmp_path, short_mission, ref3):
    r = simulate([ref3], short_mission, [0])
    t, c = r.positions_ned.shape[1:3]
    readings = np.full((t, c, 16), 7.0)
    readings[:, 0, 4] = 2.0
    write_rerun(tmp_path / "a.rrd", r.times_s, r.positions_ned[0], ref3, short_mission, readings_m=readings,
                detected=readings < 7.0)
    assert verify(tmp_path / "a.rrd").returncode == 0
    stats = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "stats", str(tmp_path / "a.rrd")],
                           capture_output=True, text=True, timeout=60)
    for entity in ("world/copters", "world/cones", "world/rays", "world/forces", "world/trails"):
        assert entity in stats.stdout + stats.stderr


def test_live_stream_to_a_file(tmp_path):
    live = LiveRecording(3, spawn=False, path=tmp_path / "live.rrd")
    for k in range(20):
        for i in range(3):
            live.pose(i, k * 0.1, (k * 0.1, i, -5.0))
    live.pose(9, 0.0, (0, 0, 0))  # not a copter of this fleet: ignored
    live.close()
    assert verify(tmp_path / "live.rrd").returncode == 0


def test_trajectory_csv(tmp_path):
    pos = np.zeros((3, 2, 3))
    pos[:, 1, 0] = [1, 2, 3]
    write_trajectory_csv(tmp_path / "t.csv", np.array([0.0, 0.1, 0.2]), pos)
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "t_s,copter,north_m,east_m,down_m" and len(lines) == 7
    assert lines[-1] == "0.200,1,3.0000,0.0000,0.0000"
