// People: the enrolled styles (with a looping preview of their 9.6-s enrollment span) and enrollment
// from an uploaded motion file, a Quest capture take or a demo-world clip, with a movable window.

import { api, status, upload } from "./api.js";
import { drawTimeline } from "./charts.js";
import { preview } from "./view3d.js";

const $ = (id) => document.getElementById(id);
let held = null;      // the recording waiting to be enrolled: its timeline from the server
let info = null;
export let people = [];
let onChange = () => {};

export async function initPeople(serverInfo, changed) {
  info = serverInfo; onChange = changed;
  $("motion-upload").onclick = uploadMotion;
  $("take-btn").onclick = () => choose("recordings/take", { take: $("take-select").value }, $("take-select").selectedOptions[0]);
  $("world-btn").onclick = () => choose("recordings/world", { clip: $("world-select").value }, $("world-select").selectedOptions[0]);
  $("enroll-start").oninput = () => showWindow();
  $("timeline").onclick = (e) => {
    if (!held) return;
    const r = $("timeline").getBoundingClientRect();
    const s = ((e.clientX - r.left) / r.width) * held.seconds - held.window_s / 2;
    $("enroll-start").value = Math.max(0, Math.min(s, held.seconds - held.window_s));
    showWindow();
  };
  $("enroll-btn").onclick = enroll;
  $("take-row").hidden = !info.captures;
  $("world-row").hidden = !info.world;
  if (info.captures) {
    const { takes } = await api("GET", "captures");
    $("take-select").innerHTML = takes.map((t) =>
      `<option value="${t.take}" data-speaker="${t.speaker || ""}">${t.take} ${t.speaker || ""} (${(t.seconds || 0).toFixed(0)} s)</option>`).join("");
  }
  if (info.world) {
    const { people: ps } = await api("GET", "world");
    $("world-select").innerHTML = ps.map((p) =>
      `<option value="${p.clips[0]}" data-speaker="${p.speaker}">${p.speaker} (${p.split}, ${p.domain})</option>`).join("");
  }
  await refresh();
}

export async function refresh() {
  people = (await api("GET", "people")).people;
  const ul = $("people-list");
  ul.innerHTML = "";
  for (const p of people) {
    const li = document.createElement("li");
    li.dataset.id = p.id;
    const c = document.createElement("canvas");
    c.width = 84; c.height = 84;
    const name = document.createElement("div");
    name.className = "person-name"; name.textContent = p.name;
    const del = document.createElement("button");
    del.textContent = "remove";
    del.onclick = async () => { await api("DELETE", `people/${p.id}`); await refresh(); };
    li.append(c, name, del);
    ul.appendChild(li);
    api("GET", `people/${p.id}/preview`).then((pv) => preview(c, pv.positions, info.parents, pv.fps, info.head)).catch(() => {});
  }
  onChange(people);
}

function hold(tl, speaker) {
  held = tl;
  $("enroll-window").hidden = false;
  const max = Math.max(0, tl.seconds - tl.window_s);
  $("enroll-start").max = max.toFixed(3);
  $("enroll-start").value = tl.start_s;
  $("person-name").value = tl.speaker || speaker || "";
  showWindow();
}

function showWindow() {
  if (!held) return;
  const s = parseFloat($("enroll-start").value);
  $("enroll-range").textContent = `${s.toFixed(2)}–${(s + held.window_s).toFixed(2)} s of ${held.seconds.toFixed(1)} s`;
  drawTimeline($("timeline"), held, s);
}

async function uploadMotion() {
  const f = $("motion-file").files[0];
  if (!f) { status("people-status", "choose a .npz or .bvh file first", "error"); return; }
  status("people-status", `reading ${f.name}…`);
  try {
    hold(await upload("recordings", f, f.name), f.name.replace(/\.[^.]*$/, ""));
    const notes = held.warnings.length ? ` (note: ${held.warnings.join("; ")})` : "";
    status("people-status", `${f.name}: ${held.seconds.toFixed(1)} s of motion; move the 9.6-s window, then Enroll${notes}`, "ok");
  } catch (e) {
    held = null; $("enroll-window").hidden = true;
    status("people-status", e.message, "error");
  }
}

async function choose(path, body, option) {
  status("people-status", "reading…");
  try {
    hold(await api("POST", path, body), option ? option.dataset.speaker : "");
    status("people-status", `${held.source}: ${held.seconds.toFixed(1)} s of motion; move the 9.6-s window, then Enroll`, "ok");
  } catch (e) {
    held = null; $("enroll-window").hidden = true;
    status("people-status", e.message, "error");
  }
}

async function enroll() {
  if (!held) return;
  try {
    const p = await api("POST", "people", { recording: held.recording, name: $("person-name").value,
                                             start_s: parseFloat($("enroll-start").value) });
    held = null; $("enroll-window").hidden = true;
    status("people-status", `enrolled ${p.name} from ${p.start_s.toFixed(2)} s of ${p.source}`, "ok");
    await refresh();
  } catch (e) {
    status("people-status", e.message, "error");
  }
}
