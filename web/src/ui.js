// Small DOM helpers shared by the pages: messages, formatting, escaping.

import { testHook } from "./hook.js";

/** Escape text for innerHTML. */
export function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

/** Show a message at the top of the page; kind: "error" | "info" | "ok". Returns the element. */
export function showMessage(text, kind = "error", { timeout = kind === "error" ? 0 : 6000 } = {}) {
  const box = document.getElementById("messages");
  const el = document.createElement("div");
  el.className = `message ${kind}`;
  el.dataset.testid = `message-${kind}`;
  el.innerHTML = `<span class="text"></span><button type="button" aria-label="Dismiss">×</button>`;
  el.querySelector(".text").textContent = text;
  el.querySelector("button").addEventListener("click", () => el.remove());
  box.appendChild(el);
  if (timeout) setTimeout(() => el.remove(), timeout);
  testHook.app.messages.push({ kind, text });
  return el;
}

/** Remove the messages shown (only the errors when errorsOnly). */
export function clearMessages(errorsOnly = false) {
  document.querySelectorAll(errorsOnly ? "#messages .message.error" : "#messages .message").forEach((m) => m.remove());
}

/** Seconds -> "1 h 02 min", "3 min 05 s", "12 s"; null -> "—". */
export function formatDuration(s) {
  if (s === null || s === undefined || !Number.isFinite(Number(s))) return "—";
  s = Math.max(0, Math.round(Number(s)));
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${String(s % 60).padStart(2, "0")} s`;
  return `${Math.floor(s / 3600)} h ${String(Math.floor((s % 3600) / 60)).padStart(2, "0")} min`;
}

export function formatBytes(n) {
  if (!Number.isFinite(n)) return "";
  const u = ["B", "KiB", "MiB", "GiB"];
  let i = 0;
  while (n >= 1024 && i < u.length - 1) { n /= 1024; i++; }
  return `${n.toFixed(i ? 1 : 0)} ${u[i]}`;
}

/** A job's progress as 0..100 (the API reports 0..100; tolerate 0..1 fractions too). */
export function progressOf(job) {
  let p = Number(job?.progress ?? 0);
  if (!Number.isFinite(p)) p = 0;
  if (job?.status === "succeeded") p = 100;
  return Math.max(0, Math.min(100, p));
}

export function statusBadge(status) {
  return `<span class="badge status-${esc(status)}" data-testid="job-status">${esc(status)}</span>`;
}
