// Canvas charts: the enrollment timeline and the robot's reported joint angles over the plan.

// Timeline: per-frame arm speed (15 Hz) as a curve, invalid frames shaded red, the 9.6-s window in blue.
export function drawTimeline(canvas, tl, startS) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height, n = tl.speed.length;
  ctx.clearRect(0, 0, W, H);
  const x = (i) => (i / Math.max(1, n - 1)) * (W - 2) + 1;
  ctx.fillStyle = "#f6d4d4";
  for (let i = 0; i < n; i++) if (!tl.valid[i]) ctx.fillRect(x(i), 0, Math.max(1, W / n), H - 14);
  const a = Math.round(startS * tl.fps), b = a + Math.round(tl.window_s * tl.fps);
  ctx.fillStyle = "rgba(45,108,223,0.18)"; ctx.strokeStyle = "#2d6cdf"; ctx.lineWidth = 2;
  ctx.fillRect(x(a), 0, x(Math.min(b, n - 1)) - x(a), H - 14);
  ctx.strokeRect(x(a), 1, x(Math.min(b, n - 1)) - x(a), H - 16);
  const top = Math.max(...tl.speed, 1e-6);
  ctx.strokeStyle = "#333"; ctx.lineWidth = 1; ctx.beginPath();
  tl.speed.forEach((v, i) => { const y = H - 16 - (v / top) * (H - 22); if (i) ctx.lineTo(x(i), y); else ctx.moveTo(x(i), y); });
  ctx.stroke();
  ctx.fillStyle = "#555"; ctx.font = "10px sans-serif";
  for (let s = 0; s <= tl.seconds; s += Math.max(1, Math.round(tl.seconds / 8))) {
    ctx.fillText(`${s}s`, x(s * tl.fps) + 1, H - 3);
  }
}

const JOINT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

// Robot chart: 8 rows (one per joint), the plan as a thin line, the reported angles as dots, time in s.
export function drawRobot(canvas, plan, reported) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height, L = 104;
  ctx.clearRect(0, 0, W, H);
  if (!plan) return;
  const tEnd = Math.max(plan.times[plan.times.length - 1] || 1, ...reported.map((r) => r[0]));
  const rowH = (H - 14) / 8;
  const x = (t) => L + (t / tEnd) * (W - L - 6);
  ctx.font = "10px sans-serif";
  for (let j = 0; j < 8; j++) {
    const vals = plan.angles.map((a) => a[j]).concat(reported.map((r) => r[j + 1]));
    let lo = Math.min(...vals), hi = Math.max(...vals);
    if (hi - lo < 0.05) { lo -= 0.05; hi += 0.05; }
    const y = (v) => j * rowH + rowH - 2 - ((v - lo) / (hi - lo)) * (rowH - 4);
    ctx.fillStyle = "#444"; ctx.fillText(plan.joints[j], 2, j * rowH + rowH / 2 + 3);
    ctx.strokeStyle = "#eee"; ctx.beginPath(); ctx.moveTo(L, (j + 1) * rowH); ctx.lineTo(W, (j + 1) * rowH); ctx.stroke();
    ctx.strokeStyle = "#999"; ctx.lineWidth = 1; ctx.beginPath();
    plan.times.forEach((t, i) => { const yy = y(plan.angles[i][j]); if (i) ctx.lineTo(x(t), yy); else ctx.moveTo(x(t), yy); });
    ctx.stroke();
    ctx.fillStyle = JOINT_COLOURS[j];
    for (const r of reported) ctx.fillRect(x(r[0]) - 1, y(r[j + 1]) - 1, 2.5, 2.5);
  }
  ctx.fillStyle = "#555";
  for (let s = 0; s <= tEnd; s += Math.max(1, Math.round(tEnd / 6))) ctx.fillText(`${s}s`, x(s), H - 2);
  ctx.fillStyle = "#fffc"; ctx.fillRect(W - 176, 0, 176, 12);
  ctx.fillStyle = "#555"; ctx.fillText("grey line: plan   dots: reported", W - 172, 9);
}
