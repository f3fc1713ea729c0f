// The job page's metrics table: each metric with its meaning and unit
// (docs/evaluation.md) as a short label and a tooltip.

import { esc } from "./ui.js";

/** What each metric means and its unit: a short label shown next to the name and a
 * longer explanation as the row's tooltip. */
export const METRIC_INFO = {
  sL2: { label: "mean error × 10³",
    title: "sL2: mean Euclidean distance between the predicted and the true correspondence, of the normalised size (sequence scaled to unit size), × 10³ (lower is better)" },
  rank: { label: "% of vertices closer",
    title: "rank: percentage of the target frame's vertices that lie closer to the true correspondence than the prediction does (lower is better)" },
  AUC: { label: "area under PCK, %",
    title: "AUC: area under the PCK curve (share of vertices within a squared-error threshold, thresholds 0 to 0.02), in % (higher is better)" },
  CD: { label: "Chamfer distance × 10³",
    title: "CD: symmetric Chamfer distance between the predicted points and the ground-truth vertices, averaged over frames, × 10³ (lower is better)" },
  pairs: { label: "frame pairs scored",
    title: "pairs: number of frame pairs (A, B) the correspondence metrics are averaged over (drawn at random within the sequence)" },
};

/** The job's metrics (name -> number, nested objects flattened) as an HTML table. */
export function metricsTable(metrics) {
  if (!metrics || typeof metrics !== "object" || !Object.keys(metrics).length) {
    return `<p class="muted">No metrics: they are computed when ground truth is given with the sequence.</p>`;
  }
  const rows = [];
  const walk = (obj, prefix) => {
    for (const [k, v] of Object.entries(obj)) {
      if (v && typeof v === "object" && !Array.isArray(v)) walk(v, `${prefix}${k} · `);
      else if (!Array.isArray(v)) rows.push([prefix + k.replace(/_/g, " "), v]);
    }
  };
  walk(metrics, "");
  const head = (k) => {
    const info = METRIC_INFO[k];
    return info
      ? `<th title="${esc(info.title)}">${esc(k)} <small class="metric-unit muted">${esc(info.label)}</small></th>`
      : `<th>${esc(k)}</th>`;
  };
  return `<table class="metrics" data-testid="metrics"><tbody>${rows.map(([k, v]) =>
    `<tr data-metric="${esc(k)}">${head(k)}<td>${esc(typeof v === "number" ? (Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(3) : +v.toPrecision(4)) : v)}</td></tr>`).join("")}</tbody></table>`;
}
