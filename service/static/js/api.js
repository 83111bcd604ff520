// The REST side of the ground-station contract (docs/api.md), for the operator.
// Every call carries `Authorization: Bearer <operator token>`; every failure becomes an
// ApiError with the HTTP status and the service's own message, so that the page can
// tell "wrong token" from "bad input" from "service down".

const BASE = "api/v1";

export class ApiError extends Error {
  constructor(status, message, body) {
    super(message);
    this.name = "ApiError";
    this.status = status; // 0: the service could not be reached
    this.body = body;
  }

  get isAuth() {
    return this.status === 401 || this.status === 403;
  }
}

/** The service's message from an error body, whatever its shape (FastAPI's or our own). */
export function errorMessage(body, fallback) {
  if (!body || typeof body !== "object") return fallback;
  const detail = body.detail ?? body.error ?? body.message;
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    // FastAPI validation errors: [{loc: [...], msg: "..."}]; name the field.
    return detail
      .map((item) => {
        if (!item || typeof item !== "object") return String(item);
        const loc = Array.isArray(item.loc) ? item.loc.filter((p) => p !== "body").join(".") : "";
        return loc ? `${loc}: ${item.msg}` : String(item.msg ?? JSON.stringify(item));
      })
      .join("\n");
  }
  if (detail && typeof detail === "object") {
    if (typeof detail.message === "string") {
      // The service's shape: {"error": {"code", "message", "field"}}; the message names the field.
      const named = !detail.field || detail.message.startsWith(detail.field);
      return named ? detail.message : `${detail.field}: ${detail.message}`;
    }
    return JSON.stringify(detail);
  }
  return fallback;
}

/** The file name of a Content-Disposition header (`filename*=UTF-8''...` or `filename="..."`),
 * its last path part only (a name is never a place to write to), or null. */
export function dispositionFilename(header) {
  if (!header) return null;
  let name = null;
  const extended = /filename\*\s*=\s*UTF-8''([^;]+)/i.exec(header);
  if (extended) {
    try {
      name = decodeURIComponent(extended[1].trim());
    } catch {
      name = null; // then the plain name, if any
    }
  }
  if (name === null) {
    const plain = /filename\s*=\s*(?:"((?:[^"\\]|\\.)*)"|([^;\s]+))/i.exec(header);
    if (plain) name = (plain[1] ?? plain[2]).replace(/\\(.)/g, "$1");
  }
  return name?.split(/[\\/]/).pop() || null;
}

export class Api {
  /** `baseUrl`: the page's own address (the service serves the page and the API). */
  constructor(baseUrl, token, fetchImpl = globalThis.fetch.bind(globalThis)) {
    this.baseUrl = new URL(".", baseUrl);
    this.token = token;
    this.fetchImpl = fetchImpl;
  }

  url(path) {
    return new URL(`${BASE}/${path}`, this.baseUrl);
  }

  async request(method, path, body, { lines = false } = {}) {
    const headers = { Accept: "application/json" };
    if (this.token) headers.Authorization = `Bearer ${this.token}`;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let response;
    try {
      response = await this.fetchImpl(this.url(path), {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: "no-store",
      });
    } catch (error) {
      throw new ApiError(0, `The service cannot be reached (${error.message}).`, null);
    }
    const text = await response.text();
    let data = null;
    if (lines && response.ok) {
      // JSON lines (the log): one object a line; a torn last line is left out.
      data = [];
      for (const line of text.split("\n")) {
        if (!line.trim()) continue;
        try {
          data.push(JSON.parse(line));
        } catch {
          break;
        }
      }
      return data;
    }
    if (text) {
      try {
        data = JSON.parse(text);
      } catch {
        data = { detail: text };
      }
    }
    if (!response.ok) {
      throw new ApiError(response.status, errorMessage(data, `${response.status} ${response.statusText}`), data);
    }
    return data;
  }

  /** The missions, as a list, whatever envelope the service wraps them in. */
  async listMissions() {
    const data = await this.request("GET", "missions");
    if (Array.isArray(data)) return data;
    if (data && Array.isArray(data.missions)) return data.missions;
    if (data && Array.isArray(data.items)) return data.items;
    return [];
  }

  getMission(id) {
    return this.request("GET", `missions/${encodeURIComponent(id)}`);
  }

  createMission(body) {
    return this.request("POST", "missions", body);
  }

  abortMission(id) {
    return this.request("POST", `missions/${encodeURIComponent(id)}/abort`);
  }

  /** Stop one drone of a team mission: its next decision is done, the others fly on. */
  stopDrone(id, drone) {
    return this.request("POST", `missions/${encodeURIComponent(id)}/drones/${drone}/abort`);
  }

  /** An operator's command for the mission's drone (hold, resume, return, land, release): 202 `{id, ...}`. */
  sendCommand(id, command) {
    return this.request("POST", `missions/${encodeURIComponent(id)}/commands`, { command });
  }

  /** The service's offline policy files (for alpha-vectors): `{policies: [{name, ...}], policy_dir_configured}`. */
  listPolicies() {
    return this.request("GET", "policies");
  }

  getBelief(id) {
    return this.request("GET", `missions/${encodeURIComponent(id)}/belief`);
  }

  /** The belief decision `seq` was planned from, as the service's log keeps it. */
  getStepBelief(id, seq) {
    return this.request("GET", `missions/${encodeURIComponent(id)}/steps/${seq}/belief`);
  }

  /** The mission's log as read from the service's database: a list of records, JSON lines. */
  getLog(id) {
    return this.request("GET", `missions/${encodeURIComponent(id)}/log`, undefined, { lines: true });
  }

  /** The log as the service sends it (JSON lines), for the operator to keep. */
  async downloadLog(id) {
    const response = await this.fetchImpl(this.url(`missions/${encodeURIComponent(id)}/log`), {
      headers: this.token ? { Authorization: `Bearer ${this.token}` } : {},
      cache: "no-store",
    }).catch((error) => {
      throw new ApiError(0, `The service cannot be reached (${error.message}).`, null);
    });
    if (!response.ok) throw new ApiError(response.status, `${response.status} ${response.statusText}`, null);
    return response.blob();
  }

  /**
   * A file the service makes (an export, the search summary) as `{blob, filename}`, the
   * name the service gives in its Content-Disposition (else `fallbackName`). A refusal is
   * an ApiError with the service's own message, as `request` gives it.
   */
  async download(path, fallbackName) {
    let response;
    try {
      response = await this.fetchImpl(this.url(path), {
        headers: this.token ? { Authorization: `Bearer ${this.token}` } : {},
        cache: "no-store",
      });
    } catch (error) {
      throw new ApiError(0, `The service cannot be reached (${error.message}).`, null);
    }
    if (!response.ok) {
      const text = await response.text().catch(() => "");
      let data = null;
      try {
        data = text ? JSON.parse(text) : null;
      } catch {
        data = { detail: text };
      }
      throw new ApiError(response.status, errorMessage(data, `${response.status} ${response.statusText}`), data);
    }
    return { blob: await response.blob(), filename: dispositionFilename(response.headers.get("Content-Disposition")) ?? fallbackName };
  }

  /** The events websocket's address; a browser cannot set headers there, so the token rides along. */
  eventsUrl(id) {
    const url = this.url(`missions/${encodeURIComponent(id)}/events`);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    if (this.token) url.searchParams.set("token", this.token);
    return url.toString();
  }
}
