// egovox live viewer: polls api/state, keeps the status panel current and draws
// the scene (z-up world, metres) with raw WebGL 1. No libraries, no build step.
'use strict';

// ---------------------------------------------------------------- vectors / matrices
// 4x4 matrices are column-major Float32Arrays, as WebGL expects.
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));
const isVec3 = (p) => Array.isArray(p) && p.length >= 3 && p.every(Number.isFinite);

function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
}

function lookAt(eye, at, up) {
  const z = norm(sub(eye, at)), x = norm(cross(up, z)), y = cross(z, x);
  return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
}

function multiply(a, b) { // a * b
  const o = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = s;
    }
  }
  return o;
}

function transform4(m, p) { // m * [p, 1] -> [x, y, z, w]
  const [x, y, z] = p;
  return [m[0] * x + m[4] * y + m[8] * z + m[12], m[1] * x + m[5] * y + m[9] * z + m[13],
    m[2] * x + m[6] * y + m[10] * z + m[14], m[3] * x + m[7] * y + m[11] * z + m[15]];
}

// Quaternion (w, x, y, z) -> row-major 3x3 rotation (object frame -> world).
function quatToMat(q) {
  let [w, x, y, z] = Array.isArray(q) && q.length === 4 && q.every(Number.isFinite) ? q : [1, 0, 0, 0];
  const l = Math.hypot(w, x, y, z) || 1;
  w /= l; x /= l; y /= l; z /= l;
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

// The 8 corners of an oriented box; corner i takes +half on axis k when bit k is set.
function boxCorners(b) {
  const c = isVec3(b.center) ? b.center : [0, 0, 0];
  const s = isVec3(b.size) ? b.size : [0, 0, 0];
  const R = quatToMat(b.rotation);
  const out = [];
  for (let i = 0; i < 8; i++) {
    const l = [(i & 1 ? 0.5 : -0.5) * s[0], (i & 2 ? 0.5 : -0.5) * s[1], (i & 4 ? 0.5 : -0.5) * s[2]];
    out.push([c[0] + dot(R[0], l), c[1] + dot(R[1], l), c[2] + dot(R[2], l)]);
  }
  return out;
}

// Blue -> cyan -> green -> yellow -> red for t in 0..1 (point height colouring).
const RAMP = [[0.25, 0.35, 0.95], [0.1, 0.8, 0.95], [0.3, 0.9, 0.35], [0.98, 0.88, 0.2], [0.95, 0.3, 0.2]];
function ramp(t) {
  const x = clamp(t, 0, 1) * (RAMP.length - 1), i = Math.min(RAMP.length - 2, Math.floor(x)), f = x - i;
  const a = RAMP[i], b = RAMP[i + 1];
  return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f];
}

// ---------------------------------------------------------------- DOM helpers
const $ = (id) => document.getElementById(id);
const fmtInt = (v) => (Number.isFinite(v) ? String(Math.round(v)) : '-');
const fmtFix = (v, n) => (Number.isFinite(v) ? v.toFixed(n) : '-');
function setText(id, text) {
  const el = $(id);
  if (el && el.textContent !== text) el.textContent = text;
}
function cell(tr, text, cls) {
  const td = document.createElement('td');
  td.textContent = text;
  if (cls) td.className = cls;
  tr.appendChild(td);
}
function colorCss(c) {
  const v = isVec3(c) ? c : [0.8, 0.8, 0.8];
  return `rgb(${v.slice(0, 3).map((x) => Math.round(clamp(x, 0, 1) * 255)).join(',')})`;
}

// ---------------------------------------------------------------- application state
const S = {
  updates: 0,
  ver: {},                   // last applied versions of the inline resources
  bin: {},                   // binary resources: {have: version, busy: bool}
  boxes: [], gt: [], traj: [], frustum: null,
  meshBounds: null, pointBounds: null,
  meshVer: 0,                // mesh version the blocks held are at (api/mesh/blocks?since=)
  imageVer: undefined,
  tables: {},                // JSON of the last rendered table contents, to skip redundant rebuilds
};
const show = { boxes: true, gt: true, mesh: true, points: true, trajectory: true, cutaway: true };
const cam = { target: [0, 0, 1], az: -Math.PI / 2 - 0.6, el: Math.PI / 4, dist: 8, fov: 50 * Math.PI / 180, touched: false };
let dirty = true;            // redraw requested

// ---------------------------------------------------------------- WebGL renderer
const LINE_VS = `attribute vec3 aPos; attribute vec3 aCol; uniform mat4 uMvp; uniform float uSize;
varying vec3 vCol;
void main() { gl_Position = uMvp * vec4(aPos, 1.0); gl_PointSize = uSize; vCol = aCol; }`;
const LINE_FS = `precision mediump float; varying vec3 vCol; uniform float uRound;
void main() {
  if (uRound > 0.5 && length(gl_PointCoord - vec2(0.5)) > 0.5) discard;
  gl_FragColor = vec4(vCol, 1.0);
}`;
const MESH_VS = `attribute vec3 aPos; attribute vec3 aNrm; uniform mat4 uMvp; varying vec3 vN; varying vec3 vP;
void main() { gl_Position = uMvp * vec4(aPos, 1.0); vN = aNrm; vP = aPos; }`;
// Cutaway: surfaces whose normal (pointing into free space) faces away from the eye are not
// drawn, so ceilings and the far sides of walls do not hide the room seen from above.
const MESH_FS = `precision mediump float; varying vec3 vN; varying vec3 vP; uniform vec3 uLight; uniform vec3 uColor;
uniform vec3 uEye; uniform float uCut;
void main() {
  if (uCut > 0.5 && dot(vN, uEye - vP) < 0.0) discard;
  float l = length(vN);
  float d = l > 1e-6 ? abs(dot(vN / l, uLight)) : 0.5;   // two-sided Lambert
  gl_FragColor = vec4(uColor * (0.35 + 0.65 * d), 1.0);
}`;

function initGL(cv) {
  let gl = null;
  try {
    gl = cv.getContext('webgl', { antialias: true }) || cv.getContext('experimental-webgl');
  } catch (e) { gl = null; }
  if (!gl) return null;
  const compile = (vs, fs) => {
    const p = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      gl.attachShader(p, s);
    }
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    const loc = (n) => gl.getUniformLocation(p, n);
    return { p, aPos: gl.getAttribLocation(p, 'aPos'), aCol: gl.getAttribLocation(p, 'aCol'),
      aNrm: gl.getAttribLocation(p, 'aNrm'), uMvp: loc('uMvp'), uSize: loc('uSize'), uRound: loc('uRound'),
      uLight: loc('uLight'), uColor: loc('uColor'), uEye: loc('uEye'), uCut: loc('uCut') };
  };
  try {
    const r = {
      gl, line: compile(LINE_VS, LINE_FS), mesh: compile(MESH_VS, MESH_FS),
      uint: !!gl.getExtension('OES_element_index_uint'),
      // line/point drawables: interleaved xyz rgb, stride 24 bytes
      d: { grid: lineBuf(gl), axes: lineBuf(gl), boxes: lineBuf(gl), gt: lineBuf(gl), traj: lineBuf(gl),
        frustum: lineBuf(gl), points: lineBuf(gl) },
      blocks: new Map(),       // surface block "x,y,z" -> { vbuf, ibuf, count, type, lo }
      gridKey: '',
    };
    cv.addEventListener('webglcontextlost', (e) => {
      e.preventDefault();
      $('nogl').textContent = 'WebGL context lost; reload the page.';
      $('nogl').hidden = false;
      document.body.dataset.webgl = '0';
    });
    return r;
  } catch (e) {
    console.error('WebGL init failed:', e);
    return null;
  }
}

function lineBuf(gl) { return { buf: gl.createBuffer(), count: 0 }; }

// Upload interleaved [x y z r g b]* floats into a line/point drawable.
function upload(d, data) {
  if (!R) return;
  const gl = R.gl;
  gl.bindBuffer(gl.ARRAY_BUFFER, d.buf);
  gl.bufferData(gl.ARRAY_BUFFER, data instanceof Float32Array ? data : new Float32Array(data), gl.DYNAMIC_DRAW);
  d.count = data.length / 6;
  dirty = true;
}

function pushSeg(out, a, b, c) { out.push(a[0], a[1], a[2], c[0], c[1], c[2], b[0], b[1], b[2], c[0], c[1], c[2]); }

// 12 edges of each box: corner pairs differing in exactly one bit.
function boxLines(boxes, fixedColor) {
  const out = [];
  for (const b of boxes) {
    const k = boxCorners(b), col = fixedColor || (isVec3(b.color) ? b.color : [0.9, 0.9, 0.9]);
    for (let i = 0; i < 8; i++) for (const bit of [1, 2, 4]) if (!(i & bit)) pushSeg(out, k[i], k[i | bit], col);
  }
  return out;
}

// Ground grid on z = 0 (1 m spacing) centred on the scene; rebuilt only when its extent changes.
function updateGrid() {
  if (!R) return;
  const b = sceneBounds();
  const c = b ? [Math.round((b.min[0] + b.max[0]) / 2), Math.round((b.min[1] + b.max[1]) / 2)] : [0, 0];
  const half = b ? clamp(Math.ceil(Math.max(b.max[0] - b.min[0], b.max[1] - b.min[1]) / 2) + 3, 6, 200) : 6;
  const key = `${c[0]},${c[1]},${half}`;
  if (key === R.gridKey) return;
  R.gridKey = key;
  const out = [];
  for (let i = -half; i <= half; i++) {
    const col = i % 5 === 0 ? [0.3, 0.33, 0.38] : [0.19, 0.21, 0.25];
    pushSeg(out, [c[0] + i, c[1] - half, 0], [c[0] + i, c[1] + half, 0], col);
    pushSeg(out, [c[0] - half, c[1] + i, 0], [c[0] + half, c[1] + i, 0], col);
  }
  upload(R.d.grid, out);
  const ax = [];
  pushSeg(ax, [0, 0, 0], [1, 0, 0], [1, 0.25, 0.25]);
  pushSeg(ax, [0, 0, 0], [0, 1, 0], [0.3, 1, 0.3]);
  pushSeg(ax, [0, 0, 0], [0, 0, 1], [0.35, 0.5, 1]);
  upload(R.d.axes, ax);
}

function drawLines(d, mode, size, round) {
  if (!d.count) return;
  const gl = R.gl, p = R.line;
  gl.bindBuffer(gl.ARRAY_BUFFER, d.buf);
  gl.vertexAttribPointer(p.aPos, 3, gl.FLOAT, false, 24, 0);
  gl.vertexAttribPointer(p.aCol, 3, gl.FLOAT, false, 24, 12);
  gl.uniform1f(p.uSize, size || 1);
  gl.uniform1f(p.uRound, round ? 1 : 0);
  gl.drawArrays(mode, 0, d.count);
}

function eyePos() {
  const ce = Math.cos(cam.el);
  return add(cam.target, scale([ce * Math.cos(cam.az), ce * Math.sin(cam.az), Math.sin(cam.el)], cam.dist));
}

function viewProj() {
  const w = canvas.clientWidth || 1, h = canvas.clientHeight || 1;
  const proj = perspective(cam.fov, w / h, Math.max(0.01, cam.dist * 0.005), cam.dist * 50 + 200);
  return multiply(proj, lookAt(eyePos(), cam.target, [0, 0, 1]));
}

function render() {
  const gl = R.gl, dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  gl.viewport(0, 0, w, h);
  gl.clearColor(0.07, 0.08, 0.1, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.enable(gl.DEPTH_TEST);
  gl.depthFunc(gl.LEQUAL);
  const mvp = viewProj();

  // mesh first, pushed back slightly so wireframes on its surface stay visible
  if (show.mesh && R.blocks.size) {
    const p = R.mesh;
    gl.useProgram(p.p);
    gl.uniformMatrix4fv(p.uMvp, false, mvp);
    gl.uniform3fv(p.uLight, norm([0.35, 0.25, 0.9]));
    gl.uniform3fv(p.uColor, [0.68, 0.74, 0.84]);
    gl.uniform3fv(p.uEye, eyePos());
    gl.uniform1f(p.uCut, show.cutaway ? 1 : 0);
    gl.enable(gl.POLYGON_OFFSET_FILL);
    gl.polygonOffset(1, 1);
    gl.enableVertexAttribArray(p.aPos);
    gl.enableVertexAttribArray(p.aNrm);
    for (const m of R.blocks.values()) {
      gl.bindBuffer(gl.ARRAY_BUFFER, m.vbuf);
      gl.vertexAttribPointer(p.aPos, 3, gl.FLOAT, false, 24, 0);
      gl.vertexAttribPointer(p.aNrm, 3, gl.FLOAT, false, 24, 12);
      if (m.type) {
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.ibuf);
        gl.drawElements(gl.TRIANGLES, m.count, m.type, 0);
      } else {
        gl.drawArrays(gl.TRIANGLES, 0, m.count);
      }
    }
    gl.disable(gl.POLYGON_OFFSET_FILL);
    gl.disableVertexAttribArray(p.aPos);
    gl.disableVertexAttribArray(p.aNrm);
  }

  const p = R.line, d = R.d;
  gl.useProgram(p.p);
  gl.uniformMatrix4fv(p.uMvp, false, mvp);
  gl.enableVertexAttribArray(p.aPos);
  gl.enableVertexAttribArray(p.aCol);
  drawLines(d.grid, gl.LINES);
  if (show.points) drawLines(d.points, gl.POINTS, Math.max(2, 2.5 * dpr), true);
  if (show.trajectory) { drawLines(d.traj, gl.LINES); drawLines(d.frustum, gl.LINES); }
  if (show.gt) drawLines(d.gt, gl.LINES);
  if (show.boxes) drawLines(d.boxes, gl.LINES);
  drawLines(d.axes, gl.LINES);
  gl.disableVertexAttribArray(p.aPos);
  gl.disableVertexAttribArray(p.aCol);
  updateLabels(mvp);
}

// "class prob" labels: HTML divs placed at each box's projected top centre.
const labelPool = [];
function updateLabels(mvp) {
  const layer = $('labels'), w = canvas.clientWidth, h = canvas.clientHeight;
  let n = 0;
  if (show.boxes) {
    for (const b of S.boxes) {
      if (!isVec3(b.center)) continue;
      const top = Math.max(...boxCorners(b).map((k) => k[2]));
      const q = transform4(mvp, [b.center[0], b.center[1], top]);
      if (q[3] <= 1e-6) continue;
      const x = (q[0] / q[3] * 0.5 + 0.5) * w, y = (0.5 - q[1] / q[3] * 0.5) * h;
      if (x < -50 || x > w + 50 || y < -20 || y > h + 20 || Math.abs(q[2] / q[3]) > 1) continue;
      let el = labelPool[n];
      if (!el) { el = document.createElement('div'); el.className = 'label'; layer.appendChild(el); labelPool.push(el); }
      const text = `${b.class ?? '?'} ${fmtFix(b.prob, 2)}`;
      if (el.textContent !== text) el.textContent = text;
      el.style.left = `${x.toFixed(1)}px`;
      el.style.top = `${(y - 2).toFixed(1)}px`;
      el.style.borderColor = colorCss(b.color);
      el.hidden = false;
      n++;
    }
  }
  for (let i = n; i < labelPool.length; i++) labelPool[i].hidden = true;
}

function frame() {
  if (R && dirty) {
    dirty = false;
    try { render(); } catch (e) { console.error('render failed:', e); }
  }
  requestAnimationFrame(frame);
}

const canvas = $('gl');
const R = initGL(canvas);    // renderer, or null without WebGL
document.body.dataset.webgl = R ? '1' : '0';
if (!R) { $('nogl').hidden = false; $('hint').hidden = true; }

// ---------------------------------------------------------------- scene geometry from the API
function setBoxes(list) { S.boxes = Array.isArray(list) ? list : []; upload0('boxes', boxLines(S.boxes)); }
function setGt(list) { S.gt = Array.isArray(list) ? list : []; upload0('gt', boxLines(S.gt, [0.62, 0.65, 0.7])); }
function upload0(name, data) { if (R) upload(R.d[name], data); dirty = true; }

function setTrajectory(traj, fr) {
  S.traj = Array.isArray(traj) ? traj.filter(isVec3) : [];
  const out = [];
  for (let i = 1; i < S.traj.length; i++) pushSeg(out, S.traj[i - 1], S.traj[i], [1, 0.85, 0.2]);
  upload0('traj', out);
  S.frustum = fr && isVec3(fr.origin) && Array.isArray(fr.corners) && fr.corners.length === 4 && fr.corners.every(isVec3) ? fr : null;
  const f = [];
  if (S.frustum) {
    const cyan = [0.2, 0.9, 1];
    for (let i = 0; i < 4; i++) {
      pushSeg(f, S.frustum.origin, S.frustum.corners[i], cyan);
      pushSeg(f, S.frustum.corners[i], S.frustum.corners[(i + 1) % 4], cyan);
    }
  }
  upload0('frustum', f);
  // first trajectory seen and the user has not moved the camera yet: aim at its centroid
  if (!cam.touched && S.traj.length) cam.target = trajCentroid();
}

function trajCentroid() {
  const c = [0, 0, 0];
  for (const p of S.traj) { c[0] += p[0]; c[1] += p[1]; c[2] += p[2]; }
  return scale(c, 1 / S.traj.length);
}

function boundsOf(points, b) {
  for (const p of points) {
    if (!b) b = { min: p.slice(0, 3), max: p.slice(0, 3) };
    for (let k = 0; k < 3; k++) { b.min[k] = Math.min(b.min[k], p[k]); b.max[k] = Math.max(b.max[k], p[k]); }
  }
  return b;
}

function sceneBounds() {
  let b = boundsOf(S.traj, null);
  for (const bx of S.boxes.concat(S.gt)) if (isVec3(bx.center)) b = boundsOf([bx.center], b);
  for (const o of [S.meshBounds, S.pointBounds]) if (o) b = boundsOf([o.min, o.max], b);
  return b;
}

// mesh blocks (api/mesh/blocks?since=V): u32 flags (bit 0: drop every block first), u32 version,
// u32 block count, then per block i32 x, y, z, u32 vertex_count, u32 triangle_count,
// f32 positions[vc*3], f32 normals[vc*3], u32 indices[tc*3]; a block without vertices is removed
function setMeshBlocks(buf) {
  const dv = new DataView(buf);
  if (buf.byteLength < 12) throw new Error('mesh blocks payload too short');
  const flags = dv.getUint32(0, true), ver = dv.getUint32(4, true), n = dv.getUint32(8, true);
  const parsed = [];
  let off = 12;
  for (let b = 0; b < n; b++) {
    if (off + 20 > buf.byteLength) throw new Error(`mesh blocks payload truncated at block ${b}`);
    const key = `${dv.getInt32(off, true)},${dv.getInt32(off + 4, true)},${dv.getInt32(off + 8, true)}`;
    const vc = dv.getUint32(off + 12, true), tc = dv.getUint32(off + 16, true);
    off += 20;
    if (off + vc * 24 + tc * 12 > buf.byteLength) throw new Error(`mesh block ${key} truncated (${vc} v, ${tc} t)`);
    const pos = new Float32Array(buf, off, vc * 3), nrm = new Float32Array(buf, off + vc * 12, vc * 3);
    const idx = new Uint32Array(buf, off + vc * 24, tc * 3);
    for (let i = 0; i < idx.length; i++) if (idx[i] >= vc) throw new Error(`mesh block ${key}: index out of range`);
    off += vc * 24 + tc * 12;
    parsed.push({ key, pos, nrm, idx, vc });
  }
  S.meshVer = ver;
  if (!R) return;
  const gl = R.gl;
  const drop = (m) => { gl.deleteBuffer(m.vbuf); gl.deleteBuffer(m.ibuf); };
  if (flags & 1) { for (const m of R.blocks.values()) drop(m); R.blocks.clear(); }
  for (const b of parsed) {
    const old = R.blocks.get(b.key);
    if (old) { drop(old); R.blocks.delete(b.key); }
    if (b.vc && b.idx.length) R.blocks.set(b.key, uploadMesh(gl, b.pos, b.nrm, b.idx, b.vc));
  }
  let lo = null;
  for (const m of R.blocks.values()) lo = boundsOf([m.lo.min, m.lo.max], lo);
  S.meshBounds = lo;
  dirty = true;
}

// One block's GL buffers: interleaved pos|normal, indexed where the indices fit.
function uploadMesh(gl, pos, nrm, idx, vc) {
  let lo = null;
  for (let i = 0; i < vc; i++) lo = boundsOf([[pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]]], lo);
  const m = { vbuf: gl.createBuffer(), ibuf: gl.createBuffer(), count: idx.length, type: 0, lo };
  const inter = (src, n) => { // interleave the chosen vertices as pos|normal
    const out = new Float32Array(n * 6);
    for (let j = 0; j < n; j++) {
      const i = src ? src[j] : j;
      out.set(pos.subarray(3 * i, 3 * i + 3), 6 * j);
      out.set(nrm.subarray(3 * i, 3 * i + 3), 6 * j + 3);
    }
    return out;
  };
  gl.bindBuffer(gl.ARRAY_BUFFER, m.vbuf);
  if (vc <= 65536 || R.uint) { // indexed: 16-bit works everywhere, 32-bit needs the extension
    gl.bufferData(gl.ARRAY_BUFFER, inter(null, vc), gl.STATIC_DRAW);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.ibuf);
    const small = vc <= 65536;
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, small ? new Uint16Array(idx) : idx, gl.STATIC_DRAW);
    m.type = small ? gl.UNSIGNED_SHORT : gl.UNSIGNED_INT;
  } else { // no OES_element_index_uint: expand to plain triangles for drawArrays
    gl.bufferData(gl.ARRAY_BUFFER, inter(idx, idx.length), gl.STATIC_DRAW);
  }
  return m;
}

// points: u32 count, f32 xyz[count*3]; coloured by z between robust low/high percentiles
function setPoints(buf) {
  if (buf.byteLength < 4) throw new Error('points payload too short');
  const n = new DataView(buf).getUint32(0, true);
  if (buf.byteLength < 4 + n * 12) throw new Error(`points payload truncated (${n})`);
  const xyz = new Float32Array(buf, 4, n * 3);
  const step = Math.max(1, Math.floor(n / 4000)), zs = [];
  for (let i = 0; i < n; i += step) zs.push(xyz[3 * i + 2]);
  zs.sort((a, b) => a - b);
  const z0 = zs.length ? zs[Math.floor(zs.length * 0.02)] : 0, z1 = zs.length ? zs[Math.floor(zs.length * 0.98)] : 1;
  const out = new Float32Array(n * 6);
  let b = null;
  for (let i = 0; i < n; i++) {
    const p = [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]];
    out.set(p, 6 * i);
    out.set(ramp((p[2] - z0) / Math.max(1e-3, z1 - z0)), 6 * i + 3);
    if (i % step === 0) b = boundsOf([p], b);
  }
  S.pointBounds = b;
  upload0('points', out);
}

// Fetch a binary resource once per version; at most one request in flight per kind.
function fetchBinary(kind, version, url, apply) {
  const r = S.bin[kind] || (S.bin[kind] = { have: undefined, busy: false });
  if (version === undefined || version === r.have || r.busy) return;
  r.busy = true;
  fetchTimeout(url, 15000)
    .then((res) => { if (!res.ok) throw new Error(`${url}: HTTP ${res.status}`); return res.arrayBuffer(); })
    .then((buf) => {
      r.have = version; // even if it fails to parse: wait for the next version instead of hammering
      apply(buf);
      updateGrid();
    })
    .catch((e) => console.warn(kind, e))
    .finally(() => { r.busy = false; });
}

function fetchTimeout(url, ms) {
  const ctl = new AbortController(), t = setTimeout(() => ctl.abort(), ms);
  return fetch(url, { cache: 'no-store', signal: ctl.signal }).finally(() => clearTimeout(t));
}

// ---------------------------------------------------------------- status panel
function updatePanel(st, boxes, gt) {
  const lat = st.snippet_latency_ms || {};
  setText('stat-frames', fmtInt(st.frames));
  setText('stat-fps', fmtFix(st.fps, 1));
  setText('stat-snippets', fmtInt(st.snippets));
  setText('stat-latency', fmtInt(lat.last));
  setText('stat-latency-p50', fmtInt(lat.p50));
  setText('stat-tracks', String(boxes.length));
  setText('stat-gt', fmtInt(Number.isFinite(st.gt_boxes) ? st.gt_boxes : gt.length));
  setText('stat-mesh', fmtInt(st.mesh_triangles));
  setText('stat-points', fmtInt(st.points));
  setText('stat-time', fmtFix(st.stream_time_s, 1));
  setText('stat-clients', fmtInt(st.clients));
  setText('stat-dropped', fmtInt(st.dropped));
  setConn(st.ended ? 'ended' : 'live');

  const metrics = st.metrics && typeof st.metrics === 'object' ? Object.entries(st.metrics) : [];
  fillTable('metrics', metrics, ([k, v]) => [[k], [Number.isFinite(v) ? v.toFixed(3) : String(v), 'n']]);
  const nodes = Array.isArray(st.nodes) ? st.nodes : [];
  fillTable('nodes', nodes, (n) => [[String(n.node ?? '?')], [String(n.state ?? '-')], [fmtInt(n.received), 'n'],
    [fmtInt(n.dropped), 'n'], [fmtFix(n.latency_p50_ms, 1), 'n']]);

  // tracked boxes per class, most frequent first
  const counts = new Map();
  for (const b of boxes) {
    const k = String(b.class ?? '?'), e = counts.get(k) || { n: 0, color: b.color };
    e.n++;
    counts.set(k, e);
  }
  const rows = [...counts].sort((a, b) => b[1].n - a[1].n || a[0].localeCompare(b[0]));
  const key = JSON.stringify(rows);
  if (S.tables.classes !== key) {
    S.tables.classes = key;
    const ul = $('classes');
    ul.textContent = '';
    for (const [name, e] of rows) {
      const li = document.createElement('li'), sw = document.createElement('span');
      sw.className = 'sw';
      sw.style.background = colorCss(e.color);
      li.appendChild(sw);
      li.appendChild(document.createTextNode(`${name}: ${e.n}`));
      ul.appendChild(li);
    }
  }
}

// One <tr> per item; rebuilt only when the contents change.
function fillTable(id, items, toCells) {
  const rows = items.map(toCells), key = JSON.stringify(rows);
  if (S.tables[id] === key) return;
  S.tables[id] = key;
  const body = $(id).tBodies[0] || $(id);
  body.textContent = '';
  for (const cells of rows) {
    const tr = document.createElement('tr');
    for (const [text, cls] of cells) cell(tr, text, cls);
    body.appendChild(tr);
  }
}

function setConn(state) {
  setText('stat-state', state);
  for (const c of ['live', 'ended', 'offline']) document.body.classList.toggle(c, c === (state === 'disconnected' ? 'offline' : state));
}

// Camera image: reload when its version changes; hide on 404.
const img = $('camera');
img.addEventListener('load', () => { img.hidden = false; $('camera-none').hidden = true; });
img.addEventListener('error', () => { img.hidden = true; $('camera-none').hidden = false; });
function updateImage(v) {
  if (v === undefined || v === null || v === S.imageVer) return;
  S.imageVer = v;
  img.src = `api/image?v=${encodeURIComponent(v)}`;
}

// ---------------------------------------------------------------- polling
function applyState(js) {
  const v = js.version || {}, st = js.status || {};
  const changed = (k) => v[k] === undefined || v[k] !== S.ver[k];
  const boxes = Array.isArray(js.boxes) ? js.boxes : [], gt = Array.isArray(js.gt) ? js.gt : [];
  let geom = false;
  if (changed('boxes')) { setBoxes(boxes); geom = true; }
  if (changed('gt')) { setGt(gt); geom = true; }
  // the frustum has no version of its own: compare it directly
  const frKey = JSON.stringify(js.frustum ?? null);
  if (changed('trajectory') || frKey !== S.ver.frustum) { setTrajectory(js.trajectory, js.frustum); geom = true; }
  if (geom) updateGrid();
  S.ver = { ...v, frustum: frKey };
  fetchBinary('mesh', v.mesh, `api/mesh/blocks?since=${S.meshVer}`, setMeshBlocks);
  fetchBinary('points', v.points, 'api/points', setPoints);
  updateImage(v.image);
  updatePanel(st, S.boxes, S.gt);
}

async function poll() {
  let js = null;
  try {
    const res = await fetchTimeout('api/state', 3000);
    if (!res.ok) throw new Error(`api/state: HTTP ${res.status}`);
    js = await res.json();
  } catch (e) {
    setConn('disconnected'); // server gone or restarting: keep polling
  }
  if (js) {
    try {
      applyState(js);
      S.updates++;
      setText('stat-updates', String(S.updates));
      document.body.dataset.ready = '1';
    } catch (e) {
      console.error('could not apply state:', e);
    }
  }
  setTimeout(poll, 250);
}

// ---------------------------------------------------------------- orbit camera input
function recentre() {
  const b = sceneBounds();
  cam.target = S.traj.length ? trajCentroid() : b ? scale(add(b.min, b.max), 0.5) : [0, 0, 1];
  if (b) cam.dist = clamp(Math.hypot(...sub(b.max, b.min)) * 1.2, 4, 500);
  dirty = true;
}

if (R) {
  let drag = null;
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  canvas.addEventListener('pointerdown', (e) => {
    drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.button === 1 || e.shiftKey };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) { // move the target in the view plane, one pixel ~ one pixel of world at the target
      const f = norm(sub(cam.target, eyePos())), right = norm(cross(f, [0, 0, 1])), up = cross(right, f);
      const k = 2 * cam.dist * Math.tan(cam.fov / 2) / (canvas.clientHeight || 1);
      cam.target = add(cam.target, add(scale(right, -dx * k), scale(up, dy * k)));
    } else {
      cam.az -= dx * 0.006;
      cam.el = clamp(cam.el + dy * 0.006, -1.55, 1.55);
    }
    cam.touched = dirty = true;
  });
  const end = (e) => { drag = null; if (canvas.hasPointerCapture(e.pointerId)) canvas.releasePointerCapture(e.pointerId); };
  canvas.addEventListener('pointerup', end);
  canvas.addEventListener('pointercancel', end);
  canvas.addEventListener('wheel', (e) => {
    e.preventDefault();
    const dy = e.deltaY * (e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1);
    cam.dist = clamp(cam.dist * Math.exp(dy * 0.0015), 0.2, 2000);
    cam.touched = dirty = true;
  }, { passive: false });
  canvas.addEventListener('dblclick', () => { cam.touched = true; recentre(); });
  window.addEventListener('resize', () => { dirty = true; });
  updateGrid();
  requestAnimationFrame(frame);
}

for (const k of Object.keys(show)) {
  const box = $(`show-${k}`);
  if (!box) continue;
  show[k] = box.checked;
  box.addEventListener('change', () => { show[k] = box.checked; dirty = true; });
}

poll();
