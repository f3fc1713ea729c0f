// The three.js viewer of a reconstruction: an animated GLB whose frames are the
// morph targets of one mesh (docs/CONTRACTS.md, solver.gltf), with play/pause,
// a frame slider, speed, display modes, the input point cloud of the current
// frame, and a picked surface point followed through all frames.

import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

export const MODES = {
  texture: "Checkerboard (UV texture)",
  patch: "Colour by patch",
  correspondence: "Colour by correspondence (UV position)",
  quality: "Colour by seam strain (quality report)",
};

/** Colour of a seam strain s given the report's thresholds: green-grey below
 * `check`, orange up to `poor`, red beyond. Returns [r, g, b] in 0..1 (linear). */
export function strainColour(s, check, poor) {
  const c = new THREE.Color();
  if (!(s > 0)) return [0.62, 0.7, 0.62];
  if (s < check) c.setRGB(0.62 + 0.3 * (s / check), 0.7, 0.62 - 0.3 * (s / check), THREE.SRGBColorSpace);
  else if (s < poor) c.setRGB(0.98, 0.6, 0.15, THREE.SRGBColorSpace);
  else c.setRGB(0.88, 0.15, 0.12, THREE.SRGBColorSpace);
  return [c.r, c.g, c.b];
}

/** A distinct colour for patch p of P (golden-angle hues). Returns [r, g, b] in 0..1. */
export function patchColour(p) {
  const c = new THREE.Color().setHSL(((p * 0.618033988749895) % 1 + 1) % 1, 0.65, 0.55);
  return [c.r, c.g, c.b];
}

/** Find a custom vertex attribute whose (lower-case) name contains one of the words. */
function findAttribute(geometry, words, exclude = []) {
  for (const [name, attr] of Object.entries(geometry.attributes)) {
    const n = name.toLowerCase();
    if (exclude.includes(n)) continue;
    if (words.some((w) => n.includes(w))) return attr;
  }
  return null;
}

export class Viewer {
  /** container: an element the canvas fills. */
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(0xf4f5f7, 1);
    this.renderer.outputColorSpace = THREE.SRGBColorSpace;
    container.appendChild(this.renderer.domElement);
    this.canvas = this.renderer.domElement;

    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
    this.camera.position.set(0, 0, 3);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener("change", () => this.requestRender());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(1, 2, 1.5);
    this.camera.add(sun);
    this.scene.add(this.camera);

    this.mesh = null;
    this.frameCount = 0;
    this.frame = 0; // the frame shown (integer part of the time)
    this.time = 0; // continuous frame time in frames
    this.fps = 10;
    this.speed = 1;
    this.playing = false;
    this.mode = "texture";
    this.pointClouds = null; // Array of Float32Array (N_k * 3), from input.npz
    this.pointsObject = null;
    this.showPoints = false;
    this.picked = null; // {a, b, c, bary: Vector3}
    this.listeners = new Set();
    this.dirty = true;
    this._clock = new THREE.Clock();
    this._resize = new ResizeObserver(() => this.resize());
    this._resize.observe(container);
    this._setupPicking();
    this.resize();
    this._loop = this._loop.bind(this);
    this._raf = requestAnimationFrame(this._loop);
  }

  get morphTargetCount() {
    return this.mesh?.geometry.morphAttributes.position?.length ?? 0;
  }

  /** Tell listeners (the controls) that the state changed. */
  onChange(fn) { this.listeners.add(fn); return () => this.listeners.delete(fn); }
  _emit() { for (const fn of this.listeners) fn(this); }
  requestRender() { this.dirty = true; }

  resize() {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.requestRender();
  }

  /** Load an animated GLB from an ArrayBuffer. Resolves when it is displayed. */
  async load(buffer) {
    const gltf = await new Promise((resolve, reject) => {
      new GLTFLoader().parse(buffer, "", resolve, (err) =>
        reject(new Error(`This GLB could not be read: ${err?.message || err}`)));
    });
    if (this.root) this.scene.remove(this.root);
    this.root = gltf.scene;
    let mesh = null;
    this.root.traverse((o) => {
      if (o.isMesh && (!mesh || (o.geometry.morphAttributes.position?.length ?? 0) >
        (mesh.geometry.morphAttributes.position?.length ?? 0))) mesh = o;
    });
    if (!mesh) throw new Error("This GLB holds no mesh to show.");
    this.mesh = mesh;
    const targets = this.morphTargetCount;
    this.frameCount = Math.max(1, targets);
    this.fps = this._frameRate(gltf.animations) ?? 10;
    this._prepareMaterials();
    this.scene.add(this.root);
    this._fitCamera();
    this.picked = null;
    this._removeMarker();
    this.setFrame(0);
    this.setMode(this.mode);
    this.ready = true;
    this._emit();
    return this;
  }

  /** Frames per second of the morph-weights animation, if the GLB has one. */
  _frameRate(animations) {
    this.animationTimes = null;
    for (const clip of animations || []) {
      for (const track of clip.tracks) {
        if (track.name.endsWith(".morphTargetInfluences") && track.times.length > 1) {
          this.animationTimes = Array.from(track.times);
          const t = track.times;
          return (t.length - 1) / Math.max(1e-6, t[t.length - 1] - t[0]);
        }
      }
    }
    return null;
  }

  _prepareMaterials() {
    const g = this.mesh.geometry;
    const original = Array.isArray(this.mesh.material) ? this.mesh.material[0] : this.mesh.material;
    const textured = original.clone();
    textured.vertexColors = false;
    textured.side = THREE.DoubleSide;
    if (!textured.map) textured.color = new THREE.Color(0xbbbbbb);
    const coloured = new THREE.MeshStandardMaterial({
      vertexColors: true, side: THREE.DoubleSide, roughness: 0.7, metalness: 0.0,
    });
    this.materials = { texture: textured, patch: coloured, correspondence: coloured, quality: coloured };

    const n = g.attributes.position.count;
    const meta = this.mesh.userData?.tcsr || {};
    this.meta = meta;
    // solver.gltf: _PATCH (patch index) -> attributes._patch; TEXCOORD_1 (raw u, v) -> uv1.
    const patchAttr = g.attributes._patch ?? findAttribute(g, ["patch"]);
    const rawUv = g.attributes.uv1 ?? findAttribute(g, ["rawuv", "_uv"], ["uv"]) ?? g.attributes.uv ?? null;
    const vertexColour = g.attributes.color ?? null;
    const patchIds = new Float32Array(n);
    let maxId = 0;
    if (patchAttr) for (let i = 0; i < n; i++) { patchIds[i] = patchAttr.getX(i); maxId = Math.max(maxId, patchIds[i]); }
    const nPatches = Number(meta.patches) || (patchAttr ? maxId + 1 : 1);
    this.patchCount = nPatches;
    // Patch colours: the texture tiles' colours (sRGB) from the file's extras where given.
    const palette = [];
    for (let p = 0; p < nPatches; p++) {
      const c = new THREE.Color();
      const given = meta.patch_colors?.[p];
      if (given) c.setRGB(given[0], given[1], given[2], THREE.SRGBColorSpace);
      else c.setRGB(...patchColour(p));
      palette.push([c.r, c.g, c.b]);
    }
    const patchCols = new Float32Array(n * 3);
    const corrCols = new Float32Array(n * 3);
    const c = new THREE.Color();
    for (let i = 0; i < n; i++) {
      let rgb;
      if (patchAttr) rgb = palette[Math.round(patchIds[i])] ?? [0.7, 0.7, 0.7];
      else if (vertexColour) rgb = [vertexColour.getX(i), vertexColour.getY(i), vertexColour.getZ(i)];
      else rgb = [0.7, 0.7, 0.7];
      patchCols.set(rgb, 3 * i);
      // Correspondence: the atlas point's place in the UV domain (u -> red, v -> green),
      // the patch in blue, so equal colours are the same material point in every frame.
      const u = rawUv ? rawUv.getX(i) : 0;
      const v = rawUv ? rawUv.getY(i) : 0;
      const w = patchAttr ? (patchIds[i] + 0.5) / nPatches : 0.5;
      c.setRGB(u, v, 0.15 + 0.85 * w, THREE.SRGBColorSpace);
      corrCols.set([c.r, c.g, c.b], 3 * i);
    }
    this.colourAttributes = {
      patch: new THREE.BufferAttribute(patchCols, 3),
      correspondence: new THREE.BufferAttribute(corrCols, 3),
      quality: new THREE.BufferAttribute(new Float32Array(n * 3).fill(0.7), 3),
    };
    this.hasPatchIds = Boolean(patchAttr);
    this.hasRawUv = Boolean(rawUv);
    this._patchIds = patchIds;
    this._rawUv = rawUv;
    if (this.quality) this._indexQuality();
  }

  /** The quality report of this reconstruction (quality.npz, docs/CONTRACTS.md):
   * strain {data, shape: [T, P, R, R]} per grid vertex and frame, the per-frame
   * strain, the thresholds, and the frames the report calls weak (with their
   * verdicts). Enables the "quality" display mode and the slider's marks. */
  setQuality({ strain, frameStrain, check, poor, frames = [] }) {
    this.quality = { strain, frameStrain, check, poor, frames };
    if (this.mesh) this._indexQuality();
    if (this.mode === "quality") this.setMode("quality");
    this._emit();
  }

  /** Each GLB vertex's index into one frame of the strain grid, from its patch and raw (u, v). */
  _indexQuality() {
    const [, P, R] = this.quality.strain.shape;
    const n = this.mesh.geometry.attributes.position.count;
    const index = new Int32Array(n);
    for (let i = 0; i < n; i++) {
      const p = Math.round(this._patchIds[i]);
      const iu = this._rawUv ? Math.round(this._rawUv.getX(i) * (R - 1)) : 0;
      const iv = this._rawUv ? Math.round(this._rawUv.getY(i) * (R - 1)) : 0;
      index[i] = p < P ? (p * R + iu) * R + iv : -1;
    }
    this._qualityIndex = index;
    this._qualityFrame = -1;
  }

  /** The seam strain of vertex i in the frame shown (0 without a report). */
  strainAt(i) {
    if (!this.quality || !this._qualityIndex) return 0;
    const [T, P, R] = this.quality.strain.shape;
    const k = Math.min(this.frame, T - 1);
    const j = this._qualityIndex[i];
    return j < 0 ? 0 : this.quality.strain.data[k * P * R * R + j];
  }

  _updateQualityColours() {
    if (this.mode !== "quality" || !this.quality || !this._qualityIndex || this._qualityFrame === this.frame) return;
    const attr = this.colourAttributes.quality;
    const { check, poor } = this.quality;
    for (let i = 0; i < attr.count; i++) attr.array.set(strainColour(this.strainAt(i), check, poor), 3 * i);
    attr.needsUpdate = true;
    this._qualityFrame = this.frame;
  }

  setMode(mode) {
    if (!MODES[mode]) throw new Error(`unknown display mode ${mode}`);
    this.mode = mode;
    if (this.mesh) {
      this.mesh.material = this.materials[mode];
      if (mode !== "texture") this.mesh.geometry.setAttribute("color", this.colourAttributes[mode]);
      this._qualityFrame = -1;
      this._updateQualityColours();
      this.mesh.material.needsUpdate = true;
    }
    this.requestRender();
    this._emit();
  }

  _fitCamera() {
    const box = new THREE.Box3();
    const g = this.mesh.geometry;
    this.mesh.updateWorldMatrix(true, false);
    const p = new THREE.Vector3();
    const base = g.attributes.position;
    const targets = g.morphAttributes.position || [];
    const step = Math.max(1, Math.floor(base.count / 2000));
    for (let i = 0; i < base.count; i += step) {
      p.fromBufferAttribute(base, i);
      box.expandByPoint(p.clone().applyMatrix4(this.mesh.matrixWorld));
      for (const t of targets) {
        const q = new THREE.Vector3().fromBufferAttribute(t, i);
        if (g.morphTargetsRelative) q.add(p);
        box.expandByPoint(q.applyMatrix4(this.mesh.matrixWorld));
      }
    }
    const centre = box.getCenter(new THREE.Vector3());
    const size = box.getSize(new THREE.Vector3()).length() || 1;
    this.sceneSize = size;
    this.controls.target.copy(centre);
    this.camera.near = size / 200;
    this.camera.far = size * 20;
    this.camera.position.copy(centre).add(new THREE.Vector3(0.35, 0.25, 1).normalize().multiplyScalar(size * 1.25));
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  /** Show frame time t (in frames, fractional values blend neighbouring frames). */
  setTime(t) {
    const T = this.frameCount;
    if (!this.mesh) return;
    t = ((t % T) + T) % T;
    this.time = t;
    const inf = this.mesh.morphTargetInfluences;
    if (inf && inf.length) {
      inf.fill(0);
      const k0 = Math.floor(t);
      const k1 = (k0 + 1) % T;
      const w = this.playing ? t - k0 : 0;
      inf[k0] = 1 - w;
      if (w > 0) inf[k1] += w;
    }
    const k = Math.floor(t);
    const changed = k !== this.frame;
    this.frame = k;
    this._updateQualityColours();
    this._updatePoints();
    this._updateMarker();
    this.requestRender();
    if (changed || !this.playing) this._emit();
  }

  setFrame(k) { this.setTime(Math.round(Number(k))); }

  play() { if (this.frameCount > 1) { this.playing = true; this._clock.getDelta(); this._emit(); } }

  pause() { this.playing = false; this.setTime(Math.round(this.time) % this.frameCount); }

  setSpeed(s) { this.speed = Number(s) || 1; this._emit(); }

  // ---- input point cloud overlay -------------------------------------------------

  /** clouds: Array of Float32Array (N_k * 3), one per frame, in the mesh's coordinates. */
  setPointClouds(clouds) {
    this.pointClouds = clouds;
    if (!this.pointsObject) {
      const mat = new THREE.PointsMaterial({ color: 0xd9480f, size: 2.5, sizeAttenuation: false });
      this.pointsObject = new THREE.Points(new THREE.BufferGeometry(), mat);
      this.pointsObject.renderOrder = 2;
      this.scene.add(this.pointsObject);
    }
    this._shownCloud = -1;
    this._updatePoints();
    this._emit();
  }

  setShowPoints(on) { this.showPoints = Boolean(on); this._updatePoints(); this.requestRender(); this._emit(); }

  _updatePoints() {
    if (!this.pointsObject) return;
    this.pointsObject.visible = this.showPoints && Boolean(this.pointClouds);
    if (!this.pointsObject.visible) return;
    const k = Math.min(this.frame, this.pointClouds.length - 1);
    if (k === this._shownCloud) return;
    this._shownCloud = k;
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(this.pointClouds[k], 3));
    this.pointsObject.geometry.dispose();
    this.pointsObject.geometry = g;
    if (this.root) this.pointsObject.matrix.copy(this.root.matrixWorld);
  }

  // ---- picking: a marker that follows a surface point ------------------------------

  _setupPicking() {
    let down = null;
    this.canvas.addEventListener("pointerdown", (e) => { down = [e.clientX, e.clientY]; });
    this.canvas.addEventListener("pointerup", (e) => {
      if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
      const r = this.canvas.getBoundingClientRect();
      this.pickAt((e.clientX - r.left) / r.width, (e.clientY - r.top) / r.height);
    });
  }

  /** Pick the surface point under normalised canvas coordinates (0..1, 0..1). */
  pickAt(x, y) {
    if (!this.mesh) return null;
    const ray = new THREE.Raycaster();
    ray.setFromCamera(new THREE.Vector2(2 * x - 1, 1 - 2 * y), this.camera);
    const hit = ray.intersectObject(this.mesh, false)[0];
    if (!hit || !hit.face) return null;
    const { a, b, c } = hit.face;
    const pa = this.mesh.getVertexPosition(a, new THREE.Vector3());
    const pb = this.mesh.getVertexPosition(b, new THREE.Vector3());
    const pc = this.mesh.getVertexPosition(c, new THREE.Vector3());
    const local = this.mesh.worldToLocal(hit.point.clone());
    const bary = THREE.Triangle.getBarycoord(local, pa, pb, pc, new THREE.Vector3());
    this.picked = { a, b, c, bary };
    this._buildTrajectory();
    this._updateMarker();
    this.requestRender();
    this._emit();
    return this.pickedPosition();
  }

  clearPick() { this.picked = null; this._removeMarker(); this.requestRender(); this._emit(); }

  /** The picked point's position (world) in the frame shown, or null. */
  pickedPosition() { return this.marker && this.picked ? this.marker.position.clone() : null; }

  /** Position (mesh-local) of vertex i in frame k, from the morph target alone. */
  _vertexInFrame(i, k, out) {
    const g = this.mesh.geometry;
    const targets = g.morphAttributes.position;
    if (!targets?.length) return out.fromBufferAttribute(g.attributes.position, i);
    const t = targets[k];
    out.fromBufferAttribute(t, i);
    if (g.morphTargetsRelative) out.add(new THREE.Vector3().fromBufferAttribute(g.attributes.position, i));
    return out;
  }

  _buildTrajectory() {
    this._removeMarker();
    const s = this.sceneSize || 1;
    this.marker = new THREE.Mesh(new THREE.SphereGeometry(s * 0.012, 16, 12),
      new THREE.MeshBasicMaterial({ color: 0xe03131, depthTest: false }));
    this.marker.renderOrder = 3;
    const pts = [];
    const { a, b, c, bary } = this.picked;
    const va = new THREE.Vector3(), vb = new THREE.Vector3(), vc = new THREE.Vector3();
    for (let k = 0; k < this.frameCount; k++) {
      this._vertexInFrame(a, k, va); this._vertexInFrame(b, k, vb); this._vertexInFrame(c, k, vc);
      const p = va.multiplyScalar(bary.x).add(vb.multiplyScalar(bary.y)).add(vc.multiplyScalar(bary.z));
      pts.push(this.mesh.localToWorld(p.clone()));
    }
    this.trajectory = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts),
      new THREE.LineBasicMaterial({ color: 0xe03131, depthTest: false, transparent: true, opacity: 0.6 }));
    this.trajectory.renderOrder = 3;
    this.trajectoryPoints = pts;
    this.scene.add(this.marker, this.trajectory);
  }

  _removeMarker() {
    for (const o of [this.marker, this.trajectory]) if (o) { this.scene.remove(o); o.geometry.dispose(); }
    this.marker = this.trajectory = null;
  }

  _updateMarker() {
    if (!this.picked || !this.marker) return;
    const { a, b, c, bary } = this.picked;
    const pa = this.mesh.getVertexPosition(a, new THREE.Vector3()).multiplyScalar(bary.x);
    const pb = this.mesh.getVertexPosition(b, new THREE.Vector3()).multiplyScalar(bary.y);
    const pc = this.mesh.getVertexPosition(c, new THREE.Vector3()).multiplyScalar(bary.z);
    this.marker.position.copy(this.mesh.localToWorld(pa.add(pb).add(pc)));
  }

  // ---- drawing ---------------------------------------------------------------

  _loop() {
    this._raf = requestAnimationFrame(this._loop);
    const dt = Math.min(this._clock.getDelta(), 0.25);
    if (this.playing && this.mesh) this.setTime(this.time + dt * this.fps * this.speed);
    if (this.dirty) this.renderNow();
  }

  /** Draw now (synchronously); the tests read pixels right after. */
  renderNow() {
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    cancelAnimationFrame(this._raf);
    this._resize.disconnect();
    this.controls.dispose();
    this.renderer.dispose();
    this.canvas.remove();
    if (window.tcsrViewer === this) delete window.tcsrViewer;
  }
}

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
  window.tcsrViewer = v;
  return v;
}
