// Readers of a job's result files for the viewer (layouts in docs/CONTRACTS.md):
// the input point clouds (input.npz) and the quality report (quality.npz).

/** input.npz (points_k (N_k, 3) per frame, or points (T, N, 3)) -> Array of Float32Array (N_k * 3). */
export function pointCloudsOf(npz) {
  const clouds = [];
  for (let k = 0; npz.has(`points_${k}`); k++) clouds.push(Float32Array.from(npz.get(`points_${k}`).data));
  if (!clouds.length && npz.has("points")) {
    const { data, shape } = npz.get("points");
    for (let k = 0; k < shape[0]; k++) clouds.push(Float32Array.from(data.subarray(k * shape[1] * 3, (k + 1) * shape[1] * 3)));
  }
  return clouds;
}

/** quality.npz and the job's weak frames (job.quality.weak_frames) -> the argument of
 * Viewer.setQuality: strain {data, shape [T, P, R, R]}, frameStrain (T,), the check and
 * poor thresholds (3 decimals), and each weak frame with its strain and verdict. */
export function qualityOf(npz, weakFrames) {
  const frameStrain = npz.get("frame_strain").data;
  const check = Number(npz.get("frame_check").data[0]);
  const poor = Number(npz.get("frame_poor").data[0]);
  const frames = weakFrames.map((frame) => ({
    frame, strain: frameStrain[frame], verdict: frameStrain[frame] >= poor ? "poor" : "check" }));
  return { strain: npz.get("strain"), frameStrain, check: +check.toFixed(3), poor: +poor.toFixed(3), frames };
}
