// Frame playback of an animated GLB through three.js's AnimationMixer on the
// file's own clip. solver.gltf writes one clip ("frames") with one channel on
// the mesh's morph weights: key k at time k / fps is one-hot on morph target k
// (STEP: T + 1 keys, the last repeating frame T - 1; LINEAR: T keys).

import * as THREE from "three";

/** Frame rate of a GLB without a clip of its own (solver.gltf's default). */
const DEFAULT_FPS = 10;

/** The weights track of a clip that drives `mesh`'s morph targets, or null. */
function weightsTrack(clip, mesh) {
  const names = [mesh.name, mesh.uuid].filter(Boolean);
  const tracks = clip.tracks.filter((t) => t.name.endsWith(".morphTargetInfluences"));
  return tracks.find((t) => names.includes(t.name.slice(0, -".morphTargetInfluences".length))) ?? tracks[0] ?? null;
}

/** A STEP clip like solver.gltf's for a morph-target mesh whose file has none:
 * key k at k / fps one-hot on target k, one extra key closing the last frame. */
function stepClip(mesh, frames) {
  const times = Float32Array.from({ length: frames + 1 }, (_, k) => k / DEFAULT_FPS);
  const values = new Float32Array((frames + 1) * frames);
  for (let k = 0; k <= frames; k++) values[k * frames + Math.min(k, frames - 1)] = 1;
  const track = new THREE.NumberKeyframeTrack(`${mesh.uuid}.morphTargetInfluences`, times, values,
    THREE.InterpolateDiscrete);
  return new THREE.AnimationClip("frames", -1, [track]);
}

/** Plays the frames of `mesh` (T morph targets, T >= 1) under `root`. A mesh
 * without morph targets is one still frame: no mixer, nothing to play. */
export class Playback {
  /** root: the GLB's scene; mesh: the mesh whose morph targets are the frames;
   * animations: the GLB's clips (gltf.animations). */
  constructor(root, mesh, animations = []) {
    const targets = mesh.geometry.morphAttributes.position?.length ?? 0;
    this.frameCount = Math.max(1, targets);
    this.frame = 0;
    this.fps = DEFAULT_FPS;
    this.mixer = null;
    this.action = null;
    this.frameTimes = [0]; // clip time (s) of frame k's key
    if (!targets) return;
    let clip = null, track = null;
    for (const c of animations) if ((track = weightsTrack(c, mesh))) { clip = c; break; }
    if (!track || track.times.length < this.frameCount) {
      clip = stepClip(mesh, this.frameCount);
      track = clip.tracks[0];
    }
    // The keys' own times (float32 in the file): setting the mixer to exactly
    // one of them shows exactly that frame, with no blend of its neighbours.
    this.frameTimes = Array.from(track.times.subarray(0, this.frameCount));
    const t = track.times;
    if (t.length > 1 && t[t.length - 1] > t[0]) this.fps = (t.length - 1) / (t[t.length - 1] - t[0]);
    this.mixer = new THREE.AnimationMixer(root);
    this.action = this.mixer.clipAction(clip, root);
    this.action.setLoop(THREE.LoopRepeat, Infinity);
    this.action.paused = true;
    this.action.play();
    this.setFrame(0);
  }

  get playing() { return Boolean(this.action && !this.action.paused); }

  /** Show frame k (an integer, wrapped into 0..T-1) and stop there. */
  setFrame(k) {
    const T = this.frameCount;
    k = ((Math.round(Number(k)) % T) + T) % T;
    this.frame = k;
    if (!this.action) return;
    this.action.paused = true;
    this.action.time = this.frameTimes[k];
    this.mixer.update(0);
  }

  /** Start playing from the frame shown; `speed` scales the clip's own rate. */
  play(speed = 1) {
    if (!this.action || this.frameCount < 2) return;
    this.mixer.timeScale = speed;
    this.action.paused = false;
  }

  /** Stop on the frame shown. */
  pause() { this.setFrame(this.frame); }

  setSpeed(speed) { if (this.mixer) this.mixer.timeScale = speed; }

  /** Advance by dt seconds of wall time while playing; returns whether the frame shown changed. */
  advance(dt) {
    if (!this.playing) return false;
    this.mixer.update(dt);
    const k = this._frameAt(this.action.time);
    const changed = k !== this.frame;
    this.frame = k;
    return changed;
  }

  /** The frame whose key is the last at or before clip time t (s). */
  _frameAt(t) {
    const times = this.frameTimes;
    let lo = 0, hi = times.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (times[mid] <= t) lo = mid; else hi = mid - 1;
    }
    return lo;
  }

  dispose() {
    if (!this.mixer) return;
    this.mixer.stopAllAction();
    this.mixer.uncacheRoot(this.mixer.getRoot());
  }
}
