// The viewer's controls: play/pause, the frame slider with the quality report's
// weak-frame marks, speed, display mode, the point overlay and the picked marker.

import { MODES } from "./colours.js";
import { testHook } from "./hook.js";
import { Viewer } from "./viewer.js";

/** Build the viewer with its controls inside `host`; returns the Viewer. */
export function createViewerPanel(host) {
  host.innerHTML = `
    <div class="viewer">
      <div class="viewer-canvas" data-testid="viewer-canvas"></div>
      <div class="viewer-controls">
        <button type="button" class="play" data-testid="play">▶ Play</button>
        <label class="grow">Frame <span class="frame-label">0 / 0</span>
          <span class="slider-wrap"><input type="range" class="frame-slider" data-testid="frame-slider" min="0" max="0" value="0" step="1">
          <span class="frame-marks" data-testid="frame-marks" hidden></span></span></label>
        <label>Speed <select class="speed">
          <option value="0.25">0.25×</option><option value="0.5">0.5×</option>
          <option value="1" selected>1×</option><option value="2">2×</option><option value="4">4×</option>
        </select></label>
      </div>
      <div class="viewer-controls">
        <label>Display <select class="mode" data-testid="display-mode">
          ${Object.entries(MODES).map(([k, v]) => `<option value="${k}">${v}</option>`).join("")}
        </select></label>
        <label><input type="checkbox" class="points" data-testid="show-points"> Input points of this frame</label>
        <button type="button" class="clear-pick" hidden>Clear marker</button>
      </div>
      <p class="quality-legend muted" data-testid="quality-legend" hidden></p>
      <div class="viewer-controls">
        <span class="pick-hint muted">Click the surface to follow a point through the frames.</span>
      </div>
    </div>`;
  const v = new Viewer(host.querySelector(".viewer-canvas"));
  const $ = (s) => host.querySelector(s);
  const slider = $(".frame-slider");
  $(".play").addEventListener("click", () => (v.playing ? v.pause() : v.play()));
  slider.addEventListener("input", () => { v.pause(); v.setFrame(Number(slider.value)); });
  $(".speed").addEventListener("change", (e) => v.setSpeed(e.target.value));
  $(".mode").addEventListener("change", (e) => v.setMode(e.target.value));
  $(".points").addEventListener("change", (e) => v.setShowPoints(e.target.checked));
  $(".clear-pick").addEventListener("click", () => v.clearPick());
  const marks = $(".frame-marks");
  let marked = null;
  v.onChange(() => {
    if (v.quality && marked !== v.quality) {
      // One mark per weak frame, placed under the slider where that frame sits.
      marked = v.quality;
      const last = Math.max(1, v.frameCount - 1);
      marks.innerHTML = v.quality.frames.map(({ frame, verdict, strain }) =>
        `<button type="button" class="frame-mark ${verdict}" data-frame="${frame}" style="left:${(100 * frame) / last}%"
          title="frame ${frame + 1}: ${verdict === "poor" ? "likely broken" : "weak"} (seam strain ${Number(strain).toFixed(3)})"
          aria-label="frame ${frame + 1} ${verdict}"></button>`).join("");
      marks.hidden = !v.quality.frames.length;
      marks.querySelectorAll(".frame-mark").forEach((b) =>
        b.addEventListener("click", () => { v.pause(); v.setFrame(Number(b.dataset.frame)); }));
    }
    const legend = $(".quality-legend");
    legend.hidden = v.mode !== "quality";
    if (v.quality) {
      legend.textContent = `Seam strain: how far each patch has moved against its neighbouring patches in this frame, compared with the rest of the sequence, in units of the first frame's largest side; orange from ${v.quality.check}, red from ${v.quality.poor}, where the surface points are likely matched to the wrong part of the shape. Marks under the slider are the frames the quality report calls weak.`;
    } else {
      legend.textContent = "This reconstruction has no quality report.";
    }
    slider.max = String(Math.max(0, v.frameCount - 1));
    if (document.activeElement !== slider || v.playing) slider.value = String(v.frame);
    $(".frame-label").textContent = `${v.frame + 1} / ${v.frameCount}`;
    $(".play").textContent = v.playing ? "❚❚ Pause" : "▶ Play";
    $(".mode").value = v.mode;
    $(".points").disabled = !v.pointClouds;
    $(".points").checked = v.showPoints;
    $(".clear-pick").hidden = !v.picked;
    $(".pick-hint").textContent = v.picked
      ? "The red marker follows the picked point; the line is its path over all frames."
      : "Click the surface to follow a point through the frames.";
  });
  testHook.viewer = v;
  return v;
}
