// The search area over the field view, for a mission created from an area on the map
// (docs/geo.md): the cells outside the area veiled, the area's outline, home, the last
// known point with its distance rings, a scale bar in metres and a north arrow.
//
// It draws on its own canvas between the belief heat map and the overlay, in the same
// grid layout, from the mission's `config.area`, whose shapes the service gives in grid
// units (cells from the corner of cell (0, 0)): no geodesy happens here. Under the heat
// map, when the service has a tile folder, it draws the map tiles (map_tiles.js); the heat
// map is then see-through (style.css). It follows the selected mission through the
// address's `#mission=` and redraws when the view resizes.

import { fitCanvas } from "./canvas.js";
import { gridLayout } from "./field_view.js";
import { drawTileLayer } from "./map_tiles.js";
import { loadToken } from "./token.js";

const OUTLINE = "#08306b";
const VEIL = "rgba(90, 90, 90, 0.35)";
const RINGS = ["25%", "50%", "75%", "95%"];

/** A round length near `metres`: 1, 2 or 5 times a power of ten. */
export function niceLength(metres) {
  if (!(metres > 0)) return 1;
  const power = 10 ** Math.floor(Math.log10(metres));
  return [5, 2, 1].map((m) => m * power).find((m) => m <= metres) ?? power;
}

/** Canvas pixels of a point in grid units (y grows north, up on the screen). */
export function gridPoint(layout, [u, v]) {
  return [layout.left + u * layout.cell, layout.top + (layout.n - v) * layout.cell];
}

/** Draw the area of `area` (a mission's `config.area`) over an n x n grid. */
export function drawAreaLayer(ctx, layout, area) {
  ctx.clearRect(0, 0, layout.width, layout.height);
  if (!area || !Array.isArray(area.outline_cells)) return;
  const { left, top, size, cell } = layout;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, size, size);
  ctx.clip();
  // Veil outside the area: the grid's square minus the polygon (even-odd).
  ctx.beginPath();
  ctx.rect(left, top, size, size);
  for (const ring of area.outline_cells) {
    ring.forEach((point, i) => {
      const [x, y] = gridPoint(layout, point);
      if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
    });
    ctx.closePath();
  }
  ctx.fillStyle = VEIL;
  ctx.fill("evenodd");
  ctx.strokeStyle = OUTLINE;
  ctx.lineWidth = 2.5;
  ctx.stroke();
  // The rings around the last known point, then the point itself.
  if (Array.isArray(area.lkp_cells)) {
    const [x, y] = gridPoint(layout, area.lkp_cells);
    ctx.setLineDash([6, 4]);
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = "#333333";
    ctx.fillStyle = "#333333";
    ctx.font = "11px sans-serif";
    (area.rings_m ?? []).forEach((radius, i) => {
      const r = (radius / area.cell_m) * cell;
      ctx.beginPath();
      ctx.arc(x, y, r, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.fillText(RINGS[i] ?? "", x + r * Math.SQRT1_2 + 3, y - r * Math.SQRT1_2 - 3);
    });
    ctx.setLineDash([]);
    ctx.lineWidth = 3;
    ctx.strokeStyle = "#000000";
    ctx.beginPath();
    ctx.moveTo(x - 7, y - 7); ctx.lineTo(x + 7, y + 7);
    ctx.moveTo(x - 7, y + 7); ctx.lineTo(x + 7, y - 7);
    ctx.stroke();
  }
  if (Array.isArray(area.home_cells)) {
    const [x, y] = gridPoint(layout, area.home_cells);
    ctx.fillStyle = "#41ab5d";
    ctx.strokeStyle = "#000000";
    ctx.lineWidth = 1;
    ctx.fillRect(x - 5, y - 5, 10, 10);
    ctx.strokeRect(x - 5, y - 5, 10, 10);
  }
  ctx.restore();
  drawScaleBar(ctx, layout, area.cell_m);
  drawNorthArrow(ctx, layout, area.heading_deg ?? 0);
}

function drawScaleBar(ctx, layout, cellM) {
  const metres = niceLength((layout.n * cellM) / 4);
  const length = (metres / cellM) * layout.cell;
  // Bottom right: the drone starts at home, often the bottom-left corner.
  const x = layout.left + layout.size - length - 12;
  const y = layout.top + layout.size - 12;
  ctx.fillStyle = "rgba(255, 255, 255, 0.8)";
  ctx.fillRect(x - 4, y - 18, length + 8, 24);
  ctx.strokeStyle = "#000000";
  ctx.lineWidth = 3;
  ctx.beginPath();
  ctx.moveTo(x, y); ctx.lineTo(x + length, y);
  ctx.stroke();
  ctx.fillStyle = "#000000";
  ctx.font = "12px sans-serif";
  ctx.fillText(metres >= 1000 ? `${metres / 1000} km` : `${metres} m`, x, y - 6);
}

function drawNorthArrow(ctx, layout, headingDeg) {
  // The grid's +y (up) is on the bearing `heading`: north is `heading` anticlockwise of up.
  const x = layout.left + layout.size - 22;
  const y = layout.top + 26;
  ctx.save();
  ctx.translate(x, y);
  ctx.fillStyle = "rgba(255, 255, 255, 0.8)";
  ctx.beginPath();
  ctx.arc(0, 0, 18, 0, 2 * Math.PI);
  ctx.fill();
  ctx.rotate((-headingDeg * Math.PI) / 180);
  ctx.fillStyle = "#000000";
  ctx.beginPath();
  ctx.moveTo(0, -14); ctx.lineTo(6, 6); ctx.lineTo(0, 2); ctx.lineTo(-6, 6);
  ctx.closePath();
  ctx.fill();
  ctx.font = "bold 10px sans-serif";
  ctx.textAlign = "center";
  ctx.fillText("N", 0, 15);
  ctx.restore();
}

// -- the page's wiring: follows the selected mission, asks the service for its area --------

const state = { missionId: null, area: null, n: null };

function missionIdFromHash() {
  const match = /mission=([^&]+)/.exec(location.hash);
  return match ? decodeURIComponent(match[1]) : null;
}

/** Draw the map tiles of `area` on `tiles`, a canvas of the stack `stack`, which then says
 * whether it shows them (`data-tiles`), so that the heat map over them lets them through. */
export function drawTilesUnder(stack, tiles, layout, area) {
  if (!tiles) return;
  const { ctx } = fitCanvas(tiles);
  drawTileLayer(tiles, ctx, layout, area).then(() => {
    if (stack) stack.dataset.tiles = tiles.dataset.tiles;
  });
}

function redraw() {
  const canvas = document.getElementById("area-layer");
  if (!canvas) return;
  const { ctx, width, height } = fitCanvas(canvas);
  canvas.dataset.area = state.area ? "drawn" : "none";
  const layout = gridLayout(width, height, state.n ?? 1);
  drawTilesUnder(document.getElementById("field-stack"), document.getElementById("tile-layer"),
    layout, state.area);
  if (!state.area) {
    ctx.clearRect(0, 0, width, height);
    return;
  }
  drawAreaLayer(ctx, layout, state.area);
}

async function follow() {
  const id = missionIdFromHash();
  if (id === state.missionId) return;
  state.missionId = id;
  state.area = null;
  redraw();
  if (!id) return;
  const token = loadToken(window.sessionStorage);
  try {
    const response = await fetch(`/api/v1/missions/${encodeURIComponent(id)}?history_limit=0`, {
      headers: token ? { Authorization: `Bearer ${token}` } : {},
    });
    if (!response.ok || state.missionId !== id) return;
    const mission = await response.json();
    const area = mission?.config?.area;
    if (area && mission.variant === "field") {
      state.area = area;
      state.n = mission.config.model.n;
    }
  } catch {
    state.area = null;  // the page's own code reports a service that does not answer
  }
  redraw();
}

if (typeof window !== "undefined" && typeof document !== "undefined") {
  window.addEventListener("hashchange", follow);
  // The page selects a mission with history.replaceState, which fires no event.
  window.setInterval(follow, 1000);
  window.addEventListener("load", follow);
  const canvas = document.getElementById("area-layer");
  if (canvas && typeof ResizeObserver !== "undefined") {
    new ResizeObserver(redraw).observe(canvas);
  }
}
