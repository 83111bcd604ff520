"""A drone's index in a team mission: what the link, the runner and the command line share.

Light on purpose (no websockets, no MAVSDK): the command line validates `--drone` with it
before anything else is imported.
"""

from __future__ import annotations

# The most drones a team mission has: the planner's `planner.config.MAX_DRONES` (the agent
# does not import the planner; a test keeps the two equal).
MAX_DRONES = 4


def check_drone(drone: object) -> int | None:
    """A drone index, 0..MAX_DRONES-1, or None (the single-drone routes); ValueError otherwise."""
    if drone is None:
        return None
    if isinstance(drone, bool) or not isinstance(drone, int) or not 0 <= drone < MAX_DRONES:
        raise ValueError(f"drone: {drone!r} is not a drone index in 0..{MAX_DRONES - 1}")
    return drone
