// The job page: progress and live loss curves (server-sent events), then the viewer,
// the metrics and the download links once the job has succeeded.

import { API, api, fetchBinary, withToken } from "./api.js";
import { LossChart } from "./chart.js";
import { actionButtons, elapsedOf, etaOf, wireActions } from "./jobs.js";
import { parseNpz } from "./npz.js";
import { byAssetRank } from "./contracts.js";
import { testHook } from "./hook.js";
import { metricsTable } from "./metrics.js";
import { pointCloudsOf, qualityOf } from "./results.js";
import { esc, formatDuration, progressOf, showMessage, statusBadge } from "./ui.js";
import { createViewerPanel } from "./viewer-panel.js";

// The assets this page reads itself (names as GET /info lists them); it fetches
// only those the job lists.
const SURFACE = "animation.glb";
const POINTS = "input.npz";
const QUALITY = "quality.npz";

/** The job's asset names -> download URLs. */
export function assetUrls(id, names) {
  const base = `${API}/jobs/${encodeURIComponent(id)}/assets`;
  return Object.fromEntries(names.map((n) => [n, `${base}/${n}`]));
}

/** The job's number of frames, or null where it does not say. */
export function frameCountOf(job) {
  const v = job?.n_frames ?? job?.frames ?? job?.frame_count ?? job?.input?.frames ?? job?.sequence?.frames;
  return Number.isFinite(Number(v)) && !Array.isArray(v) ? Number(v) : Array.isArray(v) ? v.length : null;
}

/** The job page of job `id`; server: contractsOf(/info). Returns the page's cleanup. */
export function renderJob(root, id, server) {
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
  testHook.job = { id, chart, get job() { return job; } };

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
      etaOf(job, server) != null && `about ${formatDuration(etaOf(job, server))} left`,
    ].filter(Boolean).join(" · ");
    $(".job-actions").innerHTML = actionButtons(job, server);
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
    // The results come from the job in full (GET /jobs/{id}: metrics, asset names), not
    // from an event's summary; the stream's end is followed by that request.
    if (job.status === "succeeded" && Array.isArray(j.assets) && !shownResult) { shownResult = true; showResult(); }
  };

  const refetch = async () => {
    try { update(await api(`jobs/${encodeURIComponent(id)}`)); } catch (err) {
      showMessage(err.status === 404 ? `There is no job ${id} (it may have been deleted).` : err.message);
      throw err;
    }
  };

  const startStream = () => {
    if (source) source.close();
    if (server.isTerminal(job?.status)) return;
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
      if (server.isTerminal(d.status) && source) { source.close(); source = null; refetch().catch(() => {}); }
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
    if (!server.isTerminal(job?.status)) pollTimer = setTimeout(poll, 1500);
  };

  const showResult = async () => {
    root.querySelectorAll(".result").forEach((s) => (s.hidden = false));
    $(".metrics-host").innerHTML = metricsTable(job.metrics);
    const names = job.assets;
    const links = assetUrls(id, names);
    $(".downloads").innerHTML = [...names].sort(byAssetRank(server)).map((name) =>
      `<li><a href="${esc(withToken(links[name]))}" download="${esc(name.replace(/\//g, "_"))}">${esc(server.assetLabel(name))}</a> <small class="muted">${esc(name)}</small></li>`).join("");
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
    if (!links[SURFACE]) {
      status.textContent = `This job has no surface to show (no ${SURFACE}: method ${job.method || "?"} writes none).`;
      return;
    }
    viewer = createViewerPanel($(".viewer-host"));
    status.textContent = "Downloading the animated surface…";
    try {
      await viewer.load(await fetchBinary(links[SURFACE]));
      const T = frameCountOf(job);
      status.textContent = `${viewer.frameCount} frames (${viewer.morphTargetCount} morph targets)`
        + `${T && T !== viewer.morphTargetCount ? ` — but the job has ${T} frames` : ""}, ${viewer.patchCount} patches.`;
    } catch (err) {
      status.textContent = "";
      showMessage(`The reconstruction cannot be shown: ${err.message}`);
      return;
    }
    if (job.quality && links[QUALITY]) {
      try {
        viewer.setQuality(qualityOf(await parseNpz(await fetchBinary(links[QUALITY])), job.quality.weak_frames));
      } catch (err) {
        status.textContent += ` The quality report could not be loaded (${err.message}).`;
      }
    }
    if (links[POINTS]) {
      try {
        const clouds = pointCloudsOf(await parseNpz(await fetchBinary(links[POINTS])));
        if (clouds.length) viewer.setPointClouds(clouds);
      } catch (err) {
        status.textContent += ` The input point clouds could not be loaded (${err.message}).`;
      }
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
