// In-headset status panel: a head-locked textured quad drawn with WebGL in
// every XR view (the 2-D page is not visible inside an immersive session).

import { multiply, translation } from './xrmath.js';

const VS = `attribute vec2 a_pos; attribute vec2 a_uv; uniform mat4 u_mvp; varying vec2 v_uv;
void main() { v_uv = a_uv; gl_Position = u_mvp * vec4(a_pos, 0.0, 1.0); }`;
const FS = `precision mediump float; uniform sampler2D u_tex; varying vec2 v_uv;
void main() { gl_FragColor = texture2D(u_tex, v_uv); }`;
const W = 0.40, H = 0.125;          // panel size (m), 0.9 m ahead, slightly below the eyes
const OFFSET = translation(0, -0.14, -0.9);

function shader(gl, type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
  return s;
}

export class Hud {
  constructor(gl, transparent) {
    this.gl = gl;
    this.transparent = transparent;
    const p = gl.createProgram();
    gl.attachShader(p, shader(gl, gl.VERTEX_SHADER, VS));
    gl.attachShader(p, shader(gl, gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    this.prog = p;
    this.loc = { pos: gl.getAttribLocation(p, 'a_pos'), uv: gl.getAttribLocation(p, 'a_uv'),
                 mvp: gl.getUniformLocation(p, 'u_mvp') };
    this.buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([
      -W / 2, -H / 2, 0, 1,  W / 2, -H / 2, 1, 1,  -W / 2, H / 2, 0, 0,  W / 2, H / 2, 1, 0]), gl.STATIC_DRAW);
    this.tex = gl.createTexture();
    this.canvas = document.createElement('canvas');
    this.canvas.width = 512; this.canvas.height = 160;
    this.text = null;
  }

  // lines: up to three strings; recording: red dot; done: the enrollment cue is met.
  setText(lines, recording, done) {
    const key = JSON.stringify([lines, recording, done]);
    if (key === this.text) return;
    this.text = key;
    const c = this.canvas.getContext('2d');
    c.fillStyle = 'rgba(16,20,24,0.85)';
    c.fillRect(0, 0, 512, 160);
    if (recording) { c.fillStyle = '#ff4b4b'; c.beginPath(); c.arc(34, 34, 16, 0, 2 * Math.PI); c.fill(); }
    c.fillStyle = '#e8edf2';
    c.font = 'bold 34px sans-serif';
    c.fillText(lines[0] || '', recording ? 62 : 18, 46);
    c.font = '28px sans-serif';
    c.fillStyle = done ? '#3ecf8e' : '#e8edf2';
    c.fillText(lines[1] || '', 18, 96);
    c.fillStyle = '#8d99a6';
    c.fillText(lines[2] || '', 18, 140);
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, this.canvas);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  }

  render(layer, viewerPose) {
    const gl = this.gl;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    gl.clearColor(0.06, 0.08, 0.1, this.transparent ? 0 : 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!viewerPose) return;
    gl.useProgram(this.prog);
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buf);
    gl.enableVertexAttribArray(this.loc.pos);
    gl.vertexAttribPointer(this.loc.pos, 2, gl.FLOAT, false, 16, 0);
    gl.enableVertexAttribArray(this.loc.uv);
    gl.vertexAttribPointer(this.loc.uv, 2, gl.FLOAT, false, 16, 8);
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    const model = multiply(viewerPose.transform.matrix, OFFSET);
    for (const view of viewerPose.views) {
      const vp = layer.getViewport(view);
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      const mvp = multiply(view.projectionMatrix, multiply(view.transform.inverse.matrix, model));
      gl.uniformMatrix4fv(this.loc.mvp, false, mvp);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
  }
}
