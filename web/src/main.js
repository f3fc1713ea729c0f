// Entry point: a hash router over the three pages, and the service's /info in the header.

import { API, api } from "./api.js";
import { contractsOf } from "./contracts.js";
import { testHook } from "./hook.js";
import { renderJob } from "./job.js";
import { renderJobs } from "./jobs.js";
import { renderSubmit } from "./submit.js";
import { clearMessages, esc, showMessage } from "./ui.js";
import { renderView } from "./view.js";

let cleanup = null;
let infoPromise = null;
let routes = 0; // pages routed to so far: a page whose route is no longer the last is not drawn

/** /info, shown in the header; fresh=true asks again (the queue length changes). */
function loadInfo(fresh = false) {
  if (fresh) infoPromise = null;
  infoPromise ??= api("info").then((info) => {
    testHook.app.info = info;
    const bits = [info.version && `tcsr ${info.version}`, info.device && `device ${typeof info.device === "string" ? info.device : info.device.name || info.device.type || ""}`,
      Number.isFinite(info.queue_length) && `${info.queue_length} queued`];
    document.getElementById("server-info").innerHTML = esc(bits.filter(Boolean).join(" · "));
    return info;
  }).catch((err) => {
    if (!location.hash.startsWith("#/view")) showMessage(`The tcsr service does not answer (${API}/info): ${err.message}`);
    infoPromise = null;
    return null;
  });
  return infoPromise;
}

async function route() {
  const mine = ++routes;
  if (cleanup) { try { cleanup(); } catch { /* page already gone */ } cleanup = null; }
  testHook.job = testHook.viewer = null;
  clearMessages(true); // errors belong to the page they were made on
  const root = document.getElementById("app");
  const hash = location.hash.replace(/^#/, "") || "/";
  testHook.app.route = hash;
  const info = loadInfo(true); // the header's queue length is refreshed on every page change
  document.querySelectorAll("header nav a").forEach((a) => a.classList.toggle("active", a.getAttribute("href") === `#${hash}`));
  if (hash === "/view") { cleanup = renderView(root); return; } // local files: no service needed
  // The other pages read the service's statuses, formats and asset names from /info.
  root.innerHTML = "";
  const server = contractsOf(await info);
  if (mine !== routes) return; // the user went elsewhere meanwhile
  const m = /^\/jobs\/([^/]+)$/.exec(hash);
  if (m) cleanup = renderJob(root, decodeURIComponent(m[1]), server);
  else if (hash === "/jobs") cleanup = renderJobs(root, server);
  else await renderSubmit(root, server);
}

document.getElementById("token-button").addEventListener("click", () => {
  const current = localStorage.getItem("tcsr.token") || "";
  const token = prompt("API token for this service (leave empty to send none):", current);
  if (token === null) return;
  if (token.trim()) localStorage.setItem("tcsr.token", token.trim());
  else localStorage.removeItem("tcsr.token");
  showMessage(token.trim() ? "API token saved in this browser." : "API token removed.", "ok");
  route();
});

window.addEventListener("hashchange", route);
window.addEventListener("unhandledrejection", (e) => showMessage(`Unexpected problem: ${e.reason?.message || e.reason}`));
setInterval(() => { if (!document.hidden) loadInfo(true); }, 10_000); // keep the queue length current
route();
