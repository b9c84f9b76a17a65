// Small strip charts on a <canvas>: a few series over the last seconds, autoscaled,
// with an optional dashed bound line (NIS vs its chi-square quantile). No dependencies.

export class StripChart {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {{series: {label: string, color: string}[], windowS?: number,
   *          bound?: {label: string, color: string}, minSpan?: number}} opts
   */
  constructor(canvas, opts) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.series = opts.series;
    this.windowS = opts.windowS ?? 10;
    this.boundStyle = opts.bound ?? null;
    this.minSpan = opts.minSpan ?? 1e-6;
    this.t = [];
    this.y = this.series.map(() => []);
    this.b = [];
    this.dirty = true;
  }

  clear() {
    this.t = [];
    this.y = this.series.map(() => []);
    this.b = [];
    this.dirty = true;
  }

  /** Add one sample at time t (s); values: one number (or null) per series; bound: number or null. */
  push(t, values, bound = null) {
    const n = this.t.length;
    if (n && t < this.t[n - 1]) this.clear(); // time went backwards: a new stream
    this.t.push(t);
    values.forEach((v, i) => this.y[i].push(Number.isFinite(v) ? v : null));
    this.b.push(Number.isFinite(bound) ? bound : null);
    // keep the window (trim in chunks: cheap amortised)
    const lo = t - this.windowS;
    let k = 0;
    while (k < this.t.length && this.t[k] < lo) k++;
    if (k > 64 || (k > 0 && this.t.length > 4096)) {
      this.t.splice(0, k);
      this.y.forEach((a) => a.splice(0, k));
      this.b.splice(0, k);
    }
    this.dirty = true;
  }

  _resize() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) {
      c.width = w;
      c.height = h;
    }
    return dpr;
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    const dpr = this._resize();
    const { ctx, canvas } = this;
    const W = canvas.width, H = canvas.height;
    ctx.clearRect(0, 0, W, H);
    const n = this.t.length;
    const padL = 52 * dpr, padR = 8 * dpr, padT = 20 * dpr, padB = 18 * dpr; // legend above the plot area
    const pw = W - padL - padR, ph = H - padT - padB;
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    ctx.fillStyle = "#667";
    if (n < 2) {
      ctx.fillText("waiting for data ...", padL, padT + ph / 2);
      return;
    }
    const t1 = this.t[n - 1], t0 = t1 - this.windowS;
    let lo = Infinity, hi = -Infinity;
    const scan = (a) => {
      for (let i = 0; i < n; i++) {
        if (this.t[i] < t0) continue;
        const v = a[i];
        if (v === null) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    };
    this.y.forEach(scan);
    if (this.boundStyle) scan(this.b);
    if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
    const span = Math.max(hi - lo, this.minSpan);
    const mid = (hi + lo) / 2;
    lo = mid - span * 0.55;
    hi = mid + span * 0.55;
    const X = (t) => padL + ((t - t0) / this.windowS) * pw;
    const Y = (v) => padT + (1 - (v - lo) / (hi - lo)) * ph;

    // grid and labels
    ctx.strokeStyle = "#e3e6ea";
    ctx.lineWidth = dpr;
    ctx.beginPath();
    for (let k = 0; k <= 4; k++) {
      const v = lo + ((hi - lo) * k) / 4;
      const y = Y(v);
      ctx.moveTo(padL, y);
      ctx.lineTo(W - padR, y);
      ctx.fillText(fmt(v), 2 * dpr, y + 4 * dpr);
    }
    ctx.stroke();
    ctx.fillText(`-${this.windowS} s`, padL, H - 4 * dpr);
    ctx.fillText("now", W - padR - 22 * dpr, H - 4 * dpr);

    const line = (a, color, dash) => {
      ctx.strokeStyle = color;
      ctx.lineWidth = 1.5 * dpr;
      ctx.setLineDash(dash ? [6 * dpr, 4 * dpr] : []);
      ctx.beginPath();
      let pen = false;
      for (let i = 0; i < n; i++) {
        if (this.t[i] < t0 || a[i] === null) { pen = false; continue; }
        const x = X(this.t[i]), y = Y(a[i]);
        if (pen) ctx.lineTo(x, y); else ctx.moveTo(x, y);
        pen = true;
      }
      ctx.stroke();
      ctx.setLineDash([]);
    };
    if (this.boundStyle) line(this.b, this.boundStyle.color, true);
    this.series.forEach((s, i) => line(this.y[i], s.color, false));

    // legend, top right, above the plot area
    const items = [...this.series];
    if (this.boundStyle) items.push(this.boundStyle);
    const widths = items.map((s) => ctx.measureText(s.label).width + 20 * dpr);
    let lx = W - padR - widths.reduce((a, b) => a + b, 0);
    items.forEach((s, i) => {
      ctx.fillStyle = s.color;
      ctx.fillRect(lx, 6 * dpr, 10 * dpr, 3 * dpr);
      ctx.fillStyle = "#334";
      ctx.fillText(s.label, lx + 13 * dpr, 12 * dpr);
      lx += widths[i];
    });
  }
}

function fmt(v) {
  const a = Math.abs(v);
  if (a >= 100) return v.toFixed(0);
  if (a >= 10) return v.toFixed(1);
  if (a >= 1) return v.toFixed(2);
  return v.toFixed(3);
}
