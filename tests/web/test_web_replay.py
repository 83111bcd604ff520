"""Replaying a mission from its log with the step slider, and the beliefs the replay shows."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Page, expect
from web_helpers import Flight, Service

from planner.config import ModelConfig
from planner.world import SearchWorld

# The page's modules run in the browser over the service's own log: the beliefs the
# replay draws must be the ones the planner had, step by step, fetched once each.
PAGE_BELIEFS = """async ([missionId, budget]) => {
  const { Api } = await import('./js/api.js');
  const { Timeline } = await import('./js/timeline.js');
  const api = new Api(location.href, sessionStorage.getItem('uav-search.operator-token'));
  const mission = await api.getMission(missionId);
  let fetched = 0;
  const fetchBelief = (seq) => { fetched += 1; return api.getStepBelief(missionId, seq); };
  const timeline = new Timeline(mission, { fetchBelief, ...(budget ? { beliefBudget: budget } : {}) });
  for (const row of await api.getLog(missionId)) if (row.type === 'step') timeline.ingest(row);
  // Out of order first, as an operator drags the slider.
  for (const k of [timeline.lastSeq, 1, Math.floor(timeline.lastSeq / 2)]) await timeline.ensureBelief(k);
  const out = [];
  let held = 0;
  for (let k = 0; k <= timeline.lastSeq; k += 1) {
    await timeline.ensureBelief(k);
    const snap = timeline.snapshot(k);
    out.push({ seq: snap.beliefSeq, source: snap.beliefSource, belief: Array.from(snap.belief) });
    held = Math.max(held, timeline.beliefs.size);
  }
  await timeline.fillEntropy();
  return { steps: out, held, maxBeliefs: timeline.maxBeliefs, fetched,
           entropy: timeline.series().entropy };
}"""


def fly_to_the_end(service: Service, model: dict[str, Any], planner: dict[str, Any],
                   start: dict[str, Any], seed: int, target: tuple[int, int] | None) -> Flight:
    created = service.create(model, planner, start=start)
    world = SearchWorld(ModelConfig.from_dict(model), seed=seed, start=start, target=target)
    flight = Flight(service, created, world)
    flight.fly(300, record_belief=True)
    assert flight.ended, "the simulated mission did not end within 300 steps"
    return flight


def open_mission(page: Page, service: Service, mission_id: str) -> None:
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    page.goto(service.page_url(mission_id=mission_id))


def test_slider_replays_step_k_of_a_finished_mission(page: Page, service: Service,
                                                     console_errors: list[str]) -> None:
    flight = fly_to_the_end(service, {"variant": "field", "n": 6},
                            {"algorithm": "pomcp", "time_ms": None, "simulations": 200, "seed": 7},
                            {"x": 0, "y": 5, "z": 3}, seed=11, target=(4, 1))
    last = len(flight.decisions) - 1
    open_mission(page, service, flight.mission_id)
    expect(page.locator("#mission-state")).to_have_text("found")
    expect(page.locator("#replay-status")).to_have_text("Replay of the finished mission.")
    expect(page.locator("#slider-value")).to_have_text(f"{last} / {last}")
    slider = page.locator("#step-slider")
    overlay = page.locator("#overlay-layer")
    for k in (0, 3, last // 2, last - 1):
        slider.fill(str(k))
        expect(page.locator("#slider-value")).to_have_text(f"{k} / {last}")
        obs = flight.observations[k]
        expect(overlay).to_have_attribute("data-drone", f"{obs['x']},{obs['y']},{obs['z']}")
        decision = flight.decisions[k]
        expect(page.locator("#mind-seq")).to_have_text(f"decision {k}: {decision['action']}")
        expect(page.locator("#mind-simulations")).to_have_text(f"{decision['stats']['simulations']:,}")
        looks_so_far = sum(1 for d in flight.decisions[:k] if d["action"] == "look")
        expect(overlay).to_have_attribute("data-looks", str(looks_so_far))
        expect(overlay).to_have_attribute("data-target", "")
        # The replay draws the service's logged belief of this step, and says so.
        expect(page.locator("#belief-layer")).to_have_attribute("data-belief-seq", str(k))
        expect(page.locator("#belief-layer")).to_have_attribute("data-belief-source", "log")
        expect(page.locator("#legend-text")).to_contain_text("from the log")
    slider.fill(str(last))
    expect(overlay).to_have_attribute("data-target", "4,1")
    # The operator keeps the log: the service's JSON lines, every step of the mission.
    with page.expect_download() as download_info:
        page.click("#log-button")
    download = download_info.value
    assert download.suggested_filename == f"mission-{flight.mission_id}.jsonl"
    rows = [json.loads(line) for line in Path(download.path()).read_text().splitlines()]
    assert [r["seq"] for r in rows if r["type"] == "step"] == list(range(last + 1))
    assert rows[-1]["type"] == "end" and rows[-1]["state"] == "found"
    # The keyboard steps through the replay too.
    slider.focus()
    page.keyboard.press("ArrowLeft")
    expect(page.locator("#slider-value")).to_have_text(f"{last - 1} / {last}")
    assert console_errors == []


@pytest.mark.parametrize("variant", ["field", "paper"])
def test_replayed_beliefs_are_the_planners(page: Page, service: Service, console_errors: list[str],
                                           variant: str) -> None:
    if variant == "field":
        model = {"variant": "field", "n": 7, "p_target_move": 0.1, "obs_accuracy": 0.8}
        start, target = {"x": 3, "y": 3, "z": 5}, (1, 5)
    else:
        model = {"variant": "paper", "n": 7}  # test_web_variants' model: one solve for both
        start, target = {"z": 4}, None
    planner = {"algorithm": "pomcp", "time_ms": None, "simulations": 300, "seed": 2}
    flight = fly_to_the_end(service, model, planner, start, seed=5, target=target)
    open_mission(page, service, flight.mission_id)
    expect(page.locator("#mission-state")).to_have_text("found")
    # The whole budget, and one so small that the page holds a few beliefs only.
    for budget in (None, 49 * 8):
        replayed = page.evaluate(PAGE_BELIEFS, [flight.mission_id, budget])
        steps = replayed["steps"]
        assert len(steps) == len(flight.beliefs)
        for k, (mine, theirs) in enumerate(zip(steps, flight.beliefs, strict=True)):
            assert (mine["seq"], mine["source"]) == (k, "log")
            flat = [p for row in theirs for p in row]
            assert mine["belief"] == flat, f"step {k}: the page's belief is not the planner's"
            expected_entropy = -sum(p * math.log2(p) for p in flat if p > 0)
            assert replayed["entropy"][k] == pytest.approx(expected_entropy, abs=1e-9)
        assert replayed["held"] <= replayed["maxBeliefs"]
        if budget is None:
            assert replayed["fetched"] == len(steps)  # each once: the page keeps what it fetched
        else:
            assert replayed["maxBeliefs"] < len(steps) <= replayed["fetched"]
    # At least one look carried information, so the comparison was not of priors alone.
    assert any(d["action"] == "look" for d in flight.decisions)
    assert console_errors == []


def test_slider_on_a_live_mission_goes_back_and_follows_again(page: Page, service: Service,
                                                              console_errors: list[str]) -> None:
    created = service.create({"variant": "field", "n": 7}, {"algorithm": "heuristic"})
    flight = Flight(service, created, SearchWorld(ModelConfig(variant="field", n=7), seed=3,
                                                  target=(0, 6)))
    flight.fly(6)
    open_mission(page, service, created["id"])
    expect(page.locator("#slider-value")).to_have_text("5 / 5")
    page.locator("#step-slider").fill("2")
    expect(page.locator("#replay-status")).to_have_text("Replaying an earlier step.")
    flight.fly(2)
    # New steps arrive, the view stays on the step the operator chose.
    expect(page.locator("#slider-value")).to_have_text("2 / 7")
    obs = flight.observations[2]
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", f"{obs['x']},{obs['y']},{obs['z']}")
    page.click("#live-button")
    expect(page.locator("#slider-value")).to_have_text("7 / 7")
    expect(page.locator("#replay-status")).to_have_text("Following live.")
    assert console_errors == []
