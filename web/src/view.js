// "Open a GLB": the viewer on local files (animation.glb or one frame's GLB,
// optionally input.npz). It works without the service, so it keeps its own accept list.

import { parseNpz } from "./npz.js";
import { pointCloudsOf } from "./results.js";
import { showMessage } from "./ui.js";
import { createViewerPanel } from "./viewer-panel.js";

/** The "Open a GLB" page. Returns the page's cleanup. */
export function renderView(root) {
  root.innerHTML = `
    <section class="card">
      <h1>Open an animated GLB</h1>
      <p class="muted">Look at a tcsr result from your disk: drop its animation.glb (and, for the
        point overlay, its input.npz) here or
        <label class="linklike">choose them<input type="file" class="pick" accept=".glb,.npz" multiple hidden></label>.</p>
      <div class="viewer-host dropzone-viewer"></div>
      <p class="viewer-status muted" data-testid="viewer-status"></p>
    </section>`;
  const viewer = createViewerPanel(root.querySelector(".viewer-host"));
  const status = root.querySelector(".viewer-status");
  const open = async (files) => {
    const list = [...files].sort((a, b) => (a.name.endsWith(".glb") ? -1 : 1) - (b.name.endsWith(".glb") ? -1 : 1));
    for (const file of list) {
      try {
        if (/\.npz$/i.test(file.name)) {
          const clouds = pointCloudsOf(await parseNpz(await file.arrayBuffer()));
          if (!clouds.length) throw new Error("no points_0, points_1, … (or points) arrays in it");
          viewer.setPointClouds(clouds);
          status.textContent += ` ${file.name}: ${clouds.length} point clouds.`;
        } else {
          await viewer.load(await file.arrayBuffer());
          status.textContent = `${file.name}: ${viewer.frameCount} frames, ${viewer.morphTargetCount} morph targets, ${viewer.patchCount} patches.`;
        }
      } catch (err) { showMessage(`${file.name}: ${err.message}`); }
    }
  };
  root.querySelector(".pick").addEventListener("change", (e) => open(e.target.files));
  const host = root.querySelector(".viewer-host");
  host.addEventListener("dragover", (e) => e.preventDefault());
  host.addEventListener("drop", (e) => { e.preventDefault(); open(e.dataTransfer.files); });
  return () => viewer.dispose();
}
