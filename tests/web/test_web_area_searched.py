"""The create form's areas searched before: polygons pasted or loaded from a GeoJSON file,
each with its POD or one for all, sent with the preview and the creation, drawn in the
preview, where they lower the prior; a bad POD shown at its field, and nothing created."""

from __future__ import annotations

import json
from pathlib import Path

from area_page import MISSIONS, count, fill_area, open_area_form, pixel
from geo_areas import SEARCHED_EAST, SEARCHED_WEST, area_block
from playwright.sync_api import Page, expect
from web_helpers import Service

from geo.plan import plan_area

UNIFORM = {"lkp-lat": "", "lkp-lon": "", "category": ""}


def regions_file(east_pod: object = 0.8) -> dict:
    """East with a POD of its own, west without (the form's one POD for all applies)."""
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "east ridge", "pod": east_pod},
         "geometry": SEARCHED_EAST},
        {"type": "Feature", "properties": {"name": "west gully"}, "geometry": SEARCHED_WEST},
    ]}


def brightness(rgba: list[int]) -> int:
    return sum(rgba[:3])


def test_searched_areas_lower_the_previewed_prior_inside_them(
        page: Page, service: Service, tmp_path: Path, console_errors: list[str],
        artifacts: Path) -> None:
    before = count(service)
    searched = [{"polygon": SEARCHED_EAST, "pod": 0.8}, {"polygon": SEARCHED_WEST, "pod": 0.5}]
    plain = plan_area(area_block(lkp=None, category=None))
    plan = plan_area(area_block(lkp=None, category=None, searched=searched))
    n = plan.grid.n
    assert plain.grid.n == n
    prior = lambda x, y: plan.prior[y * n + x]  # noqa: E731
    # A cell of each region, and one of the area outside both (the prior's highest there).
    east = next((x, y) for y in range(n) for x in range(n - 1, -1, -1) if plan.mask[y, x])
    west = next((x, y) for y in range(n) for x in range(n) if plan.mask[y, x])
    free = max(((x, y) for y in range(n) for x in range(n) if plan.mask[y, x]),
               key=lambda c: prior(*c))
    assert prior(*east) < prior(*west) < prior(*free)
    centre = lambda c: (c[0] + 0.5, c[1] + 0.5)  # noqa: E731

    open_area_form(page, service)
    fill_area(page, **UNIFORM)
    page.click("#area-preview-button")
    expect(page.locator("#area-preview")).to_have_attribute("data-preview", "drawn")
    flat = {c: pixel(page, "area-preview-prior", n, *centre(c)) for c in (east, west, free)}
    assert flat[east] == flat[west] == flat[free]  # uniform over the area
    assert pixel(page, "area-preview-area", n, *centre(east))[3] == 0  # nothing drawn there

    geojson = tmp_path / "searched.geojson"
    geojson.write_text(json.dumps(regions_file()))
    page.set_input_files("#f-area-searched-file", str(geojson))
    expect(page.locator("#f-area-searched")).to_have_value(geojson.read_text())
    expect(page.locator("#area-preview")).to_have_attribute("data-preview", "stale")
    page.fill("#f-area-searched-pod", "0.5")
    with page.expect_request(lambda r: r.url.endswith("/api/v1/areas/preview")) as sent:
        page.click("#area-preview-button")
    assert sent.value.post_data_json["area"]["searched"] == searched
    expect(page.locator("#area-preview")).to_have_attribute("data-preview", "drawn")
    expect(page.locator("#area-preview-caption")).to_contain_text(
        "2 areas searched before, POD 0.5 to 0.8")
    shaded = {c: pixel(page, "area-preview-prior", n, *centre(c)) for c in (east, west, free)}
    # Paler where the search was better: the east (POD 0.8) palest, the untouched cell darkest.
    assert brightness(shaded[east]) > brightness(shaded[west]) > brightness(shaded[free])
    assert brightness(shaded[east]) > brightness(flat[east])
    # The regions are drawn over the grid, where the service put them.
    assert pixel(page, "area-preview-area", n, *centre(east))[3] > 0
    assert pixel(page, "area-preview-area", n, *centre(free))[3] == 0
    page.locator("#area-preview").screenshot(path=str(artifacts / "area-form-searched.png"))

    # The creation sends them too, and the mission keeps them.
    page.select_option("#f-planner-algorithm", "heuristic")
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith(MISSIONS)) as made:
        page.click("#create-submit")
    assert made.value.post_data_json["area"]["searched"] == searched
    expect(page.locator("#create-result")).to_be_visible()
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    assert service.mission(mission_id)["config"]["area"]["searched_cells"] == \
        plan.record["searched_cells"]
    assert count(service) == before + 1
    assert console_errors == []


def test_a_bad_pod_is_shown_at_its_field_and_nothing_is_created(
        page: Page, service: Service, console_errors: list[str]) -> None:
    before = count(service)
    posted: list[str] = []
    page.on("request", lambda r: posted.append(r.url) if r.method == "POST" else None)
    open_area_form(page, service)
    fill_area(page, **UNIFORM)
    page.fill("#f-area-searched", json.dumps(regions_file()))
    # The form's own POD, out of range: caught on the page, nothing sent.
    page.fill("#f-area-searched-pod", "1.5")
    page.click("#create-submit")
    expect(page.locator("#f-area-searched-pod")).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#f-area-searched-pod-help")).to_contain_text("must be at most 1")
    # A region without a POD of its own, and none for all.
    page.fill("#f-area-searched-pod", "")
    page.click("#area-preview-button")
    expect(page.locator("#f-area-searched-pod-help")).to_contain_text('region 1 (feature 1)')
    expect(page.locator("#f-area-searched-pod-help")).to_contain_text('no "pod"')
    assert posted == []
    # A POD in the file the service refuses: its 422 names area.searched[0].pod, shown at
    # the file's field, on the preview and on the creation.
    page.fill("#f-area-searched", json.dumps(regions_file(east_pod=1.5)))
    page.fill("#f-area-searched-pod", "0.5")
    page.click("#area-preview-button")
    searched_help = page.locator("#f-area-searched-help")
    expect(page.locator("#f-area-searched")).to_have_attribute("aria-invalid", "true")
    expect(searched_help).to_contain_text("area.searched[0].pod")
    expect(page.locator("#area-preview-status")).to_contain_text("area.searched[0].pod")
    expect(page.locator("#f-area-searched-pod")).not_to_have_attribute("aria-invalid", "true")
    page.click("#create-submit")
    expect(page.locator("#create-error")).to_contain_text("area.searched[0].pod")
    expect(page.locator("#f-area-searched")).to_have_attribute("aria-invalid", "true")
    expect(searched_help).to_contain_text("area.searched[0].pod")
    assert len(posted) == 2
    assert count(service) == before
    unexpected = [e for e in console_errors if "status of 422" not in e]
    assert unexpected == []


def test_the_files_shapes_become_regions_one_polygon_each(page: Page, service: Service) -> None:
    """searchedRegions, as the page reads a file: a MultiPolygon's parts are regions of their
    own, a POD written as text is a number, and what is not a polygon is refused by name."""
    page.goto(service.page_url(token=service.token))
    two_parts = {"type": "Feature", "properties": {"pod": "0.4"}, "geometry": {
        "type": "MultiPolygon", "coordinates": [SEARCHED_EAST["coordinates"],
                                                SEARCHED_WEST["coordinates"]]}}
    line = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": SEARCHED_WEST},
        {"type": "Feature", "properties": {},
         "geometry": {"type": "LineString", "coordinates": [[6.86, 45.92], [6.87, 45.93]]}}]}
    many = [{"polygon": SEARCHED_EAST, "pod": 0.1}] * 101
    read = page.evaluate("""async (texts) => {
      const { searchedRegions } = await import('./js/area_form.js');
      return texts.map(([text, pod]) => searchedRegions(text, pod ?? undefined));
    }""", [[json.dumps(two_parts), None], [json.dumps(line), 0.3], [json.dumps(many), None],
           [json.dumps([{"polygon": SEARCHED_EAST, "pod": 0.2}]), 0.9], ["<kml/>", 0.5]])
    assert read[0]["regions"] == [{"polygon": SEARCHED_EAST, "pod": 0.4},
                                  {"polygon": SEARCHED_WEST, "pod": 0.4}]
    assert read[0]["sources"] == ["file", "file"]
    assert read[1]["error"] == "feature 1: a LineString, not a polygon"
    assert read[2]["error"] == "101 regions: the service takes at most 100"
    assert read[3]["regions"] == [{"polygon": SEARCHED_EAST, "pod": 0.2}]  # its own POD kept
    assert "KML" in read[4]["error"]
