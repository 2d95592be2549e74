// The studio API from the page: the one-time token, JSON calls, uploads, downloads and event streams.
// The token arrives in the URL fragment (#token=...), is kept in sessionStorage and removed from the URL.

let TOKEN = "";

export function takeToken() {
  const m = /token=([^&]+)/.exec(location.hash);
  if (m) {
    TOKEN = decodeURIComponent(m[1]);
    sessionStorage.setItem("cospeech-studio-token", TOKEN);
    history.replaceState(null, "", location.pathname);
  } else {
    TOKEN = sessionStorage.getItem("cospeech-studio-token") || "";
  }
  return TOKEN;
}

export class ApiError extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

async function check(r) {
  if (r.ok) return r;
  let msg = `${r.status} ${r.statusText}`;
  try { msg = (await r.json()).error || msg; } catch (e) { /* not JSON */ }
  throw new ApiError(r.status, msg);
}

function headers(extra) { return Object.assign({ Authorization: `Bearer ${TOKEN}` }, extra || {}); }

export async function api(method, path, body) {
  const opts = { method, headers: headers() };
  if (body !== undefined) {
    opts.body = JSON.stringify(body);
    opts.headers["Content-Type"] = "application/json";
  }
  const r = await check(await fetch(`/api/${path}`, opts));
  return r.json();
}

// Raw bytes (a File or Blob) as the body; the file name in X-Filename.
export async function upload(path, blob, filename, extra) {
  const r = await check(await fetch(`/api/${path}`, {
    method: "POST", body: blob, headers: headers(Object.assign({ "X-Filename": filename }, extra || {})),
  }));
  return r.json();
}

export async function blob(path) {
  const r = await check(await fetch(`/api/${path}`, { headers: headers() }));
  const name = /filename="([^"]+)"/.exec(r.headers.get("Content-Disposition") || "");
  return { blob: await r.blob(), name: name ? name[1] : path.split("/").pop() };
}

// Save a download through an <a download> (the browser's own download flow).
export async function download(path) {
  const { blob: b, name } = await blob(path);
  const url = URL.createObjectURL(b);
  const a = document.createElement("a");
  a.href = url; a.download = name; document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
  return { name, size: b.size };
}

// Server-sent events read from a fetch stream (so the token travels in a header): onEvent(obj) per event.
export async function events(path, onEvent) {
  const r = await check(await fetch(`/api/${path}`, { headers: headers({ Accept: "text/event-stream" }) }));
  const reader = r.body.getReader();
  const dec = new TextDecoder();
  let buf = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buf += dec.decode(value, { stream: true });
    let i;
    while ((i = buf.indexOf("\n\n")) >= 0) {
      const chunk = buf.slice(0, i); buf = buf.slice(i + 2);
      const data = chunk.split("\n").filter((l) => l.startsWith("data: ")).map((l) => l.slice(6)).join("\n");
      if (data) onEvent(JSON.parse(data));
    }
  }
}

export function status(id, text, kind) {
  const el = document.getElementById(id);
  el.textContent = text;
  el.className = "status" + (kind ? " " + kind : "");
}
