// A team mission (docs/api.md, "Team missions") as the page sees it: every drone's steps,
// path, looks and last decision, the latest belief whichever drone's report it followed,
// and each drone's link and telemetry. The single-drone views keep drawing drone 0 from
// the mission's timeline; this draws the others over them, each in its own colour, and
// fills the team's table. Pure data and drawing: the document is touched only by
// `renderTeamTable`, through the elements it is given.

import { cellCentre, cellOrigin } from "./field_view.js";
import { DRONE, drawDroneDisc, drawLookMarker, drawPathLine } from "./markers.js";
import { normaliseBelief } from "./timeline.js";

// Drone 0 keeps the single-drone blue; the others are told apart by hue, each dark
// enough for white digits and a white halo.
export const DRONE_COLOURS = [DRONE, "#b3400b", "#1f7a35", "#8a2aa3"];
const DISPLACEMENT = {
  north: [0, 1, 0], south: [0, -1, 0], east: [1, 0, 0], west: [-1, 0, 0],
  up: [0, 0, 1], down: [0, 0, -1], look: [0, 0, 0],
};

/** True for a mission summary (or snapshot) of a team: it carries `team`, one entry per drone. */
export function isTeamMission(mission) {
  return Array.isArray(mission?.team) && mission.team.length > 0;
}

/** The drone a step record or frame belongs to: its `drone`, else 0 (a single-drone record). */
export function droneOf(record) {
  return Number.isInteger(record?.drone) ? record.drone : 0;
}

export class TeamTracks {
  /** `mission`: the summary or detail of a team mission (`team`, `config.team.starts`). */
  constructor(mission) {
    this.drones = mission.team.length;
    this.n = mission.config?.model?.n;
    const starts = mission.config?.team?.starts ?? [];
    this.starts = Array.from({ length: this.drones }, (_, i) => {
      const s = starts[i];
      return s && Number.isInteger(s.x) ? { x: s.x, y: s.y, z: s.z } : null;
    });
    this.records = Array.from({ length: this.drones }, () => []);
    this.telemetry = Array.from({ length: this.drones }, () => null);
    this.belief = null; // {belief, drone, seq}: the latest, by arrival
    this.arrivals = 0;
    this.target = null;
  }

  /** Take a step record (history, log or live frame); false when already known or not a step. */
  ingest(record) {
    const drone = droneOf(record);
    if (!Number.isInteger(record?.seq) || drone < 0 || drone >= this.drones) return false;
    const list = this.records[drone];
    if (list[record.seq]) return false;
    list[record.seq] = record;
    this.arrivals += 1;
    if (record.observation?.found) {
      const o = record.observation;
      const last = this.pose(drone);
      this.target = { x: o.x ?? last?.x, y: o.y ?? last?.y, drone };
    }
    return true;
  }

  /** The belief that came with drone `drone`'s step `seq`: kept if it is the latest to arrive. */
  setBelief(drone, seq, raw) {
    const belief = normaliseBelief(raw, this.n);
    if (!belief) return false;
    this.belief = { belief, drone, seq };
    return true;
  }

  /** Drone `drone`'s last reported cell, or its start before its first report. */
  pose(drone) {
    const list = this.records[drone];
    for (let seq = list.length - 1; seq >= 0; seq -= 1) {
      const o = list[seq]?.observation;
      if (o && Number.isInteger(o.x) && Number.isInteger(o.y) && Number.isInteger(o.z)) return { x: o.x, y: o.y, z: o.z };
    }
    return this.starts[drone];
  }

  /** Drone `drone`'s path (cells in the order flown) and its looks, from its records. */
  track(drone) {
    const start = this.starts[drone];
    const path = start ? [{ x: start.x, y: start.y }] : [];
    const looks = [];
    const list = this.records[drone];
    for (let seq = 0; seq < list.length; seq += 1) {
      const record = list[seq];
      const o = record?.observation;
      if (!o || !Number.isInteger(o.x) || !Number.isInteger(o.y)) continue;
      const last = path[path.length - 1];
      if (!last || last.x !== o.x || last.y !== o.y) path.push({ x: o.x, y: o.y });
      const previous = seq > 0 ? list[seq - 1] : null;
      if (previous?.action === "look" && typeof o.detection === "boolean") {
        looks.push({ x: o.x, y: o.y, z: o.z, detection: o.detection });
      }
    }
    return { path, looks, pose: this.pose(drone) };
  }

  /** Drone `drone`'s last decision record (with an action or the drone's end), or null. */
  lastDecision(drone) {
    const list = this.records[drone];
    for (let seq = list.length - 1; seq >= 0; seq -= 1) if (list[seq]) return list[seq];
    return null;
  }

  /** The cell drone `drone` is commanded into next, from its last decision, or null. */
  commanded(drone) {
    const record = this.lastDecision(drone);
    const pose = this.pose(drone);
    const move = DISPLACEMENT[record?.action];
    if (!record || !pose || !move) return null;
    return { x: pose.x + move[0], y: pose.y + move[1], z: pose.z + move[2] };
  }
}

/**
 * Drones 1..k-1 over the single-drone overlay (which drew drone 0): each one's path, its
 * footprint's outline, its looks and its disc with its level, in its colour.
 */
export function drawTeamOverlay(ctx, layout, tracks, { from = 1 } = {}) {
  const { n, cell } = layout;
  for (let drone = from; drone < tracks.drones; drone += 1) {
    const colour = DRONE_COLOURS[drone % DRONE_COLOURS.length];
    const { path, looks, pose } = tracks.track(drone);
    if (path.length > 1) drawPathLine(ctx, path.map((p) => cellCentre(layout, p.x, p.y)), colour);
    if (!pose) continue;
    const reach = Math.max(0, pose.z - 1);
    const x0 = Math.max(0, pose.x - reach);
    const x1 = Math.min(n - 1, pose.x + reach);
    const y0 = Math.max(0, pose.y - reach);
    const y1 = Math.min(n - 1, pose.y + reach);
    const [left, top] = cellOrigin(layout, x0, y1);
    ctx.setLineDash([8, 5]);
    for (const [style, width] of [["#ffffff", 5], [colour, 3]]) {
      ctx.lineWidth = width;
      ctx.strokeStyle = style;
      ctx.strokeRect(left + 2.5, top + 2.5, (x1 - x0 + 1) * cell - 5, (y1 - y0 + 1) * cell - 5);
    }
    ctx.setLineDash([]);
    const r = Math.max(7, Math.min(22, cell * 0.3));
    const [cx, cy] = cellCentre(layout, pose.x, pose.y);
    drawDroneDisc(ctx, cx, cy, r, colour);
    ctx.fillStyle = "#ffffff";
    ctx.font = `bold ${Math.round(r * 1.05)}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(String(pose.z), cx, cy + 1);
    const rLook = Math.max(4, Math.min(10, cell * 0.16));
    for (const look of looks) {
      const [lx, ly] = cellOrigin(layout, look.x, look.y);
      // The lower-right corner: drone 0's looks take the lower-left one.
      drawLookMarker(ctx, lx + cell - rLook - 3, ly + cell - rLook - 3, rLook, look.detection);
    }
  }
}

function cellText(cell) {
  if (Array.isArray(cell)) return `(${cell.join(", ")})`;
  if (cell && Number.isInteger(cell.x)) return `(${cell.x}, ${cell.y}, ${cell.z})`;
  return "–";
}

/**
 * The team's table: one row per drone (its colour, state, cell, reservation, link, battery,
 * last decision) with its own stop button. `summary`: the mission's `team` entries;
 * `onStop(drone, button)`: called on a press of a drone's stop button.
 */
export function renderTeamTable(body, summary, tracks, { ended, onStop }) {
  const rows = [];
  for (const entry of summary) {
    const drone = entry.drone;
    const tr = document.createElement("tr");
    tr.dataset.drone = String(drone);
    tr.dataset.state = entry.state;
    const swatch = document.createElement("span");
    swatch.className = "drone-swatch";
    swatch.style.background = DRONE_COLOURS[drone % DRONE_COLOURS.length];
    const name = document.createElement("td");
    name.append(swatch, ` Drone ${drone}`);
    const pose = tracks?.pose(drone);
    const telemetry = tracks?.telemetry[drone] ?? entry.telemetry ?? null;
    const battery = Number.isFinite(telemetry?.battery_percent) ? `${Math.round(telemetry.battery_percent)}%` : "–";
    const decision = tracks?.lastDecision(drone) ?? entry.last_decision ?? null;
    const action = decision ? `${decision.seq}: ${decision.action ?? "none"}` : "–";
    const cells = [
      name,
      Object.assign(document.createElement("td"), { textContent: entry.state, className: "drone-state" }),
      Object.assign(document.createElement("td"), { textContent: cellText(pose ?? entry.cell) }),
      Object.assign(document.createElement("td"), { textContent: cellText(entry.reserved) }),
      Object.assign(document.createElement("td"), { textContent: entry.link ? "connected" : "not connected", className: "drone-link" }),
      Object.assign(document.createElement("td"), { textContent: battery }),
      Object.assign(document.createElement("td"), { textContent: action, className: "drone-decision" }),
    ];
    const stopCell = document.createElement("td");
    const stop = Object.assign(document.createElement("button"), { type: "button", className: "danger drone-stop", textContent: "Stop" });
    stop.dataset.drone = String(drone);
    stop.disabled = ended || entry.state !== "flying";
    stop.addEventListener("click", () => onStop(drone, stop));
    stopCell.append(stop);
    tr.append(...cells, stopCell);
    rows.push(tr);
  }
  body.replaceChildren(...rows);
}
