"""A team mission's exports and search summary, from a scripted flight of two drones over
one area, read back with independent libraries (jsonschema and shapely, fastkml, gpxpy,
lxml, pypdf): one path per drone, each with its own looks and colour, the finder named."""

from __future__ import annotations

import json
import re

import gpxpy
import jsonschema
import numpy as np
import pytest
from fastkml import kml
from geo_areas import area_block
from geojson_schema import GEOJSON_SCHEMA, closed_rings
from lxml import html
from shapely.geometry import shape
from summary_pdf import html_tables, pdf_pages

from geo.export import export, to_geojson
from geo.plan import plan_area
from geo.report import render_report
from geo.report_pdf import render_report_pdf
from geo.trace import DRONE_COLOURS, MissionTrace
from planner.config import ACTION_NAMES, LOOK, ModelConfig
from planner.search_effort import SearchEffort, TeamSearchEffort
from planner.team import intended_cell

OBS_ACCURACY = 0.88
# Drone 0 sweeps east at the top level, looking after every move; drone 1 flies low, north
# then east, onto the last known point's cell, where the subject is.
ROUTES = (["look", "east", "look", "east", "look", "north", "look", "east", "look"],
          ["north"] * 4 + ["east"] * 4)


def scripted_team_flight(found: bool = True, p_target_move: float = 0.0,
                         order: tuple[int, ...] = (0, 1)):
    """The two drones' reports in turn (in `order`, over and over), as the log keeps them;
    each drone's cells as it reported them (a find names no level: not a cell of its path)."""
    plan = plan_area(area_block())
    n, levels = plan.grid.n, plan.levels
    home = plan.start
    starts = [(home["x"], home["y"], home["z"]), (home["x"], home["y"], home["z"] - 1)]
    model = {"variant": "field", "n": n, "levels": levels, "prior": list(plan.prior),
             "p_move": 1.0, "obs_accuracy": OBS_ACCURACY, "p_target_move": p_target_move}
    config = {"model": model, "planner": {}, "start": home, "field": plan.field,
              "area": plan.record, "team": {"drones": 2, "starts": [
                  dict(zip("xyz", start, strict=True)) for start in starts]}}
    target = tuple(plan.record["lkp_cell"])
    routes = [list(ROUTES[0]), list(ROUTES[1]) if found else list(ROUTES[1][:-1])]
    cells = [[start] for start in starts]
    pending = [dict(zip("xyz", start, strict=True)) for start in starts]
    seqs = [0, 0]
    steps, at, ended = [], 1_000_000.0, False
    while not ended and any(pending):
        for drone in order:
            observation = pending[drone]
            if observation is None:
                continue
            action = routes[drone].pop(0) if routes[drone] else None
            state = "flying"
            if observation.get("found"):
                action, state, ended = None, "found", True
            if seqs[drone] > 0 and "z" in observation:
                cells[drone].append(tuple(observation[k] for k in "xyz"))
            steps.append({"seq": seqs[drone], "drone": drone, "observation": observation,
                          "action": None if action is None else ACTION_NAMES.index(action),
                          "state": state, "stats": {}, "received_at": at,
                          "decided_at": at + 0.2})
            seqs[drone] += 1
            at += 2.0
            if ended:
                break
            if action is None:
                pending[drone] = None
                continue
            x, y, z = intended_cell(n, levels, cells[drone][-1], ACTION_NAMES.index(action))
            if action == "look":
                seen = abs(x - target[0]) <= z - 1 and abs(y - target[1]) <= z - 1
                pending[drone] = {"x": x, "y": y, "z": z, "detection": seen}
            elif z == 1 and (x, y) == target:
                pending[drone] = {"found": True, "x": x, "y": y}
            else:
                pending[drone] = {"x": x, "y": y, "z": z, "detection": None}
    state = "found" if found else "exhausted"
    belief = np.asarray(plan.prior).reshape(n, n).tolist()
    trace = MissionTrace("t1", state, config, steps, belief)
    return plan, trace, cells, steps


def by_kind(collection, kind):
    return [f for f in collection["features"] if f["properties"]["kind"] == kind]


def test_the_geojson_has_one_path_per_drone_each_through_its_own_cells():
    plan, trace, cells, steps = scripted_team_flight()
    collection = json.loads(export(trace, "geojson"))
    jsonschema.Draft202012Validator(GEOJSON_SCHEMA).validate(collection)
    assert closed_rings(collection)
    paths = by_kind(collection, "path")
    assert [p["properties"]["drone"] for p in paths] == [0, 1]
    for path, flown in zip(paths, cells, strict=True):
        assert shape(path["geometry"]).is_valid
        assert np.allclose(path["geometry"]["coordinates"],
                           [plan.grid.centre_lonlat(x, y) for x, y, _z in flown], atol=1e-12)
        assert path["properties"]["levels"] == [z for *_xy, z in flown]
        assert path["properties"]["seqs"] == list(range(len(flown)))
    # Every look is its drone's, where that drone was; drone 1 flew low and never looked.
    looks = by_kind(collection, "look")
    drone_0_looks = [s for s in steps if s["drone"] == 0 and s["seq"] > 0
                     and s["observation"].get("detection") is not None]
    assert [(f["properties"]["drone"], f["properties"]["seq"]) for f in looks] == [
        (0, s["seq"]) for s in drone_0_looks]
    for feature in looks:
        x, y, z = cells[0][feature["properties"]["seq"]]
        assert (feature["properties"]["x"], feature["properties"]["y"],
                feature["properties"]["level"]) == (x, y, z)
    [found] = by_kind(collection, "found")
    assert found["properties"]["drone"] == 1
    assert (found["properties"]["x"], found["properties"]["y"]) == tuple(
        plan.record["lkp_cell"])


def test_a_single_drone_export_has_no_drone_key_and_a_team_export_no_zigzag():
    """The team's paths are not one line through every report: joined in arrival order
    they would jump between the drones at every report."""
    _plan, trace, cells, steps = scripted_team_flight()
    paths = by_kind(to_geojson(trace), "path")
    for path in paths:
        coordinates = np.asarray(path["geometry"]["coordinates"])
        hops = np.abs(np.diff(coordinates, axis=0)).max(axis=0)
        cell_deg = np.abs(np.diff(np.asarray([trace.cell_lonlat(0, 0), trace.cell_lonlat(1, 1)]),
                                  axis=0)).max(axis=0)
        assert (hops <= cell_deg * 1.01).all()  # one cell at most between two vertices
    assert len(trace.path) == sum(len(flown) for flown in cells)
    assert [p.drone for p in trace.path] == [s["drone"] for s in steps
                                             if "z" in s["observation"]]


def test_the_kml_has_one_coloured_path_placemark_per_drone():
    _plan, trace, cells, _steps = scripted_team_flight()
    document = kml.KML.from_string(export(trace, "kml")).features[0]
    folders = {folder.name: folder.features for folder in document.features}
    paths = folders["path"]
    assert [p.name for p in paths] == ["drone 0 path", "drone 1 path"]
    for placemark, flown in zip(paths, cells, strict=True):
        distinct = [c for i, c in enumerate(flown) if i == 0 or c != flown[i - 1]]
        assert len(placemark.geometry.coords) == len(distinct)
        values = {d.name: d.value for d in placemark.extended_data.elements}
        assert values["drone"] == str(cells.index(flown))
    raw = export(trace, "kml").decode()
    for drone in (0, 1):
        red, green, blue = DRONE_COLOURS[drone][1:3], DRONE_COLOURS[drone][3:5], \
            DRONE_COLOURS[drone][5:7]
        assert f"<color>ff{blue}{green}{red}</color>" in raw
    assert all(p.name.startswith("drone 0 look ") for p in folders["look"])
    assert folders["found"][0].name == "drone 1 found the target"


def test_the_gpx_has_one_track_per_drone_named_for_it():
    _plan, trace, cells, _steps = scripted_team_flight()
    gpx = gpxpy.parse(export(trace, "gpx").decode())
    tracks = {t.name: t for t in gpx.tracks}
    assert set(tracks) == {"flown path, drone 0", "flown path, drone 1", "search area"}
    for drone, flown in enumerate(cells):
        points = tracks[f"flown path, drone {drone}"].segments[0].points
        assert len(points) == len(flown)
        assert np.allclose([(p.longitude, p.latitude) for p in points],
                           [trace.cell_lonlat(x, y) for x, y, _z in flown], atol=1e-9)
        times = [p.time for p in points]
        assert times == sorted(times) and times[0] is not None
    looks = [w for w in gpx.waypoints if w.type == "look"]
    assert looks and all(w.name.startswith("drone 0 look ") for w in looks)
    assert next(w for w in gpx.waypoints if w.type == "found").comment == "by drone 1"


def test_the_page_draws_each_drone_in_its_colour_with_a_legend_and_a_line_each():
    _plan, trace, cells, steps = scripted_team_flight()
    page = render_report(trace)
    tree = html.fromstring(page)
    lines = tree.xpath("(//svg)[1]//polyline[@data-drone]")
    assert [(line.get("data-drone"), line.get("stroke")) for line in lines] == [
        ("0", DRONE_COLOURS[0]), ("1", DRONE_COLOURS[1])]
    legend = tree.xpath("(//svg)[1]//g[@class='legend']")[0]
    assert legend.xpath(".//text/text()") == ["drone 0", "drone 1"]
    assert [p.get("stroke") for p in legend.xpath(".//path")] == list(DRONE_COLOURS[:2])
    facts, _segments = html_tables(page)
    looks = sum(1 for s in steps if s["drone"] == 0 and s["observation"].get("detection")
                is not None)
    assert facts["drone 0"] == f"{sum(s['drone'] == 0 for s in steps)} steps, {looks} looks; " \
        "did not find it"
    assert facts["drone 1"] == f"{sum(s['drone'] == 1 for s in steps)} steps, 0 looks; " \
        "found the target"
    finding = steps[-1]
    assert finding["drone"] == 1 and finding["observation"]["found"]
    assert facts["outcome"] == f"found by drone 1 at its step {finding['seq']}"
    assert facts["steps"] == str(len(steps))
    # The mission's: from the first report (drone 0's) to the last decision (drone 1's).
    flown_s = round(steps[-1]["decided_at"] - steps[0]["received_at"])
    assert steps[-1]["drone"] == 1 and flown_s > 2 * len(steps) - 4
    assert facts["time flown"] == f"0 min {flown_s:02d} s"


def test_the_pdf_draws_each_drone_in_its_colour_and_says_what_the_page_says():
    _plan, trace, _cells, _steps = scripted_team_flight()
    facts, _segments = html_tables(render_report(trace))
    reader, pages = pdf_pages(render_report_pdf(trace))
    assert len(pages) == 4
    assert "drone 0" in pages[0] and "drone 1" in pages[0]  # the map's legend
    lines = pages[1].splitlines()
    for label in ("outcome", "drone 0", "drone 1", "probability of success"):
        assert f"{label} {facts[label]}" in lines, label
    # Each path's stroke colour (PDF's `r g b RG`) in the map page's drawing.
    drawing = reader.pages[0].get_contents().get_data().decode("latin-1")
    strokes = {tuple(round(float(v) * 255) for v in m.groups())
               for m in re.finditer(r"([\d.]+) ([\d.]+) ([\d.]+) RG", drawing)}
    for colour in DRONE_COLOURS[:2]:
        assert tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5)) in strokes, colour


@pytest.mark.parametrize("p_target_move", [0.0, 0.2])
def test_the_summarys_pos_is_the_team_effort_over_every_report(p_target_move):
    """POS over time for a team: every drone's reports in arrival order, the target's
    motion p_target_move / k per report; the last figure is the last report's."""
    _plan, trace, _cells, steps = scripted_team_flight(found=False,
                                                       p_target_move=p_target_move,
                                                       order=(0, 1, 1))
    series = trace.effort_over_time()
    assert len(series) == len(steps) + 1
    model = ModelConfig.from_dict(trace.model_fields)
    effort = TeamSearchEffort(model, trace.team_starts)
    for step, (_seq, _at, pos, inside) in zip(steps, series[1:], strict=True):
        effort.report(step["drone"], step["seq"], step["observation"], step["action"])
        assert (pos, inside) == pytest.approx((effort.p_success, effort.p_in_searched_area))
    assert 0.0 < series[-1][2] < 1.0
    # By hand: a SearchEffort with p_target_move / 2, fed each report's cell and whether
    # the drone's previous decision was a look.
    by_hand = SearchEffort(ModelConfig.from_dict({**trace.model_fields,
                                                  "p_target_move": p_target_move / 2}))
    previous: dict[int, int | None] = {}
    for step in steps:
        obs = step["observation"]
        by_hand.record(obs["x"], obs["y"], obs["z"], previous.get(step["drone"]) == LOOK)
        previous[step["drone"]] = step["action"]
    assert series[-1][2:] == pytest.approx((by_hand.p_success, by_hand.p_in_searched_area))
    if p_target_move:
        # Not the single drone's count: the whole step's motion per report moves it more.
        single = SearchEffort(model)
        previous.clear()
        for step in steps:
            obs = step["observation"]
            single.record(obs["x"], obs["y"], obs["z"], previous.get(step["drone"]) == LOOK)
            previous[step["drone"]] = step["action"]
        assert single.p_success != pytest.approx(series[-1][2], abs=1e-6)


def test_a_step_of_a_drone_outside_the_team_is_refused():
    _plan, trace, _cells, steps = scripted_team_flight()
    config = {"model": trace.model_fields, "area": trace.area,
              "team": {"drones": 2, "starts": [{"x": 0, "y": 0, "z": 2},
                                               {"x": 0, "y": 0, "z": 1}]}}
    for drone in (2, None, True):
        bad = [*steps[:3], {**steps[3], "drone": drone}]
        with pytest.raises(ValueError, match="steps: a step of drone"):
            MissionTrace("t1", "flying", config, bad)


def test_a_team_that_has_not_reported_yet_exports_its_starts_and_no_path():
    _plan, flown, _cells, _steps = scripted_team_flight()
    config = {"model": flown.model_fields, "area": flown.area,
              "team": {"drones": 2, "starts": [{"x": 0, "y": 0, "z": 2},
                                               {"x": 0, "y": 0, "z": 1}]}}
    trace = MissionTrace("t0", "ready", config, [])
    assert [[(p.drone, p.seq) for p in path] for path in trace.paths] == [[(0, 0)], [(1, 0)]]
    assert not by_kind(to_geojson(trace), "path")  # a LineString needs two vertices
    gpx = gpxpy.parse(export(trace, "gpx").decode())
    assert [len(t.segments[0].points) for t in gpx.tracks if t.type == "path"] == [1, 1]
    facts, _segments = html_tables(render_report(trace))
    assert facts["drone 0"] == "0 steps, 0 looks; did not find the target"
    assert facts["probability of success"] == "0.000"
