"""The suite's timing-sensitive tests pass with an empty numba cache (issue #12: on a fresh clone the first
ArduPilot JSON test timed out while numba compiled on the first packet). Kernels compile before any protocol
timer starts: the controller at World/FlightController construction, nothing numba in the JSON bridge's
sensing or in the agent."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TIMING_SENSITIVE = ["tests/test_ardupilot_json.py", "tests/test_world_lockstep.py", "tests/test_mavlink_protocol.py"]


@pytest.mark.slow
def test_timing_sensitive_tests_pass_with_an_empty_numba_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *TIMING_SENSITIVE],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert any(cache.rglob("*.nbi")), "nothing was compiled into the empty cache: the test did not run cold"


def test_the_agent_and_the_json_bridge_sensing_import_no_numba():
    code = ("import sys\n"
            "import spoc_fleet.fly.agent, spoc_fleet.core.sensing, spoc_fleet.core.behaviour, spoc_fleet.core.control\n"
            "print('numba' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
