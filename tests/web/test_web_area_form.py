"""The create form's search area: a polygon pasted or loaded from a file, its prior previewed
before anything is created, the service's 422 shown at the field it names, a mission created
from the area; and the offline map tiles under the grid."""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

import pytest
from geo_areas import BOW_TIE, HOME, L_SHAPE, LKP, POLYGON, area_block, gpx_of, kml_of
from playwright.sync_api import Page, expect
from pyproj import Transformer
from web_helpers import OPERATOR_TOKEN, Service, free_port, running_service

from geo.plan import plan_area

# A canvas pixel at grid point (u, v) (grid units: cells from the corner of cell (0, 0)),
# in the layout field_view.gridLayout gives (margins 26 left, 8 top, 8 right, 22 bottom).
PIXEL = """([id, n, u, v]) => {
  const canvas = document.getElementById(id);
  const ratio = canvas.width / canvas.clientWidth;
  const size = Math.min(canvas.clientWidth - 34, canvas.clientHeight - 30);
  const cell = size / n;
  const px = (26 + u * cell) * ratio;
  const py = (8 + (n - v) * cell) * ratio;
  return Array.from(canvas.getContext('2d').getImageData(Math.round(px), Math.round(py), 1, 1).data);
}"""
MISSIONS = "/api/v1/missions"
# Tiles at one zoom level only, so that the page draws that level: about 1.2 km of Web
# Mercator (850 m of ground here) a tile, a few tiles over the 800 m area.
ZOOM = 15
HALF_WORLD_M = math.pi * 6378137.0
TO_MERCATOR = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)


def count(service: Service) -> int:
    return len(service.client.get(MISSIONS).json()["missions"])


def open_area_form(page: Page, service: Service) -> None:
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    page.locator("#create-details").evaluate("d => { d.open = true; }")
    page.select_option("#f-area-mode", "area")
    expect(page.locator("#f-area-polygon")).to_be_visible()


def fill_area(page: Page, **changes: str) -> None:
    """The L-shaped area of the geo tests, a hiker last seen inside it; `changes` by field."""
    values = {"polygon": json.dumps(POLYGON), "cell_m": "50", "home-lat": str(HOME["lat"]),
              "home-lon": str(HOME["lon"]), "lkp-lat": str(LKP["lat"]),
              "lkp-lon": str(LKP["lon"]), "category": "hiker", **changes}
    for name, value in values.items():
        if name == "category":
            page.select_option(f"#f-area-{name}", value)
        else:
            page.fill(f"#f-area-{name}", value)


def pixel(page: Page, canvas: str, n: int, u: float, v: float) -> list[int]:
    return page.evaluate(PIXEL, [canvas, n, u, v])


def test_the_form_previews_the_prior_and_creates_nothing(page: Page, service: Service,
                                                          console_errors: list[str],
                                                          artifacts: Path) -> None:
    before = count(service)
    open_area_form(page, service)
    # The fields the area replaces are not asked for.
    expect(page.locator("#f-model-n")).to_be_hidden()
    expect(page.locator("#f-field-origin_ned_m")).to_be_hidden()
    # Dementia's first ring (300 m) is inside the 800 m area: the prior is not flat there.
    fill_area(page, category="dementia")
    page.click("#area-preview-button")
    figure = page.locator("#area-preview")
    expect(figure).to_have_attribute("data-preview", "drawn")
    plan = plan_area(area_block(category="dementia"))
    n = plan.grid.n
    assert figure.get_attribute("data-n") == str(n)
    expect(page.locator("#area-preview-caption")).to_contain_text(f"{n} × {n} cells of 50 m")
    expect(page.locator("#area-preview-caption")).to_contain_text("dementia rings 25% 300 m")
    # The heat map is the service's prior: the LKP's cell darker than a cell far from it
    # in the area, and the palest colour outside the area (prior 0), under the veil.
    lkp_x, lkp_y = plan.record["lkp_cell"]
    far = max(((x, y) for y in range(n) for x in range(n) if plan.mask[y, x]),
              key=lambda c: math.hypot(c[0] - lkp_x, c[1] - lkp_y))
    near = pixel(page, "area-preview-prior", n, lkp_x + 0.5, lkp_y + 0.5)
    away = pixel(page, "area-preview-prior", n, far[0] + 0.5, far[1] + 0.5)
    assert plan.prior[lkp_y * n + lkp_x] > plan.prior[far[1] * n + far[0]]
    assert sum(near[:3]) < sum(away[:3]), (near, away)
    outside = (12, 12)
    assert not plan.mask[outside[1], outside[0]]
    assert pixel(page, "area-preview-prior", n, 12.5, 12.5)[:3] == [255, 255, 236]
    assert pixel(page, "area-preview-area", n, 12.5, 12.5)[3] > 0  # veiled
    assert pixel(page, "area-preview-area", n, *plan.record["lkp_cells"])[3] > 0  # its cross
    page.locator("#area-preview").screenshot(path=str(artifacts / "area-form-preview.png"))
    page.locator("#area-fields").screenshot(path=str(artifacts / "area-form.png"))
    expect(page.locator("#f-start-x-help")).to_have_text("blank: home's cell")
    # A change after the preview says the preview is out of date.
    page.fill("#f-area-cell_m", "40")
    expect(figure).to_have_attribute("data-preview", "stale")
    assert count(service) == before
    assert console_errors == []


def test_an_area_file_is_read_in_the_browser(page: Page, service: Service, tmp_path: Path,
                                             console_errors: list[str]) -> None:
    area_file = tmp_path / "search-area.kml"
    area_file.write_text(kml_of(L_SHAPE))
    trail = tmp_path / "trail.gpx"
    trail.write_text(gpx_of([[6.8605, 45.9205], [6.8690, 45.9235]]))
    open_area_form(page, service)
    fill_area(page, polygon="")
    page.set_input_files("#f-area-polygon-file", str(area_file))
    expect(page.locator("#f-area-polygon")).to_have_value(area_file.read_text())
    expect(page.locator("#f-area-polygon-help")).to_contain_text("search-area.kml")
    page.set_input_files("#f-area-corridor-file", str(trail))
    page.fill("#f-area-corridor-halfwidth_m", "60")
    page.fill("#f-area-floor", "0.05")
    with page.expect_request(lambda r: r.url.endswith("/api/v1/areas/preview")) as sent:
        page.click("#area-preview-button")
    area = sent.value.post_data_json["area"]
    assert area["kml"] == area_file.read_text() and "polygon" not in area
    assert area["corridor"] == {"gpx": trail.read_text(), "halfwidth_m": 60}
    assert area["floor"] == 0.05
    expect(page.locator("#area-preview")).to_have_attribute("data-preview", "drawn")
    assert console_errors == []


def test_a_422_is_shown_at_the_field_it_names_and_nothing_is_created(
        page: Page, service: Service, console_errors: list[str]) -> None:
    before = count(service)
    open_area_form(page, service)
    # The preview: a polygon that crosses itself.
    fill_area(page, polygon=json.dumps(BOW_TIE), **{"lkp-lat": "", "lkp-lon": ""},
              category="")
    page.click("#area-preview-button")
    expect(page.locator("#f-area-polygon")).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#f-area-polygon-help")).to_contain_text("Self-intersection")
    expect(page.locator("#area-preview-status")).to_contain_text("area.polygon")
    expect(page.locator("#area-preview")).to_be_hidden()
    # Create: a last known point outside the area, which only the service can tell.
    fill_area(page, **{"lkp-lat": "45.9250", "lkp-lon": "6.8690"})
    page.click("#create-submit")
    expect(page.locator("#f-area-lkp-lat")).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#f-area-lkp-lat-help")).to_contain_text("outside the search area")
    expect(page.locator("#create-error")).to_contain_text("area.lkp")
    # The polygon's mark went with the new attempt.
    expect(page.locator("#f-area-polygon")).not_to_have_attribute("aria-invalid", "true")
    # Caught on the page: a category without a last known point.
    fill_area(page, **{"lkp-lat": "", "lkp-lon": ""})
    page.click("#create-submit")
    expect(page.locator("#f-area-lkp-lat-help")).to_contain_text("give one")
    assert count(service) == before
    unexpected = [e for e in console_errors if "status of 422" not in e]
    assert unexpected == []


def test_a_mission_is_created_from_an_area(page: Page, service: Service,
                                           console_errors: list[str]) -> None:
    open_area_form(page, service)
    page.select_option("#f-planner-algorithm", "heuristic")
    fill_area(page)
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith(MISSIONS)) as sent:
        page.click("#create-submit")
    body = sent.value.post_data_json
    assert "field" not in body and not {"n", "levels", "prior"} & set(body["model"])
    assert body["area"] == area_block(heading_deg=0)
    expect(page.locator("#create-result")).to_be_visible()
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    assert mission_id
    config = service.mission(mission_id)["config"]
    plan = plan_area(area_block())
    assert config["area"] == plan.record
    assert config["model"]["prior"] == pytest.approx(list(plan.prior))
    assert config["start"] == plan.start
    expect(page.locator("#area-layer")).to_have_attribute("data-area", "drawn")
    assert console_errors == []


# -- map tiles from the service's folder ----------------------------------------------------


def png(rgb: tuple[int, int, int], size: int = 256) -> bytes:
    """A solid PNG, written by hand."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    row = b"\x00" + bytes(rgb) * size
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(row * size)) + chunk(b"IEND", b""))


def colour_of(x: int, y: int) -> tuple[int, int, int]:
    """Each tile its own colour: neighbours differ by 80 in red or in green."""
    return (40 + 80 * (x % 3), 40 + 80 * (y % 3), 200)


def tile_of(lon: float, lat: float) -> tuple[tuple[int, int], float]:
    """The XYZ tile at ZOOM holding a point, and how far the point is from the tile's edge
    (a share of the tile's side), computed here with pyproj, not as the page does."""
    mx, my = TO_MERCATOR.transform(lon, lat)
    span = 2 * HALF_WORLD_M / 2**ZOOM
    fx, fy = (mx + HALF_WORLD_M) / span, (HALF_WORLD_M - my) / span
    margin = min(fx % 1, 1 - fx % 1, fy % 1, 1 - fy % 1)
    return (math.floor(fx), math.floor(fy)), margin


@pytest.fixture(scope="module")
def tiles_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """A service with a tile folder covering the area's grid at ZOOM, and a tile more
    around it (the tests turn the grid)."""
    root = tmp_path_factory.mktemp("tiles-web")
    plan = plan_area(area_block())
    n = plan.grid.n
    corners = [plan.grid.frame.to_lonlat(*plan.grid.grid_to_local(u * plan.grid.cell_m,
                                                                    v * plan.grid.cell_m))
               for u in (0, n) for v in (0, n)]
    xs, ys = zip(*(tile_of(float(lon), float(lat))[0] for lon, lat in corners), strict=True)
    for x in range(min(xs) - 1, max(xs) + 2):
        for y in range(min(ys) - 1, max(ys) + 2):
            path = root / "tiles" / str(ZOOM) / str(x) / f"{y}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(png(colour_of(x, y)))
    with running_service(root, free_port(), OPERATOR_TOKEN,
                         env={"UAV_SEARCH_TILES_DIR": str(root / "tiles")}) as running:
        yield running


def assert_tiles_in_place(page: Page, canvas: str, plan) -> int:
    """Every cell centre well inside a tile shows that tile's colour; returns how many."""
    n = plan.grid.n
    checked = 0
    for y in range(n):
        for x in range(n):
            (tx, ty), margin = tile_of(*plan.grid.centre_lonlat(x, y))
            if margin < 0.05:
                continue  # near a tile's edge: either side may be drawn there
            seen = pixel(page, canvas, n, x + 0.5, y + 0.5)
            expected = colour_of(tx, ty)
            assert all(abs(s - e) <= 6 for s, e in zip(seen[:3], expected, strict=True)), \
                (x, y, seen, expected)
            checked += 1
    return checked


def test_map_tiles_are_drawn_under_the_grid_where_they_belong(
        page: Page, tiles_service: Service, console_errors: list[str], artifacts: Path) -> None:
    plan = plan_area(area_block(heading_deg=20))
    created = tiles_service.create({"variant": "field"}, {"algorithm": "heuristic"},
                                   area=area_block(heading_deg=20))
    page.goto(tiles_service.page_url(token=tiles_service.token, mission_id=created["id"]))
    expect(page.locator("#tile-layer")).to_have_attribute("data-tiles", "drawn")
    expect(page.locator("#field-stack")).to_have_attribute("data-tiles", "drawn")
    # The heat map over them lets them through.
    opacity = page.locator("#belief-layer").evaluate("c => getComputedStyle(c).opacity")
    assert float(opacity) < 1
    assert assert_tiles_in_place(page, "tile-layer", plan) > plan.grid.n
    page.locator("#field-stack").screenshot(path=str(artifacts / "area-tiles.png"))
    # The form's preview draws them as well.
    page.locator("#create-details").evaluate("d => { d.open = true; }")
    page.select_option("#f-area-mode", "area")
    fill_area(page, heading_deg="20")
    page.click("#area-preview-button")
    expect(page.locator("#area-preview-tiles")).to_have_attribute("data-tiles", "drawn")
    assert assert_tiles_in_place(page, "area-preview-tiles", plan) > plan.grid.n
    assert console_errors == []


def test_without_a_tile_folder_no_tile_is_asked_for(page: Page, service: Service,
                                                    console_errors: list[str]) -> None:
    created = service.create({"variant": "field"}, {"algorithm": "heuristic"}, area=area_block())
    asked: list[str] = []
    page.on("request", lambda r: asked.append(r.url) if "/tiles/" in r.url else None)
    with page.expect_response(lambda r: r.url.endswith("/api/v1/tiles")) as folder:
        page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    assert folder.value.json()["tiles_dir_configured"] is False
    expect(page.locator("#area-layer")).to_have_attribute("data-area", "drawn")
    expect(page.locator("#tile-layer")).to_have_attribute("data-tiles", "none")
    assert asked == []
    assert console_errors == []
