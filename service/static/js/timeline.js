// One mission as the page sees it: its configuration and, by decision number `seq`,
// the observation that led to the decision, the decision (action and planner stats)
// and, where known, the belief the decision was made on. From these it derives what
// the views draw at any step k: the drone's cell, its path, the looks and what they
// saw, the target once found, and the entropy and latency series. Pure data: no DOM.
//
// Beliefs are the service's own: it sends one with every live step and keeps each in its
// log (GET .../steps/{seq}/belief), so the page fetches those it did not get live (a
// replay, a page opened mid-mission) and holds a bounded number of them.

export const ACTION_NAMES = ["north", "south", "east", "west", "up", "down", "look"];
const DISPLACEMENT = {
  north: [0, 1, 0], south: [0, -1, 0], east: [1, 0, 0], west: [-1, 0, 0],
  up: [0, 0, 1], down: [0, 0, -1], look: [0, 0, 0],
};
export const FINAL_STATES = new Set(["found", "aborted", "failed", "exhausted"]);

/** The mission's settings, with the model's defaults filled in (docs/model.md). */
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

/** The altitude of level z in metres, from the field mapping (docs/model.md), or null. */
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

/**
 * The centre of ground cell (x, y) in the vehicle's local NED frame (metres from home),
 * as the drone agent lays the grid (drone_agent/grid.py): the field's corner at
 * `origin_ned_m`, +y along the bearing `heading_deg`, +x 90 degrees clockwise from it.
 */
export function cellCentreNed(config, x, y) {
  const field = config.field;
  if (config.variant !== "field" || !field) return null;
  const [north0, east0] = Array.isArray(field.origin_ned_m) ? field.origin_ned_m.map(Number) : [0, 0];
  const cell = Number(field.cell_m ?? 10);
  const heading = (Number(field.heading_deg ?? 0) * Math.PI) / 180;
  const u = (x + 0.5) * cell;
  const v = (y + 0.5) * cell;
  return {
    north: north0 + u * -Math.sin(heading) + v * Math.cos(heading),
    east: east0 + u * Math.cos(heading) + v * Math.sin(heading),
  };
}

/**
 * The grid point under a position in the vehicle's local NED frame: the inverse of
 * `cellCentreNed`, as fractional cell coordinates (cell (x, y)'s centre is exactly (x, y)).
 * Null off the field variant or for a position that is not two numbers.
 */
export function nedToCellPoint(config, north, east) {
  // A mission created without a field block flies the contract's default mapping.
  const field = config.field ?? {};
  if (config.variant !== "field" || !Number.isFinite(north) || !Number.isFinite(east)) return null;
  const [north0, east0] = Array.isArray(field.origin_ned_m) ? field.origin_ned_m.map(Number) : [0, 0];
  const cell = Number(field.cell_m ?? 10);
  const heading = (Number(field.heading_deg ?? 0) * Math.PI) / 180;
  const dn = north - north0;
  const de = east - east0;
  // The rotation of cellCentreNed is its own inverse (orthogonal and symmetric).
  const u = dn * -Math.sin(heading) + de * Math.cos(heading);
  const v = dn * Math.cos(heading) + de * Math.sin(heading);
  return { x: u / cell - 0.5, y: v / cell - 0.5 };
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

// Beliefs kept in memory at most, in numbers (8 bytes each): 32 MB, whatever n and the
// mission's length. Past it the least recently used go; the service has them all.
const BELIEF_BUDGET = 4_000_000;

export class Timeline {
  /**
   * `fetchBelief(seq)`: a promise of the service's belief of step `seq` (null when it has
   * none), for the steps whose belief the page did not get live; `onBelief(seq)` is told
   * when one arrives, `onBeliefError(error)` when a fetch fails (that step is not asked
   * again). `beliefBudget`: numbers of belief kept in memory at most.
   */
  constructor(mission, { beliefBudget = BELIEF_BUDGET, fetchBelief = null, onBelief = null, onBeliefError = null } = {}) {
    this.config = missionConfig(mission);
    this.records = []; // by seq; holes stay undefined until filled
    this.maxBeliefs = Math.max(16, Math.floor(beliefBudget / (this.n * this.n)));
    this.beliefs = new Map(); // seq -> the service's belief, least recently used first
    this.entropy = []; // bits, by seq: kept for every belief seen (one number a step)
    this.beliefSource = []; // "live" (sent with the step) | "log" (fetched), by seq
    this.fetchBelief = fetchBelief;
    this.onBelief = onBelief;
    this.onBeliefError = onBeliefError;
    this.fetching = new Map(); // seq -> the promise of its belief
    this.missing = new Set(); // seqs whose belief the service does not have, or failed to send
    this.closed = false;
    this.derived = null;
  }

  get n() {
    return this.config.n;
  }

  /** The highest seq known, or -1. */
  get lastSeq() {
    return this.records.length - 1;
  }

  /** No more fetches (the page shows another mission). */
  close() {
    this.closed = true;
  }

  /** Add or refresh a decision record; returns true when something changed. */
  ingest(raw) {
    const record = normaliseStep(raw, this.n);
    if (!record) return false;
    const belief = record.belief;
    delete record.belief; // kept apart, and bounded
    const old = this.records[record.seq];
    let changed = !old || old.action !== record.action || old.state !== record.state
      || JSON.stringify(old.observation) !== JSON.stringify(record.observation);
    if (changed) {
      this.records[record.seq] = record;
      this.derived = null;
    } else if (record.time !== null && old.time === null) {
      old.time = record.time;
    }
    if (belief && !this.beliefs.has(record.seq)) {
      this.storeBelief(record.seq, belief, "live");
      changed = true;
    }
    return changed;
  }

  /** The service's belief of step `seq` (a live frame, GET .../belief); true if taken. */
  setBelief(seq, raw, source = "live") {
    const belief = normaliseBelief(raw, this.n);
    if (!belief || !Number.isInteger(seq) || seq < 0) return false;
    this.storeBelief(seq, belief, source);
    return true;
  }

  storeBelief(seq, belief, source) {
    this.beliefs.delete(seq);
    this.beliefs.set(seq, belief);
    this.entropy[seq] = entropyBits(belief);
    this.beliefSource[seq] = source;
    this.missing.delete(seq);
    while (this.beliefs.size > this.maxBeliefs) {
      const oldest = this.beliefs.keys().next().value;
      if (oldest === seq) break;
      this.beliefs.delete(oldest);
    }
  }

  /** The belief of step `seq` if the page holds it; else null, and it is fetched. */
  beliefAt(seq) {
    if (seq < 0 || seq > this.lastSeq) return null;
    const belief = this.beliefs.get(seq);
    if (belief) {
      this.beliefs.delete(seq); // the most recently used goes last
      this.beliefs.set(seq, belief);
      return belief;
    }
    this.fetch(seq);
    return null;
  }

  /** A promise of the belief of step `seq`: the page's, else the service's (null if none). */
  async ensureBelief(seq) {
    return this.beliefAt(seq) ?? (await this.fetch(seq));
  }

  fetch(seq) {
    if (!this.fetchBelief || this.closed || this.missing.has(seq)) return Promise.resolve(null);
    if (this.fetching.has(seq)) return this.fetching.get(seq);
    const promise = Promise.resolve()
      .then(() => this.fetchBelief(seq))
      .then((raw) => {
        if (!raw || !this.setBelief(seq, raw, "log")) {
          this.missing.add(seq);
          return null;
        }
        if (this.onBelief) this.onBelief(seq);
        return this.beliefs.get(seq) ?? null;
      }, (error) => {
        this.missing.add(seq); // not asked again on every redraw
        if (this.onBeliefError) this.onBeliefError(error);
        return null;
      })
      .finally(() => this.fetching.delete(seq));
    this.fetching.set(seq, promise);
    return promise;
  }

  /** Fetch, one after another, the beliefs of the steps whose entropy is not known yet. */
  async fillEntropy() {
    for (let seq = 0; seq <= this.lastSeq && !this.closed; seq += 1) {
      if (this.entropy[seq] === undefined && !this.missing.has(seq)) await this.fetch(seq);
    }
  }

  /** The held belief of the latest step before `seq` that has one, as [seq, belief]. */
  heldBefore(seq) {
    let best = -1;
    for (const key of this.beliefs.keys()) if (key < seq && key > best) best = key;
    return best >= 0 ? [best, this.beliefs.get(best)] : [null, null];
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
    const latency = [];
    // The field's search effort (the service's step stats): success so far, searched area.
    const success = [];
    const searched = [];
    const stat = (seq, key) => {
      const value = this.records[seq]?.stats?.[key];
      return typeof value === "number" && Number.isFinite(value) ? value : null;
    };
    for (let seq = 0; seq < this.records.length; seq += 1) {
      latency[seq] = stat(seq, "elapsed_ms");
      success[seq] = stat(seq, "p_success");
      searched[seq] = stat(seq, "p_in_searched_area");
    }
    this.derived = { poses, looks, target, foundSeq, latency, success, searched };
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
    // The belief of this step (asked of the service if need be), or meanwhile that of the
    // latest step before it that the page holds.
    let beliefSeq = seq;
    let belief = this.beliefAt(seq);
    if (!belief) [beliefSeq, belief] = this.heldBefore(seq);
    return {
      seq,
      record: this.records[seq] ?? null,
      pose: d.poses[seq],
      path: d.poses.slice(0, seq + 1).filter((p) => p && p.x !== null),
      looks: d.looks.filter((look) => look.resolvedAt <= seq),
      belief,
      beliefSeq: belief ? beliefSeq : null,
      beliefSource: belief ? this.beliefSource[beliefSeq] ?? null : null,
      target: found ? d.target : null,
    };
  }

  series() {
    const d = this.derive();
    const entropy = [];
    for (let seq = 0; seq < this.records.length; seq += 1) entropy[seq] = this.entropy[seq] ?? null;
    return { entropy, latency: d.latency, success: d.success, searched: d.searched };
  }
}
