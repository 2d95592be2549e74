// Post-take review: a tracking timeline and the excluded intervals
// (headset put on / taken off, off-topic talk, faults), saved to the server.

const $ = (id) => document.getElementById(id);

export function formatTime(s) {
  const m = Math.floor(s / 60);
  return `${m}:${(s - 60 * m).toFixed(1).padStart(4, '0')}`;
}

// "75", "1:15", "0:01:15.5" -> seconds, or NaN.
export function parseTime(text) {
  const parts = String(text).trim().split(':');
  if (!parts.length || parts.length > 3 || parts.some((p) => !/^\d+(\.\d*)?$/.test(p))) return NaN;
  return parts.reduce((acc, p) => acc * 60 + parseFloat(p), 0);
}

export class Review {
  constructor(onLog) {
    this.log = onLog;
    this.excluded = [];
    this.uploader = null;
    $('ex-add').addEventListener('click', () => this.addFromInputs());
    $('review-save').addEventListener('click', () => this.save());
  }

  // summary: the server's finish answer; coverage: [[fraction tracked per bin]], binSeconds.
  show(uploader, summary, coverage, binSeconds) {
    this.uploader = uploader;
    this.summary = summary;
    this.coverage = coverage;
    this.bin = binSeconds;
    this.excluded = (summary.excluded || []).map((e) => e.slice());
    const tr = summary.tracked || {};
    const pct = (k) => `${Math.round(100 * (tr[k] || 0))}%`;
    $('review-summary').textContent = `Take ${summary.id}: ${formatTime(summary.duration_s)} of motion ` +
      `(${summary.frames} frames), ${summary.audio_s.toFixed(1)} s of audio; tracked: head ${pct('head')}, ` +
      `left hand ${pct('left')}, right hand ${pct('right')}, body ${pct('body')}.`;
    $('review-status').textContent = 'Stored on the server. Mark intervals to leave out, then save.';
    $('review').hidden = false;
    this.render();
  }

  addFromInputs() {
    const a = parseTime($('ex-from').value), b = parseTime($('ex-to').value);
    if (!(a >= 0 && b > a)) {
      $('review-status').textContent = 'Enter from/to as M:SS with from before to.';
      return;
    }
    this.add(a, b);
    $('ex-from').value = ''; $('ex-to').value = '';
  }

  add(a, b) {
    const all = [...this.excluded, [a, b]].sort((x, y) => x[0] - y[0]);
    this.excluded = [];
    for (const [s, e] of all) {
      const last = this.excluded[this.excluded.length - 1];
      if (last && s <= last[1]) last[1] = Math.max(last[1], e); else this.excluded.push([s, e]);
    }
    this.render();
  }

  remove(i) {
    this.excluded.splice(i, 1);
    this.render();
  }

  async save() {
    $('review-status').textContent = 'saving…';
    try {
      const res = await this.uploader.review(this.excluded);
      this.excluded = res.excluded;
      $('review-status').textContent = `Saved: ${this.excluded.length} excluded interval(s).`;
      this.log(`review saved for ${res.id}`);
      this.render();
    } catch (e) {
      $('review-status').textContent = `Could not save: ${e.message}`;
    }
  }

  render() {
    const ul = $('ex-list');
    ul.replaceChildren(...this.excluded.map(([s, e], i) => {
      const li = document.createElement('li');
      const span = document.createElement('span');
      span.textContent = `excluded ${formatTime(s)} – ${formatTime(e)}`;
      const b = document.createElement('button');
      b.textContent = 'remove';
      b.addEventListener('click', () => this.remove(i));
      li.append(span, b);
      return li;
    }));
    const cv = $('timeline'), g = cv.getContext('2d');
    const dur = Math.max(this.summary.duration_s, 0.1), W = cv.width, H = cv.height;
    g.clearRect(0, 0, W, H);
    this.coverage.forEach((f, i) => {
      g.fillStyle = f > 0.9 ? '#3ecf8e' : f > 0.5 ? '#f5b942' : '#ff5c5c';
      g.fillRect((i * this.bin / dur) * W, 8, Math.ceil(this.bin / dur * W) + 1, H - 30);
    });
    g.fillStyle = 'rgba(20,20,20,0.7)';
    for (const [s, e] of this.excluded) g.fillRect(s / dur * W, 0, (Math.min(e, dur) - s) / dur * W, H - 18);
    g.fillStyle = '#8d99a6';
    g.font = '12px sans-serif';
    const step = dur > 120 ? 30 : dur > 30 ? 10 : dur > 8 ? 2 : 1;
    for (let t = 0; t <= dur; t += step) g.fillText(formatTime(t).replace(/\.\d$/, ''), t / dur * W + 2, H - 4);
  }
}
