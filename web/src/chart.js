// Loss curves on a 2D canvas: one line per loss, log-scaled y axis, iteration on x.
// No chart library: the needs are small (a few series of at most a few thousand points).

const COLOURS = ["#1c7ed6", "#e8590c", "#2f9e44", "#ae3ec9", "#f08c00", "#0c8599", "#c2255c"];

/** Human label of a loss name: "chamfer" -> "Chamfer", "metric_consistency" -> "metric consistency". */
export function lossLabel(name) {
  const s = name.replace(/^loss_/, "").replace(/_/g, " ");
  return s === "chamfer" ? "Chamfer" : s;
}

export class LossChart {
  constructor(canvas) {
    this.canvas = canvas;
    this.series = new Map(); // name -> [[iteration, value], ...]
    this.hidden = new Set();
  }

  /** Replace everything from a history list of {iteration, <loss>: value, ...} or {iteration, losses: {...}}. */
  setHistory(history) {
    this.series.clear();
    for (const row of history || []) this.add(row);
    this.draw();
  }

  /** Add one sample: {iteration, losses: {name: value}} or a flat row. */
  add(row) {
    if (!row) return;
    const it = Number(row.iteration ?? row.step ?? row.iter);
    if (!Number.isFinite(it)) return;
    const losses = row.losses && typeof row.losses === "object" ? row.losses : row;
    for (const [k, v] of Object.entries(losses)) {
      if (["iteration", "step", "iter", "elapsed_s", "time", "stage", "fraction", "lr"].includes(k)) continue;
      const x = Number(v);
      if (!Number.isFinite(x)) continue;
      if (!this.series.has(k)) this.series.set(k, []);
      const s = this.series.get(k);
      if (s.length && s[s.length - 1][0] >= it) {
        if (s[s.length - 1][0] === it) s[s.length - 1][1] = x;
        continue;
      }
      s.push([it, x]);
    }
  }

  get pointCount() {
    let n = 0;
    for (const s of this.series.values()) n += s.length;
    return n;
  }

  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth || 600, h = c.clientHeight || 240;
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.font = "12px system-ui, sans-serif";
    const pad = { l: 56, r: 12, t: 26, b: 28 };
    const visible = [...this.series.entries()].filter(([k, s]) => s.length && !this.hidden.has(k));
    if (!visible.length) {
      ctx.fillStyle = "#868e96";
      ctx.fillText("Loss curves appear here once the optimisation starts.", pad.l, h / 2);
      return;
    }
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const [, s] of visible) for (const [x, y] of s) {
      x0 = Math.min(x0, x); x1 = Math.max(x1, x);
      if (y > 0) { y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
    }
    if (!Number.isFinite(y0)) { y0 = 1e-6; y1 = 1; }
    // At most 8 decades below the largest value: a loss that starts near zero
    // (metric consistency of an untrained atlas) must not flatten the others.
    const ly1 = Math.ceil(Math.log10(y1));
    const ly0 = Math.min(ly1 - 1, Math.max(Math.floor(Math.log10(y0)), ly1 - 8));
    if (x1 <= x0) { x0 = Math.max(0, x0 - 1); x1 = x0 + 2; }
    const X = (x) => pad.l + ((x - x0) / (x1 - x0)) * (w - pad.l - pad.r);
    const Y = (y) => pad.t + (1 - (Math.log10(Math.max(y, 10 ** ly0)) - ly0) / (ly1 - ly0)) * (h - pad.t - pad.b);
    ctx.strokeStyle = "#dee2e6"; ctx.fillStyle = "#495057"; ctx.lineWidth = 1;
    const every = Math.max(1, Math.ceil((ly1 - ly0) / 6));
    for (let e = ly0; e <= ly1; e += every) {
      ctx.beginPath(); ctx.moveTo(pad.l, Y(10 ** e)); ctx.lineTo(w - pad.r, Y(10 ** e)); ctx.stroke();
      ctx.fillText(`1e${e}`, 8, Y(10 ** e) + 4);
    }
    ctx.fillText(`iteration ${x0}`, pad.l, h - 8);
    const last = `${x1}`;
    ctx.fillText(last, w - pad.r - ctx.measureText(last).width, h - 8);
    let lx = pad.l;
    [...this.series.keys()].forEach((name, i) => {
      const col = COLOURS[i % COLOURS.length];
      const s = this.series.get(name);
      const label = `${lossLabel(name)} ${s.length ? s[s.length - 1][1].toPrecision(3) : ""}`;
      ctx.fillStyle = this.hidden.has(name) ? "#adb5bd" : col;
      ctx.fillRect(lx, 9, 10, 10);
      ctx.fillText(label, lx + 14, 18);
      lx += ctx.measureText(label).width + 30;
      if (this.hidden.has(name) || !s.length) return;
      ctx.strokeStyle = col; ctx.lineWidth = 1.6; ctx.beginPath();
      s.forEach(([x, y], j) => (j ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
      ctx.stroke();
      if (s.length < 3) for (const [x, y] of s) { ctx.beginPath(); ctx.arc(X(x), Y(y), 3, 0, 2 * Math.PI); ctx.fill(); }
    });
  }
}
