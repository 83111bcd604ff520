// The create form's search area (docs/geo.md, docs/api.md "A mission from an area"): a
// field mission laid out from a polygon on the map instead of n cells and an origin.
//
// The operator pastes or loads (read here, in the browser) a GeoJSON, KML or GPX polygon,
// gives the cell size, home, and optionally the last known point with the subject's
// category, a floor and a corridor. "Preview prior" asks the service to lay the area out
// (POST /api/v1/areas/preview, nothing created) and draws the area, the LKP, its rings and
// the prior heat map, with a scale bar in metres and a north arrow, over the map tiles when
// the service has them. Create sends the `area` block (`withArea`, called by main.js); a
// 422 from either is shown at the field it names (`areaControlFor`).

import { Api, ApiError } from "./api.js";
import { drawAreaLayer, drawTilesUnder } from "./area_layer.js";
import { fitCanvas } from "./canvas.js";
import { drawBeliefLayer, gridLayout } from "./field_view.js";
import { clearFormErrors, markFieldError, setFieldHelp } from "./form_view.js";
import { controlId, enumOf } from "./mission_form.js";
import { loadToken } from "./token.js";

// The service's categories replace these at start (its OpenAPI document's `AreaIn`).
export const CATEGORIES = ["hiker", "dementia", "child-7-9", "despondent"];
// A file rides inline in the JSON body, whose cap is the service's MAX_BODY_BYTES (1 MiB).
const MAX_FILE_BYTES = 1_048_576;
const CHOICES_TIMEOUT_MS = 3000;
// What an area mission takes from the area: the form's own fields for them are not sent.
const REPLACED_MODEL_FIELDS = ["n", "levels", "prior"];
const RING_NAMES = ["25%", "50%", "75%", "95%"];

// kind: float | int | select | text (a file's text: pasted, or loaded from `accept` files).
export const AREA_FIELDS = [
  { name: "polygon", label: "Area (GeoJSON, KML or GPX)", kind: "text", accept: ".geojson,.json,.kml,.gpx",
    help: "paste the polygon or load its file: GeoJSON, KML, or a GPX track around the area" },
  { name: "cell_m", label: "Cell size (m)", kind: "float", default: "50", min: 0.5, max: 1000,
    help: "at most 101 cells a side" },
  { name: "heading_deg", label: "Grid heading (°)", kind: "float", default: "0", optional: true, min: -360, max: 360,
    help: "bearing of the grid's +y axis" },
  { name: "home-lat", label: "Home latitude", kind: "float", min: -89, max: 89,
    help: "where the drone takes off (WGS 84)" },
  { name: "home-lon", label: "Home longitude", kind: "float", min: -180, max: 180 },
  { name: "lkp-lat", label: "Last known point, lat", kind: "float", optional: true, min: -90, max: 90,
    help: "blank: a prior uniform over the area" },
  { name: "lkp-lon", label: "Last known point, lon", kind: "float", optional: true, min: -180, max: 180 },
  { name: "category", label: "Subject category", kind: "select", optional: true,
    help: "its distance rings from the LKP weight the prior" },
  { name: "floor", label: "Floor", kind: "float", optional: true, min: 0, max: 1,
    help: "share of the prior spread evenly (blank: 0)" },
  { name: "levels", label: "Flight levels", kind: "int", optional: true, min: 1, max: 101,
    help: "blank: as many as fit under 120 m" },
  { name: "corridor", label: "Corridor (GPX or GeoJSON line)", kind: "text", optional: true, accept: ".gpx,.geojson,.json",
    help: "a trail or river: cells near it get 3 times the prior" },
  { name: "corridor-halfwidth_m", label: "Corridor half-width (m)", kind: "float", optional: true, min: 0, max: 10000,
    help: "blank: 50 m" },
];

export const areaId = (name) => `f-area-${name}`;
const $ = (id) => document.getElementById(id);

// -- the area block from the form's strings (no document needed) ---------------------------

function parseNumber(text, integer) {
  if (!/^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/.test(text)) return null;
  const value = Number(text);
  if (!Number.isFinite(value) || (integer && !Number.isInteger(value))) return null;
  return value;
}

function checkedNumber(field, text) {
  const value = parseNumber(text, field.kind === "int");
  if (value === null) return { error: field.kind === "int" ? "expected a whole number" : "expected a number" };
  if (field.min !== undefined && value < field.min) return { error: `must be at least ${field.min}` };
  if (field.max !== undefined && value > field.max) return { error: `must be at most ${field.max}` };
  return { value };
}

/** A file's text as the API takes it: `{kml}` or `{gpx}` for XML, else parsed GeoJSON. */
export function geometryOf(text, geojsonKey) {
  if (text.startsWith("<")) {
    if (/<kml[\s>]/i.test(text)) return { kml: text };
    if (/<gpx[\s>]/i.test(text)) return { gpx: text };
    return { error: "expected GeoJSON, a KML document or a GPX document" };
  }
  try {
    return { [geojsonKey]: JSON.parse(text) };
  } catch (error) {
    return { error: `not GeoJSON (${error.message})` };
  }
}

/**
 * The `area` block of the strings `values` (keyed by `areaId`). Returns `{area, errors}`:
 * `errors` maps control ids to messages. The service checks everything again.
 */
export function buildAreaBlock(values) {
  const errors = {};
  const read = {};
  for (const field of AREA_FIELDS) {
    const id = areaId(field.name);
    const text = String(values[id] ?? "").trim();
    if (text === "") {
      if (!field.optional) errors[id] = field.name === "polygon" ? "required: paste the area or load its file" : "required";
      continue;
    }
    if (field.kind === "float" || field.kind === "int") {
      const { value, error } = checkedNumber(field, text);
      if (error) errors[id] = error;
      else read[field.name] = value;
    } else {
      read[field.name] = text;
    }
  }
  const area = {};
  if (read.polygon !== undefined) {
    const geometry = geometryOf(read.polygon, "polygon");
    if (geometry.error) errors[areaId("polygon")] = geometry.error;
    else if (geometry.kml) area.kml = geometry.kml;
    else if (geometry.gpx) area.gpx = geometry.gpx;
    else area.polygon = geometry.polygon;
  }
  if (read.cell_m !== undefined) area.cell_m = read.cell_m;
  if (read.heading_deg !== undefined) area.heading_deg = read.heading_deg;
  if (read["home-lat"] !== undefined && read["home-lon"] !== undefined) {
    area.home = { lat: read["home-lat"], lon: read["home-lon"] };
  }
  const lkpGiven = ["lkp-lat", "lkp-lon"].filter((name) => values[areaId(name)]?.trim());
  if (lkpGiven.length === 1) {
    errors[areaId(lkpGiven[0] === "lkp-lat" ? "lkp-lon" : "lkp-lat")] = "give both coordinates of the last known point, or neither";
  } else if (read["lkp-lat"] !== undefined && read["lkp-lon"] !== undefined) {
    area.lkp = { lat: read["lkp-lat"], lon: read["lkp-lon"] };
  }
  if (read.category !== undefined) area.category = read.category;
  if (lkpGiven.length === 2 && read.category === undefined) {
    errors[areaId("category")] = "the last known point needs the subject's category";
  } else if (lkpGiven.length === 0 && read.category !== undefined) {
    errors[areaId("lkp-lat")] = "the category weights the prior by distance from a last known point: give one";
  }
  if (read.floor !== undefined) area.floor = read.floor;
  if (read.levels !== undefined) area.levels = read.levels;
  if (read.corridor !== undefined) {
    const line = geometryOf(read.corridor, "line");
    if (line.error || line.kml) errors[areaId("corridor")] = line.error ?? "expected a GPX track or a GeoJSON line";
    else area.corridor = line.gpx ? { gpx: line.gpx } : { line: line.line };
    if (area.corridor && read["corridor-halfwidth_m"] !== undefined) {
      area.corridor.halfwidth_m = read["corridor-halfwidth_m"];
    }
  }
  return { area, errors };
}

/** The form control a service error about the area names (`area.home.lat` ->
 * f-area-home-lat), or null for an error about something else. */
export function areaControlFor(field) {
  const text = String(field ?? "");
  if (text !== "area" && !text.startsWith("area.") && !text.startsWith("area[")) return null;
  const [first, second] = text.split(/[.[\]]+/).filter(Boolean).slice(1);
  if (first === "home" || first === "lkp") return areaId(`${first}-${second === "lon" ? "lon" : "lat"}`);
  if (first === "corridor") return areaId(second === "halfwidth_m" ? "corridor-halfwidth_m" : "corridor");
  const own = { cell_m: "cell_m", heading_deg: "heading_deg", category: "category", floor: "floor",
    levels: "levels", altitudes_m: "levels", footprints_m: "levels" };
  // The polygon's file (kml, gpx), and the area as a whole (what it led to: a grid too
  // large for the service's decision ceiling, a prior the layers emptied).
  return areaId(own[first] ?? "polygon");
}

// -- the form's part in the document --------------------------------------------------------

function areaMode() {
  return $("f-area-mode")?.value === "area";
}

function areaValues() {
  const values = {};
  for (const field of AREA_FIELDS) values[areaId(field.name)] = $(areaId(field.name))?.value ?? "";
  return values;
}

/**
 * The mission request `{body, errors}` (from buildMissionRequest) as the form means it:
 * unchanged for a grid of n cells; for an area, with the `area` block and without what
 * the area replaces (the model's n, levels and prior; the `field` block).
 */
export function withArea({ body, errors }) {
  if (!areaMode()) return { body, errors };
  const kept = { ...errors };
  for (const name of REPLACED_MODEL_FIELDS) {
    if (body.model) delete body.model[name];
    delete kept[controlId("model", name)];
  }
  delete body.field;
  for (const id of Object.keys(kept)) if (id.startsWith("f-field-")) delete kept[id];
  const { area, errors: areaErrors } = buildAreaBlock(areaValues());
  return { body: { ...body, area }, errors: { ...areaErrors, ...kept } };
}

function row(field) {
  const id = areaId(field.name);
  const element = document.createElement("div");
  element.className = "field-row";
  element.dataset.fieldId = id;
  const label = Object.assign(document.createElement("label"), { htmlFor: id, textContent: field.label });
  let control;
  if (field.kind === "select") {
    control = document.createElement("select");
  } else if (field.kind === "text") {
    control = document.createElement("textarea");
    control.rows = 3;
    control.spellcheck = false;
  } else {
    control = document.createElement("input");
    control.type = "text";
    control.inputMode = "decimal";
    control.autocomplete = "off";
    if (field.optional) control.placeholder = "optional";
  }
  control.id = id;
  control.name = id;
  control.value = field.default ?? "";
  element.append(label, control);
  if (field.accept) {
    const file = Object.assign(document.createElement("input"), {
      type: "file", id: `${id}-file`, accept: field.accept, className: "file-input",
    });
    file.setAttribute("aria-label", `${field.label}: load a file`);
    file.addEventListener("change", () => loadFile(file, id));
    element.append(file);
  }
  const help = Object.assign(document.createElement("div"), {
    className: "field-help", id: `${id}-help`, textContent: field.help ?? "", hidden: !field.help,
  });
  control.setAttribute("aria-describedby", help.id);
  element.append(help);
  return element;
}

function fillCategories() {
  const select = $(areaId("category"));
  if (!select) return;
  const chosen = select.value;
  select.replaceChildren(...["", ...CATEGORIES].map((value) => Object.assign(document.createElement("option"), {
    value, textContent: value === "" ? "(none: uniform prior)" : value,
  })));
  if (CATEGORIES.includes(chosen)) select.value = chosen;
}

async function loadFile(input, targetId) {
  const file = input.files?.[0];
  if (!file) return;
  if (file.size > MAX_FILE_BYTES) {
    markFieldError(targetId, `${file.name} is ${file.size} bytes: over the service's ${MAX_FILE_BYTES} byte request limit`);
    return;
  }
  try {
    $(targetId).value = await file.text();
  } catch (error) {
    markFieldError(targetId, `${file.name} could not be read: ${error.message}`);
    return;
  }
  $(targetId).dispatchEvent(new Event("input", { bubbles: true }));
  const help = $(`${targetId}-help`);
  if (help && help.dataset.original === undefined) {
    help.textContent = `loaded ${file.name} (${file.size} bytes)`;
    help.hidden = false;
  }
}

function setMode(mode) {
  $("f-area-mode").value = mode;
  $("create-form").dataset.gridFrom = mode;
  $("area-block").hidden = mode !== "area";
  for (const axis of ["x", "y"]) {
    setFieldHelp(controlId("start", axis), mode === "area" ? "blank: home's cell" : "blank: centre");
  }
  if (mode === "area") {
    const variant = $(controlId("model", "variant"));
    if (variant.value !== "field") {
      variant.value = "field";
      variant.dispatchEvent(new Event("change"));
    }
  }
}

function resetArea() {
  for (const field of AREA_FIELDS) $(areaId(field.name)).value = field.default ?? "";
  for (const field of AREA_FIELDS.filter((f) => f.accept)) {
    $(`${areaId(field.name)}-file`).value = "";
    $(`${areaId(field.name)}-help`).textContent = field.help ?? ""; // not "loaded NAME"
  }
  setMode("cells");
  showPreview(null);
}

// -- the preview ---------------------------------------------------------------------------

let preview = null; // the last preview's properties: {n, area, prior, levels, altitudes_m, ...}

function metres(value) {
  return value >= 1000 ? `${(value / 1000).toFixed(value >= 10000 ? 0 : 1)} km` : `${Math.round(value)} m`;
}

function caption(properties) {
  const { n, area } = properties;
  const parts = [
    `${n} × ${n} cells of ${area.cell_m} m (${metres(n * area.cell_m)} a side)`,
    `${properties.cells_in_area} cells in the area, ${(properties.area_m2 / 1e6).toFixed(2)} km²`,
    `${properties.levels} levels, ${properties.altitudes_m.map((a) => a.toFixed(0)).join(", ")} m`,
  ];
  if (Array.isArray(area.rings_m)) {
    parts.push(`${area.category} rings ${area.rings_m.map((r, i) => `${RING_NAMES[i]} ${metres(r)}`).join(", ")}`);
  }
  return parts.join(" · ");
}

function drawPreview() {
  const figure = $("area-preview");
  if (!figure || !preview) return;
  const prior = fitCanvas($("area-preview-prior"));
  const layout = gridLayout(prior.width, prior.height, preview.n);
  drawBeliefLayer(prior.ctx, layout, preview.prior, { variant: "field" });
  drawAreaLayer(fitCanvas($("area-preview-area")).ctx, layout, preview.area);
  drawTilesUnder($("area-preview-stack"), $("area-preview-tiles"), layout, preview.area);
}

function showPreview(properties) {
  preview = properties;
  const figure = $("area-preview");
  figure.hidden = properties === null;
  figure.dataset.preview = properties === null ? "none" : "drawn";
  $("area-preview-caption").textContent = properties === null ? "" : caption(properties);
  if (properties !== null) {
    figure.dataset.n = String(properties.n);
    drawPreview();
  }
}

function setPreviewStatus(text, kind = "") {
  const status = $("area-preview-status");
  status.textContent = text;
  status.dataset.kind = kind;
}

async function onPreview() {
  clearFormErrors();
  const { area, errors } = buildAreaBlock(areaValues());
  const ids = Object.keys(errors);
  if (ids.length > 0) {
    for (const id of ids) markFieldError(id, errors[id]);
    setPreviewStatus(`Check ${ids.length === 1 ? "the marked field" : `the ${ids.length} marked fields`}.`, "error");
    $(ids[0])?.focus();
    return;
  }
  const button = $("area-preview-button");
  button.disabled = true;
  setPreviewStatus("Laying the area out…");
  try {
    const api = new Api(location.href, loadToken(window.sessionStorage));
    const collection = await api.request("POST", "areas/preview", { area });
    showPreview(collection.properties);
    setPreviewStatus("The prior as the mission would start with it; nothing is created yet.", "ok");
  } catch (error) {
    showPreview(null);
    const id = error instanceof ApiError ? areaControlFor(error.body?.error?.field) : null;
    if (id) markFieldError(id, error.message);
    setPreviewStatus(error.message || "The area could not be laid out.", "error");
  } finally {
    button.disabled = false;
  }
}

function onAreaInput() {
  const figure = $("area-preview");
  if (preview !== null && figure.dataset.preview === "drawn") {
    figure.dataset.preview = "stale";
    setPreviewStatus("Changed since this preview: press Preview prior again.");
  }
}

/** The service's categories, from its OpenAPI document; the built-in list stays otherwise. */
async function loadCategories() {
  try {
    const answer = await fetch("/openapi.json", { signal: AbortSignal.timeout(CHOICES_TIMEOUT_MS) });
    if (!answer.ok) return;
    const values = enumOf((await answer.json())?.components?.schemas?.AreaIn?.properties?.category);
    if (values && values.length) CATEGORIES.splice(0, CATEGORIES.length, ...values);
  } catch {
    return; // the built-in list
  }
  fillCategories();
}

/** Build the area part of the create form, in `#area-fields`. */
export function initAreaForm() {
  const container = $("area-fields");
  if (!container) return;
  const fieldset = document.createElement("fieldset");
  fieldset.dataset.group = "area";
  fieldset.append(Object.assign(document.createElement("legend"), { textContent: "Search area" }));
  const mode = row({ name: "mode", label: "Grid from", kind: "select",
    help: "an area lays out the grid, prior and mapping (field variant)" });
  mode.querySelector("select").replaceChildren(
    new Option("n cells, an origin", "cells"), new Option("an area on the map", "area"));
  const block = Object.assign(document.createElement("div"), { id: "area-block", hidden: true });
  block.append(...AREA_FIELDS.map(row));
  const actions = Object.assign(document.createElement("div"), { className: "form-actions" });
  const button = Object.assign(document.createElement("button"), {
    type: "button", id: "area-preview-button", className: "secondary", textContent: "Preview prior",
  });
  const status = Object.assign(document.createElement("p"), { id: "area-preview-status", className: "area-status" });
  status.setAttribute("role", "status");
  actions.append(button);
  const figure = document.createElement("figure");
  figure.id = "area-preview";
  figure.className = "area-preview";
  figure.hidden = true;
  figure.dataset.preview = "none";
  const stack = Object.assign(document.createElement("div"), { id: "area-preview-stack", className: "canvas-stack" });
  for (const [id, heat] of [["area-preview-tiles", false], ["area-preview-prior", true], ["area-preview-area", false]]) {
    const canvas = Object.assign(document.createElement("canvas"), { id });
    if (heat) canvas.className = "heat-layer";
    canvas.setAttribute("aria-hidden", "true");
    stack.append(canvas);
  }
  stack.children[1].setAttribute("aria-label", "The area's prior as a heat map");
  stack.children[1].removeAttribute("aria-hidden");
  figure.append(stack, Object.assign(document.createElement("figcaption"), {
    id: "area-preview-caption", className: "muted",
  }));
  block.append(actions, status, figure);
  fieldset.append(mode, block);
  container.replaceChildren(fieldset);
  fillCategories();

  $("f-area-mode").addEventListener("change", (event) => setMode(event.target.value));
  $(controlId("model", "variant")).addEventListener("change", (event) => {
    if (event.target.value !== "field" && areaMode()) setMode("cells");
  });
  button.addEventListener("click", onPreview);
  block.addEventListener("input", onAreaInput);
  block.addEventListener("change", onAreaInput);
  $("create-reset")?.addEventListener("click", resetArea);
  if (typeof ResizeObserver !== "undefined") new ResizeObserver(drawPreview).observe(stack);
  setMode("cells");
  loadCategories();
}
