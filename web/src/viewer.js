// The three.js viewer of a reconstruction: an animated GLB whose frames are the
// morph targets of one mesh (docs/CONTRACTS.md, solver.gltf), played through
// its animation clip (playback.js), with display modes (colours.js), the input
// point cloud of the frame shown, and a picked surface point followed through
// all frames (marker.js). The controls around it are in viewer-panel.js.

import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { MODES, qualityIndex, strainColour, surfaceColours } from "./colours.js";
import { PointMarker } from "./marker.js";
import { Playback } from "./playback.js";

export class Viewer {
  /** container: an element the canvas fills. */
  constructor(container) {
    this.container = container;
    // preserveDrawingBuffer: the browser tests read the canvas's pixels.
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
    this.playback = null;
    this.speed = 1;
    this.mode = "texture";
    this.quality = null;
    this.pointClouds = null; // Array of Float32Array (N_k * 3), from input.npz
    this.pointsObject = null;
    this.showPoints = false;
    this.marker = new PointMarker(this.scene);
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

  get morphTargetCount() { return this.mesh?.geometry.morphAttributes.position?.length ?? 0; }
  get frameCount() { return this.playback?.frameCount ?? 0; }
  /** The frame shown (0..frameCount-1). */
  get frame() { return this.playback?.frame ?? 0; }
  get fps() { return this.playback?.fps ?? 0; }
  get playing() { return Boolean(this.playback?.playing); }
  get picked() { return this.marker.picked; }
  /** The picked point's positions (world, Vector3) in every frame, or null. */
  get trajectoryPoints() { return this.marker.points; }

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

  /** Load a GLB (animated, or one still frame) from an ArrayBuffer. Resolves when it is displayed. */
  async load(buffer) {
    const gltf = await new Promise((resolve, reject) => {
      new GLTFLoader().parse(buffer, "", resolve, (err) =>
        reject(new Error(`This GLB could not be read: ${err?.message || err}`)));
    });
    const targetsOf = (o) => o.geometry.morphAttributes.position?.length ?? 0;
    let mesh = null;
    gltf.scene.traverse((o) => { if (o.isMesh && (!mesh || targetsOf(o) > targetsOf(mesh))) mesh = o; });
    if (!mesh) throw new Error("This GLB holds no mesh to show.");
    if (this.root) this.scene.remove(this.root);
    this.playback?.dispose();
    this.root = gltf.scene;
    this.mesh = mesh;
    this.playback = new Playback(this.root, mesh, gltf.animations);
    this.playback.setSpeed(this.speed);
    const colours = surfaceColours(mesh);
    this.materials = colours.materials;
    this.colourAttributes = colours.attributes;
    this.meta = colours.meta;
    this.patchCount = colours.patchCount;
    this._patchIds = colours.patchIds;
    this._rawUv = colours.rawUv;
    if (this.quality) this._indexQuality();
    this.scene.add(this.root);
    this._fitCamera();
    this.marker.unpick();
    this.setFrame(0);
    this.setMode(this.mode);
    this.ready = true;
    this._emit();
    return this;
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

  _indexQuality() {
    this._qualityIndex = qualityIndex(this.quality.strain.shape, this._patchIds, this._rawUv);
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

  // ---- playback ----------------------------------------------------------------

  /** Stop on frame k (the mixer's time set to frame k's key exactly). */
  setFrame(k) {
    if (!this.playback) return;
    this.playback.setFrame(k);
    this._frameShown(true);
  }

  play() {
    if (!this.playback || this.frameCount < 2) return;
    this._clock.getDelta(); // the first step counts from now, not from the last frame drawn
    this.playback.play(this.speed);
    this._emit();
  }

  pause() { this.setFrame(this.frame); }

  setSpeed(s) { this.speed = Number(s) || 1; this.playback?.setSpeed(this.speed); this._emit(); }

  /** After the mixer moved: what follows the frame (colours, points, marker) follows it. */
  _frameShown(changed) {
    if (changed) {
      this._updateQualityColours();
      this._updatePoints();
    }
    this.marker.update(this.mesh);
    this.requestRender();
    if (changed || !this.playing) this._emit();
  }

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

  /** Pick the surface point under normalised canvas coordinates (0..1, 0..1);
   * returns its position (world) or null where there is no surface. */
  pickAt(x, y) {
    if (!this.mesh) return null;
    const ray = new THREE.Raycaster();
    ray.setFromCamera(new THREE.Vector2(2 * x - 1, 1 - 2 * y), this.camera);
    const hit = ray.intersectObject(this.mesh, false)[0];
    if (!hit || !hit.face) return null;
    this.marker.follow(this.mesh, hit, this.frameCount, this.sceneSize || 1);
    this.requestRender();
    this._emit();
    return this.pickedPosition();
  }

  clearPick() { this.marker.unpick(); this.requestRender(); this._emit(); }

  /** The picked point's position (world) in the frame shown, or null. */
  pickedPosition() { return this.marker.position(); }

  // ---- drawing ---------------------------------------------------------------

  _loop() {
    this._raf = requestAnimationFrame(this._loop);
    const dt = Math.min(this._clock.getDelta(), 0.25);
    if (this.playing) this._frameShown(this.playback.advance(dt));
    if (this.dirty) this.renderNow();
  }

  /** Draw now (synchronously); the tests read pixels right after. */
  renderNow() {
    this.dirty = false;
    this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    cancelAnimationFrame(this._raf);
    this.playback?.dispose();
    this._resize.disconnect();
    this.controls.dispose();
    this.renderer.dispose();
    this.canvas.remove();
    this.listeners.clear();
  }
}
