import json
import math

import numpy as np
import pytest

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.genome import genome_arrays, load_genome, parse_genome, random_genome, reference_genome
from spoc_fleet.core.mission import load_mission, parse_mission


def valid(**over):
    d = {"schema": "spoc.genome/1", "ar_function": "I", "pa": 2.0, "pb": 1.0,
         "sensors": [{"yaw_rad": 0.0, "fov_deg": 22.5, "range_m": 7.0}]}
    d.update(over)
    return d


def test_reference_genome_is_the_thesis_one(mission):
    g = reference_genome("III")
    assert (g.pa, g.pb) == (1.0, 2.0)
    assert reference_genome("I").pa == 2.0 and reference_genome("II").pb == 1.0
    assert g.n_enabled == 16
    assert {s.fov_deg for s in g.sensors} == {22.5} and {s.range_m for s in g.sensors} == {7.0}
    np.testing.assert_allclose([s.yaw_rad for s in g.sensors], np.arange(16) * 2 * math.pi / 16)
    g.check_catalogue(mission.sensors)


def test_mass_from_enabled_sensors(mission):
    g = reference_genome("I")
    assert g.mass_kg(mission.vehicle, mission.sensors) == pytest.approx(0.168 + 0.190 + 0.054 + 0.040 + 16 * 0.006)
    sensors = list(g.sensors)
    sensors[3] = sensors[3].model_copy(update={"yaw_rad": -0.1})
    sensors[5] = sensors[5].model_copy(update={"yaw_rad": 2 * math.pi})  # [0, 2 pi) excludes 2 pi
    g2 = g.model_copy(update={"sensors": tuple(sensors)})
    assert g2.n_enabled == 14
    assert g2.mass_kg(mission.vehicle, mission.sensors) == pytest.approx(0.452 + 14 * 0.006)
    arr = genome_arrays([g, g2], mission)
    np.testing.assert_allclose(arr.mass_kg, [0.548, 0.536])
    assert arr.enabled.sum(axis=1).tolist() == [16, 14]


def test_json_round_trip_and_hash(tmp_path, mission):
    g = random_genome(np.random.default_rng(4), mission.sensors, "II", 25.0)
    p = tmp_path / "g.json"
    p.write_text(g.to_json())
    g2 = load_genome(p, mission.sensors)
    assert g2 == g and g2.sha256() == g.sha256()
    assert g.model_copy(update={"meta": {"x": 1}}).sha256() == g.sha256()  # meta is not a gene
    assert g.model_copy(update={"pa": g.pa + 1e-9}).sha256() != g.sha256()


def test_random_ar3_genomes_keep_pa_below_pb(mission):
    rng = np.random.default_rng(0)
    for _ in range(50):
        g = random_genome(rng, mission.sensors, "III", 10.0)
        assert g.pa <= g.pb


@pytest.mark.parametrize(
    "data, field",
    [
        (valid(pa=float("nan")), "pa"),
        (valid(pb=-1.0), "pb"),
        (valid(sensors=[{"yaw_rad": 0.0, "fov_deg": 22.5, "range_m": -2.0}]), "sensors[0].range_m"),
        (valid(sensors=[{"yaw_rad": 0.0, "fov_deg": 95.0, "range_m": 2.0}]), "sensors[0].fov_deg"),
        (valid(sensors=[{"yaw_rad": 0.0, "fov_deg": 22.5, "range_m": 9.0}]), "sensors[0].range_m"),
        (valid(sensors=[{"yaw_rad": float("nan"), "fov_deg": 22.5, "range_m": 2.0}]), "sensors[0].yaw_rad"),
        (valid(sensors=[{"yaw_rad": 0.0, "fov_deg": 22.5, "range_m": 2.0}] * 17), "sensors"),
        (valid(ar_function="IV"), "ar_function"),
        (valid(ar_function="III", pa=3.0, pb=1.0), "(file)"),
        (valid(schema="spoc.genome/3"), "schema"),
        (valid(damping_n_s_per_m=-0.5), "damping_n_s_per_m"),
        ({k: v for k, v in valid().items() if k != "schema"}, "schema"),
        (valid(colour="red"), "colour"),
        ({k: v for k, v in valid().items() if k != "pa"}, "pa"),
        ([1, 2, 3], "(file)"),
    ],
)
def test_bad_genomes_name_the_field(data, field, mission):
    with pytest.raises(SpocInputError) as e:
        parse_genome(data, "g.json", mission.sensors)
    assert e.value.field == field or e.value.field.startswith(field)
    assert "g.json" in str(e.value)


def test_not_json_at_all(tmp_path):
    p = tmp_path / "g.json"
    p.write_bytes(b"\x89PNG not json")
    with pytest.raises(SpocInputError, match="not JSON"):
        load_genome(p)
    with pytest.raises(SpocInputError, match="does not exist"):
        load_genome(tmp_path / "missing.json")


def test_ar_names_are_accepted_in_either_spelling(mission):
    assert parse_genome(valid(ar_function="arII"), None, mission.sensors).ar_function == "II"


def test_shipped_mission_has_the_thesis_values(mission):
    sc = mission.scenario
    assert (sc.formation_radius_m, sc.swarm_phase_s, sc.record_rate_hz, sc.objective_window) == (2.5, 60.0, 10.0, 25)
    assert (sc.penalty_maximised, sc.penalty_minimised, sc.collision_min_altitude_m) == (0.2, 1.8, 4.0)
    assert mission.behaviour.comfort_distance_m == 3.5
    assert mission.vehicle.bare_mass_kg == pytest.approx(0.452)
    assert mission.simulator.physics_rate_hz >= 50
    assert sc.samples == 601


def test_every_chosen_default_in_the_shipped_mission_is_justified():
    from spoc_fleet.core.mission import default_mission_path

    for line in default_mission_path().read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#") and not line.startswith(("schema", "name", "description")):
            assert "#" in line, f"value without a comment saying where it comes from: {line}"


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"scenario": {"swarm_size": 0}}, "scenario.swarm_size"),
        ({"scenario": {"objective_window": 1000}}, "scenario"),
        ({"scenario": {"swarm_sise": 5}}, "scenario.swarm_sise"),
        ({"simulator": {"fidelity": "perfect"}}, "simulator.fidelity"),
        ({"simulator": {"physics_rate_hz": 55.0}}, "simulator"),
        ({"sensors": {"fov_deg_min": 100.0, "fov_deg_max": 20.0}}, "sensors"),
        ({"vehicle": {"frame_radius_m": float("inf")}}, "vehicle.frame_radius_m"),
        ({"simulator": {"latency_s": True}}, "simulator.latency_s"),  # a typo, not 1.0 s
    ],
)
def test_bad_missions_name_the_field(patch, field, mission):
    data = mission.model_dump(by_alias=True)
    for sec, vals in patch.items():
        data[sec].update(vals)
    with pytest.raises(SpocInputError) as e:
        parse_mission(data, "m.toml")
    assert e.value.field == field


def test_mission_file_errors(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("schema = 'spoc.mission/1'\n[scenario\n")
    with pytest.raises(SpocInputError, match="not valid TOML"):
        load_mission(p)
    p.write_text("schema = 'spoc.mission/9'\n")
    with pytest.raises(SpocInputError, match="schema"):
        load_mission(p)
    p.write_text("name = 'x'\n")
    with pytest.raises(SpocInputError, match="schema"):
        load_mission(p)
    p.write_text("schema = 'spoc.mission/1'\n[scenario]\nswarm_size = 5\n")
    assert load_mission(p).scenario.swarm_size == 5  # omitted fields take the thesis defaults


def test_settings_change_fields_and_name_bad_keys(mission):
    from spoc_fleet.core.mission import apply_settings

    m = apply_settings(mission, ["simulator.latency_s=0", "scenario.leader_force_n=0.5", "simulator.fidelity=ideal",
                                 'name="ablation"'])
    assert (m.simulator.latency_s, m.scenario.leader_force_n, m.simulator.fidelity, m.name) == (0.0, 0.5, "ideal",
                                                                                               "ablation")
    assert m == mission.with_changes(simulator={"latency_s": 0.0, "fidelity": "ideal"},
                                     scenario={"leader_force_n": 0.5}, name="ablation")
    assert apply_settings(mission, []) == mission
    for bad, field in [("scenario.swarm_sise=5", "--set scenario.swarm_sise"), ("simulatr.latency_s=0", "--set simulatr.latency_s"),
                       ("scenario.swarm_size=-1", "--set scenario.swarm_size"), ("scenario=1", "--set scenario"),
                       ("latency_s=0", "--set latency_s"), ("noequals", "--set"),
                       ("scenario.takeoff_altitude_m=3.5", "--set scenario")]:
        with pytest.raises(SpocInputError) as e:
            apply_settings(mission, [bad])
        assert e.value.field == field, (bad, e.value)


def test_mission_toml_round_trip(tmp_path, mission):
    p = tmp_path / "m.toml"
    p.write_text(mission.to_toml())
    assert load_mission(p) == mission
    assert json.loads(json.dumps(mission.model_dump(by_alias=True)))["schema"] == "spoc.mission/2"


@pytest.mark.parametrize("ar", ["I", "II", "III"])
def test_shipped_reference_genomes_are_the_reference(ar, mission):
    from pathlib import Path

    p = Path(__file__).resolve().parents[1] / "missions" / "genomes" / f"reference-AR{ar}.json"
    assert load_genome(p, mission.sensors).sha256() == reference_genome(ar).sha256()


def test_input_errors_cross_process_boundaries():
    import pickle

    e = pickle.loads(pickle.dumps(SpocInputError("sensors[2].fov_deg", "too wide", "g.json")))
    assert (e.field, e.problem, e.source, str(e)) == ("sensors[2].fov_deg", "too wide", "g.json",
                                                     "g.json: sensors[2].fov_deg: too wide")
