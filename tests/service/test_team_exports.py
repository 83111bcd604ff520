"""A team mission from an area, flown over REST with each drone's token, exported (GeoJSON,
KML, GPX) and summarised (HTML, PDF): one path per drone, and the summary's probability of
success the one the service reported in the last step's stats."""

from __future__ import annotations

import json

import gpxpy
import jsonschema
import pytest
from fastkml import kml
from geo_areas import area_block
from geojson_schema import GEOJSON_SCHEMA, closed_rings
from lxml import html
from summary_pdf import html_tables, pdf_pages
from team_helpers import TeamFlight, TeamSim

from geo.commands import read_log
from geo.trace import DRONE_COLOURS, MissionTrace

DRONES = 2
# The target walks: the team's count (p_target_move / k per drone step) differs from a
# single drone's.
MODEL = {"variant": "field", "p_target_move": 0.05, "max_steps": 60}


@pytest.fixture(scope="module")
def team_flown(service, tmp_path_factory):
    """Two drones over the L-shaped area, in turn at different paces, until the service
    ends the mission; its exports, summary and log."""
    with service.client() as api:
        response = api.post("/api/v1/missions", json={
            "model": MODEL, "planner": {"simulations": 60, "seed": 3},
            "area": area_block(), "team": {"drones": DRONES}})
        assert response.status_code == 201, response.text
        mission = response.json()
        config = mission["config"]
        starts = [[c["x"], c["y"], c["z"]] for c in config["team"]["starts"]]
        sim = TeamSim({**config["model"], "levels": config["model"]["levels"]}, starts,
                      target=tuple(config["area"]["lkp_cell"]), seed=2)
        with service.client(token=None) as drone_client:
            flight = TeamFlight(drone_client, mission, sim)
            flight.fly([0, 1, 1], 400)
        assert all(flight.done)
        base = f"/api/v1/missions/{mission['id']}"
        got = {fmt: api.get(f"{base}/export", params={"format": fmt})
               for fmt in ("geojson", "kml", "gpx")}
        got["html"] = api.get(f"{base}/report")
        got["pdf"] = api.get(f"{base}/report", params={"format": "pdf"})
        assert all(r.status_code == 200 for r in got.values()), {
            k: r.text[:200] for k, r in got.items() if r.status_code != 200}
        log = tmp_path_factory.mktemp("team-log") / "mission.jsonl"
        log.write_bytes(api.get(f"{base}/log").content)
    return mission, flight, got, log


def reported_cells(steps, drone):
    return [tuple(s["observation"][k] for k in "xyz") for s in steps
            if s.get("drone") == drone and "z" in s["observation"]]


def test_the_team_flew_a_walking_target_and_found_it(team_flown):
    mission, flight, _got, _log = team_flown
    assert mission["config"]["model"]["p_target_move"] == MODEL["p_target_move"]
    assert {d["drone"] for d in flight.decisions} == set(range(DRONES))
    assert flight.decisions[-1]["state"] == "found"  # seeded: the planner's and the world's


def test_the_summarys_final_pos_is_the_last_steps_stats(team_flown):
    mission, flight, got, log = team_flown
    mission_line, steps, end = read_log(log)
    assert [s["drone"] for s in steps] == [d["drone"] for d in flight.decisions]
    trace = MissionTrace(mission["id"], end["state"], mission_line["config"], steps)
    last = flight.decisions[-1]["stats"]
    series = trace.effort_over_time()
    assert series[-1][2:] == pytest.approx((last["p_success"], last["p_in_searched_area"]),
                                           abs=1e-12)
    assert 0.0 < last["p_success"] < 1.0
    # Every step's figures, not only the last: the summary's chart is the stats' series.
    assert [p for _seq, _at, p, _in in series[1:]] == pytest.approx(
        [d["stats"]["p_success"] for d in flight.decisions], abs=1e-12)
    facts, _segments = html_tables(got["html"].text)
    assert facts["probability of success"] == f"{last['p_success']:.3f}"


def test_the_geojson_export_has_a_path_and_looks_per_drone(team_flown):
    _mission, _flight, got, log = team_flown
    collection = got["geojson"].json()
    jsonschema.Draft202012Validator(GEOJSON_SCHEMA).validate(collection)
    assert closed_rings(collection)
    _line, steps, _end = read_log(log)
    paths = [f for f in collection["features"] if f["properties"]["kind"] == "path"]
    assert [p["properties"]["drone"] for p in paths] == list(range(DRONES))
    for path in paths:
        cells = reported_cells(steps, path["properties"]["drone"])
        assert path["properties"]["levels"] == [z for *_xy, z in cells]
        assert len(path["geometry"]["coordinates"]) == len(cells)
    looks = [f["properties"] for f in collection["features"] if f["properties"]["kind"] == "look"]
    assert sorted((look["drone"], look["seq"]) for look in looks) == sorted(
        (s["drone"], s["seq"]) for s in steps
        if s["seq"] > 0 and s["observation"].get("detection") is not None)


def test_the_kml_and_gpx_exports_read_back_per_drone(team_flown):
    _mission, _flight, got, log = team_flown
    _line, steps, _end = read_log(log)
    document = kml.KML.from_string(got["kml"].content).features[0]
    folders = {folder.name: folder.features for folder in document.features}
    assert [p.name for p in folders["path"]] == [f"drone {i} path" for i in range(DRONES)]
    gpx = gpxpy.parse(got["gpx"].text)
    tracks = {t.name: t for t in gpx.tracks}
    for drone in range(DRONES):
        points = tracks[f"flown path, drone {drone}"].segments[0].points
        assert len(points) == len(reported_cells(steps, drone))


def test_the_summary_names_each_drone_in_its_colour(team_flown):
    mission, flight, got, _log = team_flown
    tree = html.fromstring(got["html"].text)
    strokes = [line.get("stroke") for line in tree.xpath("(//svg)[1]//polyline[@data-drone]")]
    assert strokes == list(DRONE_COLOURS[:DRONES])
    facts, _segments = html_tables(got["html"].text)
    last = flight.decisions[-1]
    for drone in range(DRONES):
        steps = sum(d["drone"] == drone for d in flight.decisions)
        assert facts[f"drone {drone}"].startswith(f"{steps} steps, ")
    assert facts["outcome"] == f"found by drone {last['drone']} at its step {last['seq']}"
    assert facts[f"drone {last['drone']}"].endswith("; found the target")
    others = [i for i in range(DRONES) if i != last["drone"]]
    assert all(facts[f"drone {i}"].endswith("; did not find it") for i in others)
    _reader, pages = pdf_pages(got["pdf"].content)
    lines = pages[1].splitlines()
    for label in ["outcome", "probability of success",
                  *(f"drone {i}" for i in range(DRONES))]:
        assert f"{label} {facts[label]}" in lines, label
    assert all(f"drone {i}" in pages[0] for i in range(DRONES))


def test_the_command_line_exports_the_team_from_its_log(team_flown, tmp_path):
    from uav_search.cli import main

    _mission, _flight, got, log = team_flown
    out = tmp_path / "team.geojson"
    assert main(["search-report", str(log), "-o", str(out)]) == 0
    from_log = json.loads(out.read_text())

    def paths(collection):
        return [f for f in collection["features"] if f["properties"]["kind"] == "path"]

    assert paths(from_log) == paths(got["geojson"].json())
