// The mission over time, one point per decision, with a cursor at the step shown: belief
// entropy (bits), then, for a field mission, the probability of success so far with the
// probability that the target is inside the searched area (dashed), then decision latency
// (ms). Takes a 2D context and the size to draw in; no document.

const INK = "#111418";
const GRID = "rgba(17, 20, 24, 0.18)";
const ENTROPY = "#7a1fa2";
const LATENCY = "#0b4f9c";
const CURSOR = "#d4001c";
const SUCCESS = "#0a7a3d";

/** `data`: {entropy, latency, success?, searched?: (number|null)[], cursor: seq|null, maxEntropy}. */
export function drawChart(ctx, width, height, data) {
  ctx.clearRect(0, 0, width, height);
  const gap = 14;
  const effort = (data.success ?? []).some(Number.isFinite);
  const panels = effort ? 3 : 2;
  const panelHeight = (height - gap * (panels - 1)) / panels;
  const count = Math.max(data.entropy.length, data.latency.length);
  let y = 0;
  drawPanel(ctx, { x: 0, y, width, height: panelHeight }, {
    values: data.entropy, count, colour: ENTROPY, title: "belief entropy (bits)",
    max: Math.max(data.maxEntropy ?? 0, ...data.entropy.filter(Number.isFinite), 0.5), cursor: data.cursor, digits: 2,
  });
  y += panelHeight + gap;
  if (effort) {
    drawPanel(ctx, { x: 0, y, width, height: panelHeight }, {
      values: data.success, count, colour: SUCCESS, max: 1, cursor: data.cursor, digits: 3,
      title: "P(success so far) · dashed: P(target in searched area)",
      dashed: data.searched ?? [],
    });
    y += panelHeight + gap;
  }
  drawPanel(ctx, { x: 0, y, width, height: panelHeight }, {
    values: data.latency, count, colour: LATENCY, title: "decision time (ms)",
    max: Math.max(...data.latency.filter(Number.isFinite), 1), cursor: data.cursor, digits: 1, bars: true,
  });
}

function niceMax(value) {
  const power = 10 ** Math.floor(Math.log10(value));
  for (const step of [1, 2, 2.5, 5, 10]) if (step * power >= value) return step * power;
  return 10 * power;
}

function drawPanel(ctx, box, options) {
  const left = box.x + 44;
  const right = box.x + box.width - 8;
  const top = box.y + 16;
  const bottom = box.y + box.height - 14;
  const plotWidth = Math.max(1, right - left);
  const plotHeight = Math.max(1, bottom - top);
  const max = niceMax(options.max);
  const count = Math.max(options.count, 2);
  const xAt = (i) => left + (i / (count - 1)) * plotWidth;
  const yAt = (v) => bottom - (Math.min(v, max) / max) * plotHeight;

  ctx.font = "12px system-ui, sans-serif";
  ctx.fillStyle = INK;
  ctx.textAlign = "left";
  ctx.textBaseline = "top";
  ctx.fillText(options.title, left, box.y);
  const values = options.values;
  const last = [...values].reverse().find(Number.isFinite);
  if (last !== undefined) {
    ctx.textAlign = "right";
    ctx.fillStyle = options.colour;
    ctx.font = "bold 12px system-ui, sans-serif";
    const shown = options.cursor !== null && Number.isFinite(values[options.cursor]) ? values[options.cursor] : last;
    ctx.fillText(shown.toFixed(options.digits), right, box.y);
  }

  ctx.strokeStyle = GRID;
  ctx.lineWidth = 1;
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillStyle = INK;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const fraction of [0, 0.5, 1]) {
    const y = Math.round(bottom - fraction * plotHeight) + 0.5;
    ctx.beginPath();
    ctx.moveTo(left, y);
    ctx.lineTo(right, y);
    ctx.stroke();
    ctx.fillText(formatTick(fraction * max), left - 4, y);
  }
  ctx.strokeStyle = INK;
  ctx.beginPath();
  ctx.moveTo(left + 0.5, top);
  ctx.lineTo(left + 0.5, bottom);
  ctx.lineTo(right, bottom + 0.5);
  ctx.stroke();

  if (options.bars) {
    const barWidth = Math.max(1, Math.min(8, plotWidth / count - 1));
    ctx.fillStyle = options.colour;
    values.forEach((v, i) => {
      if (Number.isFinite(v)) ctx.fillRect(xAt(i) - barWidth / 2, yAt(v), barWidth, bottom - yAt(v));
    });
  } else {
    ctx.strokeStyle = options.colour;
    ctx.lineWidth = 2;
    const line = (series) => {
      ctx.beginPath();
      let drawing = false;
      series.forEach((v, i) => {
        if (!Number.isFinite(v)) {
          drawing = false;
          return;
        }
        if (drawing) ctx.lineTo(xAt(i), yAt(v));
        else ctx.moveTo(xAt(i), yAt(v));
        drawing = true;
      });
      ctx.stroke();
    };
    line(values);
    if (options.dashed) {
      ctx.setLineDash([5, 4]);
      line(options.dashed);
      ctx.setLineDash([]);
    }
    ctx.fillStyle = options.colour;
    values.forEach((v, i) => {
      if (Number.isFinite(v) && count <= 80) {
        ctx.beginPath();
        ctx.arc(xAt(i), yAt(v), 2.5, 0, 2 * Math.PI);
        ctx.fill();
      }
    });
  }

  if (options.cursor !== null && options.cursor !== undefined && options.count > 0) {
    const x = Math.round(xAt(options.cursor)) + 0.5;
    ctx.strokeStyle = CURSOR;
    ctx.lineWidth = 1.5;
    ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, bottom);
    ctx.stroke();
    ctx.setLineDash([]);
  }
}

function formatTick(value) {
  if (value === 0) return "0";
  if (value >= 100) return value.toFixed(0);
  if (value >= 10) return value.toFixed(0);
  return value.toFixed(1);
}
