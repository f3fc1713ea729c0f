// The viewer's display modes: the materials and per-vertex colours of the
// surface (checkerboard texture, patch, UV position, seam strain), read from
// the GLB's attributes and extras (layout in solver/gltf.py).

import * as THREE from "three";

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

/** A distinct colour for patch p (golden-angle hues). Returns [r, g, b] in 0..1. */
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

/** The materials and colour attributes of every display mode for `mesh`.
 * Returns {materials: mode -> Material, attributes: mode -> BufferAttribute (n, 3)
 * for the coloured modes, patchIds: Float32Array (n,), rawUv: attribute (n, 2) or
 * null, patchCount, meta: the file's extras (mesh.userData.tcsr)}. */
export function surfaceColours(mesh) {
  const g = mesh.geometry;
  const original = Array.isArray(mesh.material) ? mesh.material[0] : mesh.material;
  const textured = original.clone();
  textured.vertexColors = false;
  textured.side = THREE.DoubleSide;
  if (!textured.map) textured.color = new THREE.Color(0xbbbbbb);
  const coloured = new THREE.MeshStandardMaterial({
    vertexColors: true, side: THREE.DoubleSide, roughness: 0.7, metalness: 0.0,
  });
  const materials = { texture: textured, patch: coloured, correspondence: coloured, quality: coloured };

  const n = g.attributes.position.count;
  const meta = mesh.userData?.tcsr || {};
  // solver.gltf: _PATCH (patch index) -> attributes._patch; TEXCOORD_1 (raw u, v) -> uv1.
  const patchAttr = g.attributes._patch ?? findAttribute(g, ["patch"]);
  const rawUv = g.attributes.uv1 ?? findAttribute(g, ["rawuv", "_uv"], ["uv"]) ?? g.attributes.uv ?? null;
  const vertexColour = g.attributes.color ?? null;
  const patchIds = new Float32Array(n);
  let maxId = 0;
  if (patchAttr) for (let i = 0; i < n; i++) { patchIds[i] = patchAttr.getX(i); maxId = Math.max(maxId, patchIds[i]); }
  const patchCount = Number(meta.patches) || (patchAttr ? maxId + 1 : 1);
  // Patch colours: the texture tiles' colours (sRGB) from the file's extras where given.
  const palette = [];
  for (let p = 0; p < patchCount; p++) {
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
    const w = patchAttr ? (patchIds[i] + 0.5) / patchCount : 0.5;
    c.setRGB(u, v, 0.15 + 0.85 * w, THREE.SRGBColorSpace);
    corrCols.set([c.r, c.g, c.b], 3 * i);
  }
  const attributes = {
    patch: new THREE.BufferAttribute(patchCols, 3),
    correspondence: new THREE.BufferAttribute(corrCols, 3),
    quality: new THREE.BufferAttribute(new Float32Array(n * 3).fill(0.7), 3),
  };
  return { materials, attributes, patchIds, rawUv, patchCount, meta };
}

/** Each vertex's index into one frame of the strain grid (P, R, R), from its patch
 * and raw (u, v); -1 where the patch is outside the grid. Returns Int32Array (n,). */
export function qualityIndex(strainShape, patchIds, rawUv) {
  const [, P, R] = strainShape;
  const index = new Int32Array(patchIds.length);
  for (let i = 0; i < patchIds.length; i++) {
    const p = Math.round(patchIds[i]);
    const iu = rawUv ? Math.round(rawUv.getX(i) * (R - 1)) : 0;
    const iv = rawUv ? Math.round(rawUv.getY(i) * (R - 1)) : 0;
    index[i] = p < P ? (p * R + iu) * R + iv : -1;
  }
  return index;
}
