// Reading numpy .npz archives (zip of .npy files, stored or deflated) in the browser.
// Used for the job's input.npz (points_k: (N_k, 3) float32 per frame).

const DTYPES = {
  "<f4": Float32Array, "<f8": Float64Array, "|u1": Uint8Array, "|i1": Int8Array,
  "<i2": Int16Array, "<u2": Uint16Array, "<i4": Int32Array, "<u4": Uint32Array,
  "|b1": Uint8Array, "<i8": BigInt64Array, "<u8": BigUint64Array,
};

/** Parse one .npy buffer -> { data: TypedArray, shape: number[], dtype: string }. */
export function parseNpy(buffer) {
  const bytes = new Uint8Array(buffer);
  if (bytes[0] !== 0x93 || String.fromCharCode(...bytes.slice(1, 6)) !== "NUMPY") {
    throw new Error("not a .npy array (bad magic)");
  }
  const major = bytes[6];
  const view = new DataView(buffer);
  const headerLen = major >= 2 ? view.getUint32(8, true) : view.getUint16(8, true);
  const start = major >= 2 ? 12 : 10;
  const header = new TextDecoder("latin1").decode(bytes.slice(start, start + headerLen));
  const descr = /'descr':\s*'([^']+)'/.exec(header)?.[1];
  const fortran = /'fortran_order':\s*True/.test(header);
  const shapeText = /'shape':\s*\(([^)]*)\)/.exec(header)?.[1] ?? "";
  const shape = shapeText.split(",").map((s) => s.trim()).filter(Boolean).map(Number);
  const Ctor = DTYPES[descr];
  if (!Ctor) throw new Error(`unsupported .npy dtype ${descr}`);
  if (fortran && shape.length > 1) throw new Error("Fortran-ordered .npy arrays are not supported");
  const offset = start + headerLen;
  const count = shape.reduce((a, b) => a * b, 1);
  const copy = buffer.slice(offset, offset + count * Ctor.BYTES_PER_ELEMENT);
  return { data: new Ctor(copy), shape, dtype: descr };
}

async function inflateRaw(data) {
  const stream = new Blob([data]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
  return new Response(stream).arrayBuffer();
}

/** Parse an .npz (zip) -> Map name (without .npy) -> parsed array. */
export async function parseNpz(buffer) {
  const view = new DataView(buffer);
  // End of central directory: scan backwards for its signature.
  let eocd = -1;
  for (let i = buffer.byteLength - 22; i >= Math.max(0, buffer.byteLength - 65557); i--) {
    if (view.getUint32(i, true) === 0x06054b50) { eocd = i; break; }
  }
  if (eocd < 0) throw new Error("not an .npz archive (no zip directory)");
  let count = view.getUint16(eocd + 10, true);
  let cdOffset = view.getUint32(eocd + 16, true);
  if (cdOffset === 0xffffffff || count === 0xffff) {
    // zip64: locator just before the EOCD points at the zip64 EOCD record
    const z64 = Number(view.getBigUint64(eocd - 20 + 8, true));
    count = Number(view.getBigUint64(z64 + 32, true));
    cdOffset = Number(view.getBigUint64(z64 + 48, true));
  }
  const out = new Map();
  let p = cdOffset;
  for (let n = 0; n < count; n++) {
    if (view.getUint32(p, true) !== 0x02014b50) throw new Error("corrupt .npz directory");
    const method = view.getUint16(p + 10, true);
    let csize = view.getUint32(p + 20, true);
    const nameLen = view.getUint16(p + 28, true);
    const extraLen = view.getUint16(p + 30, true);
    const commentLen = view.getUint16(p + 32, true);
    let local = view.getUint32(p + 42, true);
    const name = new TextDecoder().decode(new Uint8Array(buffer, p + 46, nameLen));
    // zip64 extra field (numpy writes it for large members)
    let e = p + 46 + nameLen;
    const eEnd = e + extraLen;
    while (e + 4 <= eEnd) {
      const id = view.getUint16(e, true);
      const size = view.getUint16(e + 2, true);
      if (id === 0x0001) {
        let q = e + 4;
        if (view.getUint32(p + 24, true) === 0xffffffff) q += 8;
        if (csize === 0xffffffff) { csize = Number(view.getBigUint64(q, true)); q += 8; }
        if (local === 0xffffffff) local = Number(view.getBigUint64(q, true));
      }
      e += 4 + size;
    }
    p = eEnd + commentLen;
    const lNameLen = view.getUint16(local + 26, true);
    const lExtraLen = view.getUint16(local + 28, true);
    const dataStart = local + 30 + lNameLen + lExtraLen;
    const raw = new Uint8Array(buffer, dataStart, csize);
    let arr;
    if (method === 0) arr = raw.slice().buffer;
    else if (method === 8) arr = await inflateRaw(raw);
    else throw new Error(`unsupported zip compression ${method} in ${name}`);
    out.set(name.replace(/\.npy$/, ""), parseNpy(arr));
  }
  return out;
}
