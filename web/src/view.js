// "Open a GLB": the viewer on a local file, no server round trip.

import { createViewerPanel } from "./viewer.js";
import { showMessage } from "./ui.js";

export function renderView(root) {
  root.innerHTML = `
    <section class="card">
      <h1>Open an animated GLB</h1>
      <p class="muted">Look at a tcsr result (animation.glb) from your disk: drop it here or
        <label class="linklike">choose it<input type="file" class="pick" accept=".glb" hidden></label>.</p>
      <div class="viewer-host dropzone-viewer"></div>
      <p class="viewer-status muted" data-testid="viewer-status"></p>
    </section>`;
  const viewer = createViewerPanel(root.querySelector(".viewer-host"));
  const open = async (file) => {
    try {
      await viewer.load(await file.arrayBuffer());
      root.querySelector(".viewer-status").textContent =
        `${file.name}: ${viewer.frameCount} frames, ${viewer.morphTargetCount} morph targets, ${viewer.patchCount} patches.`;
    } catch (err) { showMessage(`${file.name}: ${err.message}`); }
  };
  root.querySelector(".pick").addEventListener("change", (e) => e.target.files[0] && open(e.target.files[0]));
  const host = root.querySelector(".viewer-host");
  host.addEventListener("dragover", (e) => e.preventDefault());
  host.addEventListener("drop", (e) => { e.preventDefault(); if (e.dataTransfer.files[0]) open(e.dataTransfer.files[0]); });
  return () => viewer.dispose();
}
