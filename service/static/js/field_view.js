// The field seen from above, in two layers: the belief heat map over the ground cells
// (redrawn when the belief changes) and the overlay with the camera footprint, the
// path, the looks, the target and the drone (redrawn on every step). Both take a 2D
// context and the size to draw in (CSS pixels); neither touches the document.
//
// Field variant: x grows east (right), y grows north (up), as on a map. Paper variant:
// the drone's ground cell is not observed, so the view is centred on the drone and the
// heat map is the belief over where the target lies relative to it.

import { cssColour, heatColour, textColourOn } from "./colormap.js";
import { DRONE, INK, drawDroneDisc, drawLookMarker, drawPathLine, drawStar } from "./markers.js";

const PATH = DRONE;

/** Where the n x n grid sits in a width x height area, with room for the axis labels. */
export function gridLayout(width, height, n) {
  const margin = { left: 26, bottom: 22, top: 8, right: 8 };
  const size = Math.max(0, Math.min(width - margin.left - margin.right, height - margin.top - margin.bottom));
  const cell = size / n;
  return { n, cell, left: margin.left, top: margin.top, size, width, height };
}

/** Top-left corner of cell (x, y) in canvas pixels; y = 0 is the bottom row. */
export function cellOrigin(layout, x, y) {
  return [layout.left + x * layout.cell, layout.top + (layout.n - 1 - y) * layout.cell];
}

export function cellCentre(layout, x, y) {
  const [left, top] = cellOrigin(layout, x, y);
  return [left + layout.cell / 2, top + layout.cell / 2];
}

/** The cell under a canvas point, or null. */
export function cellAt(layout, px, py) {
  const x = Math.floor((px - layout.left) / layout.cell);
  const y = layout.n - 1 - Math.floor((py - layout.top) / layout.cell);
  if (x < 0 || y < 0 || x >= layout.n || y >= layout.n) return null;
  return { x, y };
}

/**
 * Display-cell probabilities: field, the belief as it is (index y*n + x); paper, the
 * belief over the drone's offset (dx, dy) from the target turned into the target's
 * offset from the drone, placed around the centre cell.
 */
export function displayBelief(belief, n, variant) {
  if (!belief) return null;
  if (variant === "field") return belief;
  const h = (n - 1) / 2;
  const out = new Float64Array(n * n);
  for (let y = 0; y < n; y += 1) {
    for (let x = 0; x < n; x += 1) {
      // Display cell (x, y) is the target at (x - h, y - h) from the drone: dx = h - x.
      const dx = h - x;
      const dy = h - y;
      out[y * n + x] = belief[(dy + h) * n + (dx + h)];
    }
  }
  return out;
}

/** Draw the grid, the axis labels and, if known, the belief as a heat map. */
export function drawBeliefLayer(ctx, layout, belief, { variant }) {
  const { n, cell } = layout;
  ctx.clearRect(0, 0, layout.width, layout.height);
  ctx.fillStyle = "#ffffff";
  ctx.fillRect(layout.left, layout.top, layout.size, layout.size);
  const shown = displayBelief(belief, n, variant);
  let max = 0;
  let total = 0;
  if (shown) for (const p of shown) { max = Math.max(max, p); total += p; }
  // The darkest colour is for a cell at least four times as likely as under a flat
  // belief: a flat belief then reads as flat (pale), not as "everywhere at once".
  const scaleMax = Math.max(max, (4 * total) / (n * n));
  const withText = cell >= 34 && shown && total > 0;
  for (let y = 0; y < n; y += 1) {
    for (let x = 0; x < n; x += 1) {
      const [left, top] = cellOrigin(layout, x, y);
      if (shown && max > 0) {
        const p = shown[y * n + x];
        const colour = heatColour(p / scaleMax);
        ctx.fillStyle = cssColour(colour);
        ctx.fillRect(left, top, cell, cell);
        if (withText) {
          const share = p / total;
          ctx.fillStyle = textColourOn(colour);
          ctx.font = `${Math.max(10, Math.min(14, cell * 0.26))}px system-ui, sans-serif`;
          ctx.textAlign = "right";
          ctx.textBaseline = "top";
          ctx.fillText(percent(share), left + cell - 3, top + 3);
        }
      }
    }
  }
  // Grid lines: thin and dark enough to read over the palest and the darkest cells.
  ctx.strokeStyle = "rgba(17, 20, 24, 0.35)";
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let i = 0; i <= n; i += 1) {
    const v = Math.round(layout.left + i * cell) + 0.5;
    ctx.moveTo(v, layout.top);
    ctx.lineTo(v, layout.top + layout.size);
    const h = Math.round(layout.top + i * cell) + 0.5;
    ctx.moveTo(layout.left, h);
    ctx.lineTo(layout.left + layout.size, h);
  }
  ctx.stroke();
  ctx.strokeStyle = INK;
  ctx.lineWidth = 2;
  ctx.strokeRect(layout.left, layout.top, layout.size, layout.size);
  drawAxes(ctx, layout, variant);
  return { max, total, scaleMax };
}

function percent(share) {
  if (share >= 0.995) return "100%";
  if (share >= 0.1) return `${Math.round(share * 100)}%`;
  if (share >= 0.005) return `${Math.max(1, Math.round(share * 100))}%`;
  return ""; // below half a percent: the colour says enough, and the grid stays readable
}

function drawAxes(ctx, layout, variant) {
  const { n, cell } = layout;
  const h = (n - 1) / 2;
  // Two-digit labels need more room than one-digit ones.
  const every = Math.max(1, Math.ceil((n > 10 ? 20 : 14) / cell));
  ctx.fillStyle = INK;
  ctx.font = "12px system-ui, sans-serif";
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (let x = 0; x < n; x += every) {
    const label = variant === "field" ? String(x) : String(x - h);
    ctx.fillText(label, layout.left + (x + 0.5) * cell, layout.top + layout.size + 4);
  }
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (let y = 0; y < n; y += every) {
    const label = variant === "field" ? String(y) : String(y - h);
    const [, top] = cellOrigin(layout, 0, y);
    ctx.fillText(label, layout.left - 5, top + cell / 2);
  }
}

/**
 * The overlay: `view` has `variant`, `pose` {x, y, z} (x, y null in paper), `path`
 * [{x, y}], `looks` [{x, y, z, detection}], `target` {x, y} or null, `levels`.
 */
export function drawOverlay(ctx, layout, view) {
  ctx.clearRect(0, 0, layout.width, layout.height);
  const { n, cell } = layout;
  const field = view.variant === "field";
  const centre = (n - 1) / 2;
  const pose = view.pose ?? {};
  const droneX = field ? pose.x : centre;
  const droneY = field ? pose.y : centre;
  const hasDrone = Number.isInteger(droneX) && Number.isInteger(droneY);

  // Camera footprint: (2z-1) x (2z-1) cells centred under the drone, clipped to the field.
  if (hasDrone && Number.isInteger(pose.z) && pose.z >= 1) {
    const reach = pose.z - 1;
    const x0 = Math.max(0, droneX - reach);
    const x1 = Math.min(n - 1, droneX + reach);
    const y0 = Math.max(0, droneY - reach);
    const y1 = Math.min(n - 1, droneY + reach);
    const [left, top] = cellOrigin(layout, x0, y1);
    const w = (x1 - x0 + 1) * cell;
    const hgt = (y1 - y0 + 1) * cell;
    ctx.setLineDash([8, 5]);
    // Outline only, so that the heat map's colours under it stay true; white under blue
    // reads over both ends of the scale.
    ctx.lineWidth = 5;
    ctx.strokeStyle = "#ffffff";
    ctx.strokeRect(left + 2.5, top + 2.5, w - 5, hgt - 5);
    ctx.strokeStyle = DRONE;
    ctx.lineWidth = 3;
    ctx.strokeRect(left + 2.5, top + 2.5, w - 5, hgt - 5);
    ctx.setLineDash([]);
  }

  // The path so far.
  if (field && view.path && view.path.length > 1) {
    drawPathLine(ctx, view.path.map((p) => cellCentre(layout, p.x, p.y)), PATH);
  }

  // Where the path began: a hollow square, so that the way the search went reads at a glance.
  if (field && view.path && view.path.length > 0) {
    const [sx, sy] = cellCentre(layout, view.path[0].x, view.path[0].y);
    const half = Math.max(5, cell * 0.16);
    ctx.lineWidth = 3;
    ctx.strokeStyle = "#ffffff";
    ctx.strokeRect(sx - half, sy - half, 2 * half, 2 * half);
    ctx.lineWidth = 2;
    ctx.strokeStyle = PATH;
    ctx.strokeRect(sx - half, sy - half, 2 * half, 2 * half);
  }

  if (view.target) {
    // Paper: once found the target is right under the drone, at the centre.
    const [tx, ty] = field ? cellCentre(layout, view.target.x, view.target.y) : cellCentre(layout, centre, centre);
    drawStar(ctx, tx, ty, Math.max(8, cell * 0.42));
  }

  // The vehicle's live position from its telemetry, between two steps: a ring, apart from
  // the disc of the cell it last reported.
  if (field && view.live) {
    const [lx, ly] = cellCentre(layout, view.live.x, view.live.y);
    const ring = Math.max(6, Math.min(16, cell * 0.22));
    ctx.lineWidth = 5;
    ctx.strokeStyle = "#ffffff";
    ctx.beginPath();
    ctx.arc(lx, ly, ring, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.lineWidth = 2.5;
    ctx.strokeStyle = DRONE;
    ctx.stroke();
  }

  if (hasDrone) {
    const [cx, cy] = cellCentre(layout, droneX, droneY);
    const r = Math.max(7, Math.min(22, cell * 0.3));
    drawDroneDisc(ctx, cx, cy, r);
    if (Number.isInteger(pose.z)) {
      ctx.fillStyle = "#ffffff";
      ctx.font = `bold ${Math.round(r * 1.05)}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      ctx.fillText(String(pose.z), cx, cy + 1);
    }
  }

  // Looks, last so that the drone never hides what the latest look from its cell said:
  // the latest per cell, in the cell's lower-left corner; filled = seen, ring with a cross = not seen.
  if (field && view.looks) {
    const latest = new Map();
    for (const look of view.looks) {
      const key = `${look.x},${look.y}`;
      const entry = latest.get(key) ?? { look, count: 0, seen: 0 };
      entry.look = look;
      entry.count += 1;
      if (look.detection) entry.seen += 1;
      latest.set(key, entry);
    }
    const r = Math.max(4, Math.min(10, cell * 0.16));
    for (const { look, count, seen } of latest.values()) {
      const [left, top] = cellOrigin(layout, look.x, look.y);
      const cx = left + r + 3;
      const cy = top + cell - r - 3;
      drawLookMarker(ctx, cx, cy, r, look.detection);
      if (count > 1 && cell >= 30) {
        ctx.fillStyle = INK;
        ctx.font = `bold ${Math.round(r * 1.2)}px system-ui, sans-serif`;
        ctx.textAlign = "left";
        ctx.textBaseline = "middle";
        // Several looks from one cell: how many of them saw the target.
        const label = `${seen}/${count}`;
        ctx.lineWidth = 3;
        ctx.strokeStyle = "#ffffff";
        ctx.strokeText(label, cx + r + 2, cy);
        ctx.fillText(label, cx + r + 2, cy);
      }
    }
  }
}
