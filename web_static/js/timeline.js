// One mission as the page sees it: its configuration and, by decision number `seq`,
// the observation that led to the decision, the decision (action and planner stats)
// and, where known, the belief the decision was made on. From these it derives what
// the views draw at any step k: the drone's cell, its path, the looks and what they
// saw, the target once found, and the entropy and latency series. Pure data: no DOM.
//
// Beliefs: the service sends its belief with every live step, but its log keeps only
// observations and decisions; for the steps whose belief the page never received (a
// replay, a page opened mid-mission) the page's own exact filter recomputes it from
// the log, and the views say which one they show.

import { SearchBeliefFilter } from "./belief_filter.js";

export const ACTION_NAMES = ["north", "south", "east", "west", "up", "down", "look"];
const DISPLACEMENT = {
  north: [0, 1, 0], south: [0, -1, 0], east: [1, 0, 0], west: [-1, 0, 0],
  up: [0, 0, 1], down: [0, 0, -1], look: [0, 0, 0],
};
export const FINAL_STATES = new Set(["found", "aborted", "failed", "exhausted"]);

/** The mission's settings, with the model's defaults filled in (model.md). */
export function missionConfig(mission) {
  const config = mission?.config ?? mission ?? {};
  const model = config.model ?? {};
  const variant = model.variant ?? "paper";
  const n = Number.isInteger(model.n) ? model.n : 7;
  const levels = variant === "field" && Number.isInteger(model.levels) ? model.levels : n;
  return {
    variant,
    n,
    levels,
    model,
    planner: config.planner ?? {},
    start: config.start ?? {},
    field: config.field ?? null,
  };
}

/** The altitude of level z in metres, from the field mapping (model.md), or null. */
export function levelAltitude(config, z) {
  const field = config.field;
  if (config.variant !== "field" || !field) return null;
  if (Array.isArray(field.altitudes_m) && field.altitudes_m.length >= z) return Number(field.altitudes_m[z - 1]);
  const cell = Number(field.cell_m ?? 10);
  const hfov = Number(field.camera_hfov_deg ?? 70);
  const minAlt = Number(field.min_alt_m ?? 5);
  const height = ((z - 0.5) * cell) / Math.tan(((hfov / 2) * Math.PI) / 180);
  return Math.max(height, minAlt);
}

/** A belief as a flat Float64Array indexed y * n + x, from the shapes a service may send. */
export function normaliseBelief(raw, n) {
  if (raw && !Array.isArray(raw) && typeof raw === "object") {
    raw = raw.grid ?? raw.belief ?? raw.values ?? raw.probabilities ?? null;
  }
  if (!Array.isArray(raw)) return null;
  const flat = Array.isArray(raw[0]) ? raw.flat() : raw;
  if (flat.length !== n * n) return null;
  const out = new Float64Array(n * n);
  for (let i = 0; i < flat.length; i += 1) {
    const value = Number(flat[i]);
    out[i] = Number.isFinite(value) && value > 0 ? value : 0;
  }
  return out;
}

/** Shannon entropy in bits of a (not necessarily normalised) distribution. */
export function entropyBits(belief) {
  let total = 0;
  for (const p of belief) total += p;
  if (!(total > 0)) return null;
  let h = 0;
  for (const p of belief) {
    if (p > 0) {
      const q = p / total;
      h -= q * Math.log2(q);
    }
  }
  return Math.max(h, 0);
}

function actionName(record) {
  if (typeof record.action === "string") return record.action;
  const index = Number.isInteger(record.action) ? record.action : record.action_index;
  return Number.isInteger(index) && index >= 0 && index < ACTION_NAMES.length ? ACTION_NAMES[index] : null;
}

/** One decision record from an events frame, a history entry or a log row. */
export function normaliseStep(raw, n) {
  if (!raw || typeof raw !== "object" || !Number.isInteger(raw.seq) || raw.seq < 0) return null;
  const observation = raw.observation ?? raw.obs ?? null;
  const stats = raw.stats && typeof raw.stats === "object" ? raw.stats : {};
  return {
    seq: raw.seq,
    observation: observation && typeof observation === "object" ? observation : {},
    action: actionName(raw),
    stats,
    state: typeof raw.state === "string" ? raw.state : null,
    belief: raw.belief === undefined ? null : normaliseBelief(raw.belief, n),
    time: raw.decided_at ?? raw.time ?? raw.at ?? null,
  };
}

export class Timeline {
  constructor(mission) {
    this.config = missionConfig(mission);
    this.records = []; // by seq; holes stay undefined until filled
    this.extraBeliefs = new Map(); // seq -> belief fetched apart from the record
    this.derived = null;
  }

  get n() {
    return this.config.n;
  }

  /** The highest seq known, or -1. */
  get lastSeq() {
    return this.records.length - 1;
  }

  /** Add or refresh a decision record; returns true when something changed. */
  ingest(raw) {
    const record = normaliseStep(raw, this.n);
    if (!record) return false;
    const old = this.records[record.seq];
    if (old) {
      // A repeat (a reconnect's replay or a poll): keep what we had, add what is new.
      if (!record.belief && old.belief) record.belief = old.belief;
      if (old.action === record.action && old.state === record.state && old.belief === record.belief) return false;
    }
    this.records[record.seq] = record;
    this.derived = null;
    return true;
  }

  setBelief(seq, raw) {
    const belief = normaliseBelief(raw, this.n);
    if (!belief || !Number.isInteger(seq) || seq < 0) return false;
    this.extraBeliefs.set(seq, belief);
    this.derived = null;
    return true;
  }

  beliefAt(seq) {
    return this.records[seq]?.belief ?? this.extraBeliefs.get(seq) ?? null;
  }

  startPose() {
    const { variant, n, levels, start } = this.config;
    const z = Number.isInteger(start.z) ? start.z : levels;
    // The planner's defaults: paper, the middle level; field, the centre at the top level.
    if (variant !== "field") return { x: null, y: null, z: Number.isInteger(start.z) ? start.z : Math.floor((n + 1) / 2) };
    const x = Number.isInteger(start.x) ? start.x : Math.floor(n / 2);
    const y = Number.isInteger(start.y) ? start.y : Math.floor(n / 2);
    return { x, y, z };
  }

  derive() {
    if (this.derived) return this.derived;
    const field = this.config.variant === "field";
    const poses = [];
    const looks = [];
    let target = null;
    let foundSeq = null;
    let previous = this.startPose();
    for (let seq = 0; seq < this.records.length; seq += 1) {
      const record = this.records[seq];
      const obs = record?.observation ?? {};
      let pose = { ...previous };
      if (Number.isInteger(obs.z)) pose.z = obs.z;
      if (field && Number.isInteger(obs.x) && Number.isInteger(obs.y)) {
        pose.x = obs.x;
        pose.y = obs.y;
      } else if (obs.found && seq > 0) {
        // A "found" report may carry no cell: the drone is where its last move took it.
        const moved = DISPLACEMENT[this.records[seq - 1]?.action ?? "look"] ?? [0, 0, 0];
        if (field) pose = { x: previous.x + moved[0], y: previous.y + moved[1], z: 1 };
        else pose.z = 1;
      }
      poses[seq] = pose;
      const before = this.records[seq - 1];
      if (seq > 0 && before?.action === "look" && typeof obs.detection === "boolean") {
        looks.push({ seq: seq - 1, resolvedAt: seq, ...poses[seq - 1], detection: obs.detection });
      }
      if (obs.found && foundSeq === null) {
        foundSeq = seq;
        target = field ? { x: pose.x, y: pose.y } : { x: 0, y: 0, relative: true };
      }
      previous = pose;
    }
    const entropy = [];
    const latency = [];
    const beliefFor = [];
    const filter = new SearchBeliefFilter(this.config);
    let lastBelief = null;
    for (let seq = 0; seq < this.records.length; seq += 1) {
      let belief = this.beliefAt(seq);
      let source = "service";
      if (!belief && this.records[seq]) {
        // Recompute from the step before (the service's belief where it sent one).
        source = "page";
        if (seq === 0) belief = filter.start(poses[0]);
        else if (lastBelief && lastBelief.seq === seq - 1 && this.records[seq - 1]) {
          belief = filter.update(lastBelief.belief, poses[seq - 1], this.records[seq - 1].action,
            this.records[seq].observation, poses[seq]);
        }
      }
      if (belief) lastBelief = { seq, belief, source };
      beliefFor[seq] = lastBelief;
      entropy[seq] = belief ? entropyBits(belief) : null;
      const elapsed = Number(this.records[seq]?.stats?.elapsed_ms);
      latency[seq] = this.records[seq] && Number.isFinite(elapsed) ? elapsed : null;
    }
    this.derived = { poses, looks, target, foundSeq, entropy, latency, beliefFor };
    return this.derived;
  }

  /** What the views draw at step k (clamped to the known steps). */
  snapshot(k) {
    const d = this.derive();
    if (this.records.length === 0) {
      return { seq: null, record: null, pose: this.startPose(), path: [], looks: [], belief: null, beliefSeq: null, beliefSource: null, target: null };
    }
    const seq = Math.max(0, Math.min(k, this.records.length - 1));
    const found = d.foundSeq !== null && d.foundSeq <= seq;
    return {
      seq,
      record: this.records[seq] ?? null,
      pose: d.poses[seq],
      path: d.poses.slice(0, seq + 1).filter((p) => p && p.x !== null),
      looks: d.looks.filter((look) => look.resolvedAt <= seq),
      belief: d.beliefFor[seq]?.belief ?? null,
      beliefSeq: d.beliefFor[seq]?.seq ?? null,
      beliefSource: d.beliefFor[seq]?.source ?? null,
      target: found ? d.target : null,
    };
  }

  series() {
    const d = this.derive();
    return { entropy: d.entropy, latency: d.latency };
  }
}
