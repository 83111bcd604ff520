"""The search summary a search manager files: one self-contained HTML page, inline SVG.

It shows the area and its prior, the path flown and its looks, the time flown, the
probability of success (POS) over time and the cumulative probability of detection (POD)
per segment (`geo.trace` says how they are counted). A team's drones each have their
path and looks in their colour (the page's), a legend, and a line in the facts. Nothing is
loaded from elsewhere: the page opens offline and prints as it shows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from html import escape
from typing import Any

import numpy as np

from geo.trace import Look, MissionTrace, drone_colour, iso

MAP_PX = 560
# A single drone's path and the outline of its looks.
PATH_COLOUR = "#2171b5"
CHART_W, CHART_H = 560, 220


def _nice_length(metres: float) -> float:
    """A round length near `metres` (1, 2 or 5 times a power of ten)."""
    if metres <= 0:
        return 1.0
    power = 10 ** math.floor(math.log10(metres))
    return max(m * power for m in (1, 2, 5) if m * power <= metres)


@dataclass(frozen=True)
class ReportMap:
    """The map's layers in the local frame (metres east and north of home, y north), as
    both the HTML and the PDF summary draw them."""

    corners_e: np.ndarray  # every cell corner, (n + 1) x (n + 1), indexed [y][x]
    corners_n: np.ndarray
    outline_e: np.ndarray  # the area's outer ring
    outline_n: np.ndarray
    lkp: tuple[float, float] | None
    rings_m: tuple[float, ...]
    # Each drone's path: (its team drone or None, the cell centres flown through in order
    # east, north).
    paths: list[tuple[int | None, np.ndarray, np.ndarray]]
    looks: list[tuple[float, float, Look]]
    found: tuple[float, float] | None
    extent: tuple[float, float, float, float]  # east min, east max, north min, north max
    bar_m: float  # the scale bar's length

    @property
    def span_m(self) -> float:
        e0, e1, n0, n1 = self.extent
        return max(e1 - e0, n1 - n0)


def report_map(trace: MissionTrace) -> ReportMap:
    """The area, LKP, rings, path, looks and find of `trace` in metres from home."""
    grid, frame = trace.grid, trace.grid.frame
    n, cell = grid.n, grid.cell_m
    ys, xs = np.mgrid[0:n + 1, 0:n + 1]
    corners_e, corners_n = grid.grid_to_local(xs * cell, ys * cell)
    outline_e, outline_n = np.asarray(frame.project(trace.polygon).exterior.coords).T
    box_e = corners_e[[0, 0, -1, -1], [0, -1, -1, 0]]
    box_n = corners_n[[0, 0, -1, -1], [0, -1, -1, 0]]
    all_e, all_n = np.concatenate([box_e, outline_e]), np.concatenate([box_n, outline_n])
    margin = 0.05 * max(np.ptp(all_e), np.ptp(all_n))
    extent = (float(all_e.min() - margin), float(all_e.max() + margin),
              float(all_n.min() - margin), float(all_n.max() + margin))
    area = trace.area
    lkp = None
    if area.get("lkp"):
        le, ln = frame.to_local(area["lkp"]["lon"], area["lkp"]["lat"])
        lkp = (float(le), float(ln))

    def centre(x: int, y: int) -> tuple[float, float]:
        ce, cn = grid.grid_to_local((x + 0.5) * cell, (y + 0.5) * cell)
        return float(ce), float(cn)

    paths = []
    for flown in trace.paths:
        centres = np.array([centre(p.x, p.y) for p in flown]).reshape(-1, 2)
        paths.append((flown[0].drone if flown else None, centres[:, 0], centres[:, 1]))
    return ReportMap(
        corners_e=corners_e, corners_n=corners_n, outline_e=outline_e, outline_n=outline_n,
        lkp=lkp, rings_m=tuple(float(r) for r in area.get("rings_m") or ()),
        paths=paths,
        looks=[(*centre(look.x, look.y), look) for look in trace.looks],
        found=None if trace.found is None else centre(trace.found.x, trace.found.y),
        extent=extent, bar_m=_nice_length((extent[1] - extent[0]) / 4))


def _map_svg(trace: MissionTrace) -> str:
    layers = report_map(trace)
    e0, e1, n0, n1 = layers.extent
    scale = MAP_PX / layers.span_m
    legend_h = 0 if trace.drones is None else 20  # a team's legend: a row of its own
    width, height = (e1 - e0) * scale, (n1 - n0) * scale + 40 + legend_h

    def xy(e: float, nn: float) -> str:
        return f"{(e - e0) * scale:.1f},{(n1 - nn) * scale:.1f}"

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" '
             f'height="{height:.0f}" viewBox="0 0 {width:.0f} {height:.0f}" role="img" '
             'aria-label="map of the search area">',
             f'<rect width="{width:.0f}" height="{height:.0f}" fill="#f7f7f2"/>']
    peak = float(trace.prior.max()) or 1.0
    ce, cn = layers.corners_e, layers.corners_n
    for y, x in zip(*np.nonzero(trace.mask), strict=True):
        rows, cols = (y, y, y + 1, y + 1), (x, x + 1, x + 1, x)
        points = " ".join(xy(ce[r, c], cn[r, c]) for r, c in zip(rows, cols, strict=True))
        opacity = 0.08 + 0.8 * trace.prior[y, x] / peak
        parts.append(f'<polygon points="{points}" fill="#d94801" '
                     f'fill-opacity="{opacity:.3f}" stroke="none"/>')
    outline = " ".join(xy(a, b) for a, b in zip(layers.outline_e, layers.outline_n,
                                                 strict=True))
    parts.append(f'<polygon points="{outline}" fill="none" stroke="#08306b" stroke-width="2"/>')
    if layers.lkp is not None:
        le, ln = layers.lkp
        for radius in layers.rings_m:
            parts.append(f'<circle cx="{(le - e0) * scale:.1f}" cy="{(n1 - ln) * scale:.1f}" '
                         f'r="{radius * scale:.1f}" fill="none" stroke="#555" '
                         'stroke-dasharray="4 3"/>')
        px, py = (le - e0) * scale, (n1 - ln) * scale
        parts.append(f'<path d="M{px - 6:.1f},{py - 6:.1f} L{px + 6:.1f},{py + 6:.1f} '
                     f'M{px - 6:.1f},{py + 6:.1f} L{px + 6:.1f},{py - 6:.1f}" stroke="#000" '
                     'stroke-width="3"><title>last known point</title></path>')
    for drone, path_e, path_n in layers.paths:
        if len(path_e) < 2:
            continue
        centres = " ".join(xy(a, b) for a, b in zip(path_e, path_n, strict=True))
        if drone is not None:  # a white edge, as the PDF's
            parts.append(f'<polyline points="{centres}" fill="none" stroke="#ffffff" '
                         'stroke-width="4" stroke-opacity="0.9"/>')
        parts.append(f'<polyline points="{centres}" fill="none" stroke="{path_colour(drone)}" '
                     + ('stroke-width="1.5" stroke-opacity="0.8"/>' if drone is None else
                        f'stroke-width="2" data-drone="{drone}"><title>drone {drone}</title>'
                        '</polyline>'))
    for le, ln, look in layers.looks:
        x, y = xy(le, ln).split(",")
        colour = "#cb181d" if look.detection else "#ffffff"
        who = "" if look.drone is None else f"drone {look.drone} "
        parts.append(f'<circle cx="{x}" cy="{y}" r="3" fill="{colour}" '
                     f'stroke="{path_colour(look.drone)}">'
                     f'<title>{who}look {look.seq}: level {look.z}</title></circle>')
    x, y = xy(0.0, 0.0).split(",")
    parts.append(f'<rect x="{float(x) - 5:.1f}" y="{float(y) - 5:.1f}" width="10" height="10" '
                 'fill="#41ab5d" stroke="#000"><title>home</title></rect>')
    if layers.found is not None:
        x, y = xy(*layers.found).split(",")
        parts.append(f'<circle cx="{x}" cy="{y}" r="8" fill="none" stroke="#cb181d" '
                     'stroke-width="3"><title>found</title></circle>')
    # Scale bar (bottom left) and north arrow (top right): the local frame's y is north.
    bar_m = layers.bar_m
    base = height - 15 - legend_h
    parts.append(f'<path d="M10,{base} h{bar_m * scale:.1f}" stroke="#000" stroke-width="3"/>'
                 f'<text x="10" y="{base - 6}" font-size="12">{bar_m:g} m</text>')
    parts.append(f'<path d="M{width - 20:.0f},40 l-7,14 h14 z" fill="#000"/>'
                 f'<text x="{width - 24:.0f}" y="34" font-size="13" font-weight="bold">N</text>')
    if trace.drones is not None:
        # The legend of a team's paths, under the scale bar.
        parts.append('<g class="legend">')
        row = height - 6
        for drone in range(trace.drones):
            x0 = 10 + 80 * drone
            parts.append(f'<path d="M{x0:.1f},{row - 4:.1f} h18" stroke="{drone_colour(drone)}" '
                         f'stroke-width="3"/><text x="{x0 + 22:.1f}" y="{row:.1f}" '
                         f'font-size="12">drone {drone}</text>')
        parts.append("</g>")
    parts.append("</svg>")
    return "".join(parts)


def path_colour(drone: int | None) -> str:
    """A team drone's colour (the page's), or the single drone's path colour."""
    return PATH_COLOUR if drone is None else drone_colour(drone)


def _pos_svg(trace: MissionTrace) -> str:
    series = trace.pos_over_time()
    span = max(1.0, max(t for _s, t, _p in series))
    left, bottom, inner_w, inner_h = 48, CHART_H - 30, CHART_W - 90, CHART_H - 50

    def xy(t: float, p: float) -> str:
        return f"{left + t / span * inner_w:.1f},{bottom - p * inner_h:.1f}"

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{CHART_W}" height="{CHART_H}" '
             'role="img" aria-label="probability of success over time">']
    for tick in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = bottom - tick * inner_h
        parts.append(f'<path d="M{left},{y:.1f} h{inner_w}" stroke="#ddd"/>'
                     f'<text x="{left - 6}" y="{y + 4:.1f}" font-size="11" '
                     f'text-anchor="end">{tick:.2f}</text>')
    for i in range(5):
        t = span * i / 4
        parts.append(f'<text x="{left + i / 4 * inner_w:.1f}" y="{bottom + 16}" '
                     f'font-size="11" text-anchor="middle">{t / 60:.1f} min</text>')
    steps = [xy(series[0][1], series[0][2])]
    for (_s, t, p), (_s0, _t0, p0) in zip(series[1:], series, strict=False):
        steps.append(xy(t, p0))
        steps.append(xy(t, p))
    parts.append(f'<polyline points="{" ".join(steps)}" fill="none" stroke="#2171b5" '
                 'stroke-width="2"/>')
    parts.append(f'<path d="M{left},{bottom} h{inner_w} M{left},{bottom} v-{inner_h}" '
                 'stroke="#000"/></svg>')
    return "".join(parts)


def _segments_svg(segments: list[dict[str, Any]]) -> str:
    if not segments:
        return ""
    bar = 22
    height = 20 + bar * len(segments)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{CHART_W}" height="{height}" '
             'role="img" aria-label="cumulative POD per segment">']
    for i, segment in enumerate(segments):
        y = 10 + i * bar
        length = (CHART_W - 140) * segment["pod"]
        parts.append(f'<text x="40" y="{y + 15}" font-size="12" text-anchor="end">'
                     f'{escape(segment["segment"])}</text>'
                     f'<rect x="48" y="{y + 3}" width="{length:.1f}" height="{bar - 6}" '
                     f'fill="#6baed6"/><text x="{52 + length:.1f}" y="{y + 15}" '
                     f'font-size="11">{segment["pod"]:.2f}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _duration(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min {secs:02d} s" if hours else f"{minutes} min {secs:02d} s"


OUTCOMES = {
    "found": "found",
    "exhausted": "not found: the step budget ran out",
    "aborted": "not found: aborted",
    "failed": "not found: the mission failed",
}


def outcome(trace: MissionTrace) -> str:
    """How the mission ended, in words (`not ended` while it is still on)."""
    if trace.state == "found" and trace.found is not None:
        if trace.found.drone is not None:
            return f"found by drone {trace.found.drone} at its step {trace.found.seq}"
        return f"found at step {trace.found.seq}"
    return OUTCOMES.get(trace.state, f"not ended ({trace.state})")


def summary_rows(trace: MissionTrace) -> list[tuple[str, str]]:
    """The mission's facts, label and value, as both summaries print them."""
    area, grid = trace.area, trace.grid
    final_pos = trace.pos_over_time()[-1][2]
    found = trace.found
    return [
        ("mission", trace.mission_id),
        ("state", trace.state),
        ("outcome", outcome(trace)),
        ("created", iso(trace.created_at) or "-"),
        ("ended", iso(trace.ended_at) or "-"),
        ("area", f"{area['area_m2'] / 1e6:.3f} km² ({area['cells_in_area']} cells of "
                 f"{grid.cell_m:g} m, grid {grid.n} x {grid.n} at {grid.heading_deg:g}°)"),
        ("home", f"{area['home']['lat']:.6f}, {area['home']['lon']:.6f}"),
        ("last known point", "-" if not area.get("lkp") else
         f"{area['lkp']['lat']:.6f}, {area['lkp']['lon']:.6f}"),
        ("subject category", area.get("category") or "- (uniform prior)"),
        ("rings (25/50/75/95%)", "-" if not area.get("rings_m") else
         ", ".join(f"{r:g} m" for r in area["rings_m"])),
        ("corridor", "-" if not area.get("corridor") else
         f"×{area['corridor']['factor']:g} within {area['corridor']['halfwidth_m']:g} m"),
        ("searched before", f"{len(area.get('searched') or ())} region(s)"),
        ("steps", str(len(trace.steps))),
        ("looks", str(len(trace.looks))),
        *drone_rows(trace),
        ("time flown", _duration(trace.time_flown_s())),
        ("probability of success", f"{final_pos:.3f}"),
        ("found", "-" if found is None else
         "{:.6f}, {:.6f} (cell {}, {}; {}step {})".format(
             *reversed(trace.cell_lonlat(found.x, found.y)), found.x, found.y,
             "" if found.drone is None else f"drone {found.drone}, its ", found.seq)),
    ]


def drone_rows(trace: MissionTrace) -> list[tuple[str, str]]:
    """A team's line per drone: its steps, its looks, and whether it found the target;
    none for a single drone."""
    if trace.drones is None:
        return []
    rows = []
    for drone in range(trace.drones):
        if trace.finder == drone:
            result = "found the target"
        elif trace.state == "found":
            result = "did not find it"
        else:
            result = "did not find the target"
        rows.append((f"drone {drone}", f"{_count(trace.drone_steps(drone), 'step')}, "
                     f"{_count(len(trace.looks_by_drone[drone]), 'look')}; {result}"))
    return rows


def _count(number: int, noun: str) -> str:
    return f"{number} {noun}{'' if number == 1 else 's'}"


SEGMENT_COLUMNS = ("segment", "cells", "POA", "POD", "POS")


def segment_rows(segments: list[dict[str, Any]]) -> list[tuple[str, str, str, str, str]]:
    """`MissionTrace.segments()` as the summaries' table prints it (`SEGMENT_COLUMNS`)."""
    return [(s["segment"], str(s["cells"]), f"{s['poa']:.3f}", f"{s['pod']:.3f}",
             f"{s['pos']:.3f}") for s in segments]


def _path_words(trace: MissionTrace) -> str:
    if trace.drones is None:
        return "blue"
    return "one colour per drone, as the legend says"


def render_report(trace: MissionTrace) -> str:
    """The whole page."""
    segments = trace.segments()
    table = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>"
                    for k, v in summary_rows(trace))
    segment_table = "".join(
        "<tr>" + "".join(f"<td>{escape(cell)}</td>" for cell in row) + "</tr>"
        for row in segment_rows(segments))
    generated = datetime.now(UTC).isoformat(timespec="seconds")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>Search summary: mission {escape(trace.mission_id)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; max-width: 60em; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }}
th {{ background: #f0f0f0; }}
figure {{ margin: 1em 0; }} figcaption {{ font-size: 0.9em; color: #555; }}
@media print {{ body {{ margin: 0; }} }}
</style></head><body>
<h1>Search summary</h1>
<p>Mission {escape(trace.mission_id)}, generated {escape(generated)} by uav-search.</p>
<table class="summary">{table}</table>
<h2>Area, prior and path</h2>
<figure>{_map_svg(trace)}<figcaption>The search area (outline), its prior (darker:
likelier), the rings of the subject category around the last known point (cross), home
(green square), the path flown ({escape(_path_words(trace))}) and its looks (circles; red: the detector said
seen), the find (red ring).</figcaption></figure>
<h2>Probability of success over time</h2>
<figure>{_pos_svg(trace)}<figcaption>POS = sum over cells of prior × cumulative POD,
after each look; a look from level z detects with probability O_A^(z-1).</figcaption>
</figure>
<h2>Cumulative probability of detection per segment</h2>
<figure>{_segments_svg(segments)}<figcaption>Segments are square blocks of cells, lettered
west to east and numbered south to north along the grid's axes.</figcaption></figure>
<table class="segments"><tr>{"".join(f"<th>{c}</th>" for c in SEGMENT_COLUMNS)}</tr>
{segment_table}</table>
</body></html>
"""
