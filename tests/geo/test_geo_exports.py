"""The exports of a scripted flight, read back with independent libraries: GeoJSON against
a schema written from RFC 7946 (jsonschema) and by shapely, KML by fastkml, GPX by gpxpy;
the report's page by lxml's HTML parser, and the report's PDF by pypdf."""

from __future__ import annotations

import json
import math

import gpxpy
import jsonschema
import numpy as np
import pytest
from fastkml import kml
from geo_areas import L_SHAPE, area_block
from geojson_schema import GEOJSON_SCHEMA, closed_rings
from lxml import html
from shapely.geometry import LinearRing, Polygon, shape
from shapely.ops import unary_union
from summary_pdf import html_tables, pdf_pages, segment_lines

from geo.export import export, to_geojson
from geo.plan import plan_area
from geo.report import render_report
from geo.report_pdf import render_report_pdf
from geo.trace import MissionTrace
from planner.config import ModelConfig
from planner.world import SearchWorld

OBS_ACCURACY = 0.88


def scripted_flight(found: bool = True):
    """Fly from home's cell to the last known point's cell, looking every other step, then
    down onto the subject (p_move = 1: every move goes as commanded)."""
    plan = plan_area(area_block())
    model = {"variant": "field", "n": plan.grid.n, "levels": plan.levels,
             "prior": list(plan.prior), "p_move": 1.0, "obs_accuracy": OBS_ACCURACY}
    config = {"model": model, "planner": {}, "start": plan.start, "field": plan.field,
              "area": plan.record}
    target = tuple(plan.record["lkp_cell"])
    world = SearchWorld(ModelConfig.from_dict(model), seed=1, start=plan.start, target=target)
    actions = []
    x, y = plan.start["x"], plan.start["y"]
    while (x, y) != target:
        actions.append("look")
        if x != target[0]:
            actions.append("east" if target[0] > x else "west")
            x += 1 if target[0] > x else -1
        else:
            actions.append("north" if target[1] > y else "south")
            y += 1 if target[1] > y else -1
    actions += ["look", "down"] if found else ["look"]
    steps, observation, at = [], world.start_observation(), 1_000_000.0
    for seq, action in enumerate(actions):
        steps.append({"seq": seq, "observation": observation, "action": action,
                      "received_at": at, "decided_at": at + 0.2})
        observation, _reward, _done = world.step(action)
        at += 4.0
    steps.append({"seq": len(actions), "observation": observation, "action": None,
                  "received_at": at, "decided_at": at + 0.2})
    belief = np.asarray(plan.prior).reshape(plan.grid.n, plan.grid.n).tolist()
    trace = MissionTrace("m1", "found" if found else "flying", config, steps, belief)
    return plan, trace, target


def test_geojson_is_valid_rfc7946_and_holds_every_part():
    plan, trace, target = scripted_flight()
    collection = json.loads(export(trace, "geojson"))
    jsonschema.Draft202012Validator(GEOJSON_SCHEMA).validate(collection)
    assert closed_rings(collection)
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    assert {"area", "home", "lkp", "ring", "path", "look", "searched", "belief",
            "found"} <= set(kinds)
    for feature in collection["features"]:
        geometry = shape(feature["geometry"])
        assert geometry.is_valid, feature["properties"]
        if feature["geometry"]["type"] == "Polygon":  # RFC 7946: exterior rings CCW
            assert LinearRing(feature["geometry"]["coordinates"][0]).is_ccw
    belief = [f["properties"] for f in collection["features"]
              if f["properties"]["kind"] == "belief"]
    assert sum(b["probability"] for b in belief) == pytest.approx(1.0)
    assert sum(b["in_area"] for b in belief) == int(plan.mask.sum())
    found = next(f for f in collection["features"] if f["properties"]["kind"] == "found")
    assert (found["properties"]["x"], found["properties"]["y"]) == target
    assert found["geometry"]["coordinates"] == pytest.approx(list(plan.grid.centre_lonlat(*target)))


def test_searched_cells_carry_the_cumulative_pod_of_the_looks_over_them():
    plan, trace, _target = scripted_flight()
    collection = to_geojson(trace)
    looks = [f["properties"] for f in collection["features"] if f["properties"]["kind"] == "look"]
    assert looks and all(look["level"] == plan.levels for look in looks)
    miss = np.ones((plan.grid.n, plan.grid.n))
    reach = plan.levels - 1
    for look in looks:  # by hand: the footprint is (2z-1)^2 cells, POD (2a - 1) / a
        accuracy = (1.0 + OBS_ACCURACY ** (look["level"] - 1)) / 2.0
        pod = (2.0 * accuracy - 1.0) / accuracy
        assert look["pod"] == pytest.approx(pod)
        for y in range(look["y"] - reach, look["y"] + reach + 1):
            for x in range(look["x"] - reach, look["x"] + reach + 1):
                if 0 <= x < plan.grid.n and 0 <= y < plan.grid.n:
                    miss[y, x] *= 1.0 - pod
    for position in trace.path:  # a pass at level 1 searches its cell with POD 1
        if position.z == 1:
            miss[position.y, position.x] = 0.0
    searched = {(f["properties"]["x"], f["properties"]["y"]): f["properties"]["pod"]
                for f in collection["features"] if f["properties"]["kind"] == "searched"}
    expected = {(x, y): 1.0 - miss[y, x] for y in range(plan.grid.n)
                for x in range(plan.grid.n) if miss[y, x] < 1.0}
    assert searched.keys() == expected.keys()
    for cell, pod in searched.items():
        assert pod == pytest.approx(expected[cell])


def test_the_exported_cells_give_back_the_area_outline_within_one_cell():
    plan, trace, _target = scripted_flight(found=False)
    collection = to_geojson(trace)
    cells = unary_union([shape(f["geometry"]) for f in collection["features"]
                         if f["properties"]["kind"] == "belief" and f["properties"]["in_area"]])
    frame = plan.grid.frame
    to_local = lambda g: __import__("shapely").transform(g, frame.to_local, interleaved=False)  # noqa: E731
    distance = to_local(cells).hausdorff_distance(to_local(Polygon(L_SHAPE)))
    assert distance <= plan.grid.cell_m * math.sqrt(2)


def test_kml_reads_back_with_fastkml():
    plan, trace, _target = scripted_flight()
    document = kml.KML.from_string(export(trace, "kml")).features[0]
    folders = {folder.name: folder.features for folder in document.features}
    assert len(folders["belief"]) == int(plan.mask.sum())
    assert len(folders["look"]) == len(trace.looks)
    area = folders["area"][0].geometry
    assert np.allclose(np.asarray(area.exterior.coords)[:, :2],
                       np.asarray(plan.record["polygon"]["coordinates"][0]), atol=1e-7)
    path = folders["path"][0].geometry
    # pygeoif reads a line without repeated vertices (a look repeats the drone's place).
    flown = [(p.x, p.y, p.z) for i, p in enumerate(trace.path)
             if i == 0 or (p.x, p.y, p.z) != (trace.path[i - 1].x, trace.path[i - 1].y,
                                              trace.path[i - 1].z)]
    assert len(path.coords) == len(flown)
    assert [c[2] for c in path.coords] == pytest.approx([trace.altitude(z) for *_, z in flown],
                                                        abs=0.05)
    values = {d.name: d.value for d in folders["belief"][0].extended_data.elements}
    assert 0.0 <= float(values["probability"]) <= 1.0
    assert {d.name: d.value for d in folders["found"][0].extended_data.elements}["kind"] == \
        "found"


def test_gpx_reads_back_with_gpxpy():
    _plan, trace, _target = scripted_flight()
    gpx = gpxpy.parse(export(trace, "gpx").decode())
    kinds = [w.type for w in gpx.waypoints]
    assert kinds.count("look") == len(trace.looks)
    assert {"home", "lkp", "found"} <= set(kinds)
    path = next(t for t in gpx.tracks if t.name == "flown path")
    points = path.segments[0].points
    assert len(points) == len(trace.path)
    times = [p.time for p in points]
    assert times == sorted(times) and times[0] is not None
    outline = next(t for t in gpx.tracks if t.name == "search area")
    assert np.allclose([(p.longitude, p.latitude) for p in outline.segments[0].points],
                       L_SHAPE, atol=1e-9)


def test_the_report_is_one_page_with_its_charts_and_nothing_from_elsewhere():
    _plan, trace, _target = scripted_flight()
    page = render_report(trace)
    tree = html.fromstring(page)
    assert len(tree.xpath("//svg")) == 3  # the map, POS over time, POD per segment
    assert not tree.xpath("//script|//link|//img|//iframe")
    assert "http" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")
    rows = {r.xpath("string(th)"): r.xpath("string(td)")
            for r in tree.xpath("//table[@class='summary']//tr")}
    final_pos = trace.pos_over_time()[-1][2]
    assert rows["probability of success"] == f"{final_pos:.3f}" and final_pos > 0.0
    assert rows["state"] == "found" and rows["looks"] == str(len(trace.looks))
    assert "drone 0" not in rows and not tree.xpath("//g[@class='legend']")  # no team
    assert rows["outcome"] == f"found at step {trace.found.seq}"
    segments = tree.xpath("//table[@class='segments']//tr")[1:]
    poa = sum(float(r.xpath("string(td[3])")) for r in segments)
    assert poa == pytest.approx(1.0, abs=0.01)


def test_the_pdf_summary_reads_back_with_pypdf_and_says_what_the_page_says():
    _plan, trace, _target = scripted_flight()
    page = render_report(trace)
    facts, segments = html_tables(page)
    reader, pages = pdf_pages(render_report_pdf(trace))
    # The map with the prior; POS over time and the facts; the segments; the final belief.
    assert len(pages) == 4
    assert reader.metadata.title == "Search summary: mission m1"
    assert facts["outcome"] == f"found at step {trace.found.seq}"
    for text in pages:
        assert "Search summary: mission m1" in text
        assert f"outcome: {facts['outcome']}" in text
    assert "Area, prior and path" in pages[0] and "metres east of home" in pages[0]
    # The scale bar's length and the north arrow, as the HTML map labels them.
    map_labels = html.fromstring(page).xpath("//svg[1]//text/text()")
    scale = next(label for label in map_labels if label.endswith(" m"))
    assert scale in pages[0].splitlines() and "N" in map_labels and "N" in pages[0].split()
    assert "Probability of success over time" in pages[1]
    assert "probability the subject is in the area searched so far" in pages[1]
    lines = pages[1].splitlines()
    for label, value in facts.items():
        assert f"{label} {value}" in lines, label
    assert segments and segment_lines(pages[2]) == [" ".join(row) for row in segments]
    assert "Final belief and path" in pages[3]


def test_the_pdf_summary_without_a_belief_has_no_belief_page():
    _plan, flown, _target = scripted_flight(found=False)
    trace = MissionTrace("m2", "exhausted", {"model": flown.model_fields, "area": flown.area,
                                             "start": {"x": flown.path[0].x,
                                                       "y": flown.path[0].y,
                                                       "z": flown.path[0].z}},
                         flown.steps, None)
    reader, pages = pdf_pages(render_report_pdf(trace))
    assert len(pages) == 3 and not any("Final belief" in text for text in pages)
    assert "outcome: not found: the step budget ran out" in pages[0]
    assert reader.metadata.subject == "outcome: not found: the step budget ran out"



def test_the_pdf_needs_no_display_and_no_pyplot(tmp_path):
    """Rendered where no display exists and an interactive backend is asked for: the PDF
    backend alone draws it, and pyplot (with its process-wide figure state) never loads."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    script = (
        "import sys\n"
        f"sys.path[:0] = [{str(here.parent / 'support')!r}, {str(here)!r}]\n"
        "from test_geo_exports import scripted_flight\n"
        "from geo.report_pdf import render_report_pdf\n"
        "body = render_report_pdf(scripted_flight()[1])\n"
        "assert body.startswith(b'%PDF-'), body[:8]\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
        "print(len(body))\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "TkAgg"
    done = subprocess.run([sys.executable, "-c", script], env=env, cwd=here.parents[1],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout) > 10_000


# The sha256 of each export of the scripted flights as commit 76e2f5e writes them (the
# exporter with one path for every mission): a single drone's exports stay byte for byte
# those, whatever a team's gain.
SINGLE_DRONE_EXPORTS = {
    (True, "geojson"): "d02f54007362beeeb5eecef3fd1bfa082d1487b7ff9422d1fec2b4c43d5ae781",
    (True, "kml"): "9823a178eb28d9a54036da0b5e2e95b59b7390559911d718fdc7cee0eb9016d8",
    (True, "gpx"): "bebcc3ae69aea5b89a4e7c4d9855011cb30532fa63c7b8b2178ccff076701e54",
    (False, "geojson"): "2d03619cde75fb11272ddd328207bc39c9b990b61d8023879ebe5fa582f08bc6",
    (False, "kml"): "ff6fccc6aefa53659d9a88dcde2f5b8a76c7e4488e4a15257f51c02e04732516",
    (False, "gpx"): "a79b7f0ae3e079ec409a547e9763eafcb87c38076f37b21ff051b1ff617a096a",
}


@pytest.mark.parametrize(("found", "fmt"), sorted(SINGLE_DRONE_EXPORTS))
def test_a_single_drones_exports_are_byte_for_byte_the_one_path_exporters(found, fmt):
    import hashlib

    _plan, trace, _target = scripted_flight(found)
    body = export(trace, fmt)
    assert hashlib.sha256(body).hexdigest() == SINGLE_DRONE_EXPORTS[(found, fmt)]
    assert b"drone" not in body
