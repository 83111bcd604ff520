"""The operator token: from the address, kept for the session, a clear message when it is wrong."""

from __future__ import annotations

import re

from playwright.sync_api import Page, expect
from web_helpers import Service

# Chromium itself logs every refused request ("Failed to load resource: ... 401"); that
# line is the browser reporting the service's answer, not an error of the page.
REFUSED_RESOURCE = re.compile(r"^Failed to load resource: the server responded with a status of 40[13]")


def test_missing_token_says_where_to_find_it(page: Page, service: Service,
                                             console_errors: list[str]) -> None:
    page.goto(service.page_url())
    banner = page.locator("#auth-banner")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("No operator token")
    expect(banner).to_contain_text("?token=")
    expect(page.locator("#service-status")).to_have_text("no token")
    # Nothing was asked of the service without a token.
    expect(page.locator("#missions-body tr")).to_have_count(0)
    assert console_errors == []


def test_wrong_token_is_refused_with_a_message_and_can_be_corrected(
        page: Page, service: Service, console_errors: list[str]) -> None:
    created = service.create({"variant": "field", "n": 5}, {"algorithm": "heuristic"})
    page.goto(service.page_url(token="not-the-token"))
    banner = page.locator("#auth-banner")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("refused the operator token")
    expect(page.locator("#service-status")).to_have_text("token refused")
    expect(page.locator("#missions-body tr")).to_have_count(0)
    assert "token=" not in page.url
    # A refused token is not kept: a reload asks again instead of failing again silently.
    page.reload()
    expect(banner).to_contain_text("No operator token")

    page.fill("#token-input", service.token)
    page.click("#token-form button")
    expect(banner).to_be_hidden()
    expect(page.locator("#service-status")).to_have_text("connected")
    expect(page.locator(f"#missions-body tr[data-mission-id='{created['id']}']")).to_be_visible()
    unexpected = [e for e in console_errors if not REFUSED_RESOURCE.match(e)]
    assert unexpected == []


def test_token_from_the_address_is_kept_for_the_session(page: Page, service: Service,
                                                        console_errors: list[str]) -> None:
    created = service.create({"variant": "paper", "n": 5}, {"algorithm": "random", "seed": 2})
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    # The token is taken out of the address bar (screenshots, shared screens) ...
    assert "token" not in page.url
    # ... and kept: a reload and a visit to a mission's own address still work.
    page.goto(service.page_url(mission_id=created["id"]))
    expect(page.locator("#service-status")).to_have_text("connected")
    expect(page.locator("#auth-banner")).to_be_hidden()
    expect(page.locator("#mission-state")).to_have_text("ready")
    expect(page.locator("#mission-summary")).to_contain_text("paper 5×5")
    page.reload()
    expect(page.locator("#mission-state")).to_have_text("ready")
    assert console_errors == []
