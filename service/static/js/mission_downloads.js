// A mission's files for the search manager (docs/geo.md, "Formats"; docs/api.md, "More of
// a mission"): the search summary as a PDF or an HTML page, and the mission on the map as
// GeoJSON, KML or GPX, for CalTopo, QGIS or Google Earth.
//
// Each is fetched with the operator token (a link cannot carry the Authorization header),
// into a Blob, and saved under the name the service gives it. Only a mission created from
// an area on the map has them: for any other the buttons are disabled and the panel says
// why. A refusal (the service's 409 no_area, a 5xx, an unreachable service) is shown in the
// panel's status line with the service's own message.

import { Api, ApiError } from "./api.js";
import { loadToken } from "./token.js";

/** What the panel offers: the route under the mission, and the name used if the service gives none. */
export const DOWNLOADS = [
  { key: "report-pdf", label: "Summary (PDF)", what: "the search summary (PDF)", path: "report?format=pdf", suffix: "-report.pdf" },
  { key: "report-html", label: "Summary (HTML)", what: "the search summary (HTML)", path: "report?format=html", suffix: "-report.html" },
  { key: "geojson", label: "GeoJSON", what: "the GeoJSON export", path: "export?format=geojson", suffix: ".geojson" },
  { key: "kml", label: "KML", what: "the KML export", path: "export?format=kml", suffix: ".kml" },
  { key: "gpx", label: "GPX", what: "the GPX export", path: "export?format=gpx", suffix: ".gpx" },
];

// The object URL outlives the click by this much: the download has its own copy by then.
const REVOKE_AFTER_MS = 10_000;

const $ = (id) => document.getElementById(id);
export const downloadButtonId = (key) => `download-${key}`;

const shown = { missionId: null, hasArea: null, busy: new Set() };

/** Why a mission has no exports or summary, or null when it has them. */
export function noAreaReason(mission) {
  if (!mission) return null;
  if (mission.config?.area) return null;
  const model = mission.config?.model ?? {};
  const n = model.n ?? mission.config?.n;
  const grid = Number.isInteger(n) ? `a grid of ${n} × ${n} cells` : "a grid";
  const variant = model.variant ?? mission.variant;
  return `Created as ${grid}${variant === "paper" ? " (paper variant)" : ""}, not from an area on the map: this mission has no place on the map, so no search summary and no exports. A mission created from a search area has them.`;
}

function setStatus(text, kind = "") {
  const status = $("downloads-status");
  if (!status) return;
  status.textContent = text;
  status.dataset.kind = kind;
}

function render() {
  const panel = $("downloads");
  if (!panel) return;
  const enabled = shown.missionId !== null && shown.hasArea === true;
  panel.dataset.area = shown.missionId === null ? "unknown" : shown.hasArea ? "area" : "none";
  for (const item of DOWNLOADS) {
    const button = $(downloadButtonId(item.key));
    if (button) button.disabled = !enabled || shown.busy.has(item.key);
  }
}

/**
 * Follow the mission the page shows (a `GET /missions/{id}` answer, or null): called on
 * every draw, it does something only when the mission or whether it has an area changes.
 */
export function showMissionDownloads(mission) {
  const missionId = mission?.id ?? null;
  const hasArea = mission ? Boolean(mission.config?.area) : null;
  if (missionId === shown.missionId && hasArea === shown.hasArea) return;
  const changedMission = missionId !== shown.missionId;
  shown.missionId = missionId;
  shown.hasArea = hasArea;
  if (changedMission) shown.busy.clear();
  const reason = $("downloads-reason");
  if (reason) {
    const text = noAreaReason(mission);
    reason.textContent = text ?? "";
    reason.hidden = text === null;
  }
  if (changedMission) setStatus("");
  render();
}

function save(blob, filename) {
  const link = document.createElement("a");
  link.href = URL.createObjectURL(blob);
  link.download = filename;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), REVOKE_AFTER_MS);
}

function failureText(item, error) {
  if (error instanceof ApiError && error.isAuth) {
    return `The service refused the operator token (${error.status}) for ${item.what}: reload the page with the address the service printed.`;
  }
  const status = error instanceof ApiError && error.status > 0 ? ` (${error.status})` : "";
  return `${item.what[0].toUpperCase()}${item.what.slice(1)} could not be downloaded${status}: ${error.message}`;
}

async function onDownload(item) {
  const missionId = shown.missionId;
  if (missionId === null || !shown.hasArea || shown.busy.has(item.key)) return;
  shown.busy.add(item.key);
  render();
  setStatus(`Preparing ${item.what}…`, "busy");
  try {
    const api = new Api(location.href, loadToken(window.sessionStorage));
    const { blob, filename } = await api.download(
      `missions/${encodeURIComponent(missionId)}/${item.path}`, `mission-${missionId}${item.suffix}`);
    save(blob, filename);
    if (shown.missionId === missionId) setStatus(`Downloaded ${filename} (${blob.size} bytes).`, "ok");
  } catch (error) {
    // An answer for a mission no longer shown is not this one's news.
    if (shown.missionId === missionId) setStatus(failureText(item, error), "error");
  } finally {
    if (shown.missionId === missionId) shown.busy.delete(item.key);
    render();
  }
}

/** Build the panel's buttons in `#downloads-buttons`. */
export function initMissionDownloads() {
  const container = $("downloads-buttons");
  if (!container) return;
  container.replaceChildren(...DOWNLOADS.map((item) => {
    const button = Object.assign(document.createElement("button"), {
      type: "button", id: downloadButtonId(item.key), className: "secondary", textContent: item.label, disabled: true,
    });
    button.dataset.download = item.key;
    button.setAttribute("aria-describedby", "downloads-reason downloads-status");
    button.addEventListener("click", () => onDownload(item));
    return button;
  }));
  render();
}
