// Talking to the tcsr service (/api/v1): JSON requests, uploads with progress,
// and API errors turned into sentences a person understands.

export const API = "/api/v1";

/** An API or network failure with a human-readable message. */
export class ApiError extends Error {
  constructor(message, { status = 0, detail = null, url = "" } = {}) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
    this.url = url;
  }
}

const STATUS_WORDS = {
  400: "The request was not accepted",
  401: "This service needs an API token (set it with the “API token” button at the top right)",
  403: "You are not allowed to do that",
  404: "Not found",
  409: "That is not possible in the job's current state",
  413: "The upload is too large",
  415: "That file type is not supported",
  422: "Some input is not valid",
  429: "Too many requests; please wait a moment",
  500: "The server failed unexpectedly",
  502: "The server is unreachable (bad gateway)",
  503: "The service is not available right now",
};

/** One FastAPI/pydantic validation item -> "iterations: must be greater than 0". */
function describeItem(item) {
  if (typeof item === "string") return item;
  if (!item || typeof item !== "object") return String(item);
  const loc = Array.isArray(item.loc) ? item.loc.filter((p) => p !== "body" && p !== "query" && p !== "path") : [];
  const where = loc.length ? `${loc.join(".")}: ` : "";
  const msg = item.msg || item.message || item.detail || JSON.stringify(item);
  return where + msg;
}

/** Turn an error response body into one readable sentence. */
export function describeError(status, body, fallback = "") {
  const head = STATUS_WORDS[status] || (status ? `Request failed (HTTP ${status})` : "Request failed");
  let detail = null;
  if (body && typeof body === "object") {
    detail = body.detail ?? body.error ?? body.message ?? null;
    if (detail && typeof detail === "object" && !Array.isArray(detail)) {
      detail = detail.message || detail.msg || detail.detail || JSON.stringify(detail);
    }
  } else if (typeof body === "string" && body.trim() && !body.trim().startsWith("<")) {
    detail = body.trim().slice(0, 500);
  }
  if (Array.isArray(detail)) detail = detail.map(describeItem).join("; ");
  if (!detail) detail = fallback;
  if (detail && detail.toLowerCase().replace(/\W/g, "") === head.toLowerCase().replace(/\W/g, "")) detail = "";
  return detail ? `${head}: ${detail}` : head + ".";
}

async function readBody(resp) {
  const text = await resp.text();
  try { return text ? JSON.parse(text) : null; } catch { return text; }
}

/** fetch JSON from the API; throws ApiError with a readable message. */
export async function api(path, { method = "GET", body = null, headers = {} } = {}) {
  const url = path.startsWith("http") || path.startsWith("/") ? path : `${API}/${path}`;
  const init = { method, headers: { Accept: "application/json", ...authHeader(), ...headers } };
  if (body !== null && !(body instanceof FormData)) {
    init.body = JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  } else if (body) {
    init.body = body;
  }
  let resp;
  try {
    resp = await fetch(url, init);
  } catch (err) {
    throw new ApiError(
      `Cannot reach the tcsr service (${err.message}). Is \`tcsr serve\` running and the network up?`,
      { url });
  }
  const data = resp.status === 204 ? null : await readBody(resp);
  if (!resp.ok) throw new ApiError(describeError(resp.status, data), { status: resp.status, detail: data, url });
  return data;
}

/** url with ?token=… where a token is set (for links and EventSource, which send no headers). */
export function withToken(url) {
  const token = localStorage.getItem("tcsr.token");
  if (!token) return url;
  return `${url}${url.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}`;
}

/** An optional API token kept in localStorage (for services that require auth). */
export function authHeader() {
  const token = localStorage.getItem("tcsr.token");
  return token ? { Authorization: `Bearer ${token}` } : {};
}

/**
 * POST a multipart form with upload progress (fetch cannot report upload progress).
 * onProgress(fraction 0..1). Resolves to the parsed JSON body; rejects with ApiError.
 */
export function upload(path, form, onProgress = () => {}) {
  const url = path.startsWith("/") ? path : `${API}/${path}`;
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", url);
    xhr.setRequestHeader("Accept", "application/json");
    for (const [k, v] of Object.entries(authHeader())) xhr.setRequestHeader(k, v);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) onProgress(e.loaded / e.total); };
    xhr.onerror = () => reject(new ApiError(
      "The upload failed: the tcsr service could not be reached or closed the connection "
      + "(a very large upload may have been refused).", { url }));
    xhr.onload = () => {
      let data = xhr.responseText;
      try { data = data ? JSON.parse(data) : null; } catch { /* keep the text */ }
      if (xhr.status >= 200 && xhr.status < 300) { onProgress(1); resolve(data); }
      else reject(new ApiError(describeError(xhr.status, data), { status: xhr.status, detail: data, url }));
    };
    xhr.send(form);
  });
}

/** Fetch a binary asset as an ArrayBuffer; 404 "not ready" reasons become messages. */
export async function fetchBinary(url) {
  let resp;
  try { resp = await fetch(url, { headers: authHeader() }); } catch (err) {
    throw new ApiError(`Cannot download ${url} (${err.message}).`, { url });
  }
  if (!resp.ok) {
    const data = await readBody(resp);
    throw new ApiError(describeError(resp.status, data, url), { status: resp.status, detail: data, url });
  }
  return resp.arrayBuffer();
}
