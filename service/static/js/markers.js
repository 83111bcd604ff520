// The markers both views draw: the drone, a look, the target. Each takes a 2D context
// and a place; none touches the document.

export const INK = "#111418";
export const DRONE = "#0b4f9c";
export const SEEN = "#0a8a3a";
export const TARGET = "#d4001c";

/** The drone: a disc (blue, or a team drone's colour) with a white rim, which reads over any cell colour. */
export function drawDroneDisc(ctx, cx, cy, r, colour = DRONE) {
  ctx.beginPath();
  ctx.arc(cx, cy, r + 2, 0, 2 * Math.PI);
  ctx.fillStyle = "#ffffff";
  ctx.fill();
  ctx.beginPath();
  ctx.arc(cx, cy, r, 0, 2 * Math.PI);
  ctx.fillStyle = colour;
  ctx.fill();
}

/** A flown path through cell centres (`points`: canvas [x, y]), over a white halo so that it reads over dark cells. */
export function drawPathLine(ctx, points, colour) {
  for (const [style, width] of [["#ffffff", 6], [colour, 3]]) {
    ctx.strokeStyle = style;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    ctx.beginPath();
    points.forEach(([px, py], i) => (i === 0 ? ctx.moveTo(px, py) : ctx.lineTo(px, py)));
    ctx.stroke();
  }
}

export function drawLookMarker(ctx, cx, cy, r, seen) {
  ctx.beginPath();
  ctx.arc(cx, cy, r, 0, 2 * Math.PI);
  ctx.fillStyle = seen ? SEEN : "#ffffff";
  ctx.fill();
  ctx.lineWidth = 2;
  ctx.strokeStyle = seen ? "#ffffff" : INK;
  ctx.stroke();
  if (!seen) {
    const d = r * 0.5;
    ctx.beginPath();
    ctx.moveTo(cx - d, cy - d);
    ctx.lineTo(cx + d, cy + d);
    ctx.moveTo(cx + d, cy - d);
    ctx.lineTo(cx - d, cy + d);
    ctx.stroke();
  }
}

export function drawStar(ctx, cx, cy, r) {
  ctx.beginPath();
  for (let i = 0; i < 10; i += 1) {
    const radius = i % 2 === 0 ? r : r * 0.45;
    const angle = -Math.PI / 2 + (i * Math.PI) / 5;
    const px = cx + radius * Math.cos(angle);
    const py = cy + radius * Math.sin(angle);
    if (i === 0) ctx.moveTo(px, py);
    else ctx.lineTo(px, py);
  }
  ctx.closePath();
  ctx.fillStyle = TARGET;
  ctx.fill();
  ctx.lineWidth = 2;
  ctx.strokeStyle = "#ffffff";
  ctx.stroke();
}
