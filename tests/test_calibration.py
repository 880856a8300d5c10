"""Calibration of the batch simulator against the JSBSim FINken, and the reality-gap command."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from sim_bridge.batch import simulate as batch_simulate
from spoc_fleet.calibration import (FIT_FIELDS, batch_response, calibrate, calibrated_mission, gap_genomes, spearman,
                                    step_program)
from spoc_fleet.core.genome import Genome, Sensor
from spoc_fleet.core.mission import load_mission


@pytest.fixture(scope="module")
def fit(mission):
    return calibrate(mission)


def test_calibration_reduces_the_fit_error_against_the_mission_defaults(fit, mission):
    assert fit.before == {k: getattr(mission.simulator, k) for k in FIT_FIELDS}
    assert fit.rms_after_mps < 0.5 * fit.rms_before_mps  # measured: 0.61 -> 0.07 m/s
    assert fit.rms_after_mps < 0.15
    # the saturating step reaches the controller's limits: the fitted limits lie near the mission's 3 m/s^2, 5 m/s
    assert 1.5 < fit.after["max_accel_mps2"] <= 3.2
    assert 4.5 < fit.after["max_speed_mps"] < 5.5
    # the controller feeds the model's rotor drag forward, so a zero setpoint coasts: little drag left
    assert fit.after["drag_per_s"] < fit.before["drag_per_s"]


def test_reported_error_is_the_rms_of_the_written_settings(fit, mission):
    sim = mission.simulator
    s = fit.after
    v = batch_response(fit.commands_ne, sim.physics_rate_hz, sim.substeps, round(s["latency_s"] * sim.physics_rate_hz),
                       s["response_lag_s"], s["max_accel_mps2"], s["max_speed_mps"], s["drag_per_s"])
    assert np.sqrt(np.mean((v - fit.jsbsim_ne) ** 2)) == pytest.approx(fit.rms_after_mps)


def test_batch_response_is_the_batch_simulators_vehicle(mission):
    """The fitted model is the batch simulator itself: a blind leader flies there exactly as batch_response says."""
    calm = mission.with_changes(simulator={"gust_accel_sd_mps2": 0.0}, scenario={"swarm_phase_s": 3.0})
    blind = Genome(ar_function="I", pa=2.0, pb=1.0, sensors=(Sensor(yaw_rad=-1.0, fov_deg=20.0, range_m=5.0),))
    r = batch_simulate([blind], calm, [0], swarm_size=2)
    sim = calm.simulator
    a = np.array(calm.leader_force_ne) / blind.mass_kg(calm.vehicle, calm.sensors)
    _, pos = batch_response(np.tile(a, (30, 1)), sim.physics_rate_hz, sim.substeps,
                            round(sim.latency_s * sim.physics_rate_hz), sim.response_lag_s, sim.max_accel_mps2,
                            sim.max_speed_mps, sim.drag_per_s, positions=True)
    np.testing.assert_allclose(r.positions_ned[0, 1:, 0, :2], pos, atol=1e-9)  # after each tick, 3 s
    assert np.linalg.norm(pos[-1]) > 1.0


def test_step_program_saturates_the_limits(mission):
    prog = step_program(mission)
    assert prog.shape[1] == 2 and np.abs(prog).max() > 2 * mission.simulator.max_accel_mps2
    assert len(prog) == round(25.0 * mission.simulator.control_rate_hz)


def test_calibrated_mission_stays_valid(fit, mission):
    cal = calibrated_mission(mission, fit, "test")
    assert cal.name.endswith("-calibrated") and "calibrated against the JSBSim" in cal.description
    for k in FIT_FIELDS:
        assert getattr(cal.simulator, k) == fit.after[k]
    assert cal.scenario == mission.scenario and cal.vehicle == mission.vehicle


def test_spearman_edge_cases():
    assert spearman([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert np.isnan(spearman([1, 1, 1], [1, 2, 3]))


def test_gap_genomes_are_seeded(mission):
    a, b = gap_genomes(3, mission, 5), gap_genomes(3, mission, 5)
    assert [g.sha256() for g in a] == [g.sha256() for g in b]
    assert [g.ar_function for g in a] == ["I", "II", "III"]
    assert gap_genomes(3, mission, 6)[0].sha256() != a[0].sha256()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "spoc_fleet", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_calibrate_cli_writes_a_valid_mission_plot_and_reality_gap(tmp_path, mission):
    """The whole command on a small set: 3 genomes, 1 repeat, a 3 s swarm phase."""
    m = tmp_path / "short.toml"
    m.write_text(mission.with_changes(scenario={"swarm_phase_s": 3.0}).to_toml())
    out, png, fig, js = tmp_path / "cal.toml", tmp_path / "fit.png", tmp_path / "gap.png", tmp_path / "gap.json"
    r = run_cli("calibrate", "--mission", m, "-o", out, "--plot", png, "--reality-gap", "3", "--repeats", "1",
                "--figure", fig, "--gap-json", js, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "fit error" in r.stdout and "before" in r.stdout and "after" in r.stdout
    cal = load_mission(out)  # a valid mission
    data = tomllib.loads(out.read_text())
    assert data["schema"] == "spoc.mission/2" and out.read_text().startswith("# Written by spoc-fleet")
    assert cal.simulator.drag_per_s < mission.simulator.drag_per_s
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gap = json.loads(js.read_text())
    assert gap["schema"] == "spoc.reality-gap/1" and len(gap["genomes"]) == 3
    for o in ("aggregation", "motion", "cohesion"):
        assert f"spearman_{o}_before=" in r.stdout and f"spearman_{o}_after=" in r.stdout
        rho = gap["spearman"]["after"][o]
        assert rho != rho or -1.0 <= rho <= 1.0  # nan (a tie) or a correlation
    assert {"jsbsim_cohesion", "before_cohesion", "after_cohesion"} <= set(gap["genomes"][0])


@pytest.mark.parametrize("args, needle", [
    (["--reality-gap", "1"], "--reality-gap"),
    (["--reality-gap", "-3"], "--reality-gap"),
    (["--figure", "x.png"], "only with --reality-gap"),
    (["--sitl"], "only with --reality-gap"),
    (["--reality-gap", "2", "--repeats", "0"], "--repeats"),
    (["-o", "/nonexistent-dir/cal.toml"], "does not exist"),
])
def test_calibrate_bad_input_exits_2(tmp_path, args, needle):
    r = run_cli("calibrate", *args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert needle in r.stderr and "Traceback" not in r.stderr


def test_calibrate_rejects_a_mission_the_finken_cannot_fly(tmp_path, mission):
    m = tmp_path / "hex.toml"
    m.write_text(mission.with_changes(vehicle={"rotor_count": 6}).to_toml())
    out = tmp_path / "cal.toml"
    r = run_cli("calibrate", "--mission", m, "-o", out)
    assert r.returncode == 2 and "rotor_count" in r.stderr and not out.exists()
