// The submit page: drop a folder, a zip or per-frame files (or take a sample),
// set the method and the main parameters (defaults shown), upload with progress,
// then go to the job's page.

import { API, api, upload, ApiError } from "./api.js";
import { esc, formatBytes, showMessage, clearMessages } from "./ui.js";

// The form's own fields first; then the solver's public parameters (the schema marks them).
const FIRST = ["method", "preset"];
const HIDDEN_FILE = /(^|\/)(\.|__MACOSX\/)|(^|\/)(Thumbs\.db|desktop\.ini)$/i;

/** Read all files of a dropped folder (DataTransfer entries), recursively, with their paths. */
async function filesFromEntry(entry, prefix = "") {
  if (entry.isFile) {
    const file = await new Promise((res, rej) => entry.file(res, rej));
    return [{ file, path: prefix + file.name }];
  }
  if (!entry.isDirectory) return [];
  const reader = entry.createReader();
  const out = [];
  for (;;) {
    const batch = await new Promise((res, rej) => reader.readEntries(res, rej));
    if (!batch.length) break;
    for (const e of batch) out.push(...(await filesFromEntry(e, `${prefix}${entry.name}/`)));
  }
  return out;
}

/** Natural sort (frame2 before frame10), by path. */
export function naturalSort(items) {
  const coll = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" });
  return items.sort((a, b) => coll.compare(a.path, b.path));
}

/** The upload form fields the API accepts, from its OpenAPI schema (name -> schema). */
async function uploadFields() {
  try {
    const spec = await api(`${API}/openapi.json`);
    const op = spec.paths?.["/api/v1/jobs"]?.post;
    let schema = op?.requestBody?.content?.["multipart/form-data"]?.schema;
    if (schema?.$ref) schema = spec.components.schemas[schema.$ref.split("/").pop()];
    return { properties: schema?.properties || {}, required: new Set(schema?.required || []) };
  } catch {
    return { properties: {}, required: new Set() };
  }
}

/** The solver's tunables (name -> {type, default, help}), when the API lists them. */
async function solverParameters() {
  try {
    const r = await api("parameters"); // {methods, presets, parameters: name -> {type, default, help}}
    const out = { ...(r.parameters || {}) };
    if (r.methods) out.method = { ...(out.method || {}), type: "str", default: out.method?.default ?? r.methods[0], choices: r.methods, help: out.method?.help || "the reconstruction method" };
    if (r.presets) out.preset = { ...(out.preset || {}), type: "str", default: out.preset?.default ?? r.presets[0], choices: r.presets, help: out.preset?.help || "fast (CPU) or paper (the published settings)" };
    return out;
  } catch { return {}; }
}

function isFileField(s) {
  return s && (s.format === "binary" || s.contentMediaType || s.items?.format === "binary"
    || s.items?.contentMediaType || (s.anyOf || []).some(isFileField));
}

/** The input's id for a parameter path: "model.code_size" -> "param-model-code_size". */
const paramId = (name) => `param-${name.replace(/\./g, "-")}`;

function fieldInput(name, spec, value) {
  const type = spec.type || "str";
  const choices = spec.choices || spec.enum;
  const id = paramId(name);
  const help = spec.help || spec.description || "";
  let input;
  if (choices) {
    input = `<select id="${id}" name="${esc(name)}">${choices.map((c) =>
      `<option value="${esc(c)}" ${String(c) === String(value) ? "selected" : ""}>${esc(c)}</option>`).join("")}</select>`;
  } else if (type === "bool" || type === "boolean") {
    input = `<input id="${id}" name="${esc(name)}" type="checkbox" ${value ? "checked" : ""}>`;
  } else if (["int", "integer", "float", "number"].includes(type)) {
    const step = type === "int" || type === "integer" ? "1" : "any";
    input = `<input id="${id}" name="${esc(name)}" type="number" step="${step}" value="${esc(value ?? "")}" placeholder="${esc(spec.default ?? "")}">`;
  } else {
    const v = Array.isArray(value) ? value.join(", ") : value ?? "";
    input = `<input id="${id}" name="${esc(name)}" type="text" value="${esc(v)}">`;
  }
  const def = spec.default === undefined || spec.default === null ? "" :
    ` <span class="muted">(default ${esc(Array.isArray(spec.default) ? spec.default.join(", ") : spec.default)})</span>`;
  return `<label class="param" title="${esc(help)}" data-type="${esc(type)}"><span>${esc(name)}${def}</span>${input}
    ${help ? `<small class="muted">${esc(help)}</small>` : ""}</label>`;
}

/** "PLY, OBJ" from [".ply", ".obj"]. */
const formatList = (exts) => exts.map((e) => e.replace(/^\./, "").toUpperCase()).join(", ");

/** The submit page; server: contractsOf(/info) (its formats; info: methods, presets). */
export async function renderSubmit(root, server) {
  const info = server.info;
  // Load what the form needs first, so that the form appears only once it works.
  root.innerHTML = `<p class="muted">Loading the parameters…</p>`;
  const route = location.hash;
  const [fields, params, samples] = await Promise.all([uploadFields(), solverParameters(), listSamples()]);
  if (location.hash !== route) return; // the user went elsewhere meanwhile
  root.innerHTML = `
    <section class="card">
      <h1>Reconstruct a point-cloud sequence</h1>
      <p class="muted">Drop a folder of per-frame files${server.frameFormats.length ? ` (${esc(formatList(server.frameFormats))})` : ""},
        a zip of them, a whole sequence in one file${server.sequenceFormats.length ? ` (${esc(formatList(server.sequenceFormats))})` : ""},
        or several frame files. Frames are ordered by their names (frame2 before frame10).</p>
      <div class="dropzone" data-testid="dropzone" tabindex="0">
        <p><strong>Drop files or a folder here</strong></p>
        <p>or <label class="linklike">choose files<input type="file" class="pick-files" multiple hidden></label>
          · <label class="linklike">choose a folder<input type="file" class="pick-folder" webkitdirectory hidden></label></p>
        <p class="chosen muted" data-testid="chosen">Nothing chosen yet.</p>
      </div>
      <div class="samples" data-testid="samples"></div>
      <form class="params">
        <h2>Parameters</h2>
        <div class="param-grid main-params"></div>
        <details><summary>Advanced parameters</summary><div class="more-params"></div></details>
        <div class="extra-files"></div>
        <label class="param"><span>Name (optional)</span><input name="name" type="text" data-testid="job-name" placeholder="my sequence"></label>
        <div class="actions">
          <button type="submit" class="primary" data-testid="submit" disabled>Start reconstruction</button>
          <progress class="upload-progress" max="1" value="0" hidden></progress>
          <span class="upload-text muted"></span>
        </div>
      </form>
    </section>`;
  const $ = (s) => root.querySelector(s);
  let chosen = []; // [{file, path}]
  let sample = null; // name of a server-side sample

  // Parameters: the solver's tunables; the API form's own scalar fields too.
  const specs = {};
  for (const [name, s] of Object.entries(params)) specs[name] = { ...s };
  for (const [name, s] of Object.entries(fields.properties)) {
    if (isFileField(s) || name === "name" || name === "params" || name === "parameters") continue;
    if (name === "job_id") continue;
    const plain = s.anyOf ? s.anyOf.find((x) => x.type && x.type !== "null") || {} : s;
    specs[name] = { type: plain.type || "string", default: s.default ?? undefined,
      help: s.description, choices: plain.enum, ...specs[name] };
  }
  if (specs.method && !specs.method.choices) specs.method.choices = info?.methods;
  if (specs.preset && !specs.preset.choices) specs.preset.choices = info?.presets;
  const main = [...FIRST.filter((n) => specs[n]), ...Object.keys(specs).filter((n) => specs[n].public)];
  $(".main-params").innerHTML = main.map((n) => fieldInput(n, specs[n], specs[n].default)).join("");
  // Advanced: every other parameter, one group per section of the configuration.
  const sections = new Map();
  for (const n of Object.keys(specs).filter((n) => !main.includes(n))) {
    const section = specs[n].section || "run";
    if (!sections.has(section)) sections.set(section, []);
    sections.get(section).push(n);
  }
  $(".more-params").innerHTML = [...sections].map(([section, names]) =>
    `<fieldset class="param-section" data-section="${esc(section)}"><legend>${esc(section)}</legend>
      ${names.map((n) => fieldInput(n, specs[n], specs[n].default)).join("")}</fieldset>`).join("");
  const fileFields = Object.entries(fields.properties).filter(([, s]) => isFileField(s));
  const seqField = pickSequenceField(fileFields.map(([n]) => n));
  $(".extra-files").innerHTML = fileFields.filter(([n]) => n !== seqField).map(([n, s]) =>
    `<label class="param"><span>${esc(n.replace(/_/g, " "))} (optional)</span>
      <input type="file" name="${esc(n)}" class="extra-file" ${s.type === "array" ? "multiple" : ""}>
      ${s.description ? `<small class="muted">${esc(s.description)}</small>` : ""}</label>`).join("");

  const setChosen = (items, sampleName = null) => {
    sample = sampleName;
    chosen = naturalSort(items.filter((it) => !HIDDEN_FILE.test(it.path)));
    const skipped = chosen.filter((it) => !server.accepts(it.path));
    const total = chosen.reduce((a, it) => a + it.file.size, 0);
    let text;
    if (sample) text = `Sample “${sample}” selected.`;
    else if (!chosen.length) text = "Nothing chosen yet.";
    else if (chosen.length === 1) text = `${chosen[0].path} (${formatBytes(total)})`;
    else text = `${chosen.length} files, ${formatBytes(total)}: ${chosen.slice(0, 3).map((c) => c.path).join(", ")}${chosen.length > 3 ? ", …" : ""}`;
    if (skipped.length) text += ` — note: ${skipped.length} file(s) with an unknown extension (e.g. ${skipped[0].path}) will be rejected by the server.`;
    $(".chosen").textContent = text;
    $("[data-testid=submit]").disabled = !chosen.length && !sample;
  };

  const dz = $(".dropzone");
  dz.addEventListener("dragover", (e) => { e.preventDefault(); dz.classList.add("over"); });
  dz.addEventListener("dragleave", () => dz.classList.remove("over"));
  dz.addEventListener("drop", async (e) => {
    e.preventDefault();
    dz.classList.remove("over");
    const items = [...(e.dataTransfer.items || [])];
    const entries = items.map((i) => i.webkitGetAsEntry?.()).filter(Boolean);
    try {
      if (entries.length) {
        const all = [];
        for (const en of entries) all.push(...(await filesFromEntry(en)));
        // a dropped folder: drop its own name from the paths
        setChosen(all);
      } else {
        setChosen([...e.dataTransfer.files].map((f) => ({ file: f, path: f.name })));
      }
    } catch (err) {
      showMessage(`Could not read the dropped files: ${err.message}`);
    }
  });
  $(".pick-files").addEventListener("change", (e) =>
    setChosen([...e.target.files].map((f) => ({ file: f, path: f.name }))));
  $(".pick-folder").addEventListener("change", (e) =>
    setChosen([...e.target.files].map((f) => ({ file: f, path: f.webkitRelativePath || f.name }))));

  // Samples: one click selects and submits.
  $(".samples").innerHTML = samples.length
    ? `<span>Or try a sample:</span> ${samples.map((s) =>
      `<button type="button" class="sample" data-name="${esc(s.name)}" data-testid="sample-${esc(s.name)}"
        title="${esc(s.description || "")}">${esc(s.title || s.name)}</button>`).join(" ")}
      <label class="inline">frames <input type="number" class="sample-frames" data-testid="sample-frames" min="2" step="1" value="12"></label>
      <label class="inline">points per frame <input type="number" class="sample-points" data-testid="sample-points" min="100" step="100" value="2000"></label>
      <small class="muted">(a sample starts at once with the parameters below; it has ground truth, so the result gets metrics)</small>`
    : "";
  root.querySelectorAll("button.sample").forEach((b) => b.addEventListener("click", () => {
    setChosen([], b.dataset.name);
    $("form.params").requestSubmit();
  }));

  $("form.params").addEventListener("submit", async (e) => {
    e.preventDefault();
    clearMessages();
    let paramValues;
    try { paramValues = readParams(root, specs); } catch (err) { showMessage(err.message); return; }
    const name = $("[name=name]").value.trim();
    const formFields = new Set(Object.entries(fields.properties).filter(([, sp]) => !isFileField(sp)).map(([n]) => n));
    const direct = {}, extra = {};
    for (const [k, v] of Object.entries(paramValues)) (formFields.has(k) ? direct : extra)[k] = v;
    let body;
    if (sample) {
      // POST /jobs/from-sample: JSON {sample, method, preset, name, params}
      const { method, preset, ...rest } = paramValues;
      body = { sample, params: rest, sample_options: {} };
      const nf = Number($(".sample-frames").value), np = Number($(".sample-points").value);
      if (Number.isInteger(nf) && nf !== 12) body.sample_options.n_frames = nf;
      if (Number.isInteger(np) && np !== 2000) body.sample_options.n_points = np;
      if (method) body.method = method;
      if (preset) body.preset = preset;
      if (name) body.name = name;
    } else {
      body = new FormData();
      for (const it of chosen) body.append(seqField, it.file, it.path.split("/").pop());
      for (const input of root.querySelectorAll(".extra-file")) for (const f of input.files) body.append(input.name, f, f.name);
      for (const [k, v] of Object.entries(direct)) body.append(k, String(v));
      if (Object.keys(extra).length) body.append("params", JSON.stringify(extra));
      if (name) body.append("name", name);
    }
    const bar = $(".upload-progress"), text = $(".upload-text"), btn = $("[data-testid=submit]");
    bar.hidden = false; btn.disabled = true; text.textContent = "Uploading…";
    try {
      const job = sample
        ? await api("jobs/from-sample", { method: "POST", body })
        : await upload("jobs", body, (f) => {
          bar.value = f;
          text.textContent = f < 1 ? `Uploading… ${Math.round(100 * f)} %` : "Checking the sequence…";
        });
      text.textContent = "Accepted.";
      location.hash = `#/jobs/${encodeURIComponent(job.id)}`;
    } catch (err) {
      text.textContent = "";
      showMessage(err instanceof ApiError ? err.message : `The upload failed: ${err.message}`);
    } finally {
      bar.hidden = true; btn.disabled = !chosen.length && !sample;
    }
  });
}

function pickSequenceField(names) {
  for (const want of ["files", "file", "sequence", "upload", "input", "frames"]) if (names.includes(want)) return want;
  return names.find((n) => !/truth|gt/i.test(n)) || "files";
}

/** Parameters that differ from their defaults, typed; throws with a readable message. */
function readParams(root, specs) {
  const out = {};
  for (const label of root.querySelectorAll(".param[data-type]")) {
    const input = label.querySelector("input, select");
    const name = input.name;
    const spec = specs[name];
    if (!spec) continue;
    const type = spec.type;
    let value;
    if (input.type === "checkbox") value = input.checked;
    else if (input.value.trim() === "") continue;
    else if (["int", "integer"].includes(type)) {
      value = Number(input.value);
      if (!Number.isInteger(value)) throw new Error(`Parameter “${name}” must be a whole number, got “${input.value}”.`);
    } else if (["float", "number"].includes(type)) {
      value = Number(input.value);
      if (!Number.isFinite(value)) throw new Error(`Parameter “${name}” must be a number, got “${input.value}”.`);
    } else if (type.startsWith("list")) {
      value = input.value.split(/[,\s]+/).filter(Boolean).map(Number);
      if (value.some((x) => !Number.isFinite(x))) throw new Error(`Parameter “${name}” must be a list of numbers, got “${input.value}”.`);
    } else value = input.value;
    const def = spec.default;
    if (JSON.stringify(value) === JSON.stringify(def) && name !== "method") continue;
    out[name] = value;
  }
  return out;
}

/** Sample sequences offered by the server: [{name, title, description}]. */
async function listSamples() {
  let list;
  try { list = await api("samples"); } catch { list = []; }
  if (list && !Array.isArray(list)) list = list.items || list.samples || Object.keys(list).map((name) => ({ name }));
  return (list || []).map((s) => (typeof s === "string" ? { name: s } : s));
}
