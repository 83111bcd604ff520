// Map tiles under a search area's grid, from the service's tile folder (docs/geo.md, "The
// page's map"): XYZ tiles of Web Mercator, `/tiles/{z}/{x}/{y}.png`, that the operator
// filled beforehand. Nothing is fetched from anywhere but the service.
//
// The service gives, with the area, the affine map from Web Mercator metres to grid units
// (`mercator_to_cells`, fitted with pyproj); each tile is one image drawn through that map
// composed with the tile's own place, so no projection is computed here.

import { loadToken } from "./token.js";

// Web Mercator's world is a square of 2 pi R metres a side (R: WGS 84's equatorial radius).
const HALF_WORLD_M = Math.PI * 6378137;
const WORLD_M = 2 * HALF_WORLD_M;
// More tiles than this for one view is a zoom level too fine for it.
export const MAX_TILES = 64;
const CACHE_SIZE = 256;

/** Cells per Web Mercator metre of an affine fit (the square root of its determinant). */
function cellsPerMetre(fit) {
  const [[a, b], [d, e]] = fit.matrix;
  return Math.sqrt(Math.abs(a * e - b * d));
}

/** Web Mercator (x, y) of grid point (u, v): the fit inverted. */
export function gridToMercator(fit, u, v) {
  const [[a, b, c], [d, e, f]] = fit.matrix;
  const det = a * e - b * d;
  const du = u - c;
  const dv = v - f;
  return [fit.x0 + (e * du - b * dv) / det, fit.y0 + (a * dv - d * du) / det];
}

/** The tiles of zoom `z` that cover the n x n grid, as [x, y] pairs (XYZ: y from the north). */
export function tilesCovering(fit, n, z) {
  const count = 2 ** z;
  const span = WORLD_M / count;
  const corners = [[0, 0], [n, 0], [0, n], [n, n]].map(([u, v]) => gridToMercator(fit, u, v));
  const xs = corners.map(([x]) => Math.floor((x + HALF_WORLD_M) / span));
  const ys = corners.map(([, y]) => Math.floor((HALF_WORLD_M - y) / span));
  const clamp = (i) => Math.min(count - 1, Math.max(0, i));
  const tiles = [];
  for (let y = clamp(Math.min(...ys)); y <= clamp(Math.max(...ys)); y += 1) {
    for (let x = clamp(Math.min(...xs)); x <= clamp(Math.max(...xs)); x += 1) tiles.push([x, y]);
  }
  return tiles;
}

/**
 * The zoom level of `zooms` to draw an n x n grid of `cellPx` screen pixels a cell with:
 * the one whose tile pixels come nearest the screen's, among those needing at most
 * MAX_TILES tiles; null when none does.
 */
export function chooseZoom(zooms, fit, n, cellPx) {
  const screenPxPerMetre = cellPx * cellsPerMetre(fit);
  const ideal = Math.log2((screenPxPerMetre * WORLD_M) / 256);
  const ranked = [...zooms].sort((p, q) => Math.abs(p - ideal) - Math.abs(q - ideal) || q - p);
  return ranked.find((z) => tilesCovering(fit, n, z).length <= MAX_TILES) ?? null;
}

/**
 * The canvas transform [a, b, c, d, e, f] (as `ctx.transform` takes it) that draws tile
 * (z, x, y), an image `width` pixels a side, where it lies under the grid of `layout`.
 */
export function tileTransform(layout, fit, z, x, y, width) {
  const [[a, b, c], [d, e, f]] = fit.matrix;
  const span = WORLD_M / 2 ** z;
  const left = -HALF_WORLD_M + x * span - fit.x0; // the tile's north-west corner, from x0, y0
  const top = HALF_WORLD_M - y * span - fit.y0;
  const metresPerPx = span / width;
  const u0 = a * left + b * top + c;
  const v0 = d * left + e * top + f;
  const cell = layout.cell;
  return [
    cell * a * metresPerPx, -cell * d * metresPerPx,
    -cell * b * metresPerPx, cell * e * metresPerPx,
    layout.left + cell * u0, layout.top + cell * (layout.n - v0),
  ];
}

// -- the service's folder -----------------------------------------------------------------

let folderAnswer = null; // a promise of {tiles_dir_configured, zooms}, asked once a page
const cache = new Map(); // "z/x/y" -> a promise of an ImageBitmap, or null when absent

function authHeaders() {
  const token = loadToken(window.sessionStorage);
  return token ? { Authorization: `Bearer ${token}` } : {};
}

/** The service's tile folder: its zoom levels, or none when it has no folder. */
export function tileFolder() {
  if (folderAnswer === null) {
    folderAnswer = fetch("/api/v1/tiles", { headers: authHeaders() })
      .then((response) => (response.ok ? response.json() : null))
      .catch(() => null)
      .then((answer) => {
        if (answer === null) folderAnswer = null; // ask again next time (a token given later)
        return answer?.tiles_dir_configured ? answer.zooms ?? [] : [];
      });
  }
  return folderAnswer;
}

function tileImage(z, x, y) {
  const key = `${z}/${x}/${y}`;
  if (!cache.has(key)) {
    if (cache.size >= CACHE_SIZE) cache.delete(cache.keys().next().value);
    cache.set(key, fetch(`/tiles/${key}.png`, { headers: authHeaders() })
      .then((response) => (response.ok ? response.blob() : null))
      .then((blob) => (blob ? createImageBitmap(blob) : null))
      .catch(() => null));
  }
  return cache.get(key);
}

const generations = new WeakMap(); // canvas -> the draw it shows (a later one wins)

/**
 * Draw the tiles under the grid of `layout` for `area` (a mission's or a preview's area
 * record) on `ctx`, the 2D context of `canvas`, cleared first. Resolves to the number of
 * tiles drawn, and marks `canvas.dataset.tiles` "drawn" or "none".
 */
export async function drawTileLayer(canvas, ctx, layout, area) {
  const generation = (generations.get(canvas) ?? 0) + 1;
  generations.set(canvas, generation);
  const fit = area?.mercator_to_cells;
  let drawn = 0;
  let tiles = [];
  let images = [];
  let z = null;
  if (fit && Array.isArray(fit.matrix) && layout.cell > 0) {
    const zooms = await tileFolder();
    z = chooseZoom(zooms, fit, layout.n, layout.cell * (window.devicePixelRatio || 1));
    if (z !== null) {
      tiles = tilesCovering(fit, layout.n, z);
      images = await Promise.all(tiles.map(([x, y]) => tileImage(z, x, y)));
    }
  }
  if (generations.get(canvas) !== generation) return 0; // a newer draw took over
  // Cleared only now, so that the old tiles stay until the new ones are at hand.
  ctx.clearRect(0, 0, layout.width, layout.height);
  if (z !== null) {
    ctx.save();
    ctx.beginPath();
    ctx.rect(layout.left, layout.top, layout.size, layout.size);
    ctx.clip();
    tiles.forEach(([x, y], i) => {
      const image = images[i];
      if (!image) return;
      ctx.save();
      ctx.transform(...tileTransform(layout, fit, z, x, y, image.width));
      ctx.drawImage(image, 0, 0);
      ctx.restore();
      drawn += 1;
    });
    ctx.restore();
  }
  canvas.dataset.tiles = drawn > 0 ? "drawn" : "none";
  return drawn;
}
