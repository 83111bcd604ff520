"""The page on a laptop and on a tablet, and readable in daylight (text contrast)."""

from __future__ import annotations

from pathlib import Path

import pytest
from playwright.sync_api import Browser, expect
from web_helpers import Flight, Service

from planner.config import ModelConfig
from planner.world import SearchWorld

SCREENS = {
    "laptop": {"width": 1366, "height": 768},
    "tablet-landscape": {"width": 1180, "height": 820},
    "tablet-portrait": {"width": 820, "height": 1180},
    "phone": {"width": 390, "height": 844},
}

# WCAG contrast of every visible element's own text against the first opaque
# background up its ancestors (the page has no text over images or gradients).
CONTRAST = """() => {
  const parse = (c) => { const m = c.match(/[\\d.]+/g); return m ? m.map(Number) : null; };
  const lum = ([r, g, b]) => {
    const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; };
    return 0.2126 * f(r) + 0.7152 * f(g) + 0.0722 * f(b);
  };
  const background = (el) => {
    for (let e = el; e; e = e.parentElement) {
      const c = parse(getComputedStyle(e).backgroundColor);
      if (c && (c.length < 4 || c[3] > 0.9)) return c;
    }
    return [255, 255, 255];
  };
  const worst = [];
  for (const el of document.querySelectorAll('body *')) {
    const own = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!own || !el.checkVisibility() || el.closest('[disabled]') || el.disabled) continue;
    const style = getComputedStyle(el);
    const fg = parse(style.color);
    const bg = background(el);
    const [a, b] = [lum(fg), lum(bg)].sort((x, y) => y - x);
    const ratio = (a + 0.05) / (b + 0.05);
    worst.push({ ratio, text: el.textContent.trim().slice(0, 40), tag: el.tagName });
  }
  return worst.sort((x, y) => x.ratio - y.ratio).slice(0, 5);
}"""


@pytest.fixture(scope="module")
def flying_mission(service: Service) -> Flight:
    created = service.create({"variant": "field", "n": 9, "levels": 5},
                             {"algorithm": "pomcp", "time_ms": None, "simulations": 150})
    flight = Flight(service, created, SearchWorld(ModelConfig(variant="field", n=9, levels=5),
                                                  seed=8, target=(7, 2)))
    flight.fly(8)
    return flight


@pytest.mark.parametrize("screen", sorted(SCREENS))
def test_fits_the_screen_and_reads_in_daylight(browser: Browser, service: Service,
                                               flying_mission: Flight, artifacts: Path,
                                               screen: str) -> None:
    context = browser.new_context(viewport=SCREENS[screen], has_touch=screen != "laptop")
    page = context.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(service.page_url(token=service.token, mission_id=flying_mission.mission_id))
        expect(page.locator("#mission-state")).to_have_text("flying")
        expect(page.locator("#mission-step")).to_have_text(str(len(flying_mission.decisions)))
        width = SCREENS[screen]["width"]
        # Nothing sticks out sideways: no horizontal scrolling on any of these screens.
        assert page.evaluate("document.documentElement.scrollWidth") <= width
        field = page.locator("#field-stack").bounding_box()
        assert field is not None
        # The field is the main thing: big and square, and on a tablet above the fold.
        assert field["width"] >= min(420, width * 0.8)
        assert abs(field["width"] - field["height"]) <= 2
        assert field["y"] < SCREENS[screen]["height"] * 0.5
        # Touch targets of the controls an operator uses in flight.
        for selector in ("#abort-button", "#live-button", "#refresh-missions"):
            box = page.locator(selector).bounding_box()
            assert box is not None and box["height"] >= 40, selector
        worst = page.evaluate(CONTRAST)
        assert worst and worst[0]["ratio"] >= 4.5, worst
        page.screenshot(path=str(artifacts / f"layout-{screen}.png"), full_page=True)
    finally:
        context.close()
    assert errors == []
