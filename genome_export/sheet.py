"""The printable sensor-mounting sheet: 1:1 template, part and mass table, AR force plot (PDF; SVG/PNG options).

Page geometry is in millimetres on paper. A matplotlib axes whose box is W mm wide and whose x-limits
span W mm draws at exactly 1:1, so the template is drawn in mm data coordinates; the 100 mm scale bar is
drawn in page inches (`dpi_scale_trans`), independent of the template, so a print check of the bar is
a check of the printer. When the frame does not fit one sheet (the FINken's 36 cm ring does not fit A4),
the template is split into overlapping tiles with shared registration crosses; then the PDF has
tiles + 2 pages, else exactly 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spoc_fleet.core.behaviour import ar_force
from spoc_fleet.core.choices import PAPERS_MM, check_choice
from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.behaviour import AR
from spoc_fleet.core.genome import Genome
from spoc_fleet.core.mission import Mission
from spoc_fleet.core.constants import GRAVITY_MPS2

from spoc_fleet.core.sonar_catalogue import Catalogue, suggest_part
from .params import sensor_instances

MM_PER_IN = 25.4
PT_PER_MM = 72.0 / MM_PER_IN
SCALE_BAR_MM = 100.0
SCALE_BAR_RGB = (0.1, 0.2, 0.3)  # unique stroke colour: tests find the bar in the PDF by it
SCALE_BAR_GID = "scale-bar-100mm"
MARGIN_MM = 10.0
HEADER_MM = 25.0
FOOTER_MM = 17.0
OVERLAP_MM = 10.0
WEDGE_MM = 25.0  # FOV wedges are drawn this far beyond the mounting point (the range is in the table)
DEFAULT_MAX_THRUST_N = 12.0  # chosen: 4 x 3 N, a 2:1 thrust/weight quad of the FINken's size; measure yours
G = GRAVITY_MPS2


@dataclass(frozen=True)
class Mark:
    """One enabled sensor on the template: position of its mounting point in mm (x right, y front)."""

    gene: int
    instance: str
    yaw_deg: float
    fov_deg: float
    range_m: float
    x_mm: float
    y_mm: float


def check_paper(paper: str) -> tuple[float, float]:
    return PAPERS_MM[check_choice(paper, "--paper", PAPERS_MM)]


def marks(genome: Genome, mission: Mission) -> list[Mark]:
    r_mm = mission.vehicle.frame_radius_m * 1000.0
    out = []
    for gene, sfx in sensor_instances(genome).items():
        s = genome.sensors[gene]
        out.append(Mark(gene, sfx, math.degrees(s.yaw_rad), s.fov_deg, s.range_m,
                        r_mm * math.sin(s.yaw_rad), r_mm * math.cos(s.yaw_rad)))
    return out


def stock_wiring(genome: Genome, mission: Mission, fc=None, catalogue: Catalogue | None = None) -> dict[int, str]:
    """Genome sensor -> where the stock-firmware file puts it ("RNGFND3 0x72", "RNGFND4 pin 13"); the sheet
    prints it beside each sonar. Empty when the board cannot wire the genome (the params export says why)."""
    from spoc_fleet.core.fc_params import stock_parameters

    try:
        table = stock_parameters(genome, mission, sysid=1, fc=fc, catalogue=catalogue).instances
    except SpocInputError:
        return {}
    return {r.gene: f"RNGFND{r.suffix} " + (f"0x{r.address:02X}" if r.interface == "i2c" else f"pin {r.pin}")
            for r in table if r.gene is not None}


def template_extent_mm(mission: Mission) -> float:
    """Half-width of the square the template needs (frame, wedges, labels)."""
    return mission.vehicle.frame_radius_m * 1000.0 + WEDGE_MM + 4.0


# ---- drawing the template in mm -------------------------------------------------------------------
def draw_template(ax, genome: Genome, mission: Mission, grid_mm: float = 50.0, wiring: dict | None = None) -> None:
    """Frame outline, centre and front marks, mounting points, axes, FOV wedges, index and yaw; in mm."""
    from matplotlib.patches import Circle, Wedge

    r = mission.vehicle.frame_radius_m * 1000.0
    ext = template_extent_mm(mission)
    ax.add_patch(Circle((0, 0), r, fill=False, lw=1.2, color="k"))
    ax.add_patch(Circle((0, 0), r - 8.0, fill=False, lw=0.4, color="0.6", ls=":"))
    ax.plot([0, 0], [-12, 12], color="k", lw=0.8)  # centre cross
    ax.plot([-12, 12], [0, 0], color="k", lw=0.8)
    ax.add_patch(Circle((0, 0), 3.0, fill=False, lw=0.8, color="k"))
    ax.text(4, -9, "centre", fontsize=6)
    # front mark: an arrow along +y outside the frame
    ax.annotate("", xy=(0, 60), xytext=(0, 16),
                arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.4))
    ax.text(0, 63, "FRONT", color="tab:red", ha="center", va="bottom", fontsize=9, weight="bold")
    # registration crosses every grid_mm, shared by overlapping tiles
    n = int(ext // grid_mm) + 1
    for i in range(-n, n + 1):
        for j in range(-n, n + 1):
            x, y = i * grid_mm, j * grid_mm
            if (x, y) == (0, 0):
                continue
            ax.plot([x - 3, x + 3], [y, y], color="0.55", lw=0.4)
            ax.plot([x, x], [y - 3, y + 3], color="0.55", lw=0.4)
    for m in marks(genome, mission):
        theta = 90.0 - m.yaw_deg  # matplotlib angle: counter-clockwise from +x
        (axis_line,) = ax.plot([0, m.x_mm], [0, m.y_mm], color="tab:blue", lw=0.4, ls="--")
        axis_line.set_gid(f"sensor-axis-{m.instance}")  # centre to mounting point: tests measure it in the SVG
        ax.add_patch(Wedge((m.x_mm, m.y_mm), WEDGE_MM, theta - m.fov_deg / 2, theta + m.fov_deg / 2,
                           color="tab:blue", alpha=0.18, lw=0))
        ux, uy = math.sin(math.radians(m.yaw_deg)), math.cos(math.radians(m.yaw_deg))
        ax.plot([m.x_mm, m.x_mm + WEDGE_MM * ux], [m.y_mm, m.y_mm + WEDGE_MM * uy], color="tab:blue", lw=0.9)
        ax.plot([m.x_mm], [m.y_mm], marker="+", color="k", ms=9, mew=1.0)
        ax.add_patch(Circle((m.x_mm, m.y_mm), 1.5, fill=False, lw=0.6, color="k"))
        lx, ly = m.x_mm - 17 * ux, m.y_mm - 17 * uy  # label inside the ring, on the axis
        stock = (wiring or {}).get(m.gene)
        ax.text(lx, ly, f"{m.instance}\n{m.yaw_deg:.1f}°" + (f"\n{stock}" if stock else ""), ha="center",
                va="center", fontsize=7 if not stock else 5.5, weight="bold", linespacing=0.95)


def _mm_axes(fig, page_mm, box_mm, window_mm):
    """An axes occupying `box_mm` (left, bottom, w, h on the page) that shows `window_mm` (x0, y0) at 1:1."""
    pw, ph = page_mm
    left, bottom, w, h = box_mm
    ax = fig.add_axes([left / pw, bottom / ph, w / pw, h / ph])
    ax.set_xlim(window_mm[0], window_mm[0] + w)
    ax.set_ylim(window_mm[1], window_mm[1] + h)
    ax.set_aspect("auto")
    ax.set_axis_off()
    return ax


def draw_scale_bar(fig, x_mm: float, y_mm: float) -> None:
    """A 100 mm bar with 10 mm ticks, placed in page inches (not data), labelled."""
    from matplotlib.lines import Line2D

    t = fig.dpi_scale_trans
    x0, y0 = x_mm / MM_PER_IN, y_mm / MM_PER_IN
    bar = Line2D([x0, x0 + SCALE_BAR_MM / MM_PER_IN], [y0, y0], transform=t, color=SCALE_BAR_RGB, lw=1.5,
                 solid_capstyle="butt")
    bar.set_gid(SCALE_BAR_GID)
    fig.add_artist(bar)
    for k in range(11):
        xt = x0 + 10.0 * k / MM_PER_IN
        h = 3.0 if k % 5 == 0 else 1.8
        fig.add_artist(Line2D([xt, xt], [y0, y0 + h / MM_PER_IN], transform=t, color="k", lw=0.5))
    fig.text(x0 + SCALE_BAR_MM / MM_PER_IN / 2, y0 - 1.5 / MM_PER_IN, "100 mm: measure this bar after printing",
             transform=t, ha="center", va="top", fontsize=7)


@dataclass(frozen=True)
class Tiling:
    cols: int
    rows: int
    box_mm: tuple[float, float, float, float]  # content box on the page
    origins_mm: tuple[tuple[float, float], ...]  # lower-left template coordinate of each tile, row-major from top


def tiling(mission: Mission, page_mm: tuple[float, float]) -> Tiling:
    pw, ph = page_mm
    w, h = pw - 2 * MARGIN_MM, ph - 2 * MARGIN_MM - HEADER_MM - FOOTER_MM
    box = (MARGIN_MM, MARGIN_MM + FOOTER_MM, w, h)
    ext = template_extent_mm(mission)
    size = 2 * ext
    cols = 1 if size <= w else math.ceil((size - OVERLAP_MM) / (w - OVERLAP_MM))
    rows = 1 if size <= h else math.ceil((size - OVERLAP_MM) / (h - OVERLAP_MM))
    span_w = cols * w - (cols - 1) * OVERLAP_MM
    span_h = rows * h - (rows - 1) * OVERLAP_MM
    x_start, y_top = -span_w / 2, span_h / 2
    origins = tuple((x_start + c * (w - OVERLAP_MM), y_top - h - r * (h - OVERLAP_MM))
                    for r in range(rows) for c in range(cols))
    return Tiling(cols, rows, box, origins)


# ---- pages --------------------------------------------------------------------------------------------
def _header(fig, page_mm, lines: list[tuple[str, float, str]]):
    pw, ph = page_mm
    y = ph - MARGIN_MM
    for text, size, weight in lines:
        fig.text(MARGIN_MM / pw, y / ph, text, fontsize=size, weight=weight, va="top")
        y -= size * 0.5 + 1.8


def template_pages(genome: Genome, mission: Mission, page_mm, provenance: str, wiring: dict | None = None) -> list:
    plt = _plt()
    til = tiling(mission, page_mm)
    figs = []
    n = len(til.origins_mm)
    for k, origin in enumerate(til.origins_mm):
        fig = plt.figure(figsize=(page_mm[0] / MM_PER_IN, page_mm[1] / MM_PER_IN))
        tile = "" if n == 1 else f"   tile {k + 1} of {n} (row {k // til.cols + 1}, column {k % til.cols + 1})"
        _header(fig, page_mm, [
            (f"SPOC sensor-mounting template, 1:1, seen from above{tile}", 11, "bold"),
            ("PRINT AT 100 % (actual size; switch off 'fit to page'). The bar at the bottom must measure 100 mm.", 8, "bold"),
            (f"Frame ring radius {mission.vehicle.frame_radius_m * 1000:.0f} mm. + = mounting point, solid line = "
             f"sensor axis, wedge = FOV; label = rangefinder instance and yaw (deg clockwise from FRONT), then the "
             f"stock-firmware RNGFND with its I2C address or analog pin.", 7, "normal"),
            ("Tiles overlap by 10 mm: stick them so the grey crosses (every 50 mm) lie on each other." if n > 1
             else "Grey crosses every 50 mm.", 7, "normal"),
        ])
        pw, ph = page_mm
        fig.text(1 - MARGIN_MM / pw, (MARGIN_MM + 8.0) / ph, provenance.replace("  source", "\nsource", 1),
                 fontsize=5.5, ha="right", va="center", linespacing=1.3)
        ax = _mm_axes(fig, page_mm, til.box_mm, origin)
        draw_template(ax, genome, mission, wiring=wiring)
        from matplotlib.patches import Rectangle

        fig.add_artist(Rectangle((til.box_mm[0] / page_mm[0], til.box_mm[1] / page_mm[1]),
                                 til.box_mm[2] / page_mm[0], til.box_mm[3] / page_mm[1],
                                 transform=fig.transFigure, fill=False, lw=0.4, color="0.5", ls="--"))
        draw_scale_bar(fig, MARGIN_MM, MARGIN_MM + 7.0)
        figs.append(fig)
    return figs


def mass_budget(genome: Genome, mission: Mission, max_thrust_n: float | None = None) -> dict:
    """Sensor and total mass (kg), hover thrust and the thrust margin left for manoeuvres."""
    thrust = max_thrust_n if max_thrust_n is not None else getattr(mission.vehicle, "max_thrust_n", DEFAULT_MAX_THRUST_N)
    sensors_kg = mission.sensors.sensor_kg * genome.n_enabled
    total = genome.mass_kg(mission.vehicle, mission.sensors)
    hover_n = total * G
    return {"sensors_kg": sensors_kg, "bare_kg": mission.vehicle.bare_mass_kg, "total_kg": total,
            "hover_n": hover_n, "max_thrust_n": thrust, "thrust_to_weight": thrust / hover_n,
            "margin_fraction": (thrust - hover_n) / thrust}


def table_rows(genome: Genome, catalogue: Catalogue | None = None, wiring: dict | None = None) -> list[dict]:
    rows = []
    for gene, sfx in sensor_instances(genome).items():
        s = genome.sensors[gene]
        sug = suggest_part(s, catalogue)
        rows.append({"instance": sfx, "gene": gene, "yaw_deg": math.degrees(s.yaw_rad), "fov_deg": s.fov_deg,
                     "range_m": s.range_m, "part": f"{sug.part.part} {sug.part.name}",
                     "beam_deg": sug.part.beam_deg, "part_range_m": sug.part.max_range_m, "covers": sug.covers,
                     "note": sug.note, "stock": (wiring or {}).get(gene, "not held")})
    return rows


def table_page(genome: Genome, mission: Mission, page_mm, provenance: str, catalogue=None, max_thrust_n=None,
               wiring: dict | None = None):
    plt = _plt()
    fig = plt.figure(figsize=(page_mm[0] / MM_PER_IN, page_mm[1] / MM_PER_IN))
    _header(fig, page_mm, [("Sensors, parts and mass budget", 13, "bold"), (provenance.replace("  source", "\nsource", 1), 6.5, "normal")])
    rows = table_rows(genome, catalogue, wiring)
    cols = ["RNGFND", "gene", "yaw [deg cw]", "FOV [deg]", "range [m]", "suggested part", "beam [deg]",
            "part range [m]", "covers", "stock: RNGFND, I2C addr / pin"]
    cells = [[r["instance"], str(r["gene"]), f"{r['yaw_deg']:.1f}", f"{r['fov_deg']:.1f}", f"{r['range_m']:.2f}",
              r["part"], f"{r['beam_deg']:g}", f"{r['part_range_m']:g}", "yes" if r["covers"] else "NO",
              r["stock"]] for r in rows]
    pw, ph = page_mm
    top = (ph - MARGIN_MM - 22) / ph
    height = min(0.6, 0.028 * (len(cells) + 1))
    ax = fig.add_axes([MARGIN_MM / pw, top - height, 1 - 2 * MARGIN_MM / pw, height])
    ax.set_axis_off()
    if cells:
        t = ax.table(cellText=cells, colLabels=cols, loc="upper center", cellLoc="center",
                     colWidths=[0.06, 0.04, 0.08, 0.07, 0.07, 0.25, 0.07, 0.09, 0.06, 0.16])
        t.auto_set_font_size(False)
        t.set_fontsize(7)
        t.scale(1, 1.25)
        for (i, j), cell in t.get_celld().items():
            if i > 0 and j == 8 and cells[i - 1][8] == "NO":
                cell.get_text().set_color("tab:red")
    else:
        ax.text(0.5, 0.5, "no enabled sensors", ha="center")
    mb = mass_budget(genome, mission, max_thrust_n)
    lines = [
        "Mass budget (thesis table 2.1; sonar with cable and mount as in the mission)",
        f"  frame, battery, rotors: {mb['bare_kg'] * 1000:.0f} g",
        f"  sonars: {genome.n_enabled} x {mission.sensors.sensor_kg * 1000:.1f} g = {mb['sensors_kg'] * 1000:.0f} g",
        f"  total: {mb['total_kg'] * 1000:.0f} g   hover thrust {mb['hover_n']:.2f} N",
        f"  max thrust {mb['max_thrust_n']:.1f} N: thrust/weight {mb['thrust_to_weight']:.2f}, "
        f"{mb['margin_fraction'] * 100:.0f} % of the thrust left above hover",
    ]
    uncovered = [r for r in rows if not r["covers"]]
    if uncovered:
        lines.append("")
        lines += [f"RNGFND{r['instance']}: {r['note']}" for r in uncovered]
    lines += ["", "Beam widths are estimates read from the MaxBotix beam plots (see the catalogue file);",
              "'covers' = beam >= FOV and part range >= range. I2C parts are preferred (16 sonars on one bus)."]
    y = top - height - 0.03
    for line in lines:
        fig.text(MARGIN_MM / pw, y, line, fontsize=8, va="top", family="monospace" if line.startswith("  ") else None)
        y -= 0.022
    return fig


def ar_page(genome: Genome, mission: Mission, page_mm, provenance: str):
    plt = _plt()
    fig = plt.figure(figsize=(page_mm[0] / MM_PER_IN, page_mm[1] / MM_PER_IN))
    _header(fig, page_mm, [("Attraction-repulsion behaviour", 13, "bold"), (provenance.replace("  source", "\nsource", 1), 6.5, "normal")])
    ax = fig.add_axes([0.14, 0.45, 0.78, 0.4])
    ranges = sorted({round(s.range_m, 3) for s in genome.sensors if s.enabled})
    r_max = max(ranges + [mission.behaviour.comfort_distance_m * 1.5])
    r = np.linspace(0.05, r_max * 1.05, 500)
    ar = AR[genome.ar_function]
    pc = genome.pc(mission.behaviour) if ar.has_comfort_distance else 0.0
    f = ar_force(ar.id, r, genome.pa, genome.pb, pc)
    ax.plot(r, f, color="tab:red", lw=1.6, label=f"F(r), AR {genome.ar_function}")
    ax.axhline(0, color="k", lw=0.8)
    lo, hi = np.percentile(f, [2, 100])
    ax.set_ylim(max(lo, -3 * abs(hi) - 1), hi * 1.1 + 0.5)
    if ar.has_comfort_distance:
        d = mission.behaviour.comfort_distance_m
        ax.axvline(d, color="k", ls="--", lw=1.0, label=f"comfort distance d = {d} m (F = 0)")
    for i, rr in enumerate(ranges):
        ax.axvline(rr, color="tab:blue", ls=":", lw=1.0, label="detection range(s)" if i == 0 else None)
    ax.set_xlabel("distance to the sensed copter r [m]")
    ax.set_ylabel("force [N]  (+ attracts, - repels)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    text = [f"AR {genome.ar_function}:  Pa = {genome.pa:.4g}   Pb = {genome.pb:.4g}"
            + (f"   Pc = {pc:.4g} (= d^2 / ln(Pb/Pa))" if ar.has_comfort_distance else ""),
            ar.formula,
            f"Detection ranges of the enabled sensors: {', '.join(f'{x:g}' for x in ranges) or 'none'} m.",
            "Each sensor that detects a copter nearer than its range adds F(reading) along its axis;",
            *([f"minus damping {genome.damping_n_s_per_m:.4g} N s/m x the copter's own velocity (SWARM_AP_DAMP);"]
              if genome.damping_n_s_per_m else []),
            f"the sum divided by the copter's mass ({genome.mass_kg(mission.vehicle, mission.sensors) * 1000:.0f} g) "
            "is the acceleration command."]
    y = 0.36
    for line in text:
        fig.text(0.14, y, line, fontsize=9, va="top")
        y -= 0.03
    return fig


# ---- output ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def provenance_line(genome: Genome, mission: Mission, source: str, date: str) -> str:
    from spoc_fleet.core import __version__

    return (f"genome sha256 {genome.sha256()}  source {Path(source).name}  mission {mission.name}  "
            f"spoc-export {__version__}  {date}")


def write_sheet(genome: Genome, mission: Mission, pdf_path: Path, *, paper: str = "a4", source: str = "",
                date: str = "", svg_path: Path | None = None, png_path: Path | None = None,
                catalogue: Catalogue | None = None, max_thrust_n: float | None = None, fc=None) -> int:
    """Write the PDF (and the SVG/PNG of the whole template at 1:1); returns the PDF's page count.

    Paths are written by the caller's atomic context; here they are plain temporary files.
    """
    from matplotlib.backends.backend_pdf import PdfPages

    plt = _plt()
    page_mm = check_paper(paper)
    prov = provenance_line(genome, mission, source, date)
    wiring = stock_wiring(genome, mission, fc, catalogue)
    figs = template_pages(genome, mission, page_mm, prov, wiring)
    figs.append(table_page(genome, mission, page_mm, prov, catalogue, max_thrust_n, wiring))
    figs.append(ar_page(genome, mission, page_mm, prov))
    with PdfPages(pdf_path, metadata={"Title": "SPOC sensor-mounting sheet", "Subject": prov,
                                      "Creator": "spoc-export"}) as pdf:
        for fig in figs:
            pdf.savefig(fig)
            plt.close(fig)
    if svg_path is not None or png_path is not None:
        fig = whole_template_figure(genome, mission, prov, wiring)
        if svg_path is not None:
            fig.savefig(svg_path, format="svg")
        if png_path is not None:
            fig.savefig(png_path, format="png", dpi=110)
        plt.close(fig)
    return len(figs)


def whole_template_figure(genome: Genome, mission: Mission, provenance: str, wiring: dict | None = None):
    """The template on one canvas of its own size at 1:1 (for SVG: laser cutters, large-format printers)."""
    plt = _plt()
    ext = template_extent_mm(mission)
    side = 2 * ext
    page = (side + 2 * MARGIN_MM, side + 2 * MARGIN_MM + FOOTER_MM + 12)
    fig = plt.figure(figsize=(page[0] / MM_PER_IN, page[1] / MM_PER_IN))
    fig.text(MARGIN_MM / page[0], 1 - 4 / page[1], "SPOC sensor-mounting template 1:1 (print at 100 %)  " + provenance,
             fontsize=6, va="top")
    ax = _mm_axes(fig, page, (MARGIN_MM, MARGIN_MM + FOOTER_MM, side, side), (-ext, -ext))
    draw_template(ax, genome, mission, wiring=wiring)
    draw_scale_bar(fig, MARGIN_MM, MARGIN_MM + 7.0)
    return fig
