"""The missions in memory: lookup by id, by token, by state, and the cap on active ones."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from service.auth import digest_matches
from service.errors import ApiError
from service.mission import ALL_STATES, Mission
from service.team import token_drone


class MissionRegistry:
    """Every mission of this service, oldest first (the log's order at load, then creation)."""

    def __init__(self) -> None:
        self._missions: dict[str, Mission] = {}
        # Creations past the cap check whose mission is not added yet: counted as active, so
        # that concurrent creations cannot pass the cap.
        self._creating = 0

    def __len__(self) -> int:
        return len(self._missions)

    def __iter__(self) -> Iterator[Mission]:
        return iter(list(self._missions.values()))

    def add(self, mission: Mission) -> None:
        self._missions[mission.id] = mission

    def find(self, mission_id: str) -> Mission | None:
        return self._missions.get(mission_id)

    def get(self, mission_id: str) -> Mission:
        """The mission, or 404 `not_found`."""
        mission = self._missions.get(mission_id)
        if mission is None:
            raise ApiError(404, "not_found", f"mission {mission_id!r} not found", "mission_id")
        return mission

    def listing(self, state: str | None = None) -> list[Mission]:
        """The missions, oldest first; with `state`, only those in it."""
        return [m for m in self._missions.values() if state is None or m.state == state]

    def ids(self, where: Callable[[Mission], bool] | None = None) -> list[str]:
        return [m.id for m in self._missions.values() if where is None or where(m)]

    @staticmethod
    def token_matches(mission: Mission, token: str) -> bool:
        """Whether `token` is the mission's drone token (a team's: drone 0's)."""
        return digest_matches(token, mission.token_sha256)

    @staticmethod
    def token_drone(mission: Mission, token: str) -> int | None:
        """The drone whose token `token` is (a single-drone mission's: 0), or None."""
        if mission.team is None:
            return 0 if digest_matches(token, mission.token_sha256) else None
        return token_drone(mission, lambda digest: digest_matches(token, digest))

    def any_token_matches(self, token: str) -> bool:
        """Whether `token` is some mission's drone token (any drone of a team)."""
        return any(self.token_drone(m, token) is not None for m in self._missions.values())

    def count_by_state(self) -> dict[str, int]:
        counts = dict.fromkeys(ALL_STATES, 0)
        for mission in self._missions.values():
            counts[mission.state] += 1
        return counts

    @contextmanager
    def reserve_active(self, limit: int) -> Iterator[None]:
        """A place for one more active mission while it is being created, or 409
        `too_many_missions`. Checked and reserved with no await in between."""
        active = sum(not m.ended for m in self._missions.values()) + self._creating
        if active >= limit:
            raise ApiError(409, "too_many_missions",
                           f"{active} missions are active, the limit is {limit}; end one first")
        self._creating += 1
        try:
            yield
        finally:
            self._creating -= 1
