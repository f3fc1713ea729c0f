// A picked surface point followed through the frames: a red marker at its
// place in the frame shown and a line along its path over all frames. The point
// is fixed by its triangle and barycentric coordinates, so it is the same
// material point in every frame (the frames share one mesh's vertices).

import * as THREE from "three";

/** Position (mesh-local) of vertex i in frame k, from morph target k alone. */
function vertexInFrame(mesh, i, k, out) {
  const g = mesh.geometry;
  const targets = g.morphAttributes.position;
  if (!targets?.length) return out.fromBufferAttribute(g.attributes.position, i);
  out.fromBufferAttribute(targets[k], i);
  if (g.morphTargetsRelative) out.add(new THREE.Vector3().fromBufferAttribute(g.attributes.position, i));
  return out;
}

export class PointMarker {
  constructor(scene) {
    this.scene = scene;
    this.picked = null; // {a, b, c, bary: Vector3}
    this.marker = null;
    this.trajectory = null;
    this.points = null; // Array of Vector3 (world), one per frame
  }

  /** Follow the point of `mesh` that a raycast `hit` found, over `frameCount` frames;
   * size: the scene's extent (for the marker's radius). */
  follow(mesh, hit, frameCount, size) {
    const { a, b, c } = hit.face;
    const pa = mesh.getVertexPosition(a, new THREE.Vector3());
    const pb = mesh.getVertexPosition(b, new THREE.Vector3());
    const pc = mesh.getVertexPosition(c, new THREE.Vector3());
    const local = mesh.worldToLocal(hit.point.clone());
    const bary = THREE.Triangle.getBarycoord(local, pa, pb, pc, new THREE.Vector3());
    this.picked = { a, b, c, bary };
    this._build(mesh, frameCount, size);
    this.update(mesh);
  }

  _build(mesh, frameCount, size) {
    this.clear();
    this.marker = new THREE.Mesh(new THREE.SphereGeometry(size * 0.012, 16, 12),
      new THREE.MeshBasicMaterial({ color: 0xe03131, depthTest: false }));
    this.marker.renderOrder = 3;
    const pts = [];
    const { a, b, c, bary } = this.picked;
    const va = new THREE.Vector3(), vb = new THREE.Vector3(), vc = new THREE.Vector3();
    for (let k = 0; k < frameCount; k++) {
      vertexInFrame(mesh, a, k, va); vertexInFrame(mesh, b, k, vb); vertexInFrame(mesh, c, k, vc);
      const p = va.multiplyScalar(bary.x).add(vb.multiplyScalar(bary.y)).add(vc.multiplyScalar(bary.z));
      pts.push(mesh.localToWorld(p.clone()));
    }
    this.trajectory = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts),
      new THREE.LineBasicMaterial({ color: 0xe03131, depthTest: false, transparent: true, opacity: 0.6 }));
    this.trajectory.renderOrder = 3;
    this.points = pts;
    this.scene.add(this.marker, this.trajectory);
  }

  /** Move the marker to the point's place under the mesh's current morph influences. */
  update(mesh) {
    if (!this.picked || !this.marker) return;
    const { a, b, c, bary } = this.picked;
    const pa = mesh.getVertexPosition(a, new THREE.Vector3()).multiplyScalar(bary.x);
    const pb = mesh.getVertexPosition(b, new THREE.Vector3()).multiplyScalar(bary.y);
    const pc = mesh.getVertexPosition(c, new THREE.Vector3()).multiplyScalar(bary.z);
    this.marker.position.copy(mesh.localToWorld(pa.add(pb).add(pc)));
  }

  /** The point's position (world) in the frame shown, or null. */
  position() { return this.marker && this.picked ? this.marker.position.clone() : null; }

  /** Forget the point and take the marker and its path out of the scene. */
  clear() {
    for (const o of [this.marker, this.trajectory]) if (o) { this.scene.remove(o); o.geometry.dispose(); }
    this.marker = this.trajectory = null;
  }

  unpick() { this.picked = null; this.points = null; this.clear(); }
}
