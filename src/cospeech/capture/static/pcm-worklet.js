// AudioWorklet processor: forwards microphone samples (channel 0) to the page
// in blocks of about 2048 frames, each tagged with the AudioContext frame index
// of its first sample (so the page can place audio exactly on the take clock).
class PcmCapture extends AudioWorkletProcessor {
  constructor() {
    super();
    this.buf = new Float32Array(4096);
    this.n = 0;
    this.start = 0;
  }

  flush() {
    if (this.n > 0) this.port.postMessage({ frame: this.start, samples: this.buf.slice(0, this.n) });
    this.n = 0;
  }

  process(inputs) {
    const ch = inputs[0] && inputs[0][0];
    const len = ch ? ch.length : 128;  // no input yet: keep the timeline with silence
    if (this.n > 0 && currentFrame !== this.start + this.n) this.flush();
    if (this.n + len > this.buf.length) this.flush();
    if (this.n === 0) this.start = currentFrame;
    if (ch) this.buf.set(ch, this.n); else this.buf.fill(0, this.n, this.n + len);
    this.n += len;
    if (this.n >= 2048) this.flush();
    return true;
  }
}
registerProcessor('pcm-capture', PcmCapture);
