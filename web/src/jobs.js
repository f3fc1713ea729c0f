// The job list: status, live progress bar, elapsed and remaining time; cancel, restart, delete.

import { api } from "./api.js";
import { esc, formatDuration, progressOf, showMessage, statusBadge } from "./ui.js";

/** Elapsed seconds of a job from whatever timing fields it has. */
export function elapsedOf(job) {
  if (Number.isFinite(job?.elapsed_s) && job.elapsed_s > 0) return job.elapsed_s;
  const t = job?.timings || {};
  if (Number.isFinite(t.elapsed_s) && t.elapsed_s > 0) return t.elapsed_s;
  const start = job?.started_at || t.started_at;
  if (!start) return Number.isFinite(t.elapsed_s) ? t.elapsed_s : null;
  const end = job?.finished_at || t.finished_at;
  return ((end ? Date.parse(end) : Date.now()) - Date.parse(start)) / 1000;
}

/** When the job was created (ISO string) or null. */
export function createdOf(job) {
  return job?.timings?.created_at || job?.created_at || null;
}

/** Seconds the job has left by its own estimate, or null (none, or it has stopped);
 * server: contractsOf(/info). */
export function etaOf(job, server) {
  if (server.isTerminal(job?.status)) return null;
  const v = job?.eta_s ?? job?.estimated_time_left_s ?? job?.timings?.eta_s;
  return Number.isFinite(v) ? v : null;
}

/** Cancel / restart / delete buttons for a job (wired by wireActions); server: contractsOf(/info). */
export function actionButtons(job, server) {
  const running = !server.isTerminal(job.status);
  return `
    <button type="button" data-act="cancel" data-id="${esc(job.id)}" ${running ? "" : "disabled"}>Cancel</button>
    <button type="button" data-act="restart" data-id="${esc(job.id)}" ${running ? "disabled" : ""}>Restart</button>
    <button type="button" data-act="delete" data-id="${esc(job.id)}" class="danger">Delete</button>`;
}

/** Make the buttons of actionButtons under root work; onDone(act, id) after a successful action. */
export function wireActions(root, onDone) {
  root.querySelectorAll("button[data-act]").forEach((b) => b.addEventListener("click", async () => {
    const { act, id } = b.dataset;
    if (act === "delete" && !confirm("Delete this job and all its results?")) return;
    b.disabled = true;
    try {
      if (act === "delete") await api(`jobs/${encodeURIComponent(id)}`, { method: "DELETE" });
      else await api(`jobs/${encodeURIComponent(id)}/${act}`, { method: "POST" });
      showMessage(act === "delete" ? "Job deleted." : act === "cancel" ? "Cancel requested." : "Job restarted.", "ok");
      onDone(act, id);
    } catch (err) {
      showMessage(err.message);
      b.disabled = false;
    }
  }));
}

/** The job list page; server: contractsOf(/info). Returns the page's cleanup. */
export function renderJobs(root, server) {
  root.innerHTML = `
    <section class="card">
      <h1>Jobs</h1>
      <div class="filters">Show <select class="filter" data-testid="status-filter">
        <option value="">all</option>${server.statuses.map((st) => `<option>${esc(st)}</option>`).join("")}</select></div>
      <table class="jobs" data-testid="jobs-table"><thead><tr>
        <th>Job</th><th>Status</th><th>Progress</th><th>Elapsed</th><th>Remaining</th><th>Created</th><th></th>
      </tr></thead><tbody><tr><td colspan="7" class="muted">Loading…</td></tr></tbody></table>
      <div class="pager"></div>
    </section>`;
  let timer = null;
  let offset = 0;
  const limit = 25;
  const refresh = async () => {
    clearTimeout(timer);
    if (!root.isConnected) return;
    const status = root.querySelector(".filter").value;
    let page;
    try {
      const q = new URLSearchParams({ limit: String(limit), offset: String(offset) });
      if (status) q.set("status", status);
      page = await api(`jobs?${q}`);
    } catch (err) {
      root.querySelector("tbody").innerHTML = `<tr><td colspan="7" class="error-text">${esc(err.message)}</td></tr>`;
      timer = setTimeout(refresh, 5000);
      return;
    }
    const jobs = Array.isArray(page) ? page : page.items || page.jobs || [];
    const total = page.total ?? jobs.length;
    const body = root.querySelector("tbody");
    body.innerHTML = jobs.length ? jobs.map((j) => `
      <tr data-job="${esc(j.id)}">
        <td><a href="#/jobs/${esc(j.id)}">${esc(j.name || j.id)}</a><br><small class="muted">${esc(j.method || j.params?.method || "")}</small></td>
        <td>${statusBadge(j.status)}</td>
        <td><progress max="100" value="${progressOf(j)}"></progress> ${Math.floor(progressOf(j))} %
          <br><small class="muted">${esc(j.stage || "")}</small></td>
        <td>${formatDuration(elapsedOf(j))}</td>
        <td>${formatDuration(etaOf(j, server))}</td>
        <td><small>${createdOf(j) ? esc(new Date(createdOf(j)).toLocaleString()) : ""}</small></td>
        <td class="row-actions">${actionButtons(j, server)}</td>
      </tr>`).join("") : `<tr><td colspan="7" class="muted">No jobs yet. <a href="#/">Submit a sequence.</a></td></tr>`;
    wireActions(body, () => refresh());
    const pager = root.querySelector(".pager");
    pager.innerHTML = total > limit ? `
      <button type="button" class="prev" ${offset ? "" : "disabled"}>‹ Newer</button>
      ${offset + 1}–${Math.min(offset + limit, total)} of ${total}
      <button type="button" class="next" ${offset + limit < total ? "" : "disabled"}>Older ›</button>` : "";
    pager.querySelector(".prev")?.addEventListener("click", () => { offset = Math.max(0, offset - limit); refresh(); });
    pager.querySelector(".next")?.addEventListener("click", () => { offset += limit; refresh(); });
    const active = jobs.some((j) => !server.isTerminal(j.status));
    timer = setTimeout(refresh, active ? 1500 : 5000);
  };
  root.querySelector(".filter").addEventListener("change", () => { offset = 0; refresh(); });
  refresh();
  return () => clearTimeout(timer);
}
