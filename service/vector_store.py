"""Solved offline vectors kept on disk, so that the service solves each model once.

POMCP's default leaf on the paper variant (n <= 9) solves alpha vectors when a
planner is made: about 10 s at n = 7, 22 s at n = 9, in the request that creates
the mission. Kept here (one `.npz` per solve key, beside the mission log), a
second mission of the same model, or the same model after a restart, loads them
in milliseconds. A file that cannot be read, or whose arrays do not fit the model,
is solved again and written over; a failed write is logged and the mission goes
on with the vectors in memory.
"""

from __future__ import annotations

import logging
import os
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from uav_search.atomic import write_atomically

logger = logging.getLogger(__name__)

_KEY = re.compile(r"[0-9a-f]{16,64}")


class VectorStore:
    """A folder of solved vectors, one `<solve key>.npz` each (`planner.point_based.SolveStore`)."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        if not _KEY.fullmatch(key):
            raise ValueError(f"key: {key!r} is not a solve key (hex digits)")
        return self.folder / f"{key}.npz"

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            # Our own handle: np.load leaves its own open when a torn file makes it raise.
            with path.open("rb") as handle:
                archive = np.load(handle, allow_pickle=False)
                if not isinstance(archive, np.lib.npyio.NpzFile):
                    raise ValueError("not an .npz archive")
                with archive:
                    return {name: archive[name] for name in archive.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            logger.warning("solved vectors %s unreadable (%s): solving again", path, error)
            return None

    def save(self, key: str, solution: Mapping[str, np.ndarray]) -> None:
        path = self.path(key)
        try:
            # A crash leaves the old file or the whole new one.
            write_atomically(path, lambda out: np.savez(out, **solution))
            logger.info("solved vectors kept in %s", path)
        except OSError as error:
            logger.warning("could not keep solved vectors in %s (%s)", path, error)
