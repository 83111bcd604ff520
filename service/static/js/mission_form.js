// The create-mission form as data: every model and planner parameter of the contract
// (docs/api.md, docs/model.md), with the model's defaults, and the function that turns
// the form's strings into the request body. main.js renders these and reads them back;
// the service checks everything again and its 422 message is shown as it is.

// The planners that decide in flight, within a budget per decision; `alpha-vectors` flies
// an offline (SARSOP) policy file from the service's policy folder instead: no budget, no
// search knobs, a file name.
// The service's own lists replace these at start (`applyPlannerChoices`, from its OpenAPI
// document, which the planner's config builds): these are only what the page shows when it
// cannot read them.
export const ONLINE_ALGORITHMS = ["pomcp", "heuristic", "random"];
// What a mission flies when it names no algorithm, per variant: the service's (its OpenAPI
// document's `x-default-by-variant`, read by applyPlannerChoices); the page's own lists,
// without that document, know pomcp only.
export const DEFAULT_ALGORITHMS = { paper: "pomcp", field: "pomcp" };

// kind: int | float | select | bool | list | text. `optional`: blank means "not sent"
// (the service's default applies). `variants`: shown only for those model variants;
// `algorithms`: shown only for those planner algorithms (on a field or a whole group). A
// field hidden either way is not sent. `suggest`: where the page finds values to offer
// in the field's list (the operator may still type another).
export const FIELD_GROUPS = [
  {
    key: "model",
    legend: "Search model",
    fields: [
      { name: "variant", label: "Variant", kind: "select", options: ["field", "paper"], default: "field",
        help: "field: what flies (absolute cells); paper: the article's relative model" },
      { name: "n", label: "Grid size n", kind: "int", default: 7, min: 3, max: 101,
        help: "cells a side (paper: odd)" },
      { name: "levels", label: "Flight levels", kind: "int", optional: true, min: 1, max: 101, variants: ["field"],
        help: "blank: n levels" },
      { name: "p_move", label: "p_move", kind: "float", default: 0.88, min: 0, max: 1, step: 0.01,
        help: "chance a move goes as commanded" },
      { name: "obs_accuracy", label: "obs_accuracy", kind: "float", default: 0.88, min: 0.5, max: 1, step: 0.01,
        help: "detector accuracy base O_A" },
      { name: "r_found", label: "r_found", kind: "float", default: 10, step: 1 },
      { name: "r_out", label: "r_out", kind: "float", default: -1, step: 1 },
      { name: "discount", label: "Discount γ", kind: "float", default: 0.95, min: 0, max: 1, step: 0.01 },
      { name: "max_steps", label: "max_steps", kind: "int", default: 1000, min: 1 },
      { name: "p_target_move", label: "p_target_move", kind: "float", default: 0, min: 0, max: 1, step: 0.01,
        variants: ["field"], help: "chance the target walks to a neighbour cell each step" },
      { name: "prior", label: "Prior (n×n)", kind: "list", optional: true, variants: ["field"],
        help: "blank: uniform; else n*n weights, row by row from y = 0" },
    ],
  },
  {
    key: "planner",
    legend: "Planner",
    fields: [
      { name: "algorithm", label: "Algorithm", kind: "select", options: [...ONLINE_ALGORITHMS, "alpha-vectors"], default: "pomcp" },
      { name: "policy_file", label: "Policy file", kind: "text", algorithms: ["alpha-vectors"], suggest: "policies",
        help: "the name of a .policy file in the service's policy folder (paper variant only)" },
      { name: "time_ms", label: "Time per decision (ms)", kind: "float", default: 100, optional: true, min: 0, step: 10,
        algorithms: ONLINE_ALGORITHMS, help: "blank: no time limit" },
      { name: "simulations", label: "Simulations per decision", kind: "int", optional: true, min: 1,
        algorithms: ONLINE_ALGORITHMS, help: "blank: no count limit; either budget ends a decision" },
      { name: "seed", label: "Seed", kind: "int", default: 1, min: 0 },
    ],
  },
  {
    key: "planner",
    legend: "Planner, advanced (blank: the planner's default)",
    collapsed: true,
    algorithms: ONLINE_ALGORITHMS,
    fields: [
      { name: "exploration", label: "UCB exploration", kind: "float", optional: true, min: 0 },
      { name: "max_nodes", label: "Tree nodes, max", kind: "int", optional: true, min: 16 },
      { name: "max_depth", label: "Search depth, max", kind: "int", optional: true, min: 1 },
      { name: "leaf", label: "Leaf value", kind: "select", optional: true, options: ["", "belief", "mdp", "rollout", "rollout-policy"] },
      { name: "reuse_tree", label: "Reuse tree", kind: "select", optional: true, options: ["", "true", "false"] },
      { name: "belief", label: "Belief", kind: "select", optional: true, options: ["", "exact", "particle"] },
      { name: "particles", label: "Particles", kind: "int", optional: true, min: 10 },
    ],
  },
  {
    key: "start",
    legend: "Start (blank: the model's default)",
    fields: [
      { name: "x", label: "Start x", kind: "int", optional: true, min: 0, variants: ["field"], help: "blank: centre" },
      { name: "y", label: "Start y", kind: "int", optional: true, min: 0, variants: ["field"], help: "blank: centre" },
      { name: "z", label: "Start level z", kind: "int", optional: true, min: 1, help: "blank: top level (field)" },
    ],
  },
  {
    key: "field",
    legend: "Mapping to the world",
    variants: ["field"],
    fields: [
      { name: "origin_ned_m", label: "Origin N, E (m)", kind: "list", default: "0, 0", length: 2,
        help: "the grid's corner in the local NED frame, from home" },
      { name: "heading_deg", label: "Heading (°)", kind: "float", default: 0, step: 1 },
      { name: "cell_m", label: "Cell size (m)", kind: "float", default: 10, min: 0, step: 1 },
      { name: "altitudes_m", label: "Altitudes (m)", kind: "list", optional: true,
        help: "blank: from the camera; else one altitude per level" },
      { name: "camera_hfov_deg", label: "Camera HFOV (°)", kind: "float", default: 70, min: 1, max: 179, step: 1 },
      { name: "min_alt_m", label: "Minimum altitude (m)", kind: "float", default: 5, min: 0, step: 1 },
    ],
  },
];

/** Form control id of a field (the same name may appear in two groups' keys only once). */
export function fieldId(group, field) {
  return `f-${group.key}-${field.name}`;
}

/** The control id of the field `name` of the group keyed `key` (the first such group). */
export function controlId(key, name) {
  for (const group of FIELD_GROUPS) {
    const field = group.key === key ? group.fields.find((f) => f.name === name) : undefined;
    if (field) return fieldId(group, field);
  }
  throw new Error(`no form field ${key}.${name}`);
}

export function fieldVisible(group, field, variant, algorithm) {
  const variants = field.variants ?? group.variants;
  const algorithms = field.algorithms ?? group.algorithms;
  return (!variants || variants.includes(variant)) && (!algorithms || algorithms.includes(algorithm));
}

/** The form's default model variant. */
export function variantDefault() {
  return FIELD_GROUPS.find((g) => g.key === "model").fields.find((f) => f.name === "variant").default;
}

export function defaultValues() {
  const values = {};
  for (const group of FIELD_GROUPS) {
    for (const field of group.fields) {
      values[fieldId(group, field)] = field.default === undefined ? "" : String(field.default);
    }
  }
  return values;
}

function parseNumber(text, integer) {
  if (!/^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/.test(text)) return null;
  const value = Number(text);
  if (!Number.isFinite(value)) return null;
  if (integer && !Number.isInteger(value)) return null;
  return value;
}

function parseField(field, text) {
  switch (field.kind) {
    case "int":
    case "float": {
      const value = parseNumber(text, field.kind === "int");
      if (value === null) return { error: field.kind === "int" ? "expected a whole number" : "expected a number" };
      if (field.min !== undefined && value < field.min) return { error: `must be at least ${field.min}` };
      if (field.max !== undefined && value > field.max) return { error: `must be at most ${field.max}` };
      return { value };
    }
    case "list": {
      const parts = text.split(/[\s,;]+/).filter(Boolean);
      const numbers = parts.map((part) => parseNumber(part, false));
      if (numbers.some((value) => value === null)) return { error: "expected numbers separated by commas or spaces" };
      if (field.length && numbers.length !== field.length) return { error: `expected ${field.length} numbers` };
      return { value: numbers };
    }
    case "select":
      if (field.name === "reuse_tree") return { value: text === "true" };
      return { value: text };
    default:
      return { value: text };
  }
}

/**
 * Turn the form's strings (keyed by `fieldId`) into the POST /missions body.
 * Returns `{body, errors}`: `errors` maps field ids to messages (empty when the body is good).
 */
export function buildMissionRequest(values) {
  const variantText = values[controlId("model", "variant")] || "field";
  const algorithmText = values[controlId("planner", "algorithm")] || "pomcp";
  const body = {};
  const errors = {};
  for (const group of FIELD_GROUPS) {
    for (const field of group.fields) {
      if (!fieldVisible(group, field, variantText, algorithmText)) continue;
      const id = fieldId(group, field);
      const text = String(values[id] ?? "").trim();
      if (text === "") {
        if (field.optional) continue;
        errors[id] = "required";
        continue;
      }
      const parsed = parseField(field, text);
      if (parsed.error) {
        errors[id] = parsed.error;
        continue;
      }
      body[group.key] = body[group.key] ?? {};
      body[group.key][field.name] = parsed.value;
    }
  }
  const model = body.model ?? {};
  if (model.prior && Number.isInteger(model.n) && model.prior.length !== model.n * model.n) {
    errors[controlId("model", "prior")] =
      `expected ${model.n * model.n} weights (n×n), got ${model.prior.length}`;
  }
  const planner = body.planner ?? {};
  // The contract's "no limit" is null, sent explicitly so that the service's default
  // budget does not silently apply when the operator cleared it (or, for alpha-vectors,
  // is not recorded as if an offline policy had one).
  if (body.planner) {
    if (planner.time_ms === undefined) planner.time_ms = null;
    if (planner.simulations === undefined) planner.simulations = null;
    if (planner.algorithm === "pomcp" && planner.time_ms === null && planner.simulations === null) {
      errors[controlId("planner", "time_ms")] = "POMCP needs a budget: a time, a number of simulations, or both";
    }
  }
  if (body.start && Object.keys(body.start).length === 0) delete body.start;
  return { body, errors };
}

/** The enum of a property of an OpenAPI schema, directly or inside `anyOf` (an optional
 * field); null when it has none. */
export function enumOf(property) {
  if (!property || typeof property !== "object") return null;
  if (Array.isArray(property.enum)) return property.enum.filter((v) => typeof v === "string");
  for (const option of property.anyOf ?? []) {
    const found = enumOf(option);
    if (found) return found;
  }
  return null;
}

/** Take the planner's choices (algorithms, leaf values, beliefs) from the service's OpenAPI
 * document, so that the form offers exactly what the service accepts. Returns true when the
 * document had them; the built-in lists stay otherwise. */
export function applyPlannerChoices(openapi) {
  const planner = openapi?.components?.schemas?.PlannerIn?.properties;
  const algorithms = enumOf(planner?.algorithm);
  if (!algorithms || !algorithms.length) return false;
  // Every algorithm but the offline policy decides in flight within a budget.
  ONLINE_ALGORITHMS.splice(0, ONLINE_ALGORITHMS.length, ...algorithms.filter((a) => a !== "alpha-vectors"));
  const byVariant = planner.algorithm?.["x-default-by-variant"] ?? {};
  for (const [variant, algorithm] of Object.entries(byVariant)) {
    if (variant in DEFAULT_ALGORITHMS && algorithms.includes(algorithm)) DEFAULT_ALGORITHMS[variant] = algorithm;
  }
  const lists = { algorithm: algorithms, leaf: enumOf(planner.leaf), belief: enumOf(planner.belief) };
  for (const group of FIELD_GROUPS) {
    if (group.key !== "planner") continue;
    for (const field of group.fields) {
      const values = lists[field.name];
      if (field.kind !== "select" || !values || !values.length) continue;
      field.options = field.optional ? ["", ...values] : [...values];
      if (field.name === "algorithm") field.default = DEFAULT_ALGORITHMS[variantDefault()];
    }
  }
  return true;
}
