// WebXR test double for headless Chromium (injected before the page loads).
//
// Replays known poses: window.__XR_TEST_DATA = {rate, frames: [...], grantBody,
// bodyNames} where frames use the capture session format (head, hands.left/right
// with 25 joints, body).  Poses are interpolated linearly in time from the moment
// the immersive session starts (window.__xrTest.start, performance.now() ms).
// window.__xrTest.pinch(handedness, holdMs) plays selectstart/select/selectend.
(() => {
  const DATA = window.__XR_TEST_DATA;
  const HAND = ['wrist', 'thumb-metacarpal', 'thumb-phalanx-proximal', 'thumb-phalanx-distal', 'thumb-tip',
    ...['index', 'middle', 'ring', 'pinky'].flatMap((f) => ['metacarpal', 'phalanx-proximal',
      'phalanx-intermediate', 'phalanx-distal', 'tip'].map((j) => `${f}-finger-${j}`))];

  function matrixOf(p, q) {
    const [x, y, z, w] = q;
    return new Float32Array([
      1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w), 0,
      2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w), 0,
      2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y), 0,
      p[0], p[1], p[2], 1]);
  }
  function rotate(q, v) {  // rotate v by unit quaternion q
    const m = matrixOf([0, 0, 0], q);
    return [m[0] * v[0] + m[4] * v[1] + m[8] * v[2], m[1] * v[0] + m[5] * v[1] + m[9] * v[2],
            m[2] * v[0] + m[6] * v[1] + m[10] * v[2]];
  }
  class RigidTransform {
    constructor(p, q) {
      this.position = { x: p[0], y: p[1], z: p[2], w: 1 };
      this.orientation = { x: q[0], y: q[1], z: q[2], w: q[3] };
      this.matrix = matrixOf(p, q);
      this._p = p; this._q = q;
    }
    get inverse() {
      const qi = [-this._q[0], -this._q[1], -this._q[2], this._q[3]];
      const pi = rotate(qi, this._p).map((v) => -v);
      return new RigidTransform(pi, qi);
    }
  }
  const lerp = (a, b, w) => a.map((v, i) => v + (b[i] - v) * w);
  const nlerp = (a, b, w) => {
    const d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    const bb = d < 0 ? b.map((v) => -v) : b;
    const q = lerp(a, bb, w);
    const n = Math.hypot(...q);
    return q.map((v) => v / n);
  };
  function sample(tMs) {  // interpolated record at test time tMs
    const s = Math.max(0, (tMs - window.__xrTest.start) / 1000) * DATA.rate;
    const i = Math.min(Math.floor(s), DATA.frames.length - 1);
    const j = Math.min(i + 1, DATA.frames.length - 1);
    const w = Math.min(s - i, 1);
    const A = DATA.frames[i], B = DATA.frames[j];
    const pose = (a, b) => (a && b ? { p: lerp(a.p, b.p, w), q: nlerp(a.q, b.q, w) } : a || null);
    const hand = (a, b) => (a && b ? { p: a.p.map((v, k) => lerp(v, b.p[k], w)),
      q: a.q.map((v, k) => nlerp(v, b.q[k], w)), r: a.r } : null);
    const out = { head: pose(A.head, B.head), left: hand(A.hands.left, B.hands.left),
                  right: hand(A.hands.right, B.hands.right), body: null };
    if (A.body && B.body) out.body = { p: A.body.p.map((v, k) => lerp(v, B.body.p[k], w)), q: A.body.q };
    return out;
  }
  const perspective = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1.0002, -1, 0, 0, -0.020002, 0]);

  class FakeFrame {
    constructor(session, time) {
      this.session = session;
      this.s = sample(time);
      if (session.enabledFeatures.includes('body-tracking') && this.s.body) {
        const m = new Map();
        DATA.bodyNames.forEach((n, k) => m.set(n, { bodyJoint: n, k }));
        this.body = m;
      }
    }
    getViewerPose() {
      const h = this.s.head;
      if (!h) return null;
      const transform = new RigidTransform(h.p, h.q);
      const views = ['left', 'right'].map((eye, k) => ({
        eye, projectionMatrix: perspective,
        transform: new RigidTransform(rotate(h.q, [k ? 0.032 : -0.032, 0, 0]).map((v, i) => v + h.p[i]), h.q) }));
      return { transform, views, emulatedPosition: false };
    }
    getJointPose(space) {
      const h = this.s[space.handedness];
      if (!h) return null;
      return { transform: new RigidTransform(h.p[space.k], h.q[space.k]), radius: h.r[space.k] };
    }
    getPose(space) {
      if (!this.s.body || !('bodyJoint' in space)) return null;
      const p = this.s.body.p[space.k];
      return p ? { transform: new RigidTransform(p, this.s.body.q[space.k]) } : null;
    }
  }

  function makeHand(handedness) {
    const m = new Map();
    HAND.forEach((n, k) => m.set(n, { jointName: n, handedness, k }));
    return m;
  }

  class FakeSession extends EventTarget {
    constructor(mode, features) {
      super();
      this.mode = mode;
      this.enabledFeatures = features;
      this.renderState = { baseLayer: null };
      this.frameRate = 60;
      this.inputSources = ['left', 'right'].map((h) => ({ handedness: h, targetRayMode: 'tracked-pointer',
        profiles: ['generic-hand'], hand: makeHand(h), targetRaySpace: {} }));
      this.ended = false;
    }
    requestReferenceSpace(type) {
      return ['local-floor', 'local', 'viewer'].includes(type) ? Promise.resolve({ type })
        : Promise.reject(new DOMException('unsupported', 'NotSupportedError'));
    }
    updateRenderState(s) { Object.assign(this.renderState, s); }
    requestAnimationFrame(cb) {
      return window.requestAnimationFrame((ts) => { if (!this.ended) cb(ts, new FakeFrame(this, ts)); });
    }
    cancelAnimationFrame(id) { window.cancelAnimationFrame(id); }
    end() {
      if (this.ended) return Promise.resolve();
      this.ended = true;
      window.__xrTest.ended = true;
      this.dispatchEvent(new Event('end'));
      return Promise.resolve();
    }
  }

  const xr = {
    isSessionSupported: (mode) => Promise.resolve(mode === 'immersive-ar' || mode === 'immersive-vr'),
    requestSession(mode, init = {}) {
      if (!navigator.userActivation.isActive) {
        return Promise.reject(new DOMException('requestSession needs a user gesture', 'SecurityError'));
      }
      const supported = ['hand-tracking', 'local-floor', 'local', 'viewer'].concat(DATA.grantBody ? ['body-tracking'] : []);
      const req = init.requiredFeatures || [];
      if (!req.every((f) => supported.includes(f))) return Promise.reject(new DOMException('feature', 'NotSupportedError'));
      const granted = ['viewer', 'local', ...req, ...(init.optionalFeatures || []).filter((f) => supported.includes(f))];
      window.__xrTest.start = performance.now();
      window.__xrTest.session = new FakeSession(mode, [...new Set(granted)]);
      window.__xrTest.micBeforeSession = window.__xrTest.micGranted === true;
      return Promise.resolve(window.__xrTest.session);
    },
  };
  Object.defineProperty(navigator, 'xr', { value: xr, configurable: true });
  window.XRWebGLLayer = class {
    constructor(session, gl) {
      this.framebuffer = null;
      this.framebufferWidth = gl.drawingBufferWidth;
      this.framebufferHeight = gl.drawingBufferHeight;
    }
    getViewport(view) {
      const w = this.framebufferWidth / 2;
      return { x: view.eye === 'left' ? 0 : w, y: 0, width: w, height: this.framebufferHeight };
    }
  };
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (C) C.prototype.makeXRCompatible = () => Promise.resolve();
  }
  const gum = navigator.mediaDevices.getUserMedia.bind(navigator.mediaDevices);
  navigator.mediaDevices.getUserMedia = async (c) => {
    const s = await gum(c);
    window.__xrTest.micGranted = true;
    return s;
  };
  window.__xrTest = {
    start: null, session: null, ended: false, micGranted: false,
    async pinch(handedness, holdMs) {
      const s = window.__xrTest.session;
      const src = s.inputSources.find((x) => x.handedness === handedness);
      const fire = (type) => { const e = new Event(type); e.inputSource = src; s.dispatchEvent(e); };
      fire('selectstart');
      await new Promise((r) => setTimeout(r, holdMs));
      fire('select');
      fire('selectend');
    },
  };
})();
