"""`spoc-fleet sim stepresponse`: the tuned controller's step responses stay within their budget; bad input exits 2."""

import json
import subprocess
import sys

import pytest

from spoc_fleet.core.genome import reference_genome
from sim_bridge.control.stepresponse import run_all, step_metrics

# what the tuning promises (docs/simulation-jsbsim.md); measured values are well inside
BUDGET = {  # step: (max rise s, max overshoot %, max settling s)
    "position": (1.6, 10.0, 3.0),
    "velocity": (1.0, 10.0, 2.0),
    "acceleration": (0.3, 10.0, 0.5),
    "attitude": (0.3, 5.0, 0.5),
    "yaw": (1.0, 5.0, 1.5),
    "altitude": (2.0, 5.0, 3.5),
}


def test_step_metrics_of_a_known_curve():
    import numpy as np

    t = np.linspace(0, 5, 501)
    y = 1 - np.exp(-t / 0.5)  # first order, tau 0.5 s: rise 2.197 tau, settling (5 %) 3 tau, no overshoot
    m = step_metrics(t, y, 0.0, 1.0)
    assert m.rise_s == pytest.approx(2.197 * 0.5, abs=0.02)
    assert m.settling_s == pytest.approx(3 * 0.5, abs=0.02)
    assert m.overshoot_pct == 0.0
    m = step_metrics(t, 1 - np.exp(-t) * np.cos(4 * t), 0.0, 1.0)
    assert m.overshoot_pct > 20


def test_tuned_responses_within_budget(mission):
    for r in run_all(reference_genome(), mission):
        rise, over, settle = BUDGET[r.name]
        m = r.metrics
        assert m.rise_s <= rise and m.overshoot_pct <= over and m.settling_s <= settle, (r.name, m)


def test_cli_plots_and_reports(tmp_path):
    from typer.testing import CliRunner

    from spoc_fleet.cli import app

    out = tmp_path / "steps.png"
    res = CliRunner().invoke(app, ["sim", "stepresponse", "--plot", str(out), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["schema"] == "spoc.stepresponse/1" and len(data["genome_sha256"]) == 64
    assert [s["step"] for s in data["steps"]] == list(BUDGET)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = CliRunner().invoke(app, ["sim", "stepresponse"], env={"COLUMNS": "160"})
    assert res.exit_code == 0 and "overshoot" in res.stdout and "settling" in res.stdout


@pytest.mark.parametrize("args, field", [
    (["--plot", "steps.txt"], "--plot"),
    (["--plot", "no/such/folder/steps.png"], "--plot"),
    (["--physics-rate", "20"], "--physics-rate"),
])
def test_cli_bad_input_exits_2_without_output(tmp_path, args, field):
    p = subprocess.run([sys.executable, "-m", "spoc_fleet", "sim", "stepresponse", *args], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and field in p.stderr
    assert list(tmp_path.iterdir()) == []
