"""The search summary as a PDF a search manager files, drawn with matplotlib.

The same summary as `geo.report`'s HTML page, from the same functions: the map's layers
(`report_map`), the facts (`summary_rows`), POS over time (`MissionTrace.effort_over_time`)
and the segments (`segment_rows`), so the two never disagree on a figure.

- Page 1: the area map in metres from home: the prior per cell, the outline, the last known
  point and its rings, home, the path flown with its looks (a team's: each drone's path in
  its colour, the page's), the find, a scale bar and a north arrow.
- Page 2: the probability of success and the probability that the subject is in the
  area searched so far, against time; the mission's facts.
- Page 3: the cumulative POD per segment, as bars and as a table.
- Page 4, when the belief is at hand (the service's report; a log has none): the final
  belief on the same map.

Only matplotlib's object API and its PDF backend are used, never pyplot: no display is
needed, and no global figure state is shared between the service's threads.
"""

from __future__ import annotations

import io
import threading
from datetime import UTC, datetime
from typing import Any

import matplotlib
import numpy as np
from matplotlib import colormaps, patheffects
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from geo.report import (
    PATH_COLOUR,
    SEGMENT_COLUMNS,
    ReportMap,
    outcome,
    path_colour,
    report_map,
    segment_rows,
    summary_rows,
)
from geo.trace import MissionTrace

A4_INCHES = (8.27, 11.69)
# TrueType (42) rather than matplotlib's default Type 3 fonts: the text of the PDF can be
# searched, copied and read back by a PDF reader.
RC = {"pdf.fonttype": 42, "font.family": "DejaVu Sans", "font.size": 9,
      "axes.titlesize": 11, "axes.titleweight": "bold"}
# The cells are drawn as one image at this resolution (vectors would show seams between
# neighbouring cells in most viewers, and weigh 10,000 paths at 101 cells a side); the
# outline, path, looks and text stay vectors.
RASTER_DPI = 200
# rc_context changes matplotlib's process-wide settings for its duration: one render at a time.
_RENDER_LOCK = threading.Lock()

OUTLINE, PATH, RING = "#08306b", PATH_COLOUR, "#555555"
SEEN, HOME = "#cb181d", "#41ab5d"
# Oranges without its darkest end, so that the path and looks stay visible on likely cells.
CELLS = ListedColormap(colormaps["Oranges"](np.linspace(0.04, 0.7, 256)))


def _page(trace: MissionTrace, generated: str) -> Figure:
    figure = Figure(figsize=A4_INCHES)
    figure.text(0.06, 0.965, f"Search summary: mission {trace.mission_id}", fontsize=15,
                fontweight="bold", va="top")
    figure.text(0.06, 0.935, f"outcome: {outcome(trace)} · generated {generated} by "
                "uav-search", fontsize=9, color="#444", va="top")
    return figure


def _draw_map(ax: Axes, layers: ReportMap, values: np.ndarray, shown: np.ndarray,
              label: str, drones: int | None) -> None:
    """`values` per cell (where `shown`) under the outline, LKP, rings, path, looks, find;
    a team's (`drones`) paths each in its drone's colour, with a legend line each."""
    figure = ax.get_figure()
    e0, e1, n0, n1 = layers.extent
    peak = float(values[shown].max()) if shown.any() else 0.0
    shading = ax.pcolormesh(layers.corners_e, layers.corners_n,
                            np.ma.masked_where(~shown, values), cmap=CELLS, vmin=0.0,
                            vmax=peak or 1.0, shading="flat", rasterized=True)
    colour_bar = figure.colorbar(shading, ax=ax, orientation="horizontal", fraction=0.04,
                                 pad=0.07, aspect=40)
    colour_bar.set_label(label)
    ax.plot(layers.outline_e, layers.outline_n, color=OUTLINE, linewidth=1.6)
    if layers.lkp is not None:
        for radius in layers.rings_m:
            ax.add_patch(Circle(layers.lkp, radius, fill=False, edgecolor=RING,
                                linestyle=(0, (4, 3)), linewidth=0.9))
        ax.plot(*layers.lkp, marker="x", color="black", markersize=10, markeredgewidth=2.5,
                linestyle="none")
    for drone, path_e, path_n in layers.paths:
        if len(path_e) < 2:
            continue
        if drone is None:
            ax.plot(path_e, path_n, color=PATH, linewidth=1.2, alpha=0.85)
        else:
            # A white edge: the page's drone colours include an orange as dark as the
            # likeliest cells'.
            ax.plot(path_e, path_n, color=path_colour(drone), linewidth=1.8, zorder=2.5,
                    path_effects=[patheffects.withStroke(linewidth=3.6, foreground="white")])
    if layers.looks:
        looks_e, looks_n, looks = zip(*layers.looks, strict=True)
        ax.scatter(looks_e, looks_n, s=22, zorder=3, linewidths=0.9,
                   edgecolors=[path_colour(look.drone) for look in looks],
                   c=[SEEN if look.detection else "white" for look in looks])
    ax.plot(0.0, 0.0, marker="s", markersize=8, color=HOME, markeredgecolor="black",
            linestyle="none")
    if layers.found is not None:
        ax.plot(*layers.found, marker="o", markersize=16, markerfacecolor="none",
                markeredgecolor=SEEN, markeredgewidth=2.5, linestyle="none")
    ax.set_xlim(e0, e1)
    ax.set_ylim(n0, n1)
    ax.set_aspect("equal")
    ax.set_facecolor("#f7f7f2")
    ax.set_xlabel("metres east of home")
    ax.set_ylabel("metres north of home")
    # Scale bar (bottom left) and north arrow (top right): the frame's y axis is north.
    span = layers.span_m
    x0, y0 = e0 + 0.04 * span, n0 + 0.04 * span
    ax.plot([x0, x0 + layers.bar_m], [y0, y0], color="black", linewidth=3,
            solid_capstyle="butt")
    ax.text(x0 + layers.bar_m + 0.01 * span, y0, f"{layers.bar_m:g} m", fontsize=9,
            va="center")
    ax.annotate("N", xy=(0.94, 0.96), xytext=(0.94, 0.84), xycoords="axes fraction",
                textcoords="axes fraction", ha="center", va="top", fontsize=12,
                fontweight="bold", arrowprops={"facecolor": "black", "width": 3,
                                               "headwidth": 10, "headlength": 10})
    legend = [
        Line2D([], [], color=OUTLINE, linewidth=1.6, label="search area"),
        Line2D([], [], marker="x", color="black", markeredgewidth=2.5, linestyle="none",
               label="last known point"),
        Line2D([], [], color=RING, linestyle=(0, (4, 3)), label="rings 25/50/75/95%"),
        Line2D([], [], marker="s", color=HOME, markeredgecolor="black", linestyle="none",
               label="home"),
        *([Line2D([], [], color=PATH, label="path flown")] if drones is None else
          [Line2D([], [], color=path_colour(drone), linewidth=2, label=f"drone {drone}")
           for drone in range(drones)]),
        Line2D([], [], marker="o", markerfacecolor="white", markeredgecolor=PATH,
               linestyle="none", label="look"),
        Line2D([], [], marker="o", markerfacecolor=SEEN, markeredgecolor=PATH,
               linestyle="none", label="look: seen"),
        Line2D([], [], marker="o", markerfacecolor="none", markeredgecolor=SEEN,
               markeredgewidth=2.5, markersize=12, linestyle="none", label="found"),
    ]
    ax.legend(handles=legend, loc="upper left", bbox_to_anchor=(0.0, -0.2), ncol=4,
              fontsize=8, frameon=False)


def _map_page(trace: MissionTrace, layers: ReportMap, generated: str, values: np.ndarray,
              shown: np.ndarray, title: str, label: str) -> Figure:
    figure = _page(trace, generated)
    ax = figure.add_axes((0.1, 0.3, 0.8, 0.6))
    ax.set_title(title, loc="left")
    _draw_map(ax, layers, values, shown, label, trace.drones)
    return figure


def _table(ax: Axes, rows: list[tuple[str, ...]], columns: tuple[str, ...] | None,
           widths: list[float]) -> None:
    ax.axis("off")
    table = ax.table(cellText=[list(row) for row in rows],
                     colLabels=list(columns) if columns else None, colWidths=widths,
                     cellLoc="left", colLoc="left", loc="upper left")
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    table.scale(1.0, 1.35)
    for (row, _col), cell in table.get_celld().items():
        cell.set_edgecolor("#cccccc")
        if row == 0 and columns:
            cell.set_facecolor("#f0f0f0")


def _effort_page(trace: MissionTrace, generated: str) -> Figure:
    figure = _page(trace, generated)
    series = trace.effort_over_time()
    minutes = np.array([at for _seq, at, _pos, _in in series]) / 60.0
    ax = figure.add_axes((0.1, 0.62, 0.84, 0.27))
    ax.step(minutes, [pos for *_rest, pos, _in in series], where="post", color=PATH,
            linewidth=1.8, label="probability of success (POS)")
    ax.step(minutes, [inside for *_rest, inside in series], where="post", color="#e6550d",
            linewidth=1.4, linestyle="--", label="probability the subject is in the area "
            "searched so far")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlim(0.0, max(float(minutes[-1]), 1.0 / 60.0))
    ax.set_xlabel("minutes since the first step")
    ax.set_ylabel("probability")
    ax.grid(color="#dddddd", linewidth=0.6)
    ax.set_title("Probability of success over time", loc="left")
    ax.legend(loc="upper left", fontsize=8)
    facts = figure.add_axes((0.06, 0.05, 0.88, 0.48))
    facts.set_title("Mission", loc="left")
    _table(facts, summary_rows(trace), None, [0.25, 0.75])
    return figure


def _segments_page(trace: MissionTrace, segments: list[dict[str, Any]], generated: str
                   ) -> Figure:
    figure = _page(trace, generated)
    rows = segment_rows(segments)
    bars = figure.add_axes((0.12, 0.62, 0.8, 0.27))
    bars.set_title("Cumulative probability of detection (POD) per segment", loc="left")
    if segments:
        positions = np.arange(len(segments))
        bars.barh(positions, [s["pod"] for s in segments], color="#6baed6")
        bars.set_yticks(positions, [s["segment"] for s in segments])
        bars.invert_yaxis()
    bars.set_xlim(0.0, 1.0)
    bars.set_xlabel("cumulative POD (prior-weighted over the segment's cells)")
    bars.grid(axis="x", color="#dddddd", linewidth=0.6)
    figure.text(0.12, 0.55, "Segments are square blocks of cells, lettered west to east and "
                "numbered south to north along the grid's axes.\nPOA: the prior's mass in "
                "the segment; POD: its cells' cumulative POD weighted by the prior; "
                "POS = POA x POD.", fontsize=8, color="#444", va="top")
    table = figure.add_axes((0.12, 0.04, 0.8, 0.47))
    _table(table, rows, SEGMENT_COLUMNS, [0.19] * len(SEGMENT_COLUMNS))
    return figure


def render_report_pdf(trace: MissionTrace) -> bytes:
    """The summary as a PDF of A4 pages (3, or 4 with the final belief)."""
    generated = datetime.now(UTC).isoformat(timespec="seconds")
    segments = trace.segments()
    buffer = io.BytesIO()
    with _RENDER_LOCK, matplotlib.rc_context(RC):
        layers = report_map(trace)
        pages = [_map_page(trace, layers, generated, trace.prior, trace.mask,
                           "Area, prior and path", "prior probability per cell"),
                 _effort_page(trace, generated),
                 _segments_page(trace, segments, generated)]
        belief = trace.belief
        if belief is not None and belief.size:
            pages.append(_map_page(trace, layers, generated, belief, trace.mask | (belief > 0),
                                   "Final belief and path",
                                   "belief: probability that the subject is there"))
        metadata = {"Title": f"Search summary: mission {trace.mission_id}",
                    "Subject": f"outcome: {outcome(trace)}", "Creator": "uav-search",
                    "Producer": f"matplotlib {matplotlib.__version__}"}
        with PdfPages(buffer, metadata=metadata) as pdf:
            for figure in pages:
                pdf.savefig(figure, dpi=RASTER_DPI)
    return buffer.getvalue()
