// s2m motion preview: forward kinematics and a Canvas 2D perspective drawing of the skeleton,
// clocked by the <audio> element so motion and speech stay in sync.
//
// Inputs (both embedded in the page by export/html.rs, nothing is fetched):
// - <script type="application/json" id="s2m-motion">: the "s2m-motion" v1 JSON (fps, frames,
//   joints, parents with parent index < child index, offsets in metres with Y up, and per frame
//   44 local rotations as x, y, z, w quaternions: child world = parent world * local).
// - <audio id="s2m-audio">: the speech as a WAV data: URI (no src when there is no audio).
//
// Clock: while playing and the audio is advancing, time = audio.currentTime (extrapolated with
// performance.now() between its updates). When the audio cannot play (autoplay blocked, no
// output device, audio shorter than the motion) time runs on performance.now() alone, so the
// figure moves anyway. The slider seeks both.
//
// window.s2mPreview exposes the state for tests (time, frame, playing, clockSource, camera).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const canvas = $("s2m-canvas");
  const ctx = canvas.getContext("2d");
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

  // Drawing style per joint (the bone from its parent to it): finger bones thin, left blue,
  // right orange, the spine grey.
  const isFinger = m.joints.map((n) => /index|middle|pinky|ring|thumb/.test(n));
  const color = m.joints.map((n) =>
    n.startsWith("left") ? "#5fa8ff" : n.startsWith("right") ? "#ff9f4a" : "#c8ccd4");
  const headJoint = m.joints.indexOf("head");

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
  // Orbit around the centre of the rest pose; yaw about Y, pitch about the camera's X axis.
  const rest = pose(0, true).pos;
  const lo = [0, 1, 2].map((k) => Math.min(...rest.map((p) => p[k])));
  const hi = [0, 1, 2].map((k) => Math.max(...rest.map((p) => p[k])));
  const target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
  const size = Math.max(0.2, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  const floorY = lo[1] - 0.15 * size; // a reference grid just below the figure
  const FOV = (35 * Math.PI) / 180;
  const home = { yaw: 0.35, pitch: 0.15, dist: 1.7 * size };
  const cam = { ...home };
  let W = 0, H = 0, F = 1;

  // World point -> [screen x, screen y, depth], or null when behind the camera.
  function project(p) {
    const dx = p[0] - target[0], dy = p[1] - target[1], dz = p[2] - target[2];
    const cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw);
    const cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    const x1 = cy * dx - sy * dz, z1 = sy * dx + cy * dz;
    const y2 = cp * dy - sp * z1, z2 = sp * dy + cp * z1;
    const depth = cam.dist - z2;
    if (depth < 0.05 * size) return null;
    return [W / 2 + (F * x1) / depth, H / 2 - (F * y2) / depth, depth];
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
  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth || 800, h = canvas.clientHeight || 600;
    if (w !== W || h !== H || canvas.width !== Math.round(w * dpr)) {
      W = w;
      H = h;
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    F = H / 2 / Math.tan(FOV / 2);
  }

  function drawFloor() {
    ctx.strokeStyle = "#343943";
    ctx.lineWidth = 1;
    const step = 0.25, n = 4;
    for (let i = -n; i <= n; i++) {
      for (const [a, b] of [
        [[target[0] + i * step, floorY, target[2] - n * step], [target[0] + i * step, floorY, target[2] + n * step]],
        [[target[0] - n * step, floorY, target[2] + i * step], [target[0] + n * step, floorY, target[2] + i * step]],
      ]) {
        const pa = project(a), pb = project(b);
        if (!pa || !pb) continue;
        ctx.beginPath();
        ctx.moveTo(pa[0], pa[1]);
        ctx.lineTo(pb[0], pb[1]);
        ctx.stroke();
      }
    }
  }

  function draw(t) {
    resize();
    ctx.fillStyle = "#1e2126";
    ctx.fillRect(0, 0, W, H);
    drawFloor();

    const { pos, rot } = pose(t, false);
    const pts = pos.map(project);
    // Painter's algorithm: bones, joint dots and the head, far to near.
    const items = [];
    for (let j = 0; j < J; j++) {
      const r = isFinger[j] ? 0.006 : 0.025; // metres
      const a = pts[j];
      if (!a) continue;
      const p = parents[j];
      if (p >= 0 && pts[p]) {
        const b = pts[p];
        items.push({ depth: (a[2] + b[2]) / 2, kind: "bone", a, b, w: (2 * r * F) / ((a[2] + b[2]) / 2), c: color[j] });
      }
      items.push({ depth: a[2] - 1e-4, kind: "dot", a, w: (1.3 * r * F) / a[2], c: "#f2f3f5" });
    }
    if (headJoint >= 0) {
      const hr = rot[headJoint], hp = pos[headJoint];
      const centre = rotate(hr, [0, 0.09, 0.01]);
      const nose = rotate(hr, [0, 0.08, 0.11]);
      const c = project([hp[0] + centre[0], hp[1] + centre[1], hp[2] + centre[2]]);
      const n = project([hp[0] + nose[0], hp[1] + nose[1], hp[2] + nose[2]]);
      if (c) items.push({ depth: c[2], kind: "head", a: c, w: (0.1 * F) / c[2], c: "#c8ccd4" });
      if (n) items.push({ depth: n[2], kind: "dot", a: n, w: (0.02 * F) / n[2], c: "#ff6b6b" });
    }
    items.sort((x, y) => y.depth - x.depth);
    ctx.lineCap = "round";
    for (const it of items) {
      if (it.kind === "bone") {
        ctx.strokeStyle = it.c;
        ctx.lineWidth = Math.max(1, it.w);
        ctx.beginPath();
        ctx.moveTo(it.b[0], it.b[1]);
        ctx.lineTo(it.a[0], it.a[1]);
        ctx.stroke();
      } else {
        ctx.fillStyle = it.c;
        ctx.globalAlpha = it.kind === "head" ? 0.55 : 1;
        ctx.beginPath();
        ctx.arc(it.a[0], it.a[1], Math.max(1, it.w), 0, 2 * Math.PI);
        ctx.fill();
        ctx.globalAlpha = 1;
      }
    }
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
    play,
    pause,
    seek,
    ready: false,
  };
  tick();
  window.s2mPreview.ready = true;
})();
