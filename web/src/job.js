// The job page: progress and live loss curves (server-sent events), then the viewer,
// the metrics and the download links once the job has succeeded.

import { API, api, fetchBinary, withToken } from "./api.js";
import { LossChart } from "./chart.js";
import { actionButtons, elapsedOf, etaOf, wireActions } from "./jobs.js";
import { parseNpz } from "./npz.js";
import { esc, formatDuration, progressOf, showMessage, statusBadge, TERMINAL } from "./ui.js";
import { createViewerPanel } from "./viewer.js";

const ASSET_LABELS = {
  "animation.glb": "Animated surface (GLB, morph targets)",
  "reconstruction.npz": "Reconstruction samples (NPZ)",
  "input.npz": "Input point clouds as used (NPZ)",
  "correspondences.npz": "Correspondence maps (NPZ)",
  "surface.npz": "Surface grids (NPZ)",
  "quality.npz": "Quality report per vertex and frame (NPZ)",
  "report.json": "Run report (JSON)",
};

/** The job's asset URLs: name -> url (from the job's links where given). */
export function assetLinks(job) {
  const base = `${API}/jobs/${encodeURIComponent(job.id)}/assets`;
  const out = {};
  const given = job.assets || job.links?.assets || null;
  if (Array.isArray(given)) {
    for (const a of given) {
      const name = typeof a === "string" ? a : a.name || a.path;
      const url = typeof a === "string" ? `${base}/${a}` : a.url || a.href || `${base}/${name}`;
      if (name) out[name] = url;
    }
  } else if (given && typeof given === "object") {
    for (const [name, url] of Object.entries(given)) out[name] = typeof url === "string" ? url : url?.url || `${base}/${name}`;
  }
  if (!Object.keys(out).length) {
    for (const n of ["animation.glb", "reconstruction.npz", "input.npz"]) out[n] = `${base}/${n}`;
    const T = frameCountOf(job);
    for (let k = 0; k < (T || 0); k++) out[`frames/${k}.glb`] = `${base}/frames/${k}.glb`;
  }
  return out;
}

/** input.npz (points_k (N_k, 3) per frame, or points (T, N, 3)) -> Array of Float32Array. */
export function pointCloudsOf(npz) {
  const clouds = [];
  for (let k = 0; npz.has(`points_${k}`); k++) clouds.push(Float32Array.from(npz.get(`points_${k}`).data));
  if (!clouds.length && npz.has("points")) {
    const { data, shape } = npz.get("points");
    for (let k = 0; k < shape[0]; k++) clouds.push(Float32Array.from(data.subarray(k * shape[1] * 3, (k + 1) * shape[1] * 3)));
  }
  return clouds;
}

export function frameCountOf(job) {
  const v = job?.n_frames ?? job?.frames ?? job?.frame_count ?? job?.input?.frames ?? job?.sequence?.frames;
  return Number.isFinite(Number(v)) && !Array.isArray(v) ? Number(v) : Array.isArray(v) ? v.length : null;
}

/** What each metric means and its unit (/work/shared/EVALUATION.md): a short label shown
 * next to the name and a longer explanation as the row's tooltip. */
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

function metricsTable(metrics) {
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

export function renderJob(root, id) {
  root.innerHTML = `
    <section class="card">
      <div class="job-head">
        <h1 class="job-title">Job <code>${esc(id)}</code></h1>
        <span class="status-slot"></span>
        <span class="job-actions"></span>
      </div>
      <div class="progress-row">
        <progress class="job-progress" data-testid="job-progress" max="100" value="0"></progress>
        <span class="progress-text" data-testid="progress-text">—</span>
      </div>
      <p class="job-facts muted"></p>
      <div class="job-error" data-testid="job-error" hidden></div>
    </section>
    <section class="card"><h2>Loss curves</h2><canvas class="loss-chart" data-testid="loss-chart"></canvas></section>
    <section class="card result" hidden>
      <h2>Reconstruction</h2>
      <div class="quality-verdict" data-testid="quality" hidden></div>
      <div class="viewer-host"></div>
      <p class="viewer-status muted" data-testid="viewer-status"></p>
    </section>
    <section class="card result" hidden><h2>Metrics</h2><div class="metrics-host"></div></section>
    <section class="card result" hidden><h2>Downloads</h2><ul class="downloads" data-testid="downloads"></ul></section>`;
  const $ = (s) => root.querySelector(s);
  const chart = new LossChart($(".loss-chart"));
  let job = null;
  let source = null;
  let pollTimer = null;
  let viewer = null;
  let shownResult = false;
  let closed = false;
  window.tcsrJob = { id, chart, get job() { return job; } };

  const update = (j) => {
    if (!j || closed) return;
    job = { ...(job || {}), ...j };
    const p = progressOf(job);
    $(".status-slot").innerHTML = statusBadge(job.status);
    $(".job-title").innerHTML = `${esc(job.name || "Job")} <code>${esc(id)}</code>`;
    const bar = $(".job-progress");
    bar.value = Math.max(Number(bar.value), p); // never goes backwards on screen
    const it = job.iteration != null ? ` · iteration ${job.iteration}${job.total_iterations || job.iterations ? ` of ${job.total_iterations || job.iterations}` : ""}` : "";
    $(".progress-text").textContent = `${Math.floor(bar.value)} %${job.stage ? ` · ${job.stage}` : ""}${it}`;
    const method = job.method || job.params?.method || job.config?.method;
    const T = frameCountOf(job);
    $(".job-facts").textContent = [
      method && `method ${method}`, T && `${T} frames`,
      `elapsed ${formatDuration(elapsedOf(job))}`,
      etaOf(job) != null && `about ${formatDuration(etaOf(job))} left`,
    ].filter(Boolean).join(" · ");
    $(".job-actions").innerHTML = actionButtons(job);
    wireActions($(".job-actions"), (act) => {
      if (act === "delete") { location.hash = "#/jobs"; return; }
      refetch().then(() => { if (act === "restart") { $(".job-progress").value = 0; chart.setHistory([]); startStream(); } });
    });
    const err = $(".job-error");
    if (job.status === "failed" || job.error) {
      err.hidden = false;
      err.textContent = `This job ${job.status === "failed" ? "failed" : "reported a problem"}: ${job.error || job.error_message || "no reason was given"}`;
    } else err.hidden = true;
    const history = j.loss_history || j.history;
    if (Array.isArray(history)) chart.setHistory(history);
    else if (j.losses && Object.keys(j.losses).length) { chart.add({ iteration: j.iteration ?? 0, losses: j.losses }); chart.draw(); }
    if (job.status === "succeeded" && !shownResult) { shownResult = true; showResult(); }
  };

  const refetch = async () => {
    try { update(await api(`jobs/${encodeURIComponent(id)}`)); } catch (err) {
      showMessage(err.status === 404 ? `There is no job ${id} (it may have been deleted).` : err.message);
      throw err;
    }
  };

  const startStream = () => {
    if (source) source.close();
    if (TERMINAL.has(job?.status)) return;
    if (!window.EventSource) { poll(); return; }
    source = new EventSource(withToken(`${API}/jobs/${encodeURIComponent(id)}/events`));
    let failures = 0;
    const onData = (e) => {
      failures = 0;
      let d;
      try { d = JSON.parse(e.data); } catch { return; }
      if (d.job && typeof d.job === "object") d = d.job;
      if (d.status === "deleted") { source.close(); source = null; showMessage("This job was deleted."); return; }
      update(d);
      if (TERMINAL.has(d.status) && source) { source.close(); source = null; refetch().catch(() => {}); }
    };
    source.onmessage = onData;
    for (const t of ["progress", "status", "update", "job", "done", "end", "finished"]) source.addEventListener(t, onData);
    source.onerror = () => {
      failures += 1;
      if (failures >= 3 && source) { source.close(); source = null; poll(); }
    };
  };

  const poll = async () => {
    clearTimeout(pollTimer);
    if (closed) return;
    try { await refetch(); } catch { /* shown */ }
    if (!TERMINAL.has(job?.status)) pollTimer = setTimeout(poll, 1500);
  };

  const showResult = async () => {
    root.querySelectorAll(".result").forEach((s) => (s.hidden = false));
    $(".metrics-host").innerHTML = metricsTable(job.metrics);
    const links = assetLinks(job);
    const order = Object.keys(ASSET_LABELS);
    const rank = (n) => (order.includes(n) ? order.indexOf(n) : order.length + Number(/\d+/.exec(n)?.[0] ?? 0));
    const label = (n) => ASSET_LABELS[n] || (/^frames\/(\d+)\.glb$/.test(n) ? `Frame ${Number(/\d+/.exec(n)[0]) + 1} surface (GLB)` : n);
    $(".downloads").innerHTML = Object.entries(links).sort(([a], [b]) => rank(a) - rank(b)).map(([name, url]) =>
      `<li><a href="${esc(withToken(url))}" download="${esc(name.replace(/\//g, "_"))}">${esc(label(name))}</a> <small class="muted">${esc(name)}</small></li>`).join("");
    const verdict = $(".quality-verdict");
    if (job.quality) {
      const q = job.quality;
      const said = { good: "good", check: "check the marked frames", poor: "poor: likely broken in places" };
      verdict.hidden = false;
      verdict.className = `quality-verdict ${q.verdict}`;
      verdict.innerHTML = `<strong>Quality: ${esc(said[q.verdict] || q.verdict)}</strong>`
        + `${q.attempts > 1 ? ` <small class="muted">(best of ${q.attempts} training attempts)</small>` : ""}`
        + `<ul>${q.reasons.map((r) => `<li>${esc(r)}</li>`).join("")}</ul>`;
    }
    const status = $(".viewer-status");
    viewer = createViewerPanel($(".viewer-host"));
    status.textContent = "Downloading the animated surface…";
    try {
      const glb = await fetchBinary(links["animation.glb"] || `${API}/jobs/${encodeURIComponent(id)}/assets/animation.glb`);
      await viewer.load(glb);
      const T = frameCountOf(job);
      status.textContent = `${viewer.frameCount} frames (${viewer.morphTargetCount} morph targets)`
        + `${T && T !== viewer.morphTargetCount ? ` — but the job has ${T} frames` : ""}, ${viewer.patchCount} patches.`;
    } catch (err) {
      status.textContent = "";
      showMessage(`The reconstruction cannot be shown: ${err.message}`);
      return;
    }
    if (job.quality && links["quality.npz"]) {
      try {
        const npz = await parseNpz(await fetchBinary(links["quality.npz"]));
        const frameStrain = npz.get("frame_strain").data;
        const check = Number(npz.get("frame_check").data[0]);
        const poor = Number(npz.get("frame_poor").data[0]);
        const frames = job.quality.weak_frames.map((frame) => ({
          frame, strain: frameStrain[frame], verdict: frameStrain[frame] >= poor ? "poor" : "check" }));
        viewer.setQuality({ strain: npz.get("strain"), frameStrain, check: +check.toFixed(3), poor: +poor.toFixed(3), frames });
      } catch (err) {
        status.textContent += ` The quality report could not be loaded (${err.message}).`;
      }
    }
    try {
      const clouds = pointCloudsOf(await parseNpz(await fetchBinary(links["input.npz"] || `${API}/jobs/${encodeURIComponent(id)}/assets/input.npz`)));
      if (clouds.length) viewer.setPointClouds(clouds);
    } catch (err) {
      status.textContent += ` The input point clouds could not be loaded (${err.message}).`;
    }
  };

  refetch().then(startStream).catch(() => {});
  return () => {
    closed = true;
    if (source) source.close();
    clearTimeout(pollTimer);
    if (viewer) viewer.dispose();
  };
}
