// Small canvas drawings for the wizard feedback (no library): image-coverage heat map, tilt histogram,
// gravity directions on two hemispheres, bars. Every function takes a <canvas> and plain JSON values
// as the API sends them, sizes the canvas to its CSS box (device pixels) and redraws it completely.

const INK = "#1d2430", MUTED = "#667085", LINE = "#e3e6ea", ACCENT = "#1f5fbf", OK = "#127a3e";

function setup(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(10, canvas.clientWidth), h = Math.max(10, canvas.clientHeight);
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  g.font = "12px system-ui, sans-serif";
  g.textBaseline = "middle";
  return { g, w, h };
}

function waiting(g, w, h, text) {
  g.fillStyle = MUTED;
  g.textAlign = "center";
  g.fillText(text, w / 2, h / 2);
}

// blue (few) -> dark blue (many); empty cells stay light grey so that the gaps stand out
function heat(t) {
  const a = Math.max(0, Math.min(1, t));
  const r = Math.round(219 - a * (219 - 31)), gg = Math.round(234 - a * (234 - 95)), b = Math.round(254 - a * (254 - 191));
  return `rgb(${r},${gg},${b})`;
}

// grid: rows x cols counts of target blobs per image cell (row 0 = top of the image)
export function drawCoverage(canvas, grid, imageSize) {
  const { g, w, h } = setup(canvas);
  if (!grid || !grid.length) return waiting(g, w, h, "no view yet");
  const rows = grid.length, cols = grid[0].length;
  const aspect = imageSize ? imageSize[0] / imageSize[1] : cols / rows;
  let gw = w - 8, gh = gw / aspect;
  if (gh > h - 22) { gh = h - 22; gw = gh * aspect; }
  const x0 = (w - gw) / 2, y0 = 4;
  const max = Math.max(1, ...grid.flat());
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      const n = grid[r][c];
      const x = x0 + (c * gw) / cols, y = y0 + (r * gh) / rows;
      g.fillStyle = n ? heat(0.25 + 0.75 * (n / max)) : "#f1f2f4";
      g.fillRect(x + 1, y + 1, gw / cols - 2, gh / rows - 2);
      g.fillStyle = n / max > 0.6 ? "#fff" : (n ? INK : "#b42318");
      g.textAlign = "center";
      g.fillText(n ? String(n) : "empty", x + gw / cols / 2, y + gh / rows / 2);
    }
  }
  g.strokeStyle = INK;
  g.strokeRect(x0 + 0.5, y0 + 0.5, gw - 1, gh - 1);
  g.fillStyle = MUTED;
  g.textAlign = "center";
  g.fillText("image (top left = pixel 0,0): LED blobs of the accepted views per cell", w / 2, y0 + gh + 10);
}

// bins: edges (k+1), hist: counts (k)
export function drawHistogram(canvas, bins, hist, { xlabel = "", good = null } = {}) {
  const { g, w, h } = setup(canvas);
  if (!hist || !hist.length) return waiting(g, w, h, "no data yet");
  const left = 26, bottom = 30, top = 8, right = 6;
  const pw = w - left - right, ph = h - top - bottom;
  const max = Math.max(1, ...hist);
  const bw = pw / hist.length;
  g.strokeStyle = LINE;
  g.beginPath(); g.moveTo(left, top + ph + 0.5); g.lineTo(left + pw, top + ph + 0.5); g.stroke();
  for (let i = 0; i < hist.length; i++) {
    const bh = (hist[i] / max) * ph;
    const lo = bins[i];
    g.fillStyle = good && lo >= good[0] && lo < good[1] ? OK : ACCENT;
    g.fillRect(left + i * bw + 2, top + ph - bh, bw - 4, bh);
    g.textAlign = "center";
    const inside = bh > 18; // the count inside a tall bar (white), above a short one
    g.fillStyle = inside ? "#fff" : INK;
    if (hist[i]) g.fillText(String(hist[i]), left + (i + 0.5) * bw, inside ? top + ph - bh + 9 : top + ph - bh - 7);
    g.fillStyle = MUTED;
    g.fillText(`${bins[i]}-${bins[i + 1]}`, left + (i + 0.5) * bw, top + ph + 9);
  }
  g.fillStyle = MUTED;
  g.textAlign = "center";
  g.fillText(xlabel, left + pw / 2, h - 7);
}

// directions: unit vectors in body axes (gravity directions held). Two discs, Lambert azimuthal
// equal-area projection of each hemisphere (z_B >= 0 left, z_B < 0 right), x_B right, y_B up.
export function drawSphere(canvas, directions, { coverage = null } = {}) {
  const { g, w, h } = setup(canvas);
  const R = Math.min((w - 30) / 4, (h - 48) / 2);
  const cy = 8 + R;
  const centres = [w / 2 - R - 10, w / 2 + R + 10];
  const titles = ["+z_B hemisphere", "-z_B hemisphere"];
  for (let k = 0; k < 2; k++) {
    const cx = centres[k];
    g.fillStyle = "#f7f8fa";
    g.strokeStyle = MUTED;
    g.beginPath(); g.arc(cx, cy, R, 0, 2 * Math.PI); g.fill(); g.stroke();
    g.strokeStyle = LINE;
    for (const polar of [Math.PI / 6, Math.PI / 3]) { // 30 and 60 deg from the pole (equal-area radii)
      g.beginPath(); g.arc(cx, cy, R * Math.sqrt(1 - Math.cos(polar)), 0, 2 * Math.PI); g.stroke();
    }
    g.beginPath(); g.moveTo(cx - R, cy); g.lineTo(cx + R, cy); g.moveTo(cx, cy - R); g.lineTo(cx, cy + R); g.stroke();
    g.fillStyle = MUTED;
    g.textAlign = "center";
    g.fillText(titles[k], cx, cy + R + 11);
    g.fillText("x", cx + R + 6, cy);
    g.fillText("y", cx, cy - R - 5 < 4 ? 4 : cy - R - 5);
  }
  if (!directions || !directions.length) {
    g.fillStyle = MUTED;
    g.textAlign = "center";
    g.fillText("no orientation held yet", w / 2, h - 8);
    return;
  }
  for (const d of directions) {
    const n = Math.hypot(d[0], d[1], d[2]) || 1;
    const x = d[0] / n, y = d[1] / n, z = d[2] / n;
    const k = z >= 0 ? 0 : 1;
    const s = Math.sqrt(1 / (1 + Math.abs(z))); // Lambert equal-area: r = sqrt(2 (1 - |z|)) / sqrt(2)
    const px = centres[k] + R * x * s, py = cy - R * y * s;
    g.fillStyle = ACCENT;
    g.beginPath(); g.arc(px, py, 3, 0, 2 * Math.PI); g.fill();
  }
  g.fillStyle = INK;
  g.textAlign = "center";
  const cov = coverage == null ? "" : `, ${(100 * coverage).toFixed(0)} % of the sphere covered`;
  g.fillText(`${directions.length} directions of gravity in body axes${cov}`, w / 2, h - 8);
}

// values with labels and a target line (e.g. RMS rate per body axis against the brisk threshold)
export function drawBars(canvas, values, labels, { target = null, unit = "", digits = 2 } = {}) {
  const { g, w, h } = setup(canvas);
  if (!values || !values.length) return waiting(g, w, h, "no data yet");
  const left = 40, right = 10, top = 10, bottom = 22;
  const pw = w - left - right, ph = h - top - bottom;
  const max = Math.max(target || 0, ...values) * 1.15 || 1;
  const bw = pw / values.length;
  for (let i = 0; i < values.length; i++) {
    const bh = (values[i] / max) * ph;
    g.fillStyle = target != null && values[i] < target ? "#e69500" : OK;
    g.fillRect(left + i * bw + 8, top + ph - bh, bw - 16, bh);
    g.fillStyle = INK;
    g.textAlign = "center";
    g.fillText(`${values[i].toFixed(digits)} ${unit}`, left + (i + 0.5) * bw, Math.max(top + 6, top + ph - bh - 8));
    g.fillStyle = MUTED;
    g.fillText(labels[i], left + (i + 0.5) * bw, top + ph + 11);
  }
  if (target != null) {
    const y = top + ph - (target / max) * ph;
    g.strokeStyle = "#b42318";
    g.setLineDash([5, 4]);
    g.beginPath(); g.moveTo(left, y); g.lineTo(left + pw, y); g.stroke();
    g.setLineDash([]);
    g.fillStyle = "#b42318";
    g.textAlign = "left";
    g.fillText(`${target}`, 4, y);
  }
}

// an estimate over time with its +-1 sigma band: points [[x, value, sigma], ...] (e.g. the live
// time-offset estimate in ms against seconds of motion)
export function drawTrace(canvas, points, { xlabel = "", unit = "" } = {}) {
  const { g, w, h } = setup(canvas);
  const pts = (points || []).filter((p) => Number.isFinite(p[1]) && Number.isFinite(p[2]));
  if (!pts.length) return waiting(g, w, h, "no estimate yet");
  const left = 52, right = 10, top = 10, bottom = 26;
  const pw = w - left - right, ph = h - top - bottom;
  const x0 = Math.min(...pts.map((p) => p[0])), x1 = Math.max(x0 + 1e-9, ...pts.map((p) => p[0]));
  const last = pts[pts.length - 1];
  const span = Math.max(3 * last[2], 0.5);
  let lo = Math.min(...pts.slice(-30).map((p) => p[1] - p[2])), hi = Math.max(...pts.slice(-30).map((p) => p[1] + p[2]));
  lo = Math.min(lo, last[1] - span); hi = Math.max(hi, last[1] + span);
  const X = (x) => left + ((x - x0) / (x1 - x0)) * pw, Y = (v) => top + ph - ((v - lo) / (hi - lo)) * ph;
  g.fillStyle = "rgba(31,95,191,0.15)";
  g.beginPath();
  pts.forEach((p, i) => (i ? g.lineTo(X(p[0]), Y(p[1] + p[2])) : g.moveTo(X(p[0]), Y(p[1] + p[2]))));
  for (let i = pts.length - 1; i >= 0; i--) g.lineTo(X(pts[i][0]), Y(pts[i][1] - pts[i][2]));
  g.closePath(); g.fill();
  g.strokeStyle = ACCENT;
  g.beginPath();
  pts.forEach((p, i) => (i ? g.lineTo(X(p[0]), Y(p[1])) : g.moveTo(X(p[0]), Y(p[1]))));
  g.stroke();
  g.fillStyle = MUTED;
  g.textAlign = "right";
  for (const v of [lo, (lo + hi) / 2, hi]) g.fillText(`${v.toFixed(2)} ${unit}`, left - 4, Y(v));
  g.textAlign = "center";
  g.fillText(xlabel, left + pw / 2, h - 7);
  g.fillStyle = INK;
  g.textAlign = "left";
  g.fillText(`${last[1].toFixed(2)} ± ${last[2].toFixed(2)} ${unit}`, left + 6, top + 8);
}
