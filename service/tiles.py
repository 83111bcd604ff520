"""The map tile folder: an offline background for the operator's page.

The operator fills one folder beforehand (`UAV_SEARCH_TILES_DIR`, `serve --tiles-dir`) with
map tiles in the XYZ scheme, `{z}/{x}/{y}.png` (what QGIS's "Generate XYZ tiles", gdal2tiles
with `--xyz` or a tile downloader write), and the page draws those under the grid. The
service reads only that folder and never fetches a tile from anywhere: a tile that is not
there is a 404.

A request names a tile by three whole numbers, never by a path: the file's path is built
from the numbers, so no name can climb out of the folder, and a symlink in the folder that
leads out of it is refused as `service.policies` refuses one. Only PNG files are served.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from service.errors import ApiError, invalid
from service.policies import resolves_inside

# Web Mercator tiles go to about zoom 22 (3 cm a pixel); beyond is not a map.
MAX_ZOOM = 24
# A 256-pixel tile is tens of kilobytes; a file this large is not one.
MAX_TILE_BYTES = 4 * 2**20
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_WHOLE = re.compile(r"[0-9]{1,8}")


def tile_number(name: str, text: str, below: int) -> int:
    """A tile coordinate from the request's path, or a 422 naming it (`z`, `x` or `y`)."""
    if not _WHOLE.fullmatch(text):
        raise invalid(f"{name}: {text[:40]!r} is not a tile coordinate (a whole number)", name)
    value = int(text)
    if value >= below:
        raise invalid(f"{name}: {value} is out of range (0 to {below - 1})", name)
    return value


def no_tile(message: str) -> ApiError:
    return ApiError(404, "no_tile", message)


class TileFolder:
    """The configured tile folder (or none): which zoom levels it has, and its tiles."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder

    @property
    def configured(self) -> bool:
        return self.folder is not None

    def zooms(self) -> list[int]:
        """The zoom levels the folder has tiles for: its subfolders named 0 to MAX_ZOOM
        (a link among them only when it stays inside the folder). `OSError` when the folder
        itself cannot be read."""
        if self.folder is None:
            return []
        root = self.folder.resolve(strict=True)
        found = []
        with os.scandir(root) as entries:
            for entry in entries:
                # As a tile's path is built: "12", never "012".
                if not _WHOLE.fullmatch(entry.name) or str(int(entry.name)) != entry.name \
                        or int(entry.name) > MAX_ZOOM:
                    continue
                try:
                    if entry.is_symlink() and not resolves_inside(Path(entry.path), root):
                        continue
                    if not entry.is_dir():
                        continue
                except (OSError, RuntimeError):  # gone meanwhile, a symlink loop
                    continue
                found.append(int(entry.name))
        return sorted(found)

    def read(self, z: int, x: int, y: int) -> bytes:
        """Tile (z, x, y)'s PNG bytes, or a 404: no folder, no such file, a link out of the
        folder, or a file that is not a PNG."""
        if self.folder is None:
            raise ApiError(404, "no_tile_folder", "this service has no tile folder "
                           "(UAV_SEARCH_TILES_DIR, or `uav-search serve --tiles-dir`)")
        where = f"{z}/{x}/{y}.png"
        path = self.folder / str(z) / str(x) / f"{y}.png"
        try:
            root = self.folder.resolve(strict=True)
            if not resolves_inside(path, root):
                raise no_tile(f"no tile {where}: its file leads out of the tile folder")
            status = path.stat()
            if not stat.S_ISREG(status.st_mode) or status.st_size > MAX_TILE_BYTES:
                raise no_tile(f"no tile {where}: not a tile file")
            data = path.read_bytes()
        except (OSError, RuntimeError):  # absent, unreadable, a symlink loop
            raise no_tile(f"no tile {where} in the tile folder") from None
        if not data.startswith(PNG_SIGNATURE):
            raise no_tile(f"no tile {where}: the file is not a PNG image")
        return data
