// Microphone capture as 16-bit PCM chunks on the take clock.
//
// start() asks for the microphone (call it before entering the immersive
// session); beginTake(epochMs) fixes the first sample so that sample k of the
// take is at take time audio_t0_s + k / sampleRate, with take time
// (performance.now() - epochMs) / 1000 -- the clock of the motion frames.
// Chunks (ArrayBuffer of little-endian int16, mono) go to onChunk(buffer).

export const AUDIO_CHUNK_SECONDS = 1.0;
const MAX_FILL_SECONDS = 2.0;  // longest run of missing samples filled with silence

export class AudioCapture {
  constructor() {
    this.ctx = null;
    this.running = false;
    this.recording = false;
    this.onChunk = null;
    this.droppedSamples = 0;
  }

  async start() {
    if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
      throw new Error('this browser cannot record audio (no getUserMedia)');
    }
    this.stream = await navigator.mediaDevices.getUserMedia({
      audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false, autoGainControl: false },
      video: false,
    });
    this.ctx = new AudioContext({ latencyHint: 'interactive' });
    const src = this.ctx.createMediaStreamSource(this.stream);
    if (this.ctx.audioWorklet && typeof AudioWorkletNode !== 'undefined') {
      await this.ctx.audioWorklet.addModule('pcm-worklet.js');
      this.node = new AudioWorkletNode(this.ctx, 'pcm-capture',
        { numberOfInputs: 1, numberOfOutputs: 1, outputChannelCount: [1] });
      this.node.port.onmessage = (e) => this._block(e.data.frame, e.data.samples);
      this.method = 'AudioWorklet';
    } else {  // old browsers: ScriptProcessor, frames counted from the context time at start
      this.node = this.ctx.createScriptProcessor(4096, 1, 1);
      this.spFrame = null;
      this.node.onaudioprocess = (e) => {
        const data = e.inputBuffer.getChannelData(0).slice();
        if (this.spFrame === null) this.spFrame = Math.round(this.ctx.currentTime * this.ctx.sampleRate);
        this._block(this.spFrame, data);
        this.spFrame += data.length;
      };
      this.method = 'ScriptProcessor';
    }
    src.connect(this.node);
    this.node.connect(this.ctx.destination);  // the node outputs silence; this keeps it running
    if (this.ctx.state === 'suspended') await this.ctx.resume();
    this.running = true;
    return { sampleRate: this.ctx.sampleRate, method: this.method };
  }

  get sampleRate() { return this.ctx ? this.ctx.sampleRate : 0; }

  // Start collecting at the take epoch; returns the clock block of the session meta.
  beginTake(epochMs) {
    const sr = this.ctx.sampleRate;
    let ctxT, method;
    const ts = this.ctx.getOutputTimestamp ? this.ctx.getOutputTimestamp() : null;
    if (ts && ts.performanceTime > 0 && ts.contextTime > 0) {
      ctxT = ts.contextTime + (epochMs - ts.performanceTime) / 1000;
      method = 'getOutputTimestamp';
    } else {
      ctxT = this.ctx.currentTime + (epochMs - performance.now()) / 1000;
      method = 'currentTime';
    }
    this.next = Math.ceil(ctxT * sr);
    this.buf = new Int16Array(Math.round(sr * AUDIO_CHUNK_SECONDS));
    this.fill = 0;
    this.droppedSamples = 0;
    this.recording = true;
    return {
      epoch_performance_ms: epochMs,
      audio_t0_s: this.next / sr - ctxT,
      method: `${method}/${this.method}`,
      output_latency_s: this.ctx.outputLatency || 0,
      base_latency_s: this.ctx.baseLatency || 0,
    };
  }

  _block(frame, samples) {
    if (!this.recording) return;
    let start = 0;
    if (frame < this.next) {
      start = this.next - frame;
      if (start >= samples.length) return;
    } else if (frame > this.next) {  // samples never delivered: silence keeps the timeline
      const gap = frame - this.next;
      const fill = Math.min(gap, Math.round(MAX_FILL_SECONDS * this.ctx.sampleRate));
      for (let i = 0; i < fill; i++) this._push(0);
      this.droppedSamples += gap;
    }
    for (let i = start; i < samples.length; i++) {
      const v = Math.max(-1, Math.min(1, samples[i]));
      this._push(v < 0 ? Math.round(v * 32768) : Math.round(v * 32767));
    }
    this.next = frame + samples.length;
  }

  _push(v) {
    this.buf[this.fill++] = v;
    if (this.fill === this.buf.length) this._emit();
  }

  _emit() {
    if (this.fill > 0 && this.onChunk) this.onChunk(this.buf.slice(0, this.fill).buffer);
    this.fill = 0;
  }

  // Flush the last partial chunk and stop collecting.
  endTake() {
    if (!this.recording) return;
    this._emit();
    this.recording = false;
  }
}
