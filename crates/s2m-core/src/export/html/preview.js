// s2m motion preview: forward kinematics, the figure skinned to the joints and drawn shaded in
// perspective (WebGL; Canvas 2D where WebGL is unavailable), clocked by the <audio> element so
// motion and speech stay in sync.
//
// Inputs (all embedded in the page by export/html.rs, nothing is fetched):
// - <script type="application/json" id="s2m-motion">: the "s2m-motion" v1 JSON (fps, frames,
//   joints, parents with parent index < child index, offsets in metres with Y up, and per frame
//   44 local rotations as x, y, z, w quaternions: child world = parent world * local).
// - <script type="application/json" id="s2m-body">: the figure (export/mesh.rs): rest-pose
//   positions, normals, sRGB colours, the joint each vertex follows, triangle indices.
// - <audio id="s2m-audio">: the speech as a WAV data: URI (no src when there is no audio).
//
// Clock: while playing and the audio is advancing, time = audio.currentTime (extrapolated with
// performance.now() between its updates). When the audio cannot play (autoplay blocked, no
// output device, audio shorter than the motion) time runs on performance.now() alone, so the
// figure moves anyway. The slider seeks both.
//
// window.s2mPreview exposes the state for tests (time, frame, playing, clockSource, camera,
// renderer: "webgl" or "canvas2d").
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const canvas = $("s2m-canvas");
  const audio = $("s2m-audio");
  const slider = $("s2m-slider");

  function fail(msg) {
    const e = $("s2m-error");
    e.hidden = false;
    e.textContent = "cannot show this motion: " + msg;
    console.error("s2m preview: " + msg);
  }

  // ---------------------------------------------------------------- motion data
  let m;
  try {
    m = JSON.parse($("s2m-motion").textContent);
  } catch (err) {
    fail("motion JSON does not parse: " + err.message);
    return;
  }
  const J = Array.isArray(m.joints) ? m.joints.length : 0;
  const T = m.frames;
  const fps = m.fps;
  const bad =
    m.format !== "s2m-motion" ? "format is not s2m-motion" :
    m.version !== 1 ? "version is not 1" :
    !(fps > 0) ? "fps must be positive" :
    !(J > 0) || m.parents.length !== J || m.offsets.length !== J ? "joints/parents/offsets disagree" :
    !(T > 0) || m.quaternions.length !== T ? "frames does not match quaternions" :
    m.quaternions.some((q) => q.length !== 4 * J) ? "a frame does not hold 4 numbers per joint" :
    m.parents.some((p, j) => (j === 0 ? p !== -1 : !(p >= 0 && p < j))) ? "parents are not a tree in order" :
    "";
  if (bad) {
    fail(bad);
    return;
  }
  const duration = T / fps;
  const parents = m.parents;

  // All rotations in one array, normalised once (a zero quaternion becomes the identity).
  const quats = new Float64Array(T * J * 4);
  m.quaternions.forEach((frame, f) => {
    for (let j = 0; j < J; j++) {
      const o = 4 * j;
      const q = [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]];
      const n = Math.hypot(...q);
      quats.set(n > 1e-12 ? q.map((c) => c / n) : [0, 0, 0, 1], (f * J + j) * 4);
    }
  });

  // ---------------------------------------------------------------- the figure
  // s2m-body (export/mesh.rs, the figure the GLB holds): rest-pose vertices in metres, each
  // following one joint rigidly; triangles counter-clockwise seen from outside.
  let body;
  try {
    body = JSON.parse($("s2m-body").textContent);
  } catch (err) {
    fail("figure JSON does not parse: " + err.message);
    return;
  }
  const V = Array.isArray(body.joints) ? body.joints.length : 0;
  const badBody =
    !(V > 0) ? "the figure has no vertices" :
    !Array.isArray(body.positions) || body.positions.length !== 3 * V ||
    !Array.isArray(body.normals) || body.normals.length !== 3 * V ||
    !Array.isArray(body.colors) || body.colors.length !== 3 * V ? "figure arrays disagree" :
    body.joints.some((j) => !(j >= 0 && j < J)) ? "a figure vertex follows no joint" :
    !Array.isArray(body.indices) || body.indices.length % 3 !== 0 ||
    body.indices.some((i) => !(i >= 0 && i < V)) ? "figure triangles are not vertex triples" :
    "";
  if (badBody) {
    fail(badBody);
    return;
  }
  const restPos = new Float32Array(body.positions);
  const restNrm = new Float32Array(body.normals);
  const vJoint = new Uint16Array(body.joints);
  const vColor = new Float32Array(body.colors.map((c) => c / 255));
  const tris = V < 65536 ? new Uint16Array(body.indices) : new Uint32Array(body.indices);
  const skinPos = new Float32Array(3 * V), skinNrm = new Float32Array(3 * V);

  // ------------------------------------------------------------ quaternion maths
  // q = [x, y, z, w]
  function qmul(a, b) {
    return [
      a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
      a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
      a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
      a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
    ];
  }
  function rotate(q, v) {
    // v + 2w (u x v) + 2 u x (u x v), u = q.xyz
    const tx = 2 * (q[1] * v[2] - q[2] * v[1]);
    const ty = 2 * (q[2] * v[0] - q[0] * v[2]);
    const tz = 2 * (q[0] * v[1] - q[1] * v[0]);
    return [
      v[0] + q[3] * tx + (q[1] * tz - q[2] * ty),
      v[1] + q[3] * ty + (q[2] * tx - q[0] * tz),
      v[2] + q[3] * tz + (q[0] * ty - q[1] * tx),
    ];
  }
  // Local rotation of joint j at fractional frame position f (normalised lerp of neighbours).
  function localRotation(f, j) {
    const i0 = Math.min(T - 1, Math.max(0, Math.floor(f)));
    const i1 = Math.min(T - 1, i0 + 1);
    const a = Math.min(1, Math.max(0, f - i0));
    const o0 = (i0 * J + j) * 4, o1 = (i1 * J + j) * 4;
    const s = quats[o0] * quats[o1] + quats[o0 + 1] * quats[o1 + 1] +
      quats[o0 + 2] * quats[o1 + 2] + quats[o0 + 3] * quats[o1 + 3] < 0 ? -1 : 1;
    const q = [0, 1, 2, 3].map((k) => (1 - a) * quats[o0 + k] + a * s * quats[o1 + k]);
    const n = Math.hypot(q[0], q[1], q[2], q[3]) || 1;
    return q.map((c) => c / n);
  }
  // World positions and rotations of every joint; rest = true ignores the rotations.
  function pose(t, rest) {
    const f = t * fps;
    const pos = [], rot = [];
    for (let j = 0; j < J; j++) {
      const q = rest ? [0, 0, 0, 1] : localRotation(f, j);
      const p = parents[j];
      if (p < 0) {
        rot.push(q);
        pos.push(m.offsets[j].slice(0, 3));
      } else {
        rot.push(qmul(rot[p], q));
        const d = rotate(rot[p], m.offsets[j]);
        pos.push([pos[p][0] + d[0], pos[p][1] + d[1], pos[p][2] + d[2]]);
      }
    }
    return { pos, rot };
  }

  // --------------------------------------------------------------------- camera
  // Orbit around the centre of the figure at rest; yaw about Y, pitch about the camera's X axis.
  const rest = pose(0, true).pos;
  const lo = [0, 1, 2].map((k) => Math.min(...rest.map((p) => p[k])));
  const hi = [0, 1, 2].map((k) => Math.max(...rest.map((p) => p[k])));
  for (let v = 0; v < V; v++) {
    for (let k = 0; k < 3; k++) {
      lo[k] = Math.min(lo[k], restPos[3 * v + k]);
      hi[k] = Math.max(hi[k], restPos[3 * v + k]);
    }
  }
  const target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
  const size = Math.max(0.2, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  const floorY = lo[1] - 0.15 * size; // a reference grid just below the figure
  const FOV = (35 * Math.PI) / 180;
  const home = { yaw: 0.35, pitch: 0.15, dist: 1.25 * size };
  const cam = { ...home };
  let W = 0, H = 0, F = 1;

  // The camera's rotation (rows: its right, up and backward axes in world coordinates).
  function camAxes() {
    const cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw);
    const cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    return [[cy, 0, -sy], [-sp * sy, cp, -sp * cy], [cp * sy, sp, cp * cy]];
  }
  // World point -> [screen x, screen y, depth], or null when behind the camera.
  function project(p, R = camAxes()) {
    const d = [p[0] - target[0], p[1] - target[1], p[2] - target[2]];
    const x = R[0][0] * d[0] + R[0][1] * d[1] + R[0][2] * d[2];
    const y = R[1][0] * d[0] + R[1][1] * d[1] + R[1][2] * d[2];
    const z = R[2][0] * d[0] + R[2][1] * d[1] + R[2][2] * d[2];
    const depth = cam.dist - z;
    if (depth < 0.05 * size) return null;
    return [W / 2 + (F * x) / depth, H / 2 - (F * y) / depth, depth];
  }

  // Lights, in camera space (x right, y up, z toward the viewer): a key light from the upper
  // left front and a weaker fill from the right; ambient keeps the shadow side readable.
  const KEY = normalize([-0.45, 0.6, 0.65]), FILL = normalize([0.7, 0.05, 0.45]);
  const AMBIENT = 0.32, KEY_GAIN = 0.62, FILL_GAIN = 0.22;
  function normalize(v) {
    const n = Math.hypot(v[0], v[1], v[2]) || 1;
    return [v[0] / n, v[1] / n, v[2] / n];
  }

  // ---------------------------------------------------------------------- clock
  const hasAudio = audio.hasAttribute("src");
  let playing = false;
  let baseTime = 0, baseWall = 0; // while playing: time = baseTime + (now - baseWall) / 1000
  let audioOk = false; // audio.play() resolved for the current play
  let lastAudioTime = -1, lastAudioWall = 0;
  let source = "paused";
  let audioNote = hasAudio ? "" : " (no audio)";

  function clock() {
    if (!playing) return baseTime;
    const now = performance.now();
    if (audioOk && !audio.paused && !audio.ended && audio.readyState >= 2) {
      const at = audio.currentTime;
      if (at !== lastAudioTime) {
        lastAudioTime = at;
        lastAudioWall = now;
      }
      // Follow the audio while it advances; a stalled sink hands over to the timer.
      if (now - lastAudioWall < 500) {
        baseTime = lastAudioTime;
        baseWall = lastAudioWall;
        source = "audio";
        return baseTime + (now - baseWall) / 1000;
      }
    }
    source = "timer";
    return baseTime + (now - baseWall) / 1000;
  }

  function play() {
    if (playing) return;
    if (baseTime >= duration - 1e-9) baseTime = 0;
    playing = true;
    baseWall = performance.now();
    lastAudioTime = -1;
    audioOk = false;
    source = "timer";
    if (!hasAudio) return;
    try {
      audio.currentTime = baseTime;
      audio.play().then(
        () => {
          if (playing) audioOk = true;
          else audio.pause();
        },
        (err) => {
          audioNote = " (audio unavailable: " + err.name + ")";
        },
      );
    } catch (err) {
      audioNote = " (audio unavailable: " + err.name + ")";
    }
  }

  function pause() {
    if (!playing) return;
    baseTime = Math.min(clock(), duration);
    playing = false;
    audioOk = false;
    source = "paused";
    if (hasAudio) audio.pause();
    render();
  }

  function seek(t) {
    baseTime = Math.min(Math.max(0, t), duration);
    baseWall = performance.now();
    lastAudioTime = -1;
    if (hasAudio && audio.readyState >= 1) {
      try {
        audio.currentTime = baseTime;
      } catch (err) {
        audioNote = " (audio cannot seek: " + err.name + ")";
      }
    }
    render();
  }

  const frameOf = (t) => Math.min(T - 1, Math.max(0, Math.floor(t * fps + 1e-6)));

  // -------------------------------------------------------------------- drawing
  // Skinning: vertex v of joint j at rest r_j goes to world_j · (v − r_j), world_j being the
  // joint's posed rotation and position (the rest pose has no rotations).
  function skin(posed) {
    const M = posed.rot.map((q) => {
      const [x, y, z, w] = q;
      return [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
      ];
    });
    for (let v = 0; v < V; v++) {
      const j = vJoint[v], m = M[j], p = posed.pos[j], r = rest[j], o = 3 * v;
      const dx = restPos[o] - r[0], dy = restPos[o + 1] - r[1], dz = restPos[o + 2] - r[2];
      const nx = restNrm[o], ny = restNrm[o + 1], nz = restNrm[o + 2];
      skinPos[o] = p[0] + m[0] * dx + m[1] * dy + m[2] * dz;
      skinPos[o + 1] = p[1] + m[3] * dx + m[4] * dy + m[5] * dz;
      skinPos[o + 2] = p[2] + m[6] * dx + m[7] * dy + m[8] * dz;
      skinNrm[o] = m[0] * nx + m[1] * ny + m[2] * nz;
      skinNrm[o + 1] = m[3] * nx + m[4] * ny + m[5] * nz;
      skinNrm[o + 2] = m[6] * nx + m[7] * ny + m[8] * nz;
    }
  }

  // The floor grid's line segments, world coordinates.
  const floorLines = [];
  {
    const step = 0.25, n = 4;
    for (let i = -n; i <= n; i++) {
      floorLines.push(
        [target[0] + i * step, floorY, target[2] - n * step], [target[0] + i * step, floorY, target[2] + n * step],
        [target[0] - n * step, floorY, target[2] + i * step], [target[0] + n * step, floorY, target[2] + i * step]);
    }
  }
  const BACKGROUND = [0x1e, 0x21, 0x26], FLOOR = [0x34, 0x39, 0x43];

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth || 800, h = canvas.clientHeight || 600;
    if (w !== W || h !== H || canvas.width !== Math.round(w * dpr)) {
      W = w;
      H = h;
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    F = H / 2 / Math.tan(FOV / 2);
    return dpr;
  }

  // WebGL: depth-tested, back faces culled, per-pixel Lambert shading of the two lights.
  // Canvas 2D where WebGL is not available: the same triangles, flat-shaded, back to front.
  const renderer = makeWebGL() || makeCanvas2D();
  if (!renderer) {
    fail("this browser draws neither WebGL nor Canvas 2D");
    return;
  }

  function makeWebGL() {
    let gl = null;
    try {
      gl = canvas.getContext("webgl", { antialias: true, alpha: false, depth: true });
    } catch (err) {
      gl = null;
    }
    if (!gl) return null;
    const compile = (type, src) => {
      const sh = gl.createShader(type);
      gl.shaderSource(sh, src);
      gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      return sh;
    };
    const program = (vs, fs) => {
      const p = gl.createProgram();
      gl.attachShader(p, compile(gl.VERTEX_SHADER, vs));
      gl.attachShader(p, compile(gl.FRAGMENT_SHADER, fs));
      gl.linkProgram(p);
      if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
      return p;
    };
    let lit, flat;
    try {
      lit = program(
        "attribute vec3 aPos; attribute vec3 aNrm; attribute vec3 aCol;" +
        "uniform mat4 uView; uniform mat4 uProj; uniform mat3 uRot;" +
        "varying vec3 vN; varying vec3 vC;" +
        "void main() { vN = uRot * aNrm; vC = aCol; gl_Position = uProj * uView * vec4(aPos, 1.0); }",
        "precision mediump float; varying vec3 vN; varying vec3 vC;" +
        "uniform vec3 uKey; uniform vec3 uFill; uniform vec3 uGain;" +
        "void main() { vec3 n = normalize(vN);" +
        " float k = uGain.x + uGain.y * max(dot(n, uKey), 0.0) + uGain.z * max(dot(n, uFill), 0.0);" +
        " gl_FragColor = vec4(min(vC * k, 1.0), 1.0); }");
      flat = program(
        "attribute vec3 aPos; uniform mat4 uView; uniform mat4 uProj;" +
        "void main() { gl_Position = uProj * uView * vec4(aPos, 1.0); }",
        "precision mediump float; uniform vec3 uColor; void main() { gl_FragColor = vec4(uColor, 1.0); }");
    } catch (err) {
      console.warn("s2m preview: WebGL shaders failed (" + err.message + "); drawing with Canvas 2D");
      return null;
    }
    const buffer = (target, data, usage) => {
      const b = gl.createBuffer();
      gl.bindBuffer(target, b);
      gl.bufferData(target, data, usage);
      return b;
    };
    const posBuf = buffer(gl.ARRAY_BUFFER, skinPos, gl.DYNAMIC_DRAW);
    const nrmBuf = buffer(gl.ARRAY_BUFFER, skinNrm, gl.DYNAMIC_DRAW);
    const colBuf = buffer(gl.ARRAY_BUFFER, vColor, gl.STATIC_DRAW);
    const idxBuf = buffer(gl.ELEMENT_ARRAY_BUFFER, tris, gl.STATIC_DRAW);
    const wide = tris instanceof Uint32Array;
    if (wide && !gl.getExtension("OES_element_index_uint")) return null;
    const floorBuf = buffer(gl.ARRAY_BUFFER, new Float32Array(floorLines.flat()), gl.STATIC_DRAW);
    const loc = (p, names) => Object.fromEntries(names.map((n) =>
      [n, n[0] === "a" ? gl.getAttribLocation(p, n) : gl.getUniformLocation(p, n)]));
    const L = loc(lit, ["aPos", "aNrm", "aCol", "uView", "uProj", "uRot", "uKey", "uFill", "uGain"]);
    const Lf = loc(flat, ["aPos", "uView", "uProj", "uColor"]);
    const attrib = (location, buf) => {
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.enableVertexAttribArray(location);
      gl.vertexAttribPointer(location, 3, gl.FLOAT, false, 0, 0);
    };
    return {
      name: "webgl",
      draw(posed) {
        resize();
        gl.viewport(0, 0, canvas.width, canvas.height);
        gl.clearColor(...BACKGROUND.map((c) => c / 255), 1);
        gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
        gl.enable(gl.DEPTH_TEST);
        // View: camera-space = R · (p − target) − (0, 0, dist); column-major for WebGL.
        const R = camAxes();
        const t = [0, 1, 2].map((r) => -(R[r][0] * target[0] + R[r][1] * target[1] + R[r][2] * target[2]));
        t[2] -= cam.dist;
        const view = new Float32Array([
          R[0][0], R[1][0], R[2][0], 0, R[0][1], R[1][1], R[2][1], 0, R[0][2], R[1][2], R[2][2], 0, t[0], t[1], t[2], 1]);
        const f = 1 / Math.tan(FOV / 2), near = 0.02 * size, far = 40 * size;
        const proj = new Float32Array([
          f * H / W, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, (2 * far * near) / (near - far), 0]);
        const rot = new Float32Array([R[0][0], R[1][0], R[2][0], R[0][1], R[1][1], R[2][1], R[0][2], R[1][2], R[2][2]]);

        gl.useProgram(flat);
        gl.uniformMatrix4fv(Lf.uView, false, view);
        gl.uniformMatrix4fv(Lf.uProj, false, proj);
        gl.uniform3fv(Lf.uColor, FLOOR.map((c) => c / 255));
        gl.disableVertexAttribArray(L.aNrm);
        gl.disableVertexAttribArray(L.aCol);
        attrib(Lf.aPos, floorBuf);
        gl.drawArrays(gl.LINES, 0, floorLines.length);

        skin(posed);
        gl.useProgram(lit);
        gl.uniformMatrix4fv(L.uView, false, view);
        gl.uniformMatrix4fv(L.uProj, false, proj);
        gl.uniformMatrix3fv(L.uRot, false, rot);
        gl.uniform3fv(L.uKey, KEY);
        gl.uniform3fv(L.uFill, FILL);
        gl.uniform3fv(L.uGain, [AMBIENT, KEY_GAIN, FILL_GAIN]);
        gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
        gl.bufferSubData(gl.ARRAY_BUFFER, 0, skinPos);
        attrib(L.aPos, posBuf);
        gl.bindBuffer(gl.ARRAY_BUFFER, nrmBuf);
        gl.bufferSubData(gl.ARRAY_BUFFER, 0, skinNrm);
        attrib(L.aNrm, nrmBuf);
        attrib(L.aCol, colBuf);
        gl.enable(gl.CULL_FACE);
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, idxBuf);
        gl.drawElements(gl.TRIANGLES, tris.length, wide ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT, 0);
        gl.disable(gl.CULL_FACE);
      },
    };
  }

  function makeCanvas2D() {
    const ctx = canvas.getContext("2d");
    if (!ctx) return null;
    const order = new Uint32Array(tris.length / 3), depth = new Float32Array(tris.length / 3);
    const screen = new Float32Array(3 * V);
    const css = (c) => `rgb(${c[0]},${c[1]},${c[2]})`;
    return {
      name: "canvas2d",
      draw(posed) {
        const dpr = resize();
        ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
        ctx.fillStyle = css(BACKGROUND);
        ctx.fillRect(0, 0, W, H);
        const R = camAxes();
        ctx.strokeStyle = css(FLOOR);
        ctx.lineWidth = 1;
        for (let i = 0; i < floorLines.length; i += 2) {
          const a = project(floorLines[i], R), b = project(floorLines[i + 1], R);
          if (!a || !b) continue;
          ctx.beginPath();
          ctx.moveTo(a[0], a[1]);
          ctx.lineTo(b[0], b[1]);
          ctx.stroke();
        }
        skin(posed);
        for (let v = 0; v < V; v++) {
          const s = project([skinPos[3 * v], skinPos[3 * v + 1], skinPos[3 * v + 2]], R);
          screen.set(s ? s : [NaN, NaN, NaN], 3 * v);
        }
        // Front faces wind clockwise on a y-down screen; the rest are culled.
        let n = 0;
        for (let t = 0; t < tris.length; t += 3) {
          const a = 3 * tris[t], b = 3 * tris[t + 1], c = 3 * tris[t + 2];
          const area = (screen[b] - screen[a]) * (screen[c + 1] - screen[a + 1]) -
            (screen[b + 1] - screen[a + 1]) * (screen[c] - screen[a]);
          if (!(area < 0)) continue; // also skips NaN (behind the camera)
          depth[n] = screen[a + 2] + screen[b + 2] + screen[c + 2];
          order[n++] = t;
        }
        const idx = Array.from({ length: n }, (_, i) => i).sort((x, y) => depth[y] - depth[x]);
        for (const i of idx) {
          const t = order[i];
          let nx = 0, ny = 0, nz = 0, r = 0, g = 0, bl = 0;
          for (let k = 0; k < 3; k++) {
            const v = 3 * tris[t + k];
            nx += skinNrm[v]; ny += skinNrm[v + 1]; nz += skinNrm[v + 2];
            r += vColor[v]; g += vColor[v + 1]; bl += vColor[v + 2];
          }
          const cn = normalize([
            R[0][0] * nx + R[0][1] * ny + R[0][2] * nz,
            R[1][0] * nx + R[1][1] * ny + R[1][2] * nz,
            R[2][0] * nx + R[2][1] * ny + R[2][2] * nz]);
          const k = AMBIENT + KEY_GAIN * Math.max(0, cn[0] * KEY[0] + cn[1] * KEY[1] + cn[2] * KEY[2]) +
            FILL_GAIN * Math.max(0, cn[0] * FILL[0] + cn[1] * FILL[1] + cn[2] * FILL[2]);
          const col = [r, g, bl].map((c) => Math.round(Math.min(1, (c / 3) * k) * 255));
          const a = 3 * tris[t], b = 3 * tris[t + 1], c = 3 * tris[t + 2];
          ctx.fillStyle = ctx.strokeStyle = css(col);
          ctx.beginPath();
          ctx.moveTo(screen[a], screen[a + 1]);
          ctx.lineTo(screen[b], screen[b + 1]);
          ctx.lineTo(screen[c], screen[c + 1]);
          ctx.closePath();
          ctx.fill();
          ctx.stroke(); // hides the hairline seams between neighbouring triangles
        }
      },
    };
  }

  function draw(t) {
    renderer.draw(pose(t, false));
  }

  // ------------------------------------------------------------------ UI wiring
  slider.max = String(T - 1);
  $("s2m-info").textContent = `${J} joints, ${T} frames at ${fps} fps (${duration.toFixed(2)} s)`;
  $("s2m-play").addEventListener("click", play);
  $("s2m-pause").addEventListener("click", pause);
  slider.addEventListener("input", () => seek(Number(slider.value) / fps));
  document.addEventListener("keydown", (e) => {
    if (e.target === slider) return;
    if (e.key === " ") {
      e.preventDefault();
      playing ? pause() : play();
    } else if ((e.key === "ArrowLeft" || e.key === "ArrowRight") && !playing) {
      seek((frameOf(baseTime) + (e.key === "ArrowLeft" ? -1 : 1)) / fps);
    }
  });

  // Orbit: drag rotates, wheel zooms, double-click resets the view.
  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY };
    canvas.setPointerCapture(e.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    cam.yaw += (e.clientX - drag.x) * 0.01;
    cam.pitch = Math.min(1.5, Math.max(-1.5, cam.pitch + (e.clientY - drag.y) * 0.01));
    drag = { x: e.clientX, y: e.clientY };
  });
  const endDrag = () => {
    drag = null;
    canvas.classList.remove("dragging");
  };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    cam.dist = Math.min(10 * size, Math.max(0.3 * size, cam.dist * Math.exp(e.deltaY * 0.001)));
  }, { passive: false });
  canvas.addEventListener("dblclick", () => Object.assign(cam, home));

  function tick() {
    if (playing && clock() >= duration) {
      pause();
      baseTime = duration;
    }
    render();
    requestAnimationFrame(tick);
  }

  // Draws the figure and updates the labels for the current clock. Called every animation frame
  // and at once by pause() and seek(), so the labels never lag a click by one frame.
  function render() {
    const t = clock();
    const f = frameOf(t);
    if (document.activeElement !== slider || playing) slider.value = String(f);
    $("s2m-frame").textContent = `frame ${f} / ${T - 1}`;
    $("s2m-time").textContent = `${t.toFixed(2)} s / ${duration.toFixed(2)} s`;
    $("s2m-clock").textContent = `clock: ${source}${audioNote}`;
    $("s2m-play").disabled = playing;
    $("s2m-pause").disabled = !playing;
    draw(t);
  }

  window.s2mPreview = {
    frames: T,
    fps,
    duration,
    get time() { return clock(); },
    get frame() { return frameOf(clock()); },
    get playing() { return playing; },
    get clockSource() { return source; },
    get camera() { return { ...cam }; },
    renderer: renderer.name,
    play,
    pause,
    seek,
    ready: false,
  };
  tick();
  window.s2mPreview.ready = true;
})();
