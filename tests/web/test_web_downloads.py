"""The search manager's files from the page: the search summary (PDF, HTML) and the exports
(GeoJSON, KML, GPX) of a mission created from an area, fetched with the operator token and
saved under the service's names; a mission without an area says why it has none; a refusal
is shown on the page."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gpxpy
import jsonschema
from fastkml import kml
from geo_areas import area_block
from geojson_schema import GEOJSON_SCHEMA, closed_rings
from playwright.sync_api import Page, expect
from summary_pdf import html_tables, pdf_pages
from web_helpers import Flight, Service

from planner.config import ModelConfig
from planner.world import SearchWorld

STEPS = 8
REFUSALS = ("status of 409", "status of 503")


def flown_area_mission(service: Service) -> Flight:
    """A mission from the L-shaped area, flown a few steps towards a target at the LKP."""
    created = service.create({"variant": "field"}, {"algorithm": "heuristic"}, area=area_block())
    config = created["config"]
    world = SearchWorld(ModelConfig.from_dict(config["model"]), seed=3, start=config["start"],
                        target=tuple(config["area"]["lkp_cell"]))
    flight = Flight(service, created, world)
    flight.fly(STEPS)
    return flight


def download(page: Page, key: str) -> tuple[str, bytes, dict[str, Any]]:
    """Press a download button: the file's suggested name, its bytes, the request's headers."""
    with page.expect_request(lambda r: "/export" in r.url or "/report" in r.url) as sent, \
            page.expect_download() as saved:
        page.click(f"#download-{key}")
    return (saved.value.suggested_filename, Path(saved.value.path()).read_bytes(),
            sent.value.headers)


def test_the_summary_and_the_exports_download_with_the_services_names(
        page: Page, service: Service, console_errors: list[str], artifacts: Path) -> None:
    flight = flown_area_mission(service)
    mission_id = flight.mission_id
    page.goto(service.page_url(token=service.token, mission_id=mission_id))
    expect(page.locator("#downloads")).to_have_attribute("data-area", "area")
    expect(page.locator("#downloads-reason")).to_be_hidden()
    page.locator("#downloads").screenshot(path=str(artifacts / "downloads.png"))

    name, body, headers = download(page, "report-pdf")
    assert name == f"mission-{mission_id}-report.pdf"
    assert headers["authorization"] == f"Bearer {service.token}"
    assert body.startswith(b"%PDF")
    _reader, texts = pdf_pages(body)
    assert mission_id in "\n".join(texts)
    expect(page.locator("#downloads-status")).to_contain_text(name)

    name, body, _headers = download(page, "report-html")
    assert name == f"mission-{mission_id}-report.html"
    facts, segments = html_tables(body.decode())
    assert mission_id in body.decode() and facts and segments

    name, body, _headers = download(page, "geojson")
    assert name == f"mission-{mission_id}.geojson"
    collection = json.loads(body)
    jsonschema.validate(collection, GEOJSON_SCHEMA)
    assert closed_rings(collection)
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    # A look is on the map once its answer is reported: the last decision's is not yet.
    looks = sum(1 for d in flight.decisions[:-1] if d["action"] == "look")
    assert {"area", "home", "lkp", "path", "belief"} <= set(kinds)
    assert kinds.count("look") == looks
    # The page saves what the service sent, byte for byte.
    assert body == service.client.get(f"/api/v1/missions/{mission_id}/export").content

    name, body, _headers = download(page, "kml")
    assert name == f"mission-{mission_id}.kml"
    document = kml.KML.from_string(body).features[0]
    folders = {folder.name: folder.features for folder in document.features}
    assert len(folders["look"]) == looks and len(folders["area"]) == 1

    name, body, _headers = download(page, "gpx")
    assert name == f"mission-{mission_id}.gpx"
    gpx = gpxpy.parse(body.decode())
    assert [w.type for w in gpx.waypoints].count("look") == looks
    assert body == service.client.get(f"/api/v1/missions/{mission_id}/export",
                                      params={"format": "gpx"}).content
    assert console_errors == []


def test_a_mission_without_an_area_says_why_it_has_no_files(
        page: Page, service: Service, console_errors: list[str]) -> None:
    plain = service.create({"variant": "field", "n": 6, "levels": 3}, {"algorithm": "heuristic"})
    asked: list[str] = []
    page.on("request", lambda r: asked.append(r.url) if "/export" in r.url or "/report" in r.url
            else None)
    page.goto(service.page_url(token=service.token, mission_id=plain["id"]))
    expect(page.locator("#mission-state")).to_have_text("ready")
    expect(page.locator("#downloads")).to_have_attribute("data-area", "none")
    reason = page.locator("#downloads-reason")
    expect(reason).to_be_visible()
    expect(reason).to_contain_text("6 × 6 cells")
    expect(reason).to_contain_text("not from an area on the map")
    for key in ("report-pdf", "report-html", "geojson", "kml", "gpx"):
        expect(page.locator(f"#download-{key}")).to_be_disabled()
    # The service agrees: it has no files for this mission.
    assert service.client.get(f"/api/v1/missions/{plain['id']}/export").status_code == 409
    # Choosing an area mission then offers them, and says nothing against it.
    area = service.create({"variant": "field"}, {"algorithm": "heuristic"}, area=area_block())
    page.goto(service.page_url(token=service.token, mission_id=area["id"]))
    expect(page.locator("#downloads")).to_have_attribute("data-area", "area")
    expect(page.locator("#download-kml")).to_be_enabled()
    expect(reason).to_be_hidden()
    assert asked == []
    assert console_errors == []


def test_a_refusal_is_shown_on_the_page_and_the_button_comes_back(
        page: Page, service: Service, console_errors: list[str]) -> None:
    area = service.create({"variant": "field"}, {"algorithm": "heuristic"}, area=area_block())
    plain = service.create({"variant": "field", "n": 6, "levels": 3}, {"algorithm": "heuristic"})
    page.goto(service.page_url(token=service.token, mission_id=area["id"]))
    expect(page.locator("#download-report-pdf")).to_be_enabled()
    status = page.locator("#downloads-status")
    # The service's own 409: the request sent on to a mission without an area.
    elsewhere = f"{service.base_url}/api/v1/missions/{plain['id']}/report?format=pdf"
    page.route("**/report?format=pdf", lambda route: route.continue_(url=elsewhere))
    with page.expect_response(lambda r: r.url == elsewhere) as answered:
        page.click("#download-report-pdf")
    assert answered.value.status == 409
    expect(status).to_have_attribute("data-kind", "error")
    expect(status).to_contain_text("(409)")
    expect(status).to_contain_text(f"mission {plain['id']} was not created from an area")
    expect(page.locator("#download-report-pdf")).to_be_enabled()
    # A service in trouble: its 503, with its message, not swallowed.
    page.route("**/export?format=kml", lambda route: route.fulfill(
        status=503, content_type="application/json",
        body=json.dumps({"error": {"code": "shutting_down", "message": "the service is stopping",
                                   "field": None}})))
    page.click("#download-kml")
    expect(status).to_contain_text("The KML export could not be downloaded (503): the service is stopping")
    expect(page.locator("#download-kml")).to_be_enabled()
    # And the next download that works says so instead.
    with page.expect_download() as saved:
        page.click("#download-geojson")
    expect(status).to_have_attribute("data-kind", "ok")
    expect(status).to_contain_text(saved.value.suggested_filename)
    # The name is the one the service gives, whatever it is.
    def renamed(route: Any) -> None:
        answer = route.fetch()
        route.fulfill(response=answer, headers={
            **answer.headers, "content-disposition": 'attachment; filename="ridge-search.gpx"'})

    page.route("**/export?format=gpx", renamed)
    with page.expect_download() as saved:
        page.click("#download-gpx")
    assert saved.value.suggested_filename == "ridge-search.gpx"
    unexpected = [e for e in console_errors if not any(r in e for r in REFUSALS)]
    assert unexpected == []


def test_the_file_name_is_read_from_the_header_and_never_a_path(page: Page,
                                                                service: Service) -> None:
    page.goto(service.page_url(token=service.token))
    names = page.evaluate("""async (headers) => {
      const { dispositionFilename } = await import('./js/api.js');
      return headers.map(dispositionFilename);
    }""", ['attachment; filename="mission-a1-report.pdf"',
           "inline; filename=mission-a1.kml",
           "attachment; filename=\"x.gpx\"; filename*=UTF-8''Gr%C3%BCnhorn%20search.gpx",
           'attachment; filename="../../etc/passwd"',
           "attachment", None])
    assert names == ["mission-a1-report.pdf", "mission-a1.kml", "Grünhorn search.gpx",
                     "passwd", None, None]
