// Compare: an evaluation report's SRA / FGD tables and figures, and its test speakers to watch.

import { api, blob, status } from "./api.js";

const $ = (id) => document.getElementById(id);
const fmt = (s, digits) => (s ? `${s.mean.toFixed(digits)} ± ${s.sd.toFixed(digits)}` : "–");

export function initCompare(defaultPath, watch) {
  $("report-path").value = defaultPath || "";
  $("report-open").onclick = () => open($("report-path").value, watch);
  if (defaultPath) open(defaultPath, watch);
}

async function open(path, watch) {
  status("compare-status", "reading the report…");
  try {
    const r = await api("POST", "compare", { path });
    $("compare-tables").innerHTML = r.tables.map((t) => `<table class="metrics"><caption>${t.name}` +
      `${t.chance != null ? ` (chance ${t.chance.toFixed(1)} %)` : ""}</caption>` +
      `<tr><th>condition</th><th>SRA %</th><th>FGD</th></tr>` +
      t.rows.map((row) => `<tr><td>${row.condition}</td><td>${fmt(row.sra, 1)}</td><td>${fmt(row.fgd, 1)}</td></tr>`).join("") +
      `</table>`).join("");
    $("compare-figures").innerHTML = "";
    for (const name of r.figures) {
      const { blob: b } = await blob(`compare/figure/${name}`);
      const img = document.createElement("img");
      img.src = URL.createObjectURL(b); img.alt = name; img.title = name;
      $("compare-figures").appendChild(img);
    }
    const ul = $("compare-speakers");
    ul.innerHTML = "";
    for (const s of r.speakers) {
      const b = document.createElement("button");
      b.textContent = `${s.speaker}${s.have.length === 4 ? " ●" : ""}`;
      b.title = s.have.length === 4 ? "motions in the report" : "generated on demand";
      b.dataset.speaker = s.speaker;
      b.onclick = () => watch(s.speaker);
      const li = document.createElement("li"); li.appendChild(b); ul.appendChild(li);
    }
    status("compare-status", `${r.folder}: ${r.tables.length} tables, ${r.figures.length} figures, ` +
      `${r.speakers.length} test speakers (● = motions in the report)`, "ok");
  } catch (e) {
    status("compare-status", e.message, "error");
  }
}
