"""Missions on the page: the list, the create form and its errors, the abort button."""

from __future__ import annotations

from playwright.sync_api import Page, expect
from waits import WORK_TIMEOUT_S
from web_helpers import Flight, Service

from planner.config import DEFAULT_ALGORITHMS, ModelConfig, PlannerConfig
from planner.world import SearchWorld

# Every parameter of the contract (docs/api.md) and of the planner's config, as form controls.
MODEL_FIELDS = ["variant", "n", "levels", "p_move", "obs_accuracy", "r_found", "r_out", "discount",
                "max_steps", "p_target_move", "prior"]
PLANNER_FIELDS = ["algorithm", "time_ms", "simulations", "seed", "exploration", "max_nodes",
                  "max_depth", "leaf", "reuse_tree", "belief", "particles"]
START_FIELDS = ["x", "y", "z"]
FIELD_FIELDS = ["origin_ned_m", "heading_deg", "cell_m", "altitudes_m", "camera_hfov_deg",
                "min_alt_m"]


def open_page(page: Page, service: Service) -> None:
    page.goto(service.page_url(token=service.token))
    expect(page.locator("#service-status")).to_have_text("connected")
    page.locator("#create-details").evaluate("d => { d.open = true; }")


def test_form_offers_every_parameter_with_the_models_defaults(page: Page, service: Service,
                                                              console_errors: list[str]) -> None:
    open_page(page, service)
    for section, names in (("model", MODEL_FIELDS), ("planner", PLANNER_FIELDS),
                           ("start", START_FIELDS), ("field", FIELD_FIELDS)):
        for name in names:
            assert page.locator(f"#f-{section}-{name}").count() == 1, f"{section}.{name} is missing"
    model, planner = ModelConfig(), PlannerConfig()
    for name in ("n", "p_move", "obs_accuracy", "r_found", "r_out", "discount", "max_steps"):
        assert float(page.input_value(f"#f-model-{name}")) == getattr(model, name), name
    # The algorithm is the service's default for the form's variant (field, then paper).
    assert page.input_value("#f-model-variant") == "field"
    assert page.input_value("#f-planner-algorithm") == DEFAULT_ALGORITHMS["field"]
    assert float(page.input_value("#f-planner-time_ms")) == planner.time_ms
    assert int(page.input_value("#f-planner-seed")) == planner.seed
    assert page.input_value("#f-field-cell_m") == "10"
    assert page.input_value("#f-field-camera_hfov_deg") == "70"
    # The field-only parameters go away for the paper variant.
    expect(page.locator("#f-model-prior")).to_be_visible()
    page.select_option("#f-model-variant", "paper")
    expect(page.locator("#f-model-prior")).to_be_hidden()
    expect(page.locator("#f-field-cell_m")).to_be_hidden()
    expect(page.locator("#f-start-x")).to_be_hidden()
    expect(page.locator("#f-start-z")).to_be_visible()
    assert page.input_value("#f-planner-algorithm") == DEFAULT_ALGORITHMS["paper"] == planner.algorithm
    # An algorithm the operator chose stays through a change of variant.
    page.select_option("#f-planner-algorithm", "heuristic")
    page.select_option("#f-model-variant", "field")
    assert page.input_value("#f-planner-algorithm") == "heuristic"
    assert console_errors == []


def test_bad_input_is_explained_and_creates_nothing(page: Page, service: Service,
                                                   console_errors: list[str]) -> None:
    open_page(page, service)
    before = len(service.client.get("/api/v1/missions").json()["missions"])
    # Caught on the page: not a number.
    page.fill("#f-model-p_move", "lots")
    page.click("#create-submit")
    expect(page.locator("#f-model-p_move")).to_have_attribute("aria-invalid", "true")
    expect(page.locator("#f-model-p_move-help")).to_have_text("expected a number")
    expect(page.locator("#create-error")).to_be_visible()
    # Caught by the service: the paper variant needs an odd n; its message names the field.
    page.click("#create-reset")
    page.select_option("#f-model-variant", "paper")
    page.fill("#f-model-n", "8")
    page.click("#create-submit")
    expect(page.locator("#create-error")).to_contain_text("model.n")
    expect(page.locator("#f-model-n")).to_have_attribute("aria-invalid", "true")
    # A prior of the wrong length, caught on the page.
    page.click("#create-reset")
    page.fill("#f-model-prior", "1 2 3")
    page.click("#create-submit")
    expect(page.locator("#f-model-prior-help")).to_contain_text("expected 49 weights")
    after = len(service.client.get("/api/v1/missions").json()["missions"])
    assert after == before
    # A 422 is the browser reporting the service's answer, not an error of the page.
    unexpected = [e for e in console_errors if "status of 422" not in e]
    assert unexpected == []


def test_list_shows_state_step_and_algorithm(page: Page, service: Service,
                                             console_errors: list[str]) -> None:
    created = service.create({"variant": "field", "n": 5}, {"algorithm": "random", "seed": 4})
    flight = Flight(service, created, SearchWorld(ModelConfig(variant="field", n=5), seed=1,
                                                  target=(0, 0)))
    flight.fly(3)
    open_page(page, service)
    # Opened on no mission in particular, the page shows the one flying last.
    expect(page.locator("#mission-title")).to_have_attribute("title", created["id"])
    row = page.locator(f"#missions-body tr[data-mission-id='{created['id']}']")
    expect(row).to_have_attribute("aria-selected", "true")
    expect(row.locator("td").nth(1)).to_have_text("flying")
    expect(row.locator("td").nth(2)).to_have_text("3")
    expect(row.locator("td").nth(3)).to_have_text("random")
    # The list follows the service without a reload.
    flight.fly(2)
    expect(row.locator("td").nth(2)).to_have_text("5")
    row.click()
    expect(page.locator("#mission-step")).to_have_text("5")
    assert console_errors == []


def test_abort_button_ends_the_mission(page: Page, service: Service,
                                       console_errors: list[str]) -> None:
    created = service.create({"variant": "field", "n": 7},
                             {"algorithm": "pomcp", "time_ms": None, "simulations": 100})
    flight = Flight(service, created, SearchWorld(ModelConfig(variant="field", n=7), seed=2,
                                                  target=(6, 6)))
    flight.fly(2)
    page.goto(service.page_url(token=service.token) + f"#mission={created['id']}")
    expect(page.locator("#mission-state")).to_have_text("flying")
    button = page.locator("#abort-button")
    expect(button).to_be_enabled()
    # One press arms it (a stray tap on a tablet must not end a search), the second aborts.
    button.click()
    expect(button).to_have_text("Press again to abort")
    assert service.mission(created["id"])["state"] == "flying"
    button.click()
    expect(page.locator("#mission-state")).to_have_text("aborted")
    expect(button).to_be_disabled()
    assert service.mission(created["id"])["state"] == "aborted"
    row = page.locator(f"#missions-body tr[data-mission-id='{created['id']}']")
    expect(row.locator("td").nth(1)).to_have_text("aborted")
    assert console_errors == []


def test_the_default_form_creates_the_models_default_field_mission(
        page: Page, service: Service, console_errors: list[str]) -> None:
    open_page(page, service)
    page.click("#create-submit")
    expect(page.locator("#create-result")).to_contain_text("created")
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    assert mission_id is not None
    expect(page.locator("#mission-title")).to_have_attribute("title", mission_id)
    config = service.mission(mission_id)["config"]
    model, planner = ModelConfig(), PlannerConfig()
    assert config["model"]["variant"] == "field"
    for name in ("n", "p_move", "obs_accuracy", "r_found", "r_out", "discount", "max_steps",
                 "p_target_move"):
        assert config["model"][name] == getattr(model, name), name
    assert config["planner"]["algorithm"] == DEFAULT_ALGORITHMS["field"]
    assert config["planner"]["time_ms"] == planner.time_ms
    assert config["planner"]["simulations"] is None
    assert config["planner"]["seed"] == planner.seed
    assert config["field"]["cell_m"] == 10
    assert config["field"]["origin_ned_m"] == [0, 0]
    # Before the first step the page shows the model's default start: centre, top level.
    expect(page.locator("#overlay-layer")).to_have_attribute("data-drone", "3,3,7")
    expect(page.locator("#mission-state")).to_have_text("ready")
    assert console_errors == []


def test_every_parameter_of_the_form_reaches_the_mission(page: Page, service: Service,
                                                         console_errors: list[str]) -> None:
    open_page(page, service)
    page.select_option("#f-planner-algorithm", "pomcp")  # the planner with every knob
    page.click("#create-fields details > summary")  # the advanced knobs fold away
    prior = [1.0] * 49
    prior[10] = 5.0
    values = {
        "f-model-n": "7", "f-model-levels": "6", "f-model-p_move": "0.9",
        "f-model-obs_accuracy": "0.85", "f-model-r_found": "20", "f-model-r_out": "-2",
        "f-model-discount": "0.9", "f-model-max_steps": "500", "f-model-p_target_move": "0.05",
        "f-model-prior": " ".join(str(w) for w in prior),
        "f-planner-time_ms": "50", "f-planner-simulations": "400", "f-planner-seed": "9",
        "f-planner-exploration": "2.5", "f-planner-max_nodes": "50000",
        "f-planner-max_depth": "30", "f-planner-particles": "500",
        "f-start-x": "2", "f-start-y": "0", "f-start-z": "6",
        "f-field-origin_ned_m": "10, -20", "f-field-heading_deg": "15", "f-field-cell_m": "8",
        "f-field-altitudes_m": "6, 12, 18, 24, 30, 36", "f-field-camera_hfov_deg": "80",
        "f-field-min_alt_m": "4",
    }
    for control_id, value in values.items():
        page.fill(f"#{control_id}", value)
    page.select_option("#f-planner-leaf", "rollout")
    page.select_option("#f-planner-reuse_tree", "false")
    page.select_option("#f-planner-belief", "particle")
    page.click("#create-submit")
    expect(page.locator("#create-result")).to_contain_text("created")
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    assert mission_id is not None
    expect(page.locator("#mission-title")).to_have_attribute("title", mission_id)
    config = service.mission(mission_id)["config"]
    model, planner = config["model"], config["planner"]
    assert (model["n"], model["levels"], model["p_move"], model["obs_accuracy"]) == (7, 6, 0.9, 0.85)
    assert (model["r_found"], model["r_out"], model["discount"]) == (20, -2, 0.9)
    assert (model["max_steps"], model["p_target_move"]) == (500, 0.05)
    assert model["prior"] == prior
    assert (planner["time_ms"], planner["simulations"], planner["seed"]) == (50, 400, 9)
    assert (planner["exploration"], planner["max_nodes"], planner["max_depth"]) == (2.5, 50000, 30)
    assert (planner["leaf"], planner["reuse_tree"], planner["belief"]) == ("rollout", False, "particle")
    assert planner["particles"] == 500 and planner["algorithm"] == "pomcp"
    assert config["start"] == {"x": 2, "y": 0, "z": 6}
    assert config["field"]["origin_ned_m"] == [10, -20]
    assert config["field"]["altitudes_m"] == [6, 12, 18, 24, 30, 36]
    assert (config["field"]["heading_deg"], config["field"]["cell_m"]) == (15, 8)
    assert (config["field"]["camera_hfov_deg"], config["field"]["min_alt_m"]) == (80, 4)
    # The side view reads the explicit altitudes.
    expect(page.locator("#level-text")).to_contain_text("level 6 of 6 · 36.0 m")
    assert console_errors == []


def test_a_preparing_mission_is_shown_so_and_turns_ready_live(page: Page, service: Service,
                                                              console_errors: list[str]) -> None:
    # A model no other test solves: its offline vectors take seconds to tens of seconds.
    created = service.create({"variant": "paper", "n": 7, "p_move": 0.77},
                             {"algorithm": "pomcp", "simulations": 100, "seed": 1})
    assert created["state"] == "preparing"
    page.goto(service.page_url(token=service.token, mission_id=created["id"]))
    badge = page.locator("#mission-state")
    # The solve takes 6 s or more even on a fast machine: the page sees it preparing ...
    expect(badge).to_have_text("preparing")
    expect(badge).to_have_attribute("data-state", "preparing")
    # ... and follows it to ready from the events websocket, with no reload.
    expect(badge).to_have_text("ready", timeout=WORK_TIMEOUT_S * 1000)
    assert service.client.get(f"/api/v1/missions/{created['id']}").json()["state"] == "ready"
    assert console_errors == []


def test_the_form_offers_the_services_own_planner_choices(page: Page, service: Service,
                                                          console_errors: list[str]) -> None:
    """Algorithms, leaf values and beliefs come from the service (planner.config through the
    OpenAPI document): the field planner and the baselines are offered, and fly."""
    from planner.config import ALGORITHMS, BELIEFS, LEAF_VALUES

    open_page(page, service)
    offered = page.locator("#f-planner-algorithm option").evaluate_all(
        "options => options.map(o => o.value)")
    assert offered == list(ALGORITHMS)
    leaves = page.locator("#f-planner-leaf option").evaluate_all("options => options.map(o => o.value)")
    assert leaves == ["", *LEAF_VALUES]
    beliefs = page.locator("#f-planner-belief option").evaluate_all(
        "options => options.map(o => o.value)")
    assert beliefs == ["", *BELIEFS]
    # field-search decides within a budget: its budget fields are shown, and it flies.
    page.select_option("#f-planner-algorithm", "field-search")
    expect(page.locator("#f-planner-time_ms")).to_be_visible()
    before = {m["id"] for m in service.client.get("/api/v1/missions").json()["missions"]}
    page.click("#create-submit")
    # The new mission, not one an earlier test left active (the page selects that on load).
    expect(page.locator("#create-result")).to_contain_text("created")
    mission_id = page.locator("#create-result").get_attribute("data-mission-id")
    expect(page.locator("#mission-title")).to_have_attribute("title", mission_id)
    expect(page.locator("#mission-state")).to_have_text("ready", timeout=WORK_TIMEOUT_S * 1000)
    missions = service.client.get("/api/v1/missions").json()["missions"]
    created = [m for m in missions if m["id"] not in before]
    assert [(m["id"], m["algorithm"]) for m in created] == [(mission_id, "field-search")]
    assert console_errors == []
