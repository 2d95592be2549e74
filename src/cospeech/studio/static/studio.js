// The studio page: speech, generation (window by window over server-sent events), the synced 3-D
// views, exports, the robot and the Compare tab.  Motion is 15 Hz; audio plays from the server's WAV.

import { api, ApiError, blob, download, events, status, takeToken, upload } from "./api.js";
import { drawRobot } from "./charts.js";
import { initCompare } from "./compare.js";
import { MicRecorder } from "./mic.js";
import { initPeople, people } from "./people.js";
import { View, camera, clearViews, drawAll, setHeadRadius } from "./view3d.js";

const $ = (id) => document.getElementById(id);
const FPS = 15;
let info = null;
let speech = null;       // {id, seconds, source, ...}
let result = null;       // the loaded result (tracks with positions, nao angles and arm points)
let naoView = null;
let playing = false;
// what the browser test reads
const T = window.__studio = { events: [], firstWindowMs: null, genClick: null, result: null, windows: 0, camera };

async function main() {
  takeToken();
  try {
    info = await api("GET", "info");
    setHeadRadius(info.head_radius);
    $("token-status").textContent = "token accepted";
  } catch (e) {
    $("token-status").textContent = e.status === 401 ? "token refused: open the URL cospeech studio printed" : e.message;
    document.querySelectorAll("main button").forEach((b) => { b.disabled = true; });
    return;
  }
  $("tab-studio").onclick = () => tab("studio");
  $("tab-compare").onclick = () => tab("compare");
  $("gs").value = info.g_s; $("ga").value = info.g_a; $("steps").value = info.steps;
  $("sampler").innerHTML = info.samplers.map((s) => `<option${s === info.sampler ? " selected" : ""}>${s}</option>`).join("");
  $("sampler").onchange = () => { $("steps").value = { ddpm: 500, ddim: 15, dpm_solver_pp: 10, dpm_solver_pp_sde: 15, distilled: "" }[$("sampler").value]; };  // distilled: the student's own (blank)
  $("tts-voice").innerHTML = info.voices.map((v) => `<option>${v}</option>`).join("");
  $("speech-upload").onclick = uploadSpeech;
  $("tts-btn").onclick = speak;
  $("mic-btn").onclick = microphone;
  $("gen-btn").onclick = generate;
  $("play-btn").onclick = () => (playing ? stop() : play());
  for (const f of ["npz", "bvh", "json", "mp4"]) $(`exp-${f}`).onclick = () => exportAs(f);
  $("exp-track").onchange = showNao;
  $("robot-btn").onclick = robot;
  $("result-audio").onended = stop;
  await initPeople(info, peopleChanged);
  initCompare(info.report, watch);
  document.body.dataset.ready = "1";
}

function tab(name) {
  $("page-studio").hidden = name !== "studio"; $("page-compare").hidden = name !== "compare";
  $("tab-studio").classList.toggle("on", name === "studio"); $("tab-compare").classList.toggle("on", name === "compare");
}

function peopleChanged(ps) {
  const opts = ps.map((p) => `<option value="${p.id}">${p.name}</option>`).join("");
  const keep = [$("gen-person").value, $("gen-compare").value];
  $("gen-person").innerHTML = opts + `<option value="prior">prior (no style)</option>`;
  $("gen-compare").innerHTML = `<option value="">— none —</option><option value="prior">the prior</option>` + opts;
  const ids = ps.map((p) => p.id);
  $("gen-person").value = ids.includes(keep[0]) ? keep[0] : (ids[0] || "prior");  // a person over the prior
  $("gen-compare").value = ids.includes(keep[1]) || keep[1] === "prior" ? keep[1] : "";
}

// -- speech -----------------------------------------------------------------------------
function useSpeech(s, what) {
  speech = s;
  status("speech-status", `speech ready: ${what}, ${s.seconds.toFixed(2)} s`, "ok");
  blob(`speech/${s.id}/audio`).then(({ blob: b }) => {
    $("speech-audio").src = URL.createObjectURL(b); $("speech-audio").hidden = false;
  });
}

async function uploadSpeech() {
  const f = $("speech-file").files[0];
  if (!f) { status("speech-status", "choose a sound file first", "error"); return; }
  status("speech-status", `uploading ${f.name}…`);
  try { useSpeech(await upload("speech", f, f.name), f.name); } catch (e) { status("speech-status", e.message, "error"); }
}

async function speak() {
  status("speech-status", "speaking…");
  try {
    useSpeech(await api("POST", "speech/tts", { text: $("tts-text").value, voice: $("tts-voice").value }),
      `“${$("tts-text").value.slice(0, 40)}” (${$("tts-voice").value})`);
  } catch (e) { status("speech-status", e.message, "error"); }
}

let mic = null;
async function microphone() {
  if (!mic) {
    mic = new MicRecorder();
    try { await mic.start(); } catch (e) { mic = null; status("speech-status", `microphone: ${e.message}`, "error"); return; }
    $("mic-btn").textContent = "■ Stop";
    const tick = () => { if (mic) { $("mic-status").textContent = `recording ${mic.seconds().toFixed(1)} s`; setTimeout(tick, 200); } };
    tick();
    return;
  }
  const m = mic; mic = null;
  $("mic-btn").textContent = "● Record"; $("mic-status").textContent = "";
  const wav = await m.stop();
  try { useSpeech(await upload("speech", wav, "microphone.wav", { "X-Source": "microphone" }), "microphone"); } catch (e) {
    status("speech-status", e.message, "error");
  }
}

// -- generation ---------------------------------------------------------------------------
async function generate() {
  if (!speech) { status("gen-status", "make some speech first (2 · Speech)", "error"); return; }
  const ps = [$("gen-person").value];
  if ($("gen-compare").value) ps.push($("gen-compare").value);
  if (!ps[0]) { status("gen-status", "enroll a person first (or choose the prior)", "error"); return; }
  const body = { speech: speech.id, people: ps, g_s: $("gs").value, g_a: $("ga").value, sampler: $("sampler").value,
                 steps: $("steps").value, seed: $("seed").value };
  T.genClick = performance.now(); T.firstWindowMs = null; T.events = []; T.windows = 0;
  $("gen-btn").disabled = true;
  try {
    const { job } = await api("POST", "generate", body);
    await follow(job);
  } catch (e) {
    status("gen-status", e.message, "error");
  } finally {
    $("gen-btn").disabled = false;
  }
}

// Follow a job's events: a view per track filled window by window, then the stored result.
async function follow(job) {
  stop();
  $("gen-log").innerHTML = "";
  $("play-btn").disabled = true;
  let views = [], n = 1, failed = null, done = null, fixed = 0;
  await events(`jobs/${job}/events`, (ev) => {
    T.events.push({ type: ev.type, track: ev.track, k: ev.k, t: performance.now() - (T.genClick || 0) });
    if (ev.type === "start") {
      n = ev.n_windows;
      clearViews($("views"));
      views = ev.tracks.map((label) => new View($("views"), label, "human", info.parents, info.head));
      naoView = new View($("views"), "NAO (retargeted)", "nao");
      $("gen-progress").max = n * ev.tracks.filter((l) => l !== "real").length; $("gen-progress").value = 0;
      status("gen-status", `generating ${ev.seconds.toFixed(1)} s of speech: ${n} windows × ${ev.tracks.length} tracks…`);
    } else if (ev.type === "window") {
      if (T.firstWindowMs === null && !ev.fixed) T.firstWindowMs = performance.now() - T.genClick;
      const v = views[ev.track];
      v.add(ev.positions);
      v.draw(v.frames.length - 1);
      if (ev.fixed) fixed++;
      else {
        T.windows++;
        $("gen-progress").value = T.windows;
        const li = document.createElement("li");
        li.textContent = `${v.caption.textContent}: window ${ev.k + 1}/${n}` +
          (ev.seconds != null ? ` in ${(ev.seconds * 1000).toFixed(0)} ms` : "");
        $("gen-log").appendChild(li);
        status("gen-status", `window ${T.windows}/${n * (views.length - fixed)}`);
      }
    } else if (ev.type === "done") {
      done = ev;
    } else if (ev.type === "error") {
      failed = ev.error;
    }
  });
  if (failed) { status("gen-status", failed, "error"); return; }
  if (!done) { status("gen-status", "the event stream ended early; try again", "error"); return; }
  await loadResult(done.result, views);
  status("gen-status", `done in ${done.wall_s.toFixed(2)} s (first window after ${(T.firstWindowMs / 1000).toFixed(2)} s)`, "ok");
}

async function loadResult(id, views) {
  result = await api("GET", `results/${id}`);
  T.result = { id, tracks: result.tracks.map((t) => ({ label: t.label, frames: t.positions.length })) };
  if (!views || views.length !== result.tracks.length) {
    clearViews($("views"));
    views = result.tracks.map((t) => new View($("views"), t.label, "human", info.parents, info.head));
    naoView = new View($("views"), "NAO (retargeted)", "nao");
  }
  result.tracks.forEach((t, i) => { views[i].frames = []; views[i].add(t.positions); });
  $("exp-track").innerHTML = result.tracks.map((t, i) => `<option value="${i}">${t.label}</option>`).join("");
  const pick = result.tracks.findIndex((t) => t.label === "ours");
  $("exp-track").value = String(pick >= 0 ? pick : 0);
  showNao();
  $("result-name").textContent = `${id} · ${result.tracks.map((t) => t.label).join(" vs ")} · ${(result.frames / FPS).toFixed(2)} s`;
  const { blob: b } = await blob(`results/${id}/audio`);
  $("result-audio").src = URL.createObjectURL(b);
  $("play-btn").disabled = false;
  drawAll(0);
}

function showNao() {
  if (!result || !naoView) return;
  const t = result.tracks[+$("exp-track").value || 0];
  naoView.frames = []; naoView.add(t.nao_positions);
  naoView.caption.textContent = `NAO (${t.label}, retargeted)`;
  naoView.draw(naoView.frame);
}

// -- playback -----------------------------------------------------------------------------
function play(offset) {
  const a = $("result-audio");
  if (offset !== undefined) a.currentTime = offset;
  else if (a.ended || a.currentTime >= a.duration - 0.05) a.currentTime = 0;
  a.play();
  playing = true; $("play-btn").textContent = "❚❚ Pause";
  const tick = () => {
    if (!playing) return;
    const frame = Math.floor(a.currentTime * FPS);
    drawAll(frame);
    $("time").textContent = `${a.currentTime.toFixed(2)} s`;
    T.playFrame = frame;
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

function stop() {
  playing = false; $("play-btn").textContent = "▶ Play";
  $("result-audio").pause();
}

// -- export -------------------------------------------------------------------------------
async function exportAs(fmt) {
  if (!result) { status("export-status", "generate something first", "error"); return; }
  status("export-status", fmt === "mp4" ? "rendering the MP4…" : `exporting ${fmt}…`);
  try {
    const { name, size } = await download(`results/${result.id}/export/${$("exp-track").value || 0}/${fmt}`);
    status("export-status", `downloaded ${name} (${(size / 1024).toFixed(1)} KiB)`, "ok");
  } catch (e) { status("export-status", e.message, "error"); }
}

// -- robot --------------------------------------------------------------------------------
async function robot() {
  if (!result) { status("robot-status", "generate something first", "error"); return; }
  let st;
  try {
    st = await api("POST", "robot/play", { result: result.id, track: +$("exp-track").value || 0, url: $("robot-url").value });
  } catch (e) { status("robot-status", e.message, "error"); return; }
  status("robot-status", `connecting to ${st.url}${st.virtual ? " (virtual NAO)" : ""}…`);
  let audioStarted = false;
  stop();
  const poll = async () => {
    let s;
    try { s = await api("GET", "robot/status"); } catch (e) { status("robot-status", e.message, "error"); return; }
    T.robot = { state: s.state, reported: s.reported.length, error: s.error };
    drawRobot($("robot-chart"), s.plan, s.reported);
    if (s.reported.length && !audioStarted && s.state === "playing") {
      audioStarted = true;
      play(Math.max(0, s.reported[s.reported.length - 1][0]));
    }
    if (s.state === "error") { status("robot-status", `robot: ${s.error}`, "error"); return; }
    if (s.state === "done") {
      status("robot-status", `played on ${s.url}${s.virtual ? " (virtual NAO)" : ""}: ${s.windows} windows, ` +
        `gaps ${s.gaps}, ${s.reported.length} joint-angle reports`, "ok");
      return;
    }
    status("robot-status", `${s.state} on ${s.url}: ${s.reported.length} joint-angle reports`);
    setTimeout(poll, 200);
  };
  poll();
}

// -- compare ------------------------------------------------------------------------------
async function watch(speaker) {
  status("compare-status", `loading ${speaker}…`);
  try {
    const r = await api("POST", "compare/speaker", { speaker });
    tab("studio");
    if (r.result) await loadResult(r.result);
    else { T.genClick = performance.now(); await follow(r.job); }
    status("compare-status", `${speaker}: real / ours / wrong / prior in the Studio tab`, "ok");
  } catch (e) {
    status("compare-status", e instanceof ApiError ? e.message : String(e), "error");
  }
}

main();
