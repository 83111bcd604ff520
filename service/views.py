"""Missions as the API shows them (the schemas' shapes, built from the manager's objects)."""

from __future__ import annotations

from typing import Any

from planner.config import ACTION_NAMES
from service.mission import Mission, decision_json, step_json
from service.team import drone_summaries, public_block


def summary(mission: Mission) -> dict[str, Any]:
    """The mission's summary; a team's `next_seq` and `next_action` are drone 0's, and it adds
    `drones` and `team` (each drone's state)."""
    last = mission.last_step
    next_seq = mission.next_seq
    if mission.team is not None:
        first = mission.team.slots[0]
        last, next_seq = (first.steps[-1] if first.steps else None), first.next_seq
    out = {
        "id": mission.id,
        "state": mission.state,
        "step": mission.next_seq,
        "next_seq": next_seq,
        "next_action": ACTION_NAMES[last.action] if last is not None and last.action is not None
        else None,
        "variant": mission.model.variant,
        "algorithm": mission.planner.algorithm,
        "created_at": mission.created_at,
        "updated_at": mission.updated_at,
        "ended_at": mission.ended_at,
        "end_reason": mission.end_reason,
        "link_connected": bool(mission.open_links()),
        "rebuilding": not mission.rebuilt.is_set(),
    }
    if mission.team is not None:
        out["drones"] = mission.team.drones
        out["team"] = drone_summaries(mission)
    return out


def config(mission: Mission) -> dict[str, Any]:
    shown = {key: mission.config.get(key) for key in ("model", "planner", "start", "field", "policy", "area", "budget")}
    if mission.config.get("team") is not None:
        shown["team"] = public_block(mission.config["team"])
    return shown


def belief(mission: Mission) -> dict[str, Any] | None:
    if mission.belief is None:
        return None
    return {"n": mission.model.n, "variant": mission.model.variant, "seq": mission.belief_seq,
            "grid": mission.belief}


def detail(mission: Mission, history_limit: int | None = None) -> dict[str, Any]:
    steps = mission.steps if history_limit is None else mission.steps[-history_limit:]
    if history_limit == 0:
        steps = []
    last = mission.last_step
    shown = summary(mission)
    if mission.team is not None:
        # The page shows each drone's own last decision and telemetry (battery, link).
        for entry, slot in zip(shown["team"], mission.team.slots, strict=True):
            entry["last_decision"] = decision_json(slot.steps[-1]) if slot.steps else None
            entry["telemetry"] = slot.telemetry
    return {
        **shown,
        "config": config(mission),
        "last_decision": decision_json(last) if last is not None else None,
        "history": [step_json(s) for s in steps],
        "belief": belief(mission),
        "telemetry": mission.telemetry,
        "events": list(mission.recent_events),
    }
