// The capture page: WebXR hands/head/body + microphone -> chunked uploads.
//
// Flow: "Allow microphone" (getUserMedia, before any immersive session) ->
// "Enter immersive capture" (immersive-ar, else immersive-vr, with
// 'hand-tracking' required and 'body-tracking' / 'local-floor' optional) ->
// pinch or trigger ('select') starts a take, a pinch held >= 0.8 s stops it
// -> the take is finished on the server and the review panel opens.
// Frame format: see cospeech/capture/session.py.

import { AudioCapture } from './audio.js';
import { Hud } from './hud.js';
import { Review, formatTime } from './review.js';
import { Uploader } from './uploader.js';
import { pose, round } from './xrmath.js';

export const HAND_JOINTS = ['wrist',
  'thumb-metacarpal', 'thumb-phalanx-proximal', 'thumb-phalanx-distal', 'thumb-tip',
  ...['index', 'middle', 'ring', 'pinky'].flatMap((f) => ['metacarpal', 'phalanx-proximal',
    'phalanx-intermediate', 'phalanx-distal', 'tip'].map((j) => `${f}-finger-${j}`))];
export const BODY_JOINTS = ['hips', 'spine-lower', 'spine-middle', 'spine-upper', 'chest', 'neck', 'head',
  ...['left', 'right'].flatMap((s) => ['shoulder', 'scapula', 'arm-upper', 'arm-lower',
    'hand-wrist-twist', 'hand-wrist'].map((j) => `${s}-${j}`))];
export const ENROLL_SECONDS = 10;       // tracked motion needed for enrollment (paper: 9.6 s)
const MOTION_CHUNK_SECONDS = 1.0;       // motion is uploaded about once a second
const STOP_HOLD_MS = 800;               // a pinch held this long stops the take
const COVERAGE_BIN_S = 0.5;
const PAGE_VERSION = 1;

const $ = (id) => document.getElementById(id);
const S = { token: '', mode: null, xr: null, ref: null, refType: null, features: [], layer: null,
            hud: null, audio: new AudioCapture(), take: null, up: null, selectAt: 0, hint: '',
            lastUi: 0, review: null, track: {} };

function log(msg) {
  const line = `${new Date().toISOString().slice(11, 19)} ${msg}`;
  $('log').textContent = `${line}\n${$('log').textContent}`.slice(0, 6000);
  console.log(`[capture] ${msg}`);
}

async function init() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    S.token = decodeURIComponent(m[1]);
    sessionStorage.setItem('cospeech-token', S.token);
    history.replaceState(null, '', location.pathname + location.search);
  } else {
    S.token = sessionStorage.getItem('cospeech-token') || '';
  }
  $('token').value = S.token;
  let timer = null;
  $('token').addEventListener('input', () => {
    S.token = $('token').value.trim();
    sessionStorage.setItem('cospeech-token', S.token);
    clearTimeout(timer);
    timer = setTimeout(checkToken, 400);
  });
  checkToken();
  $('mic-btn').addEventListener('click', startMic);
  $('xr-btn').addEventListener('click', enterXR);
  $('stop-btn').addEventListener('click', () => stopTake('stop button'));
  $('again-btn').addEventListener('click', () => { $('review').hidden = true; $('xr-btn').disabled = !S.mode; });
  S.review = new Review(log);
  if (!navigator.xr) {
    $('xr-status').textContent = 'WebXR is not available here: open this page in the Quest browser (HTTPS or localhost).';
    return;
  }
  for (const mode of ['immersive-ar', 'immersive-vr']) {
    if (await navigator.xr.isSessionSupported(mode).catch(() => false)) { S.mode = mode; break; }
  }
  $('xr-status').textContent = S.mode ? `${S.mode} available — allow the microphone first` : 'no immersive session is supported on this device';
}

async function checkToken() {
  const el = $('token-status');
  if (!S.token) { el.textContent = 'paste the token printed by cospeech capture serve'; return; }
  try {
    const r = await fetch('api/sessions', { headers: { Authorization: `Bearer ${S.token}` }, cache: 'no-store' });
    el.textContent = r.status === 200 ? 'token accepted' : r.status === 401 ? 'token refused by the server' : `server answered ${r.status}`;
  } catch (e) {
    el.textContent = `server unreachable: ${e.message}`;
  }
}

async function startMic() {
  $('mic-btn').disabled = true;
  try {
    const info = await S.audio.start();
    $('mic-status').textContent = `microphone on (${info.sampleRate} Hz, ${info.method})`;
    $('xr-btn').disabled = !S.mode;
    log(`microphone ready at ${info.sampleRate} Hz`);
  } catch (e) {
    $('mic-btn').disabled = false;
    $('mic-status').textContent = `microphone unavailable: ${e.message}`;
    log(`microphone failed: ${e.name}: ${e.message}`);
  }
}

async function enterXR() {
  if (!S.audio.running) { log('allow the microphone first'); return; }
  if (!S.token) { log('enter the API token first (it is printed by cospeech capture serve)'); return; }
  $('xr-btn').disabled = true;
  let session;
  try {
    session = await navigator.xr.requestSession(S.mode, {
      requiredFeatures: ['hand-tracking'], optionalFeatures: ['local-floor', 'body-tracking'] });
  } catch (e) {
    $('xr-btn').disabled = false;
    $('xr-status').textContent = `could not start ${S.mode}: ${e.message}`;
    log(`requestSession failed: ${e.name}: ${e.message}`);
    return;
  }
  S.xr = session;
  S.features = session.enabledFeatures ? Array.from(session.enabledFeatures) : ['hand-tracking'];
  try {
    S.ref = await session.requestReferenceSpace('local-floor');
    S.refType = 'local-floor';
  } catch (e) {
    S.ref = await session.requestReferenceSpace('local');
    S.refType = 'local';
  }
  try {
    const canvas = document.createElement('canvas');
    const gl = canvas.getContext('webgl2', { xrCompatible: true }) || canvas.getContext('webgl', { xrCompatible: true });
    if (gl.makeXRCompatible) await gl.makeXRCompatible();
    S.layer = new XRWebGLLayer(session, gl);
    session.updateRenderState({ baseLayer: S.layer });
    S.hud = new Hud(gl, S.mode === 'immersive-ar');
  } catch (e) {
    S.hud = null;
    log(`no in-headset panel (WebGL: ${e.message})`);
  }
  session.addEventListener('selectstart', () => { S.selectAt = performance.now(); });
  session.addEventListener('select', onSelect);
  session.addEventListener('selectend', onSelectEnd);
  session.addEventListener('end', () => {
    S.xr = null;
    if (S.take && S.take.recording) stopTake('immersive session ended');
    $('xr-status').textContent = 'immersive session ended';
  });
  $('xr-status').textContent = `in ${S.mode} (${S.refType}); features: ${S.features.join(', ')}`;
  log(`immersive session started: ${S.features.join(', ')}`);
  S.hint = 'pinch to start recording';
  session.requestAnimationFrame(onFrame);
}

function onSelect() {
  if (!S.take) startTake();  // while a take is saving, select does nothing
}

function onSelectEnd() {
  const t = S.take;
  if (!t || !t.recording || S.selectAt < t.startedAt) return;
  if (performance.now() - S.selectAt >= STOP_HOLD_MS) stopTake('long pinch');
  else S.hint = 'hold the pinch ~1 s to stop';
}

function startTake() {
  const epoch = performance.now();
  const clock = S.audio.beginTake(epoch);
  const body = S.features.includes('body-tracking') ? BODY_JOINTS : [];
  const t = { epoch, startedAt: epoch, recording: true, lastT: -1, lines: [], motionN: 0,
              audioN: 0, chunkT: 0, tracked: 0, frames: 0, coverage: [], body, cueShown: false };
  S.take = t;
  S.up = new Uploader(() => S.token, updateUi);
  S.audio.onChunk = (buf) => S.up.enqueue('audio', t.audioN++, buf);
  const speaker = $('speaker').value.trim().replace(/[^A-Za-z0-9_.-]+/g, '_').replace(/^[_.-]+/, '').slice(0, 64);
  const meta = { user_agent: navigator.userAgent, session_mode: S.mode, reference_space: S.refType,
                 features_granted: S.features, joints: { hand: HAND_JOINTS, body },
                 audio: { sample_rate: S.audio.sampleRate }, clock,
                 client: { page_version: PAGE_VERSION, frame_rate: S.xr && S.xr.frameRate ? S.xr.frameRate : null } };
  if (speaker) meta.speaker = speaker;
  S.up.create(meta).then((id) => log(`take ${id} created`), (e) => {
    log(`take refused: ${e.message}`);
    if (S.take !== t) return;
    t.recording = false;
    S.audio.endTake();
    S.take = null;
    S.hint = `server refused the take (${e.message})`;
    $('stop-btn').disabled = true;
    updateUi(true);
  });
  $('stop-btn').disabled = false;
  $('review').hidden = true;
  S.hint = 'pinch and hold ~1 s to stop';
  log('recording');
  updateUi(true);
}

function flushMotion() {
  const t = S.take;
  if (!t.lines.length) return;
  S.up.enqueue('motion', t.motionN++, `${t.lines.join('\n')}\n`);
  t.lines = [];
}

async function stopTake(reason) {
  const t = S.take;
  if (!t || !t.recording) return;
  t.recording = false;
  flushMotion();
  S.audio.endTake();
  $('stop-btn').disabled = true;
  S.hint = 'saving…';
  log(`stopped (${reason}) after ${t.frames} frames; uploading the rest`);
  updateUi(true);
  try {
    const summary = await S.up.finish({ motion_chunks: t.motionN, audio_chunks: t.audioN });
    log(`take ${summary.id} stored: ${summary.frames} frames, ${summary.audio_s.toFixed(1)} s audio`);
    if (S.xr) await S.xr.end().catch(() => {});
    const cov = t.coverage.map((b) => (b ? b[1] / b[0] : 0));
    S.review.show(S.up, summary, cov, COVERAGE_BIN_S);
  } catch (e) {
    log(`could not finish the take: ${e.message} (accepted chunks are safe on the server; ` +
        '`cospeech capture recover` finalises them)');
  }
  S.take = null;
  S.hint = 'pinch to start another take';
  updateUi(true);
}

function readHand(frame, hand) {
  const p = [], q = [], r = [];
  for (const name of HAND_JOINTS) {
    const space = hand.get(name);
    const jp = space ? frame.getJointPose(space, S.ref) : null;
    if (!jp) return null;
    const o = pose(jp.transform);
    p.push(o.p); q.push(o.q); r.push(round(jp.radius, 4));
  }
  return { p, q, r };
}

function readBody(frame, names) {
  if (!names.length || !frame.body) return null;
  const p = [], q = [];
  let any = false;
  for (const name of names) {
    const space = frame.body.get(name);
    const bp = space ? frame.getPose(space, S.ref) : null;
    if (bp) { const o = pose(bp.transform); p.push(o.p); q.push(o.q); any = true; } else { p.push(null); q.push(null); }
  }
  return any ? { p, q } : null;
}

function onFrame(time, frame) {
  const session = frame.session;
  session.requestAnimationFrame(onFrame);
  const viewer = frame.getViewerPose(S.ref);
  const hands = { left: null, right: null };
  for (const src of session.inputSources) {
    if (src.hand && (src.handedness === 'left' || src.handedness === 'right')) hands[src.handedness] = readHand(frame, src.hand);
  }
  if (frame.body && !S.features.includes('body-tracking')) S.features.push('body-tracking');  // UA without enabledFeatures
  const t = S.take;
  const body = t ? readBody(frame, t.body) : null;
  S.track = { head: !!viewer, left: !!hands.left, right: !!hands.right, body: !!body };
  if (t && t.recording) {
    const ts = (time - t.epoch) / 1000;
    if (ts > t.lastT && ts >= 0) {
      const rec = { t: round(ts, 6), head: viewer ? pose(viewer.transform) : null, hands };
      if (t.body.length) rec.body = body;
      t.lines.push(JSON.stringify(rec));
      const ok = viewer && hands.left && hands.right;
      if (ok && t.lastT >= 0) t.tracked += Math.min(ts - t.lastT, 0.1);
      const bin = Math.floor(ts / COVERAGE_BIN_S);
      t.coverage[bin] = t.coverage[bin] || [0, 0];
      t.coverage[bin][0] += 1; t.coverage[bin][1] += ok ? 1 : 0;
      t.lastT = ts;
      t.frames += 1;
      if (ts - t.chunkT >= MOTION_CHUNK_SECONDS) { flushMotion(); t.chunkT = ts; }
    }
  }
  updateUi(false);
  if (S.hud && S.layer) {
    S.hud.setText(hudLines(), !!(t && t.recording), !!(t && t.tracked >= ENROLL_SECONDS));
    S.hud.render(S.layer, viewer);
  }
}

function hudLines() {
  const t = S.take;
  if (!t) return ['ready', S.hint, trackingText()];
  const el = formatTime(Math.max(t.lastT, 0));
  const cue = t.tracked >= ENROLL_SECONDS ? `✓ ${ENROLL_SECONDS} s of enrollment captured`
    : `enrollment ${t.tracked.toFixed(1)} / ${ENROLL_SECONDS} s`;
  return [t.recording ? `REC ${el}` : `saving ${el}`, cue, S.hint];
}

function trackingText() {
  const k = S.track;
  const mark = (v) => (v ? '✓' : '—');
  return `head ${mark(k.head)} · left hand ${mark(k.left)} · right hand ${mark(k.right)} · body ${mark(k.body)}`;
}

function updateUi(force) {
  const now = performance.now();
  if (!force && now - S.lastUi < 100) return;
  S.lastUi = now;
  const t = S.take;
  const recording = !!(t && t.recording);
  $('rec').className = `rec ${recording ? 'recording' : 'idle'}`;
  $('rec-label').textContent = recording ? 'REC' : t ? 'saving…' : 'not recording';
  $('tracking').textContent = trackingText();
  if (t) {
    $('elapsed').textContent = formatTime(Math.max(t.lastT, 0));
    $('tracked').textContent = `${t.tracked.toFixed(1)} s`;
    const done = t.tracked >= ENROLL_SECONDS;
    $('enroll').className = `enroll${done ? ' done' : ''}`;
    $('enroll-bar').style.width = `${Math.min(100, (100 * t.tracked) / ENROLL_SECONDS)}%`;
    $('enroll-label').textContent = done ? `✓ ${ENROLL_SECONDS} s of enrollment captured — keep talking, or stop`
      : `${t.tracked.toFixed(1)} / ${ENROLL_SECONDS} s of enrollment captured`;
    if (done && !t.cueShown) { t.cueShown = true; log(`${ENROLL_SECONDS} s of enrollment captured`); }
  }
  if (S.up) {
    $('uploads').textContent = S.up.error ? 'refused' : `${S.up.sent} sent, ${S.up.pending} queued` +
      (S.up.retries ? `, ${S.up.retries} retries` : '');
  }
}

init();
