"""docs/fidelity.md's generator: the ablation's pieces on the real batch simulator, and the whole script (slow)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spoc_fleet import fidelity
from spoc_fleet.core.mission import apply_settings

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_the_thesis_model_collides_and_the_clean_model_does_not(mission, monkeypatch):
    monkeypatch.setattr(fidelity, "SIZES", (5, 7))  # the script runs 5, 6, 7
    thesis = fidelity.measure(mission, (), repeats=2)
    clean = fidelity.measure(mission, fidelity.CLEAN, repeats=2)
    assert set(thesis) == {f"AR{ar} {c}" for ar in fidelity.ARS for c in fidelity.SIZES}
    assert all(v["collision_rate"] == 1.0 for v in thesis.values())  # issue 14: every reference run collides
    assert thesis["ARIII 7"]["first_collision_s"] > 0 and thesis["ARIII 7"]["closest_m"] < 0.45
    assert all(clean[f"ARIII {c}"]["collision_rate"] == 0.0 for c in (5, 7))
    assert clean["ARIII 7"]["first_collision_s"] is None and clean["ARIII 7"]["closest_m"] > 0.45
    table = fidelity.table_markdown([(fidelity.VARIANTS[0], thesis), (fidelity.VARIANTS[12], clean)], 2)
    assert "| thesis model (the shipped mission) – | 100/100 %" in table
    assert "| clean model" in table and "0/0 % · – ·" in table


def test_the_pair_trace_follows_the_first_colliding_pair(mission):
    tr = fidelity.pair_trace(mission)
    i, j = tr["pair"]
    assert i != j and 0 < tr["first_collision_s"] < 10
    k = int(np.argmax(tr["distance_m"] < tr["collision_distance_m"]))
    assert abs(tr["times_s"][k] - tr["first_collision_s"]) <= 0.1 + 1e-9  # the recorded sample after the hit
    assert tr["distance_m"][0] > 2.0 and np.all(np.isfinite(tr["force_i_n"]))
    calm = fidelity.pair_trace(apply_settings(mission, fidelity.CLEAN))
    assert np.isnan(calm["first_collision_s"]) and calm["distance_m"].min() > 0.45


def test_markers_are_replaced_and_must_exist(tmp_path):
    doc = tmp_path / "d.md"
    doc.write_text("a\n<!-- t -->\nold\n<!-- /t -->\nb\n")
    fidelity.write_between_markers(doc, "t", "new | table")
    assert doc.read_text() == "a\n<!-- t -->\nnew | table\n<!-- /t -->\nb\n"
    with pytest.raises(SystemExit, match="markers"):
        fidelity.write_between_markers(doc, "other", "x")


@pytest.mark.slow
def test_the_script_regenerates_the_page(tmp_path):
    docs = tmp_path / "docs"
    (docs / "figures").mkdir(parents=True)
    shutil.copy(DOCS / "fidelity.md", docs / "fidelity.md")
    r = subprocess.run([sys.executable, "-m", "spoc_fleet.fidelity", "--repeats", "1", "--docs", str(docs)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    page = (docs / "fidelity.md").read_text()
    assert "1 runs each" in page and page.count("<!-- ablation-table -->") == 1
    for png in ("fidelity-pair.png", "leader-scale.png"):
        assert (docs / "figures" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((docs / "figures" / "fidelity.json").read_text())
    assert data["schema"] == "spoc.fidelity/1" and len(data["variants"]) == len(fidelity.VARIANTS)
