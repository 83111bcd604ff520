"""The tile folder: map tiles the operator filled beforehand, served as `/tiles/{z}/{x}/{y}.png`
for the page's offline background; nothing outside the folder, nothing from the internet."""

from __future__ import annotations

import http.client
import json
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import pytest
from service_helpers import OPERATOR_TOKEN
from service_process import REPO_ROOT

AUTH = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}


@dataclass
class Answer:
    status_code: int
    headers: dict[str, str]
    content: bytes

    def json(self) -> dict:
        return json.loads(self.content)


class RawClient:
    """GET with the path sent exactly as written: http.client neither decodes nor removes
    dot segments, so what reaches the service is what an attacker would send."""

    def __init__(self, port: int) -> None:
        self.port = port

    def get(self, path: str, headers: dict[str, str] | None = None) -> Answer:
        connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        try:
            connection.request("GET", path, headers=headers or {})
            response = connection.getresponse()
            return Answer(response.status, {k.lower(): v for k, v in response.getheaders()},
                          response.read())
        finally:
            connection.close()


def png(rgb: tuple[int, int, int], size: int = 4) -> bytes:
    """A small solid PNG, written by hand (no imaging library among the dependencies)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    row = b"\x00" + bytes(rgb) * size
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(row * size)) + chunk(b"IEND", b""))


def tile_folder(root: Path) -> Path:
    folder = root / "tiles"
    (folder / "12" / "2134").mkdir(parents=True)
    (folder / "12" / "2134" / "1456.png").write_bytes(png((10, 20, 30)))
    (folder / "12" / "2134" / "1457.png").write_text("not an image")
    (root / "secret.png").write_bytes(png((200, 0, 0)))  # beside the folder
    (folder / "12" / "2134" / "1458.png").symlink_to(root / "secret.png")
    (folder / "12" / "2134" / "1459.png").symlink_to("1456.png")  # a link inside: served
    (root / "outside-zoom" / "0").mkdir(parents=True)
    (root / "outside-zoom" / "0" / "0.png").write_bytes(png((200, 0, 0)))
    (folder / "3").symlink_to(root / "outside-zoom")  # a zoom level that leads out
    (folder / "13").symlink_to("12")
    (folder / "99").mkdir()  # no such zoom
    (folder / "012").mkdir()  # a tile's path says 12
    (folder / "notes").mkdir()
    (folder / "7").write_text("a file, not a zoom level")
    return folder



@pytest.fixture(scope="module")
def tiles_service(service, tmp_path_factory):
    """A service with the folder above (`service`, the module's plain one, has none)."""
    root = tmp_path_factory.mktemp("tiles")
    folder = tile_folder(root)
    with_folder = type(service).started_in(root, {"UAV_SEARCH_TILES_DIR": str(folder)})
    with_folder.folder = folder
    yield with_folder
    with_folder.stop()


@pytest.fixture
def api(tiles_service) -> RawClient:
    return RawClient(tiles_service.port)


def test_a_tile_of_the_folder_is_served_as_it_is(api, tiles_service):
    response = api.get("/tiles/12/2134/1456.png", headers=AUTH)
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    assert response.content == (tiles_service.folder / "12" / "2134" / "1456.png").read_bytes()
    assert api.get("/tiles/12/2134/1459.png", headers=AUTH).content == response.content
    assert api.get("/tiles/13/2134/1456.png", headers=AUTH).content == response.content


def test_the_folder_lists_its_zoom_levels_only(api):
    answer = api.get("/api/v1/tiles", headers=AUTH).json()
    assert answer == {"tiles_dir_configured": True, "zooms": [12, 13], "scheme": "xyz",
                      "format": "png"}


@pytest.mark.parametrize(("path", "why"), [
    ("/tiles/12/2134/1400.png", "in the tile folder"),  # absent
    ("/tiles/14/2134/1456.png", "in the tile folder"),  # no such zoom level
    ("/tiles/12/2134/1457.png", "not a PNG"),
    ("/tiles/12/2134/1458.png", "leads out"),  # a link to a file beside the folder
    ("/tiles/3/0/0.png", "leads out"),  # a zoom level linked out of the folder
])
def test_what_the_folder_does_not_hold_is_404(api, path, why):
    response = api.get(path, headers=AUTH)
    assert response.status_code == 404
    error = response.json()["error"]
    assert error["code"] == "no_tile" and why in error["message"]


SECRET = png((200, 0, 0))


@pytest.mark.parametrize(("path", "field"), [
    ("/tiles/%2E%2E/2134/1456.png", "z"),
    ("/tiles/12/%2E%2E/1456.png", "x"),
    ("/tiles/12/2134/..png", "y"),
    ("/tiles/12/2134/-1.png", "y"),
    ("/tiles/12/+2134/1456.png", "x"),
    ("/tiles/1e1/0/0.png", "z"),
    ("/tiles/12/4096/0.png", "x"),  # 2^12 columns: 0 to 4095
    ("/tiles/25/0/0.png", "z"),
])
def test_a_coordinate_that_is_not_a_tile_number_is_422_naming_it(api, path, field):
    response = api.get(path, headers=AUTH)
    assert response.status_code == 422, response.text
    assert response.json()["error"]["field"] == field


@pytest.mark.parametrize("path", [
    "/tiles/12/2134/..%2F..%2F..%2Fsecret.png",
    "/tiles/12/..%2F..%2F..%2F/secret.png",
    "/tiles/%2E%2E%2F%2E%2E/secret.png",
    "/tiles/../../secret.png",
])
def test_no_path_climbs_out_of_the_folder(api, path):
    response = api.get(path, headers=AUTH)
    assert response.status_code in (404, 422), (path, response.status_code)
    assert SECRET not in response.content


def test_tiles_take_the_operator_token(api):
    assert api.get("/tiles/12/2134/1456.png").status_code == 401
    assert api.get("/api/v1/tiles").status_code == 401
    wrong = {"Authorization": "Bearer wrong"}
    assert api.get("/tiles/12/2134/1456.png", headers=wrong).status_code == 401



def test_without_a_folder_every_tile_is_404(service):
    client = RawClient(service.port)
    answer = client.get("/api/v1/tiles", headers=AUTH).json()
    assert answer["tiles_dir_configured"] is False and answer["zooms"] == []
    response = client.get("/tiles/12/2134/1456.png", headers=AUTH)
    assert response.status_code == 404
    assert response.json()["error"]["code"] == "no_tile_folder"


def test_serve_refuses_a_tile_folder_that_is_not_there(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "uav_search", "serve", "--db", str(tmp_path / "m.sqlite3"),
         "--tiles-dir", str(tmp_path / "missing")],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "tiles_dir" in result.stderr
