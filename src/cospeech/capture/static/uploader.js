// Sequential, retrying upload of one take's chunks (see the server's API).
//
// Chunks are sent in order, one at a time, and kept in memory until the
// server has stored them (2xx), so a network drop only delays them: each is
// retried with back-off until it is accepted.  A 4xx answer (other than 408 /
// 429) is final and is reported through onChange.

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export class UploadRefused extends Error {}

export class Uploader {
  constructor(getToken, onChange) {
    this.getToken = getToken;
    this.onChange = onChange || (() => {});
    this.queue = [];
    this.id = null;
    this.ready = null;
    this.busy = false;
    this.sent = 0;
    this.bytes = 0;
    this.retries = 0;
    this.error = null;
    this.idle = Promise.resolve();
  }

  get pending() { return this.queue.length; }

  async request(method, url, body, type) {
    const headers = { Authorization: `Bearer ${this.getToken()}` };
    if (type) headers['Content-Type'] = type;
    const r = await fetch(url, { method, headers, body, cache: 'no-store' });
    let json = null;
    try { json = await r.json(); } catch (e) { json = null; }
    return { status: r.status, json };
  }

  // Retry fn() through network errors and 5xx; throw UploadRefused on a final 4xx.
  async retry(fn) {
    let delay = 400;
    for (;;) {
      try {
        const r = await fn();
        if (r.status < 300) return r.json;
        if (r.status >= 400 && r.status < 500 && r.status !== 408 && r.status !== 429) {
          throw new UploadRefused(`${r.status}: ${(r.json && r.json.error) || 'refused'}`);
        }
      } catch (e) {
        if (e instanceof UploadRefused) { this.error = e.message; this.onChange(); throw e; }
      }
      this.retries += 1;
      this.onChange();
      await sleep(delay);
      delay = Math.min(delay * 2, 5000);
    }
  }

  create(meta) {
    this.ready = this.retry(() => this.request('POST', 'api/sessions', JSON.stringify(meta), 'application/json'))
      .then((j) => { this.id = j.id; this.onChange(); return j.id; });
    this.kick();
    return this.ready;
  }

  enqueue(kind, n, body) {
    this.queue.push({ kind, n, body });
    this.onChange();
    this.kick();
  }

  kick() {
    if (this.busy) return;
    this.busy = true;
    this.idle = this.work().finally(() => { this.busy = false; this.onChange(); });
  }

  async work() {
    await this.ready;
    while (this.queue.length) {
      const c = this.queue[0];
      const type = c.kind === 'motion' ? 'application/x-ndjson' : 'application/octet-stream';
      await this.retry(() => this.request('PUT', `api/sessions/${this.id}/${c.kind}/${c.n}`, c.body, type));
      this.queue.shift();
      this.sent += 1;
      this.bytes += typeof c.body === 'string' ? c.body.length : c.body.byteLength;
      this.onChange();
    }
  }

  async drain() {
    while (this.busy || this.queue.length) {
      await this.idle;
      if (this.queue.length && !this.busy) this.kick();
    }
  }

  async finish(counts, excluded = []) {
    await this.drain();
    const body = JSON.stringify({ ...counts, excluded });
    return this.retry(() => this.request('POST', `api/sessions/${this.id}/finish`, body, 'application/json'));
  }

  async review(excluded) {
    const body = JSON.stringify({ excluded });
    return this.retry(() => this.request('PUT', `api/sessions/${this.id}/review`, body, 'application/json'));
  }
}
