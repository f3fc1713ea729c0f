// Loads a GLB with three.js's GLTFLoader in node (no rendering; the texture
// cannot be decoded without a DOM and is reported by the loader, not fatal)
// and plays its first animation with an AnimationMixer.
// Usage: node three_check.mjs THREE_PACKAGE_DIR FILE.glb [TIME ...]
// Prints JSON: the mesh's morph target count, userData, attributes, the clip's
// duration and tracks, and for each TIME the morphTargetInfluences after
// mixer.setTime(TIME).
import { readFileSync } from "node:fs";
import { join } from "node:path";
import { pathToFileURL } from "node:url";

const [threeDir, file, ...timeArgs] = process.argv.slice(2);
const THREE = await import(pathToFileURL(join(threeDir, "build", "three.module.js")).href);
const { GLTFLoader } = await import(
  pathToFileURL(join(threeDir, "examples", "jsm", "loaders", "GLTFLoader.js")).href);

// node has no DOM: give the loader `self` (for URL.createObjectURL); decoding the
// image then fails inside the loader, which reports it and goes on untextured.
globalThis.self = globalThis;
console.error = () => {};
const data = readFileSync(file);
const buffer = data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength);
const gltf = await new Promise((resolve, reject) =>
  new GLTFLoader().parse(buffer, "", resolve, reject));

const meshes = [];
gltf.scene.traverse((o) => { if (o.isMesh) meshes.push(o); });
const mesh = meshes[0];
const out = {
  meshCount: meshes.length,
  vertexCount: mesh.geometry.attributes.position.count,
  attributes: Object.keys(mesh.geometry.attributes).sort(),
  morphPositionCount: (mesh.geometry.morphAttributes.position || []).length,
  morphNormalCount: (mesh.geometry.morphAttributes.normal || []).length,
  morphTargetsRelative: mesh.geometry.morphTargetsRelative,
  influences: mesh.morphTargetInfluences ? Array.from(mesh.morphTargetInfluences) : null,
  dictionarySize: mesh.morphTargetDictionary ? Object.keys(mesh.morphTargetDictionary).length : 0,
  userData: mesh.userData,
  doubleSided: mesh.material.side === THREE.DoubleSide,
  animations: gltf.animations.map((clip) => ({
    name: clip.name,
    duration: clip.duration,
    tracks: clip.tracks.map((t) => ({ name: t.name, keys: t.times.length,
      values: t.values.length, discrete: t.getInterpolation() === THREE.InterpolateDiscrete })),
  })),
  played: [],
};
if (gltf.animations.length > 0) {
  const mixer = new THREE.AnimationMixer(gltf.scene);
  mixer.clipAction(gltf.animations[0]).play();
  for (const arg of timeArgs) {
    mixer.setTime(Number(arg));
    out.played.push({ time: Number(arg), influences: Array.from(mesh.morphTargetInfluences) });
  }
}
process.stdout.write(JSON.stringify(out));
