// Small 4x4 matrix helpers (column-major Float32Array(16), as WebXR uses).

export function multiply(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
  }
  return out;
}

export function translation(x, y, z) {
  const m = new Float32Array(16);
  m[0] = m[5] = m[10] = m[15] = 1;
  m[12] = x; m[13] = y; m[14] = z;
  return m;
}

// Round to d decimals (keeps uploads compact: 4 decimals of a metre = 0.1 mm).
export function round(v, d) {
  const f = 10 ** d;
  return Math.round(v * f) / f;
}

export function pose(transform, dp = 4, dq = 5) {
  const p = transform.position, q = transform.orientation;
  return { p: [round(p.x, dp), round(p.y, dp), round(p.z, dp)],
           q: [round(q.x, dq), round(q.y, dq), round(q.z, dq), round(q.w, dq)] };
}
