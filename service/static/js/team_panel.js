// The page's part for a team mission: it keeps the team's tracks (js/team_view.js) from the
// mission, its log and its live frames, draws drones 1..k-1 over the field view, and fills
// the drones' table with a stop button per drone. The mission's timeline keeps drone 0's
// steps, so the single-drone views (replay slider, side view, planner's mind, chart) show
// drone 0; the heat map, while following live, shows the latest belief from any drone.

import { ApiError } from "./api.js";
import { TeamTracks, droneOf, drawTeamOverlay, isTeamMission, renderTeamTable } from "./team_view.js";

const STOP_CONFIRM_MS = 4000;

export class TeamPanel {
  constructor({ section, body, status, api, onChanged, onStopped }) {
    this.section = section;
    this.body = body;
    this.status = status;
    this.api = api; // () => the page's Api
    this.onChanged = onChanged;
    this.onStopped = onStopped;
    this.reset();
  }

  reset() {
    this.tracks = null;
    this.missionId = null;
    this.armed = null; // {drone, until}: a stop takes a second press
    this.status.textContent = "";
    this.section.hidden = true;
  }

  get active() {
    return this.tracks !== null;
  }

  /** A mission's detail or snapshot: a team mission starts (or feeds) the tracks. */
  takeMission(mission) {
    if (!isTeamMission(mission)) return;
    if (!this.tracks || this.missionId !== mission.id) {
      this.tracks = new TeamTracks(mission);
      this.missionId = mission.id;
    }
    for (const record of mission.history ?? []) this.tracks.ingest(record);
    for (const entry of mission.team) {
      if (entry.telemetry) this.tracks.telemetry[entry.drone] = entry.telemetry;
    }
    if (mission.belief && !this.tracks.belief) this.tracks.setBelief(null, mission.belief.seq ?? null, mission.belief);
  }

  /**
   * A step record (history, log, or live frame, with its belief if it came with one).
   * Returns true when it is another drone's than drone 0: the mission's timeline must not
   * take it (its seq counts that drone's steps).
   */
  takeRecord(record, belief = null) {
    if (!this.tracks) return false;
    const drone = droneOf(record);
    this.tracks.ingest(record);
    if (belief) this.tracks.setBelief(drone, record.seq, belief);
    return drone !== 0;
  }

  /** The team's side of a live frame; true when the frame is another drone's than drone 0. */
  takeFrame(frame, mission) {
    if (!this.tracks || !Number.isInteger(frame.drone)) return false;
    const entry = mission?.team?.find((e) => e.drone === frame.drone);
    if (frame.type === "telemetry") this.tracks.telemetry[frame.drone] = frame;
    if (entry && frame.type === "link") entry.link = Boolean(frame.connected);
    if (entry && frame.type === "drone" && typeof frame.state === "string") entry.state = frame.state;
    if (entry && frame.type === "step") {
      entry.next_seq = Math.max(entry.next_seq ?? 0, frame.seq + 1);
      const reserved = frame.stats?.reservation;
      entry.reserved = Array.isArray(reserved) ? reserved : frame.action ? entry.reserved : null;
      if (frame.stats?.drone_state) entry.state = frame.stats.drone_state;
    }
    return frame.drone !== 0;
  }

  /** The belief to draw while following live: the latest to arrive, from any drone. */
  liveBelief() {
    return this.tracks?.belief ?? null;
  }

  drawOverlay(ctx, layout, canvas) {
    if (!this.tracks) return;
    drawTeamOverlay(ctx, layout, this.tracks);
    // For tests and tools: every drone's cell, as the page placed it.
    canvas.dataset.team = Array.from({ length: this.tracks.drones }, (_, i) => {
      const pose = this.tracks.pose(i);
      return pose ? `${pose.x},${pose.y},${pose.z}` : "";
    }).join(";");
  }

  render(mission, ended) {
    if (!this.tracks || !isTeamMission(mission)) {
      this.section.hidden = true;
      return;
    }
    this.section.hidden = false;
    if (this.armed && Date.now() > this.armed.until) this.armed = null;
    renderTeamTable(this.body, mission.team, this.tracks, {
      ended,
      onStop: (drone, button) => this.onStopClick(mission.id, drone, button),
    });
    if (this.armed) {
      const button = this.body.querySelector(`button.drone-stop[data-drone="${this.armed.drone}"]`);
      if (button) {
        button.textContent = `Press again to stop drone ${this.armed.drone}`;
        button.dataset.armed = "true";
      }
    }
  }

  onStopClick(id, drone, button) {
    // Two presses, no modal, as the mission's abort: a stray tap must not ground a drone.
    if (!this.armed || this.armed.drone !== drone || Date.now() > this.armed.until) {
      this.armed = { drone, until: Date.now() + STOP_CONFIRM_MS };
      setTimeout(() => this.onChanged(), STOP_CONFIRM_MS + 50);
      this.onChanged();
      return;
    }
    this.armed = null;
    button.disabled = true;
    this.stop(id, drone);
  }

  async stop(id, drone) {
    try {
      await this.api().stopDrone(id, drone);
      this.status.textContent = `Drone ${drone} told to stop; the others fly on.`;
      await this.onStopped(id);
    } catch (error) {
      const text = error instanceof ApiError ? error.message : String(error);
      this.status.textContent = `Drone ${drone} could not be stopped: ${text}`;
      this.onChanged();
    }
  }
}
