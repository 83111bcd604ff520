"""Missions from a search area on the map, against a real uvicorn: created from GeoJSON, KML
or GPX, flown, exported (GeoJSON, KML, GPX) and summarised (HTML, PDF); bad input refused by
name."""

from __future__ import annotations

import json
import math

import gpxpy
import jsonschema
import numpy as np
import pytest
from fastkml import kml
from geo_areas import BOW_TIE, L_SHAPE, area_block, gpx_of, kml_of
from geojson_schema import GEOJSON_SCHEMA, closed_rings
from lxml import html
from pyproj import CRS, Transformer
from service_helpers import FIELD, create, error_of, fly_rest, mission_body, world_for
from shapely.geometry import Polygon, shape
from shapely.ops import unary_union
from summary_pdf import html_tables, pdf_pages, segment_lines

from drone_agent.runner import MissionSpec
from geo.plan import plan_area
from planner.config import MAX_N

PLANNER = {"algorithm": "pomcp", "simulations": 300, "seed": 7}


def area_mission(**changes) -> dict:
    return {"model": {"variant": "field"}, "planner": PLANNER, "area": area_block(**changes)}


def count(api) -> int:
    return len(api.get("/api/v1/missions").json()["missions"])


def test_a_mission_from_an_area_gets_the_areas_grid_prior_field_and_start(api):
    mission = create(api, area_mission())
    plan = plan_area(area_block())
    config = mission["config"]
    assert mission["variant"] == "field" and mission["state"] == "ready"
    assert config["model"]["n"] == plan.grid.n and config["model"]["levels"] == plan.levels
    prior = np.asarray(config["model"]["prior"]).reshape(plan.grid.n, plan.grid.n)
    assert prior[~plan.mask].sum() == 0.0 and prior.sum() == pytest.approx(1.0)
    assert config["field"]["origin_ned_m"] == pytest.approx(plan.field["origin_ned_m"])
    assert config["field"]["altitudes_m"] == pytest.approx(list(plan.altitudes_m))
    assert config["start"] == plan.start  # home's cell, top level
    assert config["area"]["lkp_cell"] == plan.record["lkp_cell"]
    stored = api.get(f"/api/v1/missions/{mission['id']}").json()["config"]
    assert stored["area"] == config["area"]
    belief = api.get(f"/api/v1/missions/{mission['id']}/belief").json()["grid"]
    assert np.allclose(belief, prior)
    # The drone agent reads the config as it reads any field mission's, and launches at home.
    spec = MissionSpec.from_config(stored)
    assert spec.grid.fence.contains_horizontal(0.0, 0.0)
    assert spec.start.to_dict() == plan.start


@pytest.mark.parametrize("source", ["kml", "gpx"])
def test_kml_and_gpx_areas_make_the_same_mission(api, source):
    text = kml_of(L_SHAPE) if source == "kml" else gpx_of(L_SHAPE)
    mission = create(api, area_mission(polygon=None, **{source: text}))
    plan = plan_area(area_block())
    assert mission["config"]["model"]["prior"] == pytest.approx(list(plan.prior))


def test_the_old_way_is_unchanged_and_has_no_place_on_the_map(api):
    mission = create(api, mission_body(FIELD, start={"x": 1, "y": 1, "z": 3}))
    assert mission["config"]["area"] is None
    response = api.get(f"/api/v1/missions/{mission['id']}/export")
    assert response.status_code == 409 and error_of(response)["code"] == "no_area"
    assert api.get(f"/api/v1/missions/{mission['id']}/report").status_code == 409
    pdf = api.get(f"/api/v1/missions/{mission['id']}/report", params={"format": "pdf"})
    assert pdf.status_code == 409 and error_of(pdf)["code"] == "no_area"
    assert mission["id"] in error_of(pdf)["message"]


TOO_LARGE_CELL = 5


@pytest.mark.parametrize(("body", "field", "words"), [
    (area_mission(polygon=BOW_TIE), "area.polygon", "Self-intersection"),
    (area_mission(polygon={"type": "Polygon", "coordinates": []}), "area.polygon.coordinates",
     "empty"),
    (area_mission(cell_m=TOO_LARGE_CELL), "area.cell_m", f"limit of {MAX_N} cells a side"),
    (area_mission(lkp={"lat": 45.9255, "lon": 6.8690}), "area.lkp", "outside the search area"),
    (area_mission(category="astronaut"), "area.category", "hiker"),
    (area_mission(polygon=None, kml="<kml><Polygon>"), "area.kml", "well-formed"),
    (area_mission(polygon=None, gpx="not a gpx file"), "area.gpx", "well-formed"),
    (area_mission(levels=9), "area.levels", "ceiling"),
    (area_mission(searched=[{"polygon": BOW_TIE, "pod": 0.5}]), "area.searched[0].polygon",
     "Self-intersection"),
    (area_mission(searched=[{"polygon": BOW_TIE, "pod": 1.5}]), "area.searched[0].pod", ""),
    ({**area_mission(), "field": {"cell_m": 10}}, "field", "either area or field"),
    ({**area_mission(), "model": {"variant": "field", "n": 9}}, "model.n", "from the area"),
    ({**area_mission(), "model": {"variant": "paper"}}, "model.variant", "field variant"),
    ({**area_mission(), "start": {"x": 40, "y": 0, "z": 1}}, "start.x", ""),
])
def test_bad_areas_are_refused_by_name_and_create_nothing(api, body, field, words):
    before = count(api)
    response = api.post("/api/v1/missions", json=body)
    assert response.status_code == 422, response.text
    error = error_of(response)
    assert error["field"] == field, error
    assert words in error["message"]
    assert count(api) == before


@pytest.fixture(scope="module")
def flown(service):
    """One area mission flown until found over REST, with its exports."""
    with service.client() as api:
        mission = create(api, area_mission())
        target = tuple(mission["config"]["area"]["lkp_cell"])
        world = world_for(mission, seed=5, target=target)
        decisions = fly_rest(api, mission["id"], world, max_steps=1000)
        exports = {fmt: api.get(f"/api/v1/missions/{mission['id']}/export",
                                params={"format": fmt}) for fmt in ("geojson", "kml", "gpx")}
        report = api.get(f"/api/v1/missions/{mission['id']}/report")
        exports["pdf"] = api.get(f"/api/v1/missions/{mission['id']}/report",
                                 params={"format": "pdf"})
    return mission, decisions, exports, report, target


def test_the_flown_mission_exports_valid_geojson_with_every_part(flown):
    mission, decisions, exports, _report, target = flown
    response = exports["geojson"]
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("application/geo+json")
    collection = response.json()
    jsonschema.Draft202012Validator(GEOJSON_SCHEMA).validate(collection)
    assert closed_rings(collection)
    by_kind: dict[str, list] = {}
    for feature in collection["features"]:
        by_kind.setdefault(feature["properties"]["kind"], []).append(feature)
    assert decisions[-1]["state"] == "found"
    found = by_kind["found"][0]["properties"]
    assert (found["x"], found["y"]) == target
    looks = by_kind["look"]
    assert len(looks) == sum(1 for d in decisions if d["action"] == "look")
    assert all(0.0 < f["properties"]["pod"] <= 1.0 for f in by_kind["searched"])
    probabilities = [f["properties"]["probability"] for f in by_kind["belief"]]
    assert sum(probabilities) == pytest.approx(1.0, abs=1e-6)
    path = by_kind["path"][0]
    assert len(path["geometry"]["coordinates"]) == len(decisions)


def test_the_export_gives_back_the_outline_within_one_cell(flown):
    mission, _decisions, exports, _report, _target = flown
    collection = exports["geojson"].json()
    cells = unary_union([shape(f["geometry"]) for f in collection["features"]
                         if f["properties"]["kind"] == "belief" and f["properties"]["in_area"]])
    outline = shape(next(f["geometry"] for f in collection["features"]
                         if f["properties"]["kind"] == "area"))
    # Measured in UTM 32N, a projection the service does not use.
    to_utm = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(32632),
                                  always_xy=True).transform
    import shapely

    def metres(geometry):
        return shapely.transform(geometry, to_utm, interleaved=False)

    cell_m = mission["config"]["area"]["cell_m"]
    assert metres(cells).hausdorff_distance(metres(Polygon(L_SHAPE))) <= cell_m * math.sqrt(2)
    assert metres(outline).hausdorff_distance(metres(Polygon(L_SHAPE))) < 0.01


def test_the_kml_export_reads_back_with_fastkml(flown):
    mission, decisions, exports, _report, _target = flown
    response = exports["kml"]
    assert response.status_code == 200
    assert "kml" in response.headers["content-type"]
    document = kml.KML.from_string(response.content).features[0]
    folders = {folder.name: folder.features for folder in document.features}
    assert len(folders["belief"]) >= mission["config"]["area"]["cells_in_area"]
    assert len(folders["look"]) == sum(1 for d in decisions if d["action"] == "look")
    assert folders["found"][0].geometry.geom_type == "Point"


def test_the_gpx_export_reads_back_with_gpxpy(flown):
    _mission, decisions, exports, _report, _target = flown
    response = exports["gpx"]
    assert response.status_code == 200
    gpx = gpxpy.parse(response.text)
    path = next(t for t in gpx.tracks if t.name == "flown path")
    assert len(path.segments[0].points) == len(decisions)
    assert [w.type for w in gpx.waypoints].count("found") == 1


def test_the_report_is_a_self_contained_page(flown):
    mission, decisions, _exports, report, _target = flown
    assert report.status_code == 200 and report.headers["content-type"].startswith("text/html")
    tree = html.fromstring(report.text)
    assert len(tree.xpath("//svg")) == 3
    assert not tree.xpath("//script|//link|//img|//iframe")
    rows = {r.xpath("string(th)"): r.xpath("string(td)")
            for r in tree.xpath("//table[@class='summary']//tr")}
    assert rows["mission"] == mission["id"] and rows["state"] == "found"
    assert rows["steps"] == str(len(decisions))


def test_the_pdf_report_is_a_download_that_says_what_the_page_says(flown):
    mission, decisions, exports, report, _target = flown
    response = exports["pdf"]
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/pdf"
    assert response.headers["content-disposition"] == (
        f'attachment; filename="mission-{mission["id"]}-report.pdf"')
    facts, segments = html_tables(report.text)
    reader, pages = pdf_pages(response.content)
    assert len(pages) == 4  # the service has the belief: its map is the last page
    assert reader.metadata.title == f"Search summary: mission {mission['id']}"
    assert facts["outcome"] == f"found at step {len(decisions) - 1}"
    assert all(f"outcome: {facts['outcome']}" in text for text in pages)
    lines = pages[1].splitlines()
    assert f"mission {mission['id']}" in lines and f"steps {len(decisions)}" in lines
    assert f"probability of success {facts['probability of success']}" in lines
    assert segments and segment_lines(pages[2]) == [" ".join(row) for row in segments]


@pytest.mark.parametrize(("route", "bad"), [("export", "shp"), ("report", "docx"),
                                            ("report", "geojson")])
def test_an_unknown_format_is_refused_by_name(api, flown, route, bad):
    mission = flown[0]
    response = api.get(f"/api/v1/missions/{mission['id']}/{route}", params={"format": bad})
    assert response.status_code == 422 and error_of(response)["field"] == "format"


def test_an_area_mission_survives_a_restart_with_its_map(make_service):
    first = make_service().start()
    with first.client() as api:
        mission = create(api, area_mission())
        before = api.get(f"/api/v1/missions/{mission['id']}/export").json()
    first.kill()
    second = make_service().start()
    with second.client() as api:
        after = api.get(f"/api/v1/missions/{mission['id']}/export")
        assert after.status_code == 200, after.text
        assert json.dumps(after.json(), sort_keys=True) == json.dumps(before, sort_keys=True)
    second.stop()


def test_the_command_line_makes_the_report_and_exports_from_the_log(api, flown, tmp_path,
                                                                     capsys):
    from uav_search.cli import main

    mission = flown[0]
    log = tmp_path / "mission.jsonl"
    log.write_bytes(api.get(f"/api/v1/missions/{mission['id']}/log").content)
    page = tmp_path / "report.html"
    assert main(["search-report", str(log), "-o", str(page)]) == 0
    tree = html.fromstring(page.read_text())
    rows = {r.xpath("string(th)"): r.xpath("string(td)")
            for r in tree.xpath("//table[@class='summary']//tr")}
    served = html.fromstring(flown[3].text)
    served_rows = {r.xpath("string(th)"): r.xpath("string(td)")
                   for r in served.xpath("//table[@class='summary']//tr")}
    for key in ("mission", "state", "steps", "looks", "probability of success", "found"):
        assert rows[key] == served_rows[key], key
    assert main(["search-report", str(log), "--format", "gpx", "-o",
                 str(tmp_path / "m.gpx")]) == 0
    assert len(gpxpy.parse((tmp_path / "m.gpx").read_text()).waypoints) >= 3
    capsys.readouterr()
    broken = tmp_path / "broken.jsonl"
    broken.write_text('{"type": "step"}\nnot json\n')
    assert main(["search-report", str(broken)]) == 2
    assert "broken.jsonl:2: not JSON" in capsys.readouterr().err


def test_the_command_line_makes_the_pdf_from_the_log(api, flown, tmp_path, capsys):
    from geo.commands import read_log
    from geo.trace import MissionTrace
    from uav_search.cli import main

    mission, decisions, exports, report, _target = flown
    log = tmp_path / "mission.jsonl"
    log.write_bytes(api.get(f"/api/v1/missions/{mission['id']}/log").content)
    inferred, chosen = tmp_path / "summary.pdf", tmp_path / "summary.out"
    assert main(["search-report", str(log), "-o", str(inferred)]) == 0  # from the suffix
    assert main(["search-report", str(log), "--format", "pdf", "-o", str(chosen)]) == 0
    facts, segments = html_tables(report.text)
    served = pdf_pages(exports["pdf"].content)[1]
    for path in (inferred, chosen):
        _reader, pages = pdf_pages(path.read_bytes())
        assert len(pages) == 3  # a log has no belief: no belief page
        lines = pages[1].splitlines()
        for key in ("mission", "state", "outcome", "steps", "looks", "probability of success",
                    "found"):
            assert f"{key} {facts[key]}" in lines, key
        assert segment_lines(pages[2]) == segment_lines(served[2]) == [
            " ".join(row) for row in segments]
    # The chart's figures are the service's own step stats, recomputed from the log.
    mission_line, steps, end = read_log(log)
    trace = MissionTrace(mission["id"], end["state"], mission_line["config"], steps)
    last = next(d["stats"] for d in reversed(decisions) if "p_success" in d["stats"])
    assert trace.effort_over_time()[-1][2:] == pytest.approx(
        (last["p_success"], last["p_in_searched_area"]), abs=1e-9)


def test_the_command_line_refuses_a_pdf_as_it_refuses_the_page(api, tmp_path, capsys):
    from uav_search.cli import main

    old_way = create(api, mission_body(FIELD, start={"x": 1, "y": 1, "z": 3}))
    log = tmp_path / "old.jsonl"
    log.write_bytes(api.get(f"/api/v1/missions/{old_way['id']}/log").content)
    capsys.readouterr()
    errors = {}
    for fmt in ("html", "pdf"):
        out = tmp_path / f"old.{fmt}"
        assert main(["search-report", str(log), "--format", fmt, "-o", str(out)]) == 2
        errors[fmt] = capsys.readouterr().err
        assert not out.exists()
    assert errors["pdf"] == errors["html"] and "not created from an area" in errors["pdf"]
    with pytest.raises(SystemExit) as stopped:
        main(["search-report", str(log), "--format", "docx"])
    assert stopped.value.code == 2 and "invalid choice: 'docx'" in capsys.readouterr().err


def test_an_area_preview_shows_the_prior_and_creates_nothing(api):
    before = count(api)
    response = api.post("/api/v1/areas/preview", json={"area": area_block()})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("application/geo+json")
    collection = response.json()
    jsonschema.Draft202012Validator(GEOJSON_SCHEMA).validate(collection)
    cells = {(f["properties"]["x"], f["properties"]["y"]): f["properties"]["prior"]
             for f in collection["features"] if f["properties"]["kind"] == "prior"}
    kinds = {f["properties"]["kind"] for f in collection["features"]}
    assert {"area", "home", "lkp", "ring", "prior"} <= kinds
    assert sum(cells.values()) == pytest.approx(1.0)
    assert count(api) == before
    mission = create(api, area_mission())
    n = mission["config"]["model"]["n"]
    prior = mission["config"]["model"]["prior"]
    assert collection["properties"]["n"] == n
    assert collection["properties"]["field"] == mission["config"]["field"]
    # What the page draws the preview from: the mission's own record and prior.
    assert collection["properties"]["area"] == mission["config"]["area"]
    assert collection["properties"]["prior"] == pytest.approx(prior)
    for (x, y), value in cells.items():
        assert prior[y * n + x] == pytest.approx(value)
    assert sum(prior) - sum(cells.values()) == pytest.approx(0.0, abs=1e-12)
    for changes, field in (({"polygon": BOW_TIE}, "area.polygon"),
                           ({"category": "astronaut"}, "area.category")):
        bad = api.post("/api/v1/areas/preview", json={"area": area_block(**changes)})
        assert bad.status_code == 422 and error_of(bad)["field"] == field
    assert api.post("/api/v1/areas/preview", json={"area": area_block()},
                    headers={"Authorization": "Bearer wrong"}).status_code == 401
