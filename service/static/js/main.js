// The operator's page: wires the document to the API client, the events feed, the
// mission timeline and the drawing modules. The document is touched here and in the
// two modules that fill their own parts of it (form_view.js, panels.js); the drawing
// modules only get canvas contexts.

import { Api, ApiError } from "./api.js";
import { areaControlFor, initAreaForm, withArea } from "./area_form.js";
import { fitCanvas } from "./canvas.js";
import { drawChart } from "./chart.js";
import { drawLegend } from "./colormap.js";
import { EventFeed } from "./events.js";
import { drawBeliefLayer, drawOverlay, gridLayout } from "./field_view.js";
import {
  applyVisibility,
  clearFormErrors,
  controlForField,
  fillForm,
  formValues,
  markFieldError,
  renderCreateForm,
  setFieldHelp,
  setSuggestions,
} from "./form_view.js";
import { Beeper, alertFor, enduranceLeftS, hideAlert, renderStrip, showAlert } from "./flight_strip.js";
import { DEFAULT_ALGORITHMS, applyPlannerChoices, buildMissionRequest, controlId, defaultValues } from "./mission_form.js";
import { initMissionDownloads, showMissionDownloads } from "./mission_downloads.js";
import { renderMind, renderTelemetry } from "./panels.js";
import { TeamPanel } from "./team_panel.js";
import { drawSideView } from "./side_view.js";
import { FINAL_STATES, Timeline, cellCentreNed, levelAltitude, nedToCellPoint } from "./timeline.js";
import { forgetToken, saveToken, takeToken } from "./token.js";

const LIST_POLL_MS = 2000;
const MISSION_POLL_MS = 1500;
const ABORT_CONFIRM_MS = 5000;
const COMMAND_CONFIRM_MS = 5000;
const STRIP_TICK_MS = 1000;

const $ = (id) => document.getElementById(id);

const page = {
  api: null,
  missions: [],
  selectedId: null,
  mission: null, // the last GET /missions/{id} answer (its summary fields kept fresh)
  timeline: null,
  feed: null,
  feedStatus: "–",
  followLive: true,
  shownSeq: null,
  telemetry: null,
  batteryFirst: null, // {atS, percent}: the first battery reading of this mission
  batteryLatest: null,
  beliefRequest: null,
  beliefWanted: false,
  listTimer: null,
  missionTimer: null,
  abortArmedUntil: 0,
  abortTimer: null,
  drawScheduled: false,
  beliefDrawnFor: null, // {belief, width, height}: what the belief layer shows now
  logLoadedFor: null,
  listedOnce: false,
  droneEvents: [],
  telemetryAtMs: null, // performance.now() when the last telemetry frame came
  takenOver: false, // a takeover seen and not yet released
  armedCommand: null, // {command, until}: Return and Land take a second press
  armedTimer: null,
  beeper: null,
  team: null, // TeamPanel: a team mission's other drones, their table and their stops
};

// ---------------------------------------------------------------- token and errors

function showAuthProblem(kind, detail) {
  const banner = $("auth-banner");
  const message =
    kind === "missing"
      ? "No operator token. Open the address the service printed when it started (http://HOST:PORT/?token=…), or paste the token below."
      : `The service refused the operator token${detail ? ` (${detail})` : ""}. Check the address the service printed when it started, or paste the right token below.`;
  $("auth-message").textContent = message;
  banner.hidden = false;
  banner.dataset.kind = kind;
  setServiceStatus("error", kind === "missing" ? "no token" : "token refused");
  stopPolling();
  stopFeed();
}

function hideAuthProblem() {
  $("auth-banner").hidden = true;
}

function setServiceStatus(kind, text) {
  const pill = $("service-status");
  pill.dataset.kind = kind;
  pill.textContent = text;
}

/** Route an API failure to the right place: the token banner, or the status pill. */
function reportApiError(error, where) {
  if (error instanceof ApiError && error.isAuth) {
    forgetToken(sessionStorage);
    showAuthProblem("refused", `${error.status}`);
    return true;
  }
  setServiceStatus("error", error instanceof ApiError && error.status === 0 ? "service unreachable" : `error ${where}`);
  return false;
}

// ---------------------------------------------------------------- missions list

function startPolling() {
  stopPolling();
  refreshMissions();
  page.listTimer = setInterval(refreshMissions, LIST_POLL_MS);
}

function stopPolling() {
  clearInterval(page.listTimer);
  page.listTimer = null;
  clearInterval(page.missionTimer);
  page.missionTimer = null;
}

let listInFlight = false;
async function refreshMissions() {
  if (!page.api || listInFlight) return;
  listInFlight = true;
  try {
    const missions = await page.api.listMissions();
    const first = !page.listedOnce;
    if (first && missions.length > 0) $("create-details").open = false;
    page.listedOnce = true;
    page.missions = missions;
    hideAuthProblem();
    setServiceStatus("ok", "connected");
    renderMissionList();
    if (first && !page.selectedId) {
      // Opened on no mission in particular: show the one in the air (the latest active).
      const active = missions.filter((m) => !FINAL_STATES.has(m.state)).sort((a, b) => (b.updated_at ?? 0) - (a.updated_at ?? 0));
      if (active.length > 0) selectMission(active[0].id);
    }
    const summary = missions.find((m) => m.id === page.selectedId);
    if (summary && page.mission) mergeSummary(summary);
  } catch (error) {
    reportApiError(error, "listing missions");
  } finally {
    listInFlight = false;
  }
}

function renderMissionList() {
  const body = $("missions-body");
  const rows = [...page.missions].sort((a, b) => (b.created_at ?? 0) - (a.created_at ?? 0));
  $("missions-empty").hidden = rows.length > 0;
  const fragment = document.createDocumentFragment();
  for (const listed of rows) {
    // The selected mission's row shows what the live feed knows, if that is newer.
    const live = listed.id === page.selectedId && page.mission && (page.mission.step ?? 0) >= (listed.step ?? 0);
    const mission = live ? { ...listed, state: page.mission.state, step: page.mission.step } : listed;
    const tr = document.createElement("tr");
    tr.dataset.missionId = mission.id;
    tr.tabIndex = 0;
    tr.setAttribute("aria-selected", String(mission.id === page.selectedId));
    const cells = [
      shortId(mission.id),
      null,
      String(mission.step ?? "–"),
      mission.algorithm ?? mission.config?.planner?.algorithm ?? "–",
    ];
    cells.forEach((text, i) => {
      const td = document.createElement("td");
      if (i === 1) td.append(stateBadge(mission.state));
      else td.textContent = text;
      if (i === 0) td.title = mission.id;
      tr.append(td);
    });
    fragment.append(tr);
  }
  body.replaceChildren(fragment);
}

function shortId(id) {
  return String(id).length > 12 ? `${String(id).slice(0, 10)}…` : String(id);
}

function stateBadge(state) {
  const span = document.createElement("span");
  span.className = "state-badge";
  span.dataset.state = state ?? "none";
  span.textContent = state ?? "–";
  return span;
}

function onMissionRowActivated(event) {
  const row = event.target.closest("tr[data-mission-id]");
  if (!row) return;
  if (event.type === "keydown" && event.key !== "Enter" && event.key !== " ") return;
  event.preventDefault();
  selectMission(row.dataset.missionId);
}

// ---------------------------------------------------------------- create form

async function onCreateSubmit(event) {
  event.preventDefault();
  clearFormErrors();
  $("create-result").hidden = true;
  const { body, errors } = withArea(buildMissionRequest(formValues()));
  const ids = Object.keys(errors);
  if (ids.length > 0) {
    for (const id of ids) markFieldError(id, errors[id]);
    showCreateError(`Check ${ids.length === 1 ? "the marked field" : `the ${ids.length} marked fields`}.`);
    $(ids[0])?.focus();
    return;
  }
  const button = $("create-submit");
  button.disabled = true;
  try {
    const created = await page.api.createMission(body);
    const result = $("create-result");
    result.replaceChildren(
      document.createTextNode(`Mission ${created.id} created. Drone token (shown only now): `),
      Object.assign(document.createElement("code"), { id: "created-token", textContent: created.token ?? "–" }),
    );
    result.dataset.missionId = created.id;
    result.hidden = false;
    // Room for the mission view; the result stays readable above the collapsed form.
    $("create-details").open = false;
    const selected = selectMission(created.id);
    await refreshMissions();
    await selected;
  } catch (error) {
    if (reportApiError(error, "creating the mission")) return;
    const field = error instanceof ApiError ? error.body?.error?.field : null;
    const id = areaControlFor(field) ?? controlForField(field);
    if (id) markFieldError(id, error.message);
    showCreateError(error.message || "The mission could not be created.");
  } finally {
    button.disabled = false;
  }
}

// The policy field offers the service's files (its `suggest` in mission_form.js).
const POLICY_FIELD = controlId("planner", "policy_file");

let policiesInFlight = false;
/** Offer the service's policy files in the policy field; without the list, typing still works. */
async function refreshPolicies() {
  if (!page.api || policiesInFlight) return;
  policiesInFlight = true;
  try {
    const answer = await page.api.listPolicies();
    const names = (answer?.policies ?? []).map((policy) => policy?.name).filter((name) => typeof name === "string");
    setSuggestions(POLICY_FIELD, names);
    setFieldHelp(
      POLICY_FIELD,
      answer?.policy_dir_configured === false
        ? "This service has no policy folder (serve --policy-dir): it refuses alpha-vectors missions."
        : names.length === 0
          ? "No .policy files in the service's policy folder yet; type a file's name once it is there."
          : `${names.length} .policy file${names.length === 1 ? "" : "s"} in the service's policy folder: pick one or type its name (paper variant only).`,
    );
  } catch (error) {
    if (error instanceof ApiError && error.isAuth) {
      reportApiError(error, "listing policies");
      return;
    }
    // What was offered before stays offered; the operator can type a name anyway.
    setFieldHelp(POLICY_FIELD, `The service's list of policy files could not be read (${error.message}); type the file's name.`);
  } finally {
    policiesInFlight = false;
  }
}

function onCreateFormToggle() {
  if ($("create-details").open) refreshPolicies();
}

// The variant the form showed last: a change of variant moves the algorithm from that
// variant's default to the new one's, and leaves an algorithm the operator chose.
let formVariant = null;

function onVariantChange() {
  const variant = $(controlId("model", "variant")).value;
  const algorithm = $(controlId("planner", "algorithm"));
  if (formVariant !== null && algorithm.value === DEFAULT_ALGORITHMS[formVariant]) {
    algorithm.value = DEFAULT_ALGORITHMS[variant];
  }
  formVariant = variant;
  applyVisibility();
}

function onAlgorithmChange() {
  applyVisibility();
  // A file may have been added since the form opened.
  if ($(controlId("planner", "algorithm")).value === "alpha-vectors") refreshPolicies();
}

function showCreateError(message) {
  const element = $("create-error");
  element.textContent = message;
  element.hidden = false;
}

// ---------------------------------------------------------------- one mission

function missionIdFromHash() {
  const match = /mission=([^&]+)/.exec(location.hash);
  return match ? decodeURIComponent(match[1]) : null;
}

async function selectMission(id) {
  if (!id) return;
  if (id !== page.selectedId) {
    stopFeed();
    page.selectedId = id;
    page.mission = null;
    page.timeline?.close();
    page.timeline = null;
    page.telemetry = null;
    page.team.reset();
    page.batteryFirst = null;
    page.batteryLatest = null;
    page.droneEvents = [];
    page.telemetryAtMs = null;
    page.takenOver = false;
    disarmCommand();
    hideAlert();
    $("command-status").textContent = "";
    page.followLive = true;
    page.shownSeq = null;
    page.logLoadedFor = null;
    page.beliefDrawnFor = null;
    disarmAbort();
    history.replaceState(null, "", `${location.pathname}${location.search}#mission=${encodeURIComponent(id)}`);
  }
  renderMissionList();
  await loadMission(id);
}

async function loadMission(id) {
  let mission;
  try {
    mission = await page.api.getMission(id);
  } catch (error) {
    if (reportApiError(error, "reading the mission")) return;
    if (error instanceof ApiError && error.status === 404) {
      $("mission-title").textContent = `Mission ${shortId(id)} not found`;
      $("mission-summary").textContent = "It may belong to another service or database.";
    }
    return;
  }
  if (page.selectedId !== id) return;
  applyMission(mission);
  if (FINAL_STATES.has(mission.state)) {
    stopFeed();
    await loadLog(id);
  } else if (!page.feed) {
    startFeed(id);
  }
  ensureMissionPoll();
  scheduleDraw();
}

/** Take in a mission as GET /missions/{id} (or the feed's snapshot) gives it. */
function applyMission(mission) {
  page.mission = mission;
  if (!page.timeline) page.timeline = newTimeline(mission);
  page.team.takeMission(mission);
  // A team's other drones count their own seq: their steps go to the team, not the timeline.
  for (const record of mission.history ?? []) if (!page.team.takeRecord(record)) page.timeline.ingest(record);
  if (mission.belief && !page.team.active) page.timeline.setBelief(mission.belief.seq ?? page.timeline.lastSeq, mission.belief);
  page.timeline.fillEntropy(); // the chart's earlier steps (a page opened mid-mission)
  if (Array.isArray(mission.events) && page.droneEvents.length === 0) {
    // The log's latest events (a page opened mid-mission, or a finished one), newest first.
    page.droneEvents = mission.events.slice(-6).reverse().map(loggedEvent);
  }
  if (mission.telemetry) {
    page.telemetry = mission.telemetry;
    const ageS = Date.now() / 1000 - (mission.telemetry.received_at ?? 0);
    page.telemetryAtMs = performance.now() - Math.max(0, ageS) * 1000;
    if (mission.telemetry.authority === "pilot") page.takenOver = true;
  }
  scheduleDraw();
}

/** The mission's timeline; the beliefs it lacks come from the service's log, step by step. */
function newTimeline(mission) {
  const id = mission.id;
  const timeline = new Timeline(mission, {
    fetchBelief: (seq) => page.api.getStepBelief(id, seq).catch((error) => {
      if (error instanceof ApiError && error.status === 404) return null; // not logged
      throw error;
    }),
    onBelief: () => {
      if (page.timeline === timeline) scheduleDraw();
    },
    onBeliefError: (error) => {
      if (page.timeline === timeline) reportApiError(error, "reading a step's belief");
    },
  });
  return timeline;
}

/** An event of the log (`{id, at, source, event, data}`) as the drone's events list shows it. */
function loggedEvent(row) {
  const data = row.data ?? {};
  if (row.source === "operator") {
    return { event: "command", message: `${data.command} by ${data.by}${data.forwarded === false ? " (not sent)" : ""}`, received_at: row.at };
  }
  return { ...data, event: row.event, received_at: row.at };
}

/** The log of an ended mission, for the replay (it has every step, the history may not). */
async function loadLog(id) {
  if (page.logLoadedFor === id) return;
  try {
    const log = await page.api.getLog(id);
    // Records: {"type": "mission"}, then {"type": "step", ...} for each step, then {"type": "end"}.
    for (const row of log) {
      if (row?.type === "step" && !page.team.takeRecord(row)) page.timeline.ingest(row);
    }
    page.logLoadedFor = id;
    page.timeline.fillEntropy();
    scheduleDraw();
  } catch (error) {
    if (reportApiError(error, "reading the log")) return;
    // Without the log the replay covers the history the mission gave.
    page.logLoadedFor = id;
    $("replay-status").textContent = "The log could not be read; replaying the mission's history.";
  }
}

function mergeSummary(summary) {
  // The list is polled, the feed is live: a summary older than what the feed brought
  // (fewer steps) must not take the view back.
  const before = page.mission.state;
  if ((summary.step ?? 0) < (page.mission.step ?? 0)) return;
  if (summary.step === page.mission.step && !FINAL_STATES.has(summary.state) && FINAL_STATES.has(before)) return;
  Object.assign(page.mission, summary);
  if (before !== summary.state && FINAL_STATES.has(summary.state)) {
    // Ended while we watched: fetch the final steps and the log.
    loadMission(page.selectedId);
  }
  scheduleDraw();
}

/** A slow safety net beside the feed: the summary is re-read while the feed is not open. */
function ensureMissionPoll() {
  if (page.missionTimer) return;
  page.missionTimer = setInterval(() => {
    if (!page.selectedId || !page.mission) return;
    if (FINAL_STATES.has(page.mission.state)) return;
    if (page.feedStatus !== "open") loadMission(page.selectedId);
  }, MISSION_POLL_MS);
}

// ---------------------------------------------------------------- live feed

function startFeed(id) {
  stopFeed();
  const feed = new EventFeed(page.api.eventsUrl(id), {
    onFrame: (frame) => {
      if (page.selectedId === id) handleFrame(frame);
    },
    onStatus: (status, detail) => {
      if (page.feed !== feed) return;
      page.feedStatus = status;
      $("feed-status").textContent = { open: "live", connecting: "connecting…", retrying: detail ?? "retrying", closed: "closed", auth: "token refused" }[status] ?? status;
      $("feed-status").dataset.status = status;
      if (status === "auth") showAuthProblem("refused", detail);
    },
    shouldReconnect: () => page.selectedId === id && page.mission && !FINAL_STATES.has(page.mission.state),
  });
  page.feed = feed;
  feed.start();
}

function stopFeed() {
  if (page.feed) page.feed.stop();
  page.feed = null;
  page.feedStatus = "–";
  $("feed-status").textContent = "–";
}

function handleFrame(frame) {
  const timeline = page.timeline;
  if (!timeline) return;
  const type = frame.type;
  let changed = false;
  const record = frame.step ?? frame.record ?? (Number.isInteger(frame.seq) && (type === "step" || type === "decision" || frame.observation) ? frame : null);
  // Another drone of a team: its table row, path and the live belief, not drone 0's views.
  const other = page.team.takeFrame(frame, page.mission);
  if (other) changed = true;
  if (record && page.team.takeRecord(record, frame.belief)) {
    page.mission.step = Math.max(page.mission.step ?? 0, page.team.tracks.arrivals);
  } else if (record && timeline.ingest(record)) changed = true;
  if (other) {
    if (type === "telemetry" && typeof frame.event === "string") {
      page.droneEvents = [{ ...frame, event: `drone ${frame.drone}: ${frame.event}` }, ...page.droneEvents].slice(0, 6);
    }
  } else if (frame.belief && typeof frame.belief === "object") {
    const belief = frame.belief;
    const seq = Number.isInteger(belief.seq) ? belief.seq : Number.isInteger(frame.seq) ? frame.seq : timeline.lastSeq;
    if (timeline.setBelief(seq, belief)) changed = true;
  } else if (record && !page.team.active) {
    requestBelief();
  }
  const alert = alertFor(frame, page.telemetry);
  if (alert) raiseAlert(alert, frame.received_at);
  if (type === "command") {
    $("command-status").textContent = `${frame.command} sent by ${frame.by} (command ${frame.id})`;
    const line = { event: "command", message: `${frame.command} by ${frame.by}`, received_at: frame.at };
    page.droneEvents = [line, ...page.droneEvents].slice(0, 6);
    changed = true;
  }
  if (type === "telemetry" && !other) {
    trackAuthority(frame);
    page.telemetry = frame;
    page.telemetryAtMs = performance.now();
    if (Number.isFinite(frame.battery_percent)) {
      // The drain since the first reading of this mission: what endurance is estimated from.
      const sample = { atS: Number.isFinite(frame.received_at) ? frame.received_at : Date.now() / 1000, percent: frame.battery_percent };
      if (!page.batteryFirst || sample.percent > page.batteryFirst.percent) page.batteryFirst = sample; // a new battery
      page.batteryLatest = sample;
    }
    // The drone's own events (failsafes, refusals, the end): the last few, newest first.
    if (typeof frame.event === "string") page.droneEvents = [frame, ...page.droneEvents].slice(0, 6);
    changed = true;
  }
  // Only the service's own frames speak for the mission's state (telemetry is the drone's).
  const state = type === "snapshot" ? frame.mission?.state : type === "step" || type === "state" ? frame.state : undefined;
  if (page.mission && typeof state === "string" && state !== page.mission.state) {
    page.mission.state = state;
    changed = true;
    if (FINAL_STATES.has(state)) loadMission(page.selectedId);
  }
  if (record && page.mission && !other) {
    page.mission.step = Math.max(page.mission.step ?? 0, timeline.lastSeq + 1, page.team.tracks?.arrivals ?? 0);
    page.mission.next_action = timeline.records[timeline.lastSeq]?.action ?? null;
  }
  if (type === "snapshot" && frame.mission) {
    // The feed's first frame: the mission as it is now, so nothing missed while away.
    applyMission({ ...page.mission, ...frame.mission });
  }
  if (type === "link" && page.mission) {
    // A team's link is connected while any of its drones' is.
    page.mission.link_connected = page.team.active ? page.mission.team.some((e) => e.link) : Boolean(frame.connected);
    changed = true;
  }
  if (changed) scheduleDraw();
}

// ---------------------------------------------------------------- flight strip: commands, alerts

function raiseAlert(alert, atS) {
  showAlert(alert, atS);
  page.beeper.beep();
  $("alert-banner").dataset.beeps = String(page.beeper.beeps);
}

/** Who has the vehicle, from the agent's telemetry and events (Release follows it). */
function trackAuthority(frame) {
  if (frame.event === "takeover" || frame.authority === "pilot") page.takenOver = true;
  else if (frame.authority === "agent" || frame.authority === "paused") page.takenOver = false;
  if (frame.event === "command") {
    const verdict = frame.accepted ? "accepted" : "refused";
    $("command-status").textContent = `${frame.command} (command ${frame.id ?? "?"}) ${verdict}: ${frame.message ?? ""}`;
    if (frame.accepted && frame.command === "release") page.takenOver = false;
  }
}

function drawStrip() {
  const mission = page.mission;
  const ended = mission && FINAL_STATES.has(mission.state);
  const first = page.timeline?.records?.[0];
  const startedAt = first?.received_at ?? mission?.created_at;
  const nowS = ended && Number.isFinite(mission.ended_at) ? mission.ended_at : Date.now() / 1000;
  const telemetryAgeS = page.telemetryAtMs === null ? Infinity : (performance.now() - page.telemetryAtMs) / 1000;
  const enduranceS = enduranceLeftS(page.batteryFirst, page.batteryLatest);
  renderStrip({ mission, telemetry: page.telemetry, telemetryAgeS, startedAt, nowS, enduranceS });
  if (!mission) return;
  const live = !ended && Boolean(mission.link_connected);
  const lost = page.telemetry?.authority === "lost";
  for (const button of document.querySelectorAll(".strip-commands button[data-command]")) {
    const release = button.dataset.command === "release";
    button.disabled = !live || (release ? !page.takenOver : page.takenOver || lost);
    button.title = !live ? "no drone link" : release && !page.takenOver ? "only after a takeover" : !release && page.takenOver ? "taken over: release first" : "";
  }
}

function onCommandClick(event) {
  const button = event.currentTarget;
  const command = button.dataset.command;
  if (!page.selectedId || button.disabled) return;
  if (button.dataset.confirm && page.armedCommand?.command !== command) {
    // Two presses, no modal, for what ends the flight (as for Abort).
    disarmCommand();
    page.armedCommand = { command, label: button.textContent };
    button.textContent = button.dataset.confirm;
    button.dataset.armed = "true";
    page.armedTimer = setTimeout(disarmCommand, COMMAND_CONFIRM_MS);
    return;
  }
  disarmCommand();
  sendCommand(page.selectedId, command);
}

function disarmCommand() {
  clearTimeout(page.armedTimer);
  const armed = page.armedCommand;
  page.armedCommand = null;
  if (!armed) return;
  const button = document.querySelector(`.strip-commands button[data-command="${armed.command}"]`);
  if (button) {
    button.textContent = armed.label;
    delete button.dataset.armed;
  }
}

async function sendCommand(id, command) {
  $("command-status").textContent = `${command}: sending…`;
  try {
    const answer = await page.api.sendCommand(id, command);
    if (page.selectedId === id) $("command-status").textContent = `${command} sent (command ${answer.id}); waiting for the drone's answer`;
  } catch (error) {
    if (!reportApiError(error, "sending a command") && page.selectedId === id) {
      $("command-status").textContent = `${command} not sent: ${error.message}`;
    }
  }
}

function onMuteClick() {
  page.beeper.setMuted(!page.beeper.muted);
  showMute();
}

function showMute() {
  const button = $("mute-button");
  button.setAttribute("aria-pressed", String(page.beeper.muted));
  button.textContent = page.beeper.muted ? "Unmute" : "Mute";
  button.title = page.beeper.muted ? "alert sounds are off" : "turn alert sounds off";
}

/** The current belief, when a step frame came without one (one request at a time). */
function requestBelief() {
  page.beliefWanted = true;
  if (page.beliefRequest) return;
  const id = page.selectedId;
  page.beliefWanted = false;
  page.beliefRequest = page.api
    .getBelief(id)
    .then((belief) => {
      if (page.selectedId === id && page.timeline && belief) {
        const seq = Number.isInteger(belief.seq) ? belief.seq : page.timeline.lastSeq;
        if (page.timeline.setBelief(seq, belief)) scheduleDraw();
      }
    })
    .catch((error) => {
      if (!(error instanceof ApiError && error.status === 404)) reportApiError(error, "reading the belief");
    })
    .finally(() => {
      page.beliefRequest = null;
      if (page.beliefWanted) requestBelief();
    });
}

// ---------------------------------------------------------------- abort

function onAbortClick() {
  if (!page.selectedId || !page.mission || FINAL_STATES.has(page.mission.state)) return;
  const button = $("abort-button");
  if (Date.now() > page.abortArmedUntil) {
    // Two presses, no modal: a stray tap on a tablet must not end a search.
    page.abortArmedUntil = Date.now() + ABORT_CONFIRM_MS;
    button.textContent = "Press again to abort";
    button.dataset.armed = "true";
    clearTimeout(page.abortTimer);
    page.abortTimer = setTimeout(disarmAbort, ABORT_CONFIRM_MS);
    return;
  }
  disarmAbort();
  abortMission(page.selectedId);
}

function disarmAbort() {
  page.abortArmedUntil = 0;
  clearTimeout(page.abortTimer);
  const button = $("abort-button");
  button.textContent = "Abort mission";
  delete button.dataset.armed;
}

async function abortMission(id) {
  const button = $("abort-button");
  button.disabled = true;
  try {
    const answer = await page.api.abortMission(id);
    if (page.mission && page.selectedId === id && answer?.state) page.mission.state = answer.state;
    await loadMission(id);
    await refreshMissions();
  } catch (error) {
    if (!reportApiError(error, "aborting")) $("mission-summary").textContent = `Abort failed: ${error.message}`;
  } finally {
    scheduleDraw();
  }
}

// ---------------------------------------------------------------- the log, to keep

async function onLogClick() {
  const id = page.selectedId;
  if (!id) return;
  try {
    const blob = await page.api.downloadLog(id);
    const link = document.createElement("a");
    link.href = URL.createObjectURL(blob);
    link.download = `mission-${id}.jsonl`;
    document.body.append(link);
    link.click();
    link.remove();
    // Revoked after the click has been handled: the download has its own copy by then.
    setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
  } catch (error) {
    if (!reportApiError(error, "downloading the log")) $("mission-summary").textContent = `The log could not be downloaded: ${error.message}`;
  }
}

// ---------------------------------------------------------------- replay slider

function onSliderInput() {
  const slider = $("step-slider");
  const value = Number(slider.value);
  page.followLive = value >= Number(slider.max) && !isFinal();
  page.shownSeq = value;
  scheduleDraw();
}

function onLiveClick() {
  page.followLive = true;
  page.shownSeq = null;
  scheduleDraw();
}

function isFinal() {
  return page.mission ? FINAL_STATES.has(page.mission.state) : false;
}

// ---------------------------------------------------------------- drawing

function scheduleDraw() {
  if (page.drawScheduled) return;
  page.drawScheduled = true;
  requestAnimationFrame(() => {
    page.drawScheduled = false;
    draw();
  });
}

function draw() {
  const mission = page.mission;
  const timeline = page.timeline;
  drawHeader(mission, timeline);
  if (!timeline) return;
  const last = timeline.lastSeq;
  const slider = $("step-slider");
  slider.max = String(Math.max(0, last));
  slider.disabled = last < 0;
  let seq = page.followLive || page.shownSeq === null ? last : Math.min(page.shownSeq, last);
  if (seq < 0) seq = 0;
  slider.value = String(seq);
  $("slider-value").textContent = last < 0 ? "–" : `${seq} / ${last}`;
  $("live-button").disabled = page.followLive || isFinal();
  $("replay-status").textContent =
    (last < 0 ? "Waiting for the first observation." : isFinal() ? "Replay of the finished mission." : page.followLive ? "Following live." : "Replaying an earlier step.")
    + (page.team.active ? " The slider steps through drone 0's decisions." : "");

  const snapshot = timeline.snapshot(seq);
  const config = timeline.config;
  drawFound(mission, timeline);
  // A team, live: the belief after the latest report from any drone, and its find.
  const live = page.followLive ? page.team.liveBelief() : null;
  const target = snapshot.target ?? (page.followLive || isFinal() ? page.team.tracks?.target ?? null : null);
  drawField(config, live ? { ...snapshot, belief: live.belief, beliefSeq: snapshot.seq, beliefSource: live.drone === null ? "mission" : `drone ${live.drone}`, target } : { ...snapshot, target });
  page.team.render(mission, isFinal());
  drawSide(config, snapshot);
  const record = snapshot.record;
  renderMind(record, record ? timeline.records[record.seq - 1] ?? null : null, config.planner.algorithm ?? mission?.algorithm);
  drawSeries(timeline, seq);
  renderTelemetry(page.telemetry, page.droneEvents);
  drawStrip();
}

function drawHeader(mission, timeline) {
  $("abort-button").disabled = !mission || FINAL_STATES.has(mission.state);
  $("log-button").disabled = !mission;
  showMissionDownloads(mission);
  const row = mission && document.querySelector(`#missions-body tr[data-mission-id="${CSS.escape(mission.id)}"]`);
  if (row) {
    row.cells[1].replaceChildren(stateBadge(mission.state));
    row.cells[2].textContent = String(mission.step ?? "–");
  }
  if (!mission) return;
  $("mission-title").textContent = `Mission ${shortId(mission.id)}`;
  $("mission-title").title = mission.id;
  const config = timeline?.config;
  const planner = config?.planner ?? {};
  const budget = [planner.time_ms ? `${planner.time_ms} ms` : null, planner.simulations ? `${planner.simulations} simulations` : null]
    .filter(Boolean)
    .join(" or ");
  $("mission-summary").textContent = config
    ? `${config.variant} ${config.n}×${config.n}, ${config.levels} levels · ${planner.algorithm ?? mission.algorithm}${budget ? ` (${budget})` : ""}${mission.end_reason ? ` · ${mission.end_reason}` : ""}`
    : "";
  const badge = $("mission-state");
  badge.dataset.state = mission.state;
  badge.textContent = mission.state;
  $("mission-step").textContent = String(mission.step ?? "–");
  $("mission-action").textContent = mission.next_action ?? (FINAL_STATES.has(mission.state) ? "none (ended)" : "–");
  $("link-status").textContent = mission.link_connected ? "connected" : "not connected";
  $("link-status").dataset.connected = String(Boolean(mission.link_connected));
}

/** Where the target is, once found: the cell, and where to send a ground team. */
function drawFound(mission, timeline) {
  const banner = $("found-banner");
  const found = { ...timeline.snapshot(timeline.lastSeq) };
  found.target = found.target ?? page.team.tracks?.target ?? null;
  if (!mission || mission.state !== "found" || !found.target) {
    banner.hidden = true;
    return;
  }
  const { config } = timeline;
  const steps = page.team.active ? mission.step : timeline.derive().foundSeq;
  if (config.variant !== "field") {
    banner.textContent = `Target found, under the drone, after ${steps} actions (paper variant: no ground position).`;
  } else {
    const { x, y } = found.target;
    const ned = cellCentreNed(config, x, y);
    const where = ned
      ? `: ${Math.abs(ned.north).toFixed(1)} m ${ned.north >= 0 ? "north" : "south"}, ${Math.abs(ned.east).toFixed(1)} m ${ned.east >= 0 ? "east" : "west"} of home (cell centre)`
      : "";
    banner.textContent = `Target found at cell (${x}, ${y}) after ${steps} actions${where}.`;
  }
  banner.hidden = false;
}

function drawField(config, snapshot) {
  const beliefCanvas = $("belief-layer");
  const { ctx, width, height } = fitCanvas(beliefCanvas);
  const layout = gridLayout(width, height, config.n);
  const drawn = page.beliefDrawnFor;
  // The belief layer is redrawn only when the belief or the size changed.
  if (!drawn || drawn.belief !== snapshot.belief || drawn.width !== width || drawn.height !== height || drawn.n !== config.n) {
    const { max, total, scaleMax } = drawBeliefLayer(ctx, layout, snapshot.belief, { variant: config.variant });
    page.beliefDrawnFor = { belief: snapshot.belief, width, height, n: config.n };
    beliefCanvas.dataset.beliefSeq = snapshot.beliefSeq ?? "";
    beliefCanvas.dataset.n = String(config.n);
    beliefCanvas.dataset.beliefSource = snapshot.beliefSource ?? "";
    $("legend-text").textContent = snapshot.belief
      ? `0 … ${percentText(scaleMax / (total || 1))} and up · likeliest ${likeliestText(config, snapshot.belief)} ${percentText(max / (total || 1))}${snapshot.beliefSeq !== snapshot.seq ? ` · belief of step ${snapshot.beliefSeq}` : ""}${snapshot.beliefSource === "log" ? " · from the log" : ""}`
      : "belief not known yet";
  }
  const overlay = fitCanvas($("overlay-layer"));
  const live = livePoint(config);
  drawOverlay(overlay.ctx, layout, {
    variant: config.variant,
    pose: snapshot.pose,
    path: snapshot.path,
    looks: snapshot.looks,
    target: snapshot.target,
    live,
  });
  page.team.drawOverlay(overlay.ctx, layout, $("overlay-layer"));
  const pose = snapshot.pose ?? {};
  const overlayCanvas = $("overlay-layer");
  overlayCanvas.dataset.live = live ? `${live.x.toFixed(1)},${live.y.toFixed(1)}` : "";
  overlayCanvas.dataset.drone = config.variant === "field" ? `${pose.x},${pose.y},${pose.z}` : `?,?,${pose.z}`;
  overlayCanvas.dataset.looks = String(snapshot.looks.length);
  overlayCanvas.dataset.target = snapshot.target ? `${snapshot.target.x},${snapshot.target.y}` : "";
  const seen = snapshot.looks.filter((l) => l.detection).length;
  $("field-stack").closest("figure").dataset.variant = config.variant;
  $("field-caption").textContent =
    config.variant === "field"
      ? `x east →, y north ↑ · ${snapshot.looks.length} looks (${seen} seen)${snapshot.target ? ` · target at (${snapshot.target.x}, ${snapshot.target.y})` : ""}`
      : `centred on the drone: where the target lies from it${snapshot.target ? " · target found" : ""}`;
}

// Telemetry older than this is not drawn as the vehicle's live position.
const LIVE_POSITION_MAX_AGE_S = 5;

/** The vehicle's live position as a grid point, while following live with fresh telemetry. */
function livePoint(config) {
  const position = page.telemetry?.position;
  if (!page.followLive || !position || page.telemetryAtMs === null) return null;
  if ((performance.now() - page.telemetryAtMs) / 1000 > LIVE_POSITION_MAX_AGE_S) return null;
  return nedToCellPoint(config, Number(position.north_m), Number(position.east_m));
}

/** Where the belief peaks: the target's cell (field) or its offset from the drone (paper). */
function likeliestText(config, belief) {
  let best = 0;
  for (let i = 1; i < belief.length; i += 1) if (belief[i] > belief[best]) best = i;
  const n = config.n;
  const x = best % n;
  const y = Math.floor(best / n);
  // A flat stretch of belief has many peaks: say so rather than single one out.
  let ties = 0;
  for (const p of belief) if (p >= belief[best] * (1 - 1e-9)) ties += 1;
  const more = ties > 1 ? ` and ${ties - 1} more as likely,` : "";
  if (config.variant === "field") return `cell (${x}, ${y})${more}`;
  // The belief is over the drone's offset from the target; the target is the other way.
  const h = (n - 1) / 2;
  return `target at (${h - x}, ${h - y}) from the drone${more}`;
}

function percentText(share) {
  const value = 100 * share;
  return `${value >= 10 ? value.toFixed(0) : value >= 1 ? value.toFixed(1) : value.toFixed(2)}%`;
}

function drawSide(config, snapshot) {
  const { ctx, width, height } = fitCanvas($("side-canvas"));
  drawSideView(ctx, width, height, { variant: config.variant, n: config.n, levels: config.levels, pose: snapshot.pose });
  const z = snapshot.pose?.z;
  if (!Number.isInteger(z)) {
    $("level-text").textContent = "level unknown";
    return;
  }
  const altitude = levelAltitude(config, z);
  const span = 2 * z - 1;
  $("level-text").textContent = `level ${z} of ${config.levels}${altitude !== null ? ` · ${altitude.toFixed(1)} m` : ""} · sees ${span}×${span} cells`;
}

function drawSeries(timeline, seq) {
  const { ctx, width, height } = fitCanvas($("chart-canvas"));
  const { entropy, latency, success, searched } = timeline.series();
  // Both variants' beliefs are over n*n cells: log2 of that is the entropy of a flat one.
  const cells = timeline.n * timeline.n;
  drawChart(ctx, width, height, {
    entropy, latency, success, searched, cursor: timeline.lastSeq >= 0 ? seq : null, maxEntropy: Math.log2(cells),
  });
  $("chart-canvas").dataset.effort = success.some(Number.isFinite) ? "drawn" : "none";
}

// ---------------------------------------------------------------- start

// How long the page waits for the service's OpenAPI document before it builds the form
// from its own lists.
const CHOICES_TIMEOUT_MS = 3000;

async function loadPlannerChoices() {
  try {
    const answer = await fetch("/openapi.json", { signal: AbortSignal.timeout(CHOICES_TIMEOUT_MS) });
    if (answer.ok && applyPlannerChoices(await answer.json())) return;
  } catch {
    // fall through: the page's own lists
  }
  console.warn("the service's planner choices could not be read; the form offers the page's own");
}

async function start() {
  const { token, cleanedHref } = takeToken(location.href, sessionStorage);
  if (cleanedHref !== null) history.replaceState(null, "", cleanedHref);
  await loadPlannerChoices();
  renderCreateForm();
  initAreaForm();
  initMissionDownloads();
  formVariant = $(controlId("model", "variant")).value;
  const legend = $("legend-canvas");
  drawLegend(legend.getContext("2d"), legend.width, legend.height);

  $("token-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const value = $("token-input").value.trim();
    if (!value) return;
    saveToken(sessionStorage, value);
    $("token-input").value = "";
    connect(value);
  });
  $("missions-body").addEventListener("click", onMissionRowActivated);
  $("missions-body").addEventListener("keydown", onMissionRowActivated);
  $("refresh-missions").addEventListener("click", refreshMissions);
  $("create-form").addEventListener("submit", onCreateSubmit);
  $("create-reset").addEventListener("click", () => {
    fillForm(defaultValues());
    formVariant = $(controlId("model", "variant")).value;
  });
  $(controlId("model", "variant")).addEventListener("change", onVariantChange);
  $(controlId("planner", "algorithm")).addEventListener("change", onAlgorithmChange);
  $("create-details").addEventListener("toggle", onCreateFormToggle);
  $("abort-button").addEventListener("click", onAbortClick);
  $("log-button").addEventListener("click", onLogClick);
  $("step-slider").addEventListener("input", onSliderInput);
  $("live-button").addEventListener("click", onLiveClick);
  for (const button of document.querySelectorAll(".strip-commands button[data-command]")) {
    button.addEventListener("click", onCommandClick);
  }
  page.beeper = new Beeper();
  page.team = new TeamPanel({
    section: $("team-section"),
    body: $("team-body"),
    status: $("team-status"),
    api: () => page.api,
    onChanged: scheduleDraw,
    onStopped: (id) => loadMission(id),
  });
  showMute();
  $("mute-button").addEventListener("click", onMuteClick);
  $("alert-dismiss").addEventListener("click", hideAlert);
  setInterval(drawStrip, STRIP_TICK_MS);
  window.addEventListener("hashchange", () => selectMission(missionIdFromHash()));
  new ResizeObserver(() => {
    page.beliefDrawnFor = null;
    scheduleDraw();
  }).observe($("field-stack"));

  if (!token) {
    showAuthProblem("missing");
    return;
  }
  connect(token);
}

function connect(token) {
  page.api = new Api(location.href, token);
  hideAuthProblem();
  setServiceStatus("idle", "connecting…");
  startPolling();
  if ($("create-details").open) refreshPolicies();
  const id = missionIdFromHash();
  if (id) selectMission(id);
}

start();
