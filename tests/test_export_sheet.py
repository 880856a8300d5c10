"""Mounting sheet: page sizes and the 1:1 scale measured in the written PDF/SVG drawing commands, not in our code."""

from __future__ import annotations

import math
import re
import zlib

import pytest

from genome_export.sheet import mass_budget, table_rows, tiling, write_sheet
from spoc_fleet.core.genome import Genome, Sensor

PT_PER_MM = 72 / 25.4


def pdf_pages(path):
    """MediaBox of each page object in the PDF."""
    data = path.read_bytes()
    return [tuple(float(x) for x in m.group(1).split())
            for m in re.finditer(rb"/Type /Page\b(?!s).*?/MediaBox \[ ([^\]]+) \]", data, re.S)]


def pdf_streams(path):
    data = path.read_bytes()
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", data, re.S):
        try:
            yield zlib.decompress(m.group(1)).decode("latin-1")
        except zlib.error:
            continue


def scale_bar_lengths_pt(path):
    """Length of every straight segment stroked in the scale bar's colour (0.1 0.2 0.3 RG) in the PDF."""
    out = []
    for s in pdf_streams(path):
        for m in re.finditer(r"0\.1 0\.2 0\.3 RG\s+([-\d.]+) ([-\d.]+) m\s+([-\d.]+) ([-\d.]+) l", s):
            x0, y0, x1, y1 = map(float, m.groups())
            out.append(math.hypot(x1 - x0, y1 - y0))
    return out


def svg_segment(svg_text, gid):
    m = re.search(rf'<g id="{re.escape(gid)}">\s*<path d="M ([-\d.]+) ([-\d.]+)\s+L ([-\d.]+) ([-\d.]+)', svg_text)
    assert m, gid
    x0, y0, x1, y1 = map(float, m.groups())
    return math.hypot(x1 - x0, y1 - y0)


def small_frame(mission):
    return mission.with_changes(vehicle={"frame_radius_m": 0.06})


def mixed():
    return Genome(ar_function="III", pa=1.37, pb=4.91, sensors=(
        Sensor(yaw_rad=0.3, fov_deg=20.0, range_m=6.83),
        Sensor(yaw_rad=-0.5, fov_deg=33.3, range_m=3.21),
        Sensor(yaw_rad=2.2, fov_deg=85.0, range_m=5.55),
    ))


@pytest.mark.parametrize("paper, size_pt", [("a4", (595.28, 841.89)), ("letter", (612.0, 792.0))])
def test_page_size_and_scale_bar_measure_100_mm_in_the_pdf(tmp_path, mission, ref3, paper, size_pt):
    pdf = tmp_path / "s.pdf"
    pages = write_sheet(ref3, mission, pdf, paper=paper, source="ref.json", date="2026-01-01")
    boxes = pdf_pages(pdf)
    assert len(boxes) == pages
    for box in boxes:
        assert box[0] == 0 and box[1] == 0
        assert box[2] == pytest.approx(size_pt[0], abs=0.01) and box[3] == pytest.approx(size_pt[1], abs=0.01)
    bars = scale_bar_lengths_pt(pdf)
    tiles = len(tiling(mission, (210.0, 297.0) if paper == "a4" else (215.9, 279.4)).origins_mm)
    assert len(bars) == tiles  # one bar on every template tile
    for length in bars:
        assert length == pytest.approx(283.46, abs=0.01)


def test_small_frame_gives_exactly_three_pages(tmp_path, mission, ref3):
    pdf = tmp_path / "s.pdf"
    assert write_sheet(ref3, small_frame(mission), pdf) == 3
    assert len(pdf_pages(pdf)) == 3
    assert len(scale_bar_lengths_pt(pdf)) == 1


def test_finken_frame_is_tiled_and_tiles_cover_the_template(mission):
    til = tiling(mission, (210.0, 297.0))
    assert (til.cols, til.rows) == (3, 2)
    _, _, w, h = til.box_mm
    xs = [o[0] for o in til.origins_mm]
    ys = [o[1] for o in til.origins_mm]
    ext = mission.vehicle.frame_radius_m * 1000 + 25
    assert min(xs) <= -ext and max(xs) + w >= ext and min(ys) <= -ext and max(ys) + h >= ext


def test_svg_template_is_one_to_one(tmp_path, mission, ref3):
    svg = tmp_path / "t.svg"
    png = tmp_path / "t.png"
    write_sheet(ref3, mission, tmp_path / "s.pdf", svg_path=svg, png_path=png)
    text = svg.read_text()
    assert 'viewBox="0 0 ' in text and 'pt"' in text  # user units are points
    assert svg_segment(text, "scale-bar-100mm") == pytest.approx(100 * PT_PER_MM, abs=0.01)
    # centre to each mounting point = the frame radius, 180 mm, on paper
    for sfx in "23456789ABCDEFGH":
        assert svg_segment(text, f"sensor-axis-{sfx}") == pytest.approx(180 * PT_PER_MM, abs=0.01)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_disabled_sensor_is_not_on_the_sheet(tmp_path, mission):
    g = mixed()
    svg = tmp_path / "t.svg"
    write_sheet(g, mission, tmp_path / "s.pdf", svg_path=svg)
    text = svg.read_text()
    assert re.findall(r'id="sensor-axis-(\w+)"', text) == ["2", "3"]
    rows = table_rows(g)
    assert [r["gene"] for r in rows] == [0, 2]


def test_part_suggestion_and_mass_budget(mission):
    rows = table_rows(mixed())
    assert rows[0]["covers"] and rows[0]["part"].startswith("MB1242")  # 20 deg, 6.83 m: I2CXL-EZ4
    assert not rows[1]["covers"] and "NO PART COVERS" in rows[1]["note"]  # 85 deg: wider than any part
    mb = mass_budget(mixed(), mission, max_thrust_n=12.0)
    assert mb["sensors_kg"] == pytest.approx(2 * 0.006)
    assert mb["total_kg"] == pytest.approx(mission.vehicle.bare_mass_kg + 0.012)
    assert mb["thrust_to_weight"] == pytest.approx(12.0 / (mb["total_kg"] * 9.80665))
