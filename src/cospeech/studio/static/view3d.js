// A small self-written 3-D stick-figure view on a 2-D canvas: perspective projection, orbit and zoom.
//
// Human tracks: joint positions (T, 43, 3) in the TED frame (x = subject's left, y = down, z = back,
// skeleton units) at 15 Hz, drawn bone by bone with the skeleton's parent list.  NAO tracks: arm points
// (T, 2, 4, 3) in NAO's torso frame (x forward, y left, z up, metres): [left, right] x
// [shoulder, elbow, wrist, hand], drawn with a fixed torso and head.
// Every view shares one camera (yaw, pitch, zoom), so orbiting one orbits all.

export const camera = { yaw: -0.35, pitch: 0.12, zoom: 1.0 };
// the head circle's radius (skeleton units; the server's render.canvas.HEAD_RADIUS, set by setHeadRadius)
let HEAD_RADIUS = 0.138;
export function setHeadRadius(r) { if (r > 0) HEAD_RADIUS = r; }
const views = [];

// display coordinates: X = subject's left, Y = up, Z = back (towards the viewer at yaw 0 is -Z)
function humanPoint(p) { return [p[0], -p[1], p[2]]; }
function naoPoint(p) { return [p[1], p[2], -p[0]]; }

function project(P, view) {
  const cam = view.cam || camera;
  const cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw);
  const cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
  const x = P[0] - view.center[0], y = P[1] - view.center[1], z = P[2] - view.center[2];
  const x1 = x * cy - z * sy, z1 = x * sy + z * cy;
  const y2 = y * cp - z1 * sp, z2 = y * sp + z1 * cp;
  const d = 4.0 * view.radius;
  const s = view.scale * cam.zoom * d / (d + z2);
  // seen from the front the subject's left is on the viewer's right
  return [view.canvas.width / 2 + x1 * s, view.canvas.height / 2 - y2 * s, z2];
}

const NAO_TORSO = [[0, 0.098, 0.1], [0, -0.098, 0.1], [0, 0, 0.1], [0, 0, -0.05], [0, 0.05, -0.1], [0, -0.05, -0.1]];

export class View {
  // kind: "human" (frames of (43, 3) positions, parents) or "nao" (frames of (2, 4, 3) arm points)
  constructor(container, label, kind, parents, head) {
    this.kind = kind; this.parents = parents || []; this.head = head || [];
    this.frames = []; this.frame = 0;
    this.el = document.createElement("div");
    this.el.className = "view";
    this.canvas = document.createElement("canvas");
    this.canvas.width = 260; this.canvas.height = 300;
    this.caption = document.createElement("div");
    this.caption.textContent = label;
    this.el.append(this.canvas, this.caption);
    container.appendChild(this.el);
    this.center = [0, 0, 0]; this.radius = 1; this.scale = 100;
    views.push(this);
    attachOrbit(this.canvas);
  }

  point(p) { return this.kind === "nao" ? naoPoint(p) : humanPoint(p); }

  // append frames (a list of (43, 3) or (2, 4, 3)); fit the camera on the first ones
  add(frames) {
    const first = this.frames.length === 0;
    for (const f of frames) this.frames.push(f);
    if (first && this.frames.length) this.fit(this.frames[0]);
  }

  fit(f) {
    const pts = this.kind === "nao" ? f.flat().concat(NAO_TORSO).map(naoPoint) : f.map(humanPoint);
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const p of pts) for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); }
    this.center = lo.map((v, k) => (v + hi[k]) / 2);
    this.center[1] -= (hi[1] - lo[1]) * 0.1;
    this.radius = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-3);
    if (this.kind === "human") {  // one scale for every person (side by side), centred on the spine
      this.center = [f[0][0], -f[0][1] - 0.05, f[0][2]];
      this.radius = 1.45;
    }
    this.scale = 0.62 * Math.min(this.canvas.width, this.canvas.height) / this.radius;
  }

  draw(frame) {
    const ctx = this.canvas.getContext("2d");
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    this.drawFloor(ctx);
    if (!this.frames.length) return;
    this.frame = Math.max(0, Math.min(frame, this.frames.length - 1));
    const f = this.frames[this.frame];
    if (this.kind === "nao") this.drawNao(ctx, f); else this.drawHuman(ctx, f);
  }

  drawFloor(ctx) {
    ctx.strokeStyle = "#e3e6ec"; ctx.lineWidth = 1;
    const y = this.center[1] - this.radius * 0.55, r = this.radius * 0.6;
    for (let i = -2; i <= 2; i++) {
      const a = project([this.center[0] + i * r / 2, y, this.center[2] - r], this);
      const b = project([this.center[0] + i * r / 2, y, this.center[2] + r], this);
      const c = project([this.center[0] - r, y, this.center[2] + i * r / 2], this);
      const d = project([this.center[0] + r, y, this.center[2] + i * r / 2], this);
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.moveTo(c[0], c[1]); ctx.lineTo(d[0], d[1]); ctx.stroke();
    }
  }

  line(ctx, a, b, colour, width) {
    const p = project(this.point(a), this), q = project(this.point(b), this);
    ctx.strokeStyle = colour; ctx.lineWidth = width;
    ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
  }

  drawHuman(ctx, f) {
    const segs = [];
    for (let j = 1; j < f.length; j++) {
      const par = this.parents[j];
      if (par < 0) continue;
      const side = this.frames[0][j][0] - this.frames[0][0][0];
      const colour = side > 0.04 ? "#2d6cdf" : side < -0.04 ? "#e0662d" : "#555";
      const depth = project(humanPoint(f[j]), this)[2];
      segs.push([depth, f[par], f[j], colour, j < 10 ? 3 : 1.4]);
    }
    segs.sort((a, b) => b[0] - a[0]);  // far first
    for (const s of segs) this.line(ctx, s[1], s[2], s[3], s[4]);
    if (this.head.length) {  // a head circle around the face joints (nose, eyes, ears)
      const c = [0, 1, 2].map((k) => this.head.reduce((a, j) => a + f[j][k], 0) / this.head.length);
      const r = HEAD_RADIUS;
      const p = project(humanPoint(c), this);
      const cam = this.cam || camera;
      ctx.strokeStyle = "#555"; ctx.lineWidth = 1.5; ctx.fillStyle = "rgba(244,240,232,0.85)";
      ctx.beginPath(); ctx.arc(p[0], p[1], r * this.scale * cam.zoom, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    }
  }

  drawNao(ctx, f) {
    const T = NAO_TORSO;
    const grey = "#666";
    this.line(ctx, T[0], T[1], grey, 4); this.line(ctx, T[2], T[3], grey, 6);
    this.line(ctx, T[3], T[4], grey, 4); this.line(ctx, T[3], T[5], grey, 4);
    const head = project(naoPoint([0, 0, 0.2]), this);
    ctx.strokeStyle = grey; ctx.lineWidth = 2; ctx.beginPath();
    ctx.arc(head[0], head[1], 0.06 * this.scale * (this.cam || camera).zoom, 0, 2 * Math.PI); ctx.stroke();
    this.line(ctx, T[2], [0, 0, 0.14], grey, 3);
    const colours = ["#2d6cdf", "#e0662d"];
    for (let s = 0; s < 2; s++) {
      const arm = f[s];
      for (let k = 0; k < 3; k++) this.line(ctx, arm[k], arm[k + 1], colours[s], k === 2 ? 2 : 4);
    }
  }
}

export function clearViews(container) {
  views.length = 0;
  container.innerHTML = "";
}

export function drawAll(frame) { for (const v of views) v.draw(frame); }

export function allViews() { return views; }

let dragging = null;
function attachOrbit(canvas) {
  canvas.addEventListener("pointerdown", (e) => { dragging = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointermove", (e) => {
    if (!dragging) return;
    camera.yaw += (e.clientX - dragging[0]) * 0.01;
    camera.pitch = Math.max(-1.4, Math.min(1.4, camera.pitch + (e.clientY - dragging[1]) * 0.01));
    dragging = [e.clientX, e.clientY];
    redraw();
  });
  canvas.addEventListener("pointerup", () => { dragging = null; });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    camera.zoom = Math.max(0.3, Math.min(4, camera.zoom * (e.deltaY > 0 ? 0.9 : 1.1)));
    redraw();
  }, { passive: false });
}

function redraw() { for (const v of views) v.draw(v.frame); }

// A small looping preview (people list): frames of (43, 3) positions at `fps` Hz.
export function preview(canvas, frames, parents, fps, head) {
  const v = { canvas, kind: "human", parents, head: head || [], frames, center: [0, 0, 0], radius: 1, scale: 1, frame: 0,
    cam: { yaw: -0.4, pitch: 0.1, zoom: 1 } };
  Object.setPrototypeOf(v, View.prototype);
  if (!frames.length) return;
  v.fit(frames[0]);
  let i = 0;
  const tick = () => {
    if (!canvas.isConnected) return;
    v.draw(i % frames.length);
    i++;
    setTimeout(tick, 1000 / fps);
  };
  tick();
}
