// Headless-Chromium test of the s2m HTML motion preview (crates/s2m-core/src/export/html.rs).
//
//   node preview.test.mjs PAGE.html [--out DIR]
//
// PAGE.html: a page written by `cargo run -p s2m-core --example write_preview -- PAGE.html 8`
// (8 s of motion and audio; any preview page of at least 4 s works: screenshots of a WebGL
// canvas take up to ~2 s on a loaded machine without a GPU). --out DIR keeps the screenshots.
// Chromium: $CHROMIUM, else /usr/bin/chromium (Debian's package) and a few usual paths;
// launched headless with --autoplay-policy=no-user-gesture-required and
// --enable-unsafe-swiftshader (WebGL on the CPU where there is no GPU).
//
// Fails (exit 1) on any console error, page error, or request that is not file: or data:,
// and unless: the page draws with WebGL; the figure occupies the frame (see FIGURE below);
// play advances the clock; two screenshots 0.6 s apart differ; pause stops the clock and the
// picture; the slider seeks the motion and the audio to the frame asked for; a mouse drag
// (orbit) and the wheel (zoom) change the picture; playback stops at the last frame; with
// audio.play() rejected (autoplay blocked) the figure still moves on the timer; with WebGL
// unavailable the Canvas 2D fallback draws the figure, occupying the frame, and moves it.
// Exit 2: bad arguments, or no Chromium.

import fs from "node:fs";
import path from "node:path";
import { pathToFileURL } from "node:url";
import { chromium } from "playwright-core";

const started = Date.now();
const args = process.argv.slice(2);
const outAt = args.indexOf("--out");
const outDir = outAt >= 0 ? args.splice(outAt, 2)[1] : null;
if (args.length !== 1 || !fs.existsSync(args[0])) {
  console.error("usage: node preview.test.mjs PAGE.html [--out DIR]" + (args[0] ? `\nno such file: ${args[0]}` : ""));
  process.exit(2);
}
const pageUrl = pathToFileURL(path.resolve(args[0])).href;
const candidates = process.env.CHROMIUM ? [process.env.CHROMIUM] : ["/usr/bin/chromium",
  "/usr/bin/chromium-browser", "/usr/bin/google-chrome", "/usr/bin/google-chrome-stable"];
const executablePath = candidates.find((p) => fs.existsSync(p));
if (!executablePath) {
  console.error(`chromium not found (tried ${candidates.join(", ")}): apt-get install -y chromium, or set CHROMIUM`);
  process.exit(2);
}
if (outDir) fs.mkdirSync(outDir, { recursive: true });

class Failure extends Error {}
let checks = 0;
function check(ok, what, detail = "") {
  if (!ok) throw new Failure(`${what}${detail ? ": " + detail : ""}`);
  checks++;
  console.log(`ok   ${what}${detail ? " (" + detail + ")" : ""}`);
}
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// Console errors, page errors and foreign requests of every page, reported at each check.
const problems = [];
function watch(page, label) {
  page.on("console", (m) => {
    if (m.type() === "error") problems.push(`${label}: console error: ${m.text()}`);
  });
  page.on("pageerror", (e) => problems.push(`${label}: page error: ${e.message}`));
  page.on("crash", () => problems.push(`${label}: page crashed`));
  page.on("request", (r) => {
    if (!/^(file|data):/.test(r.url())) problems.push(`${label}: request to ${r.url().slice(0, 100)}`);
  });
  page.on("requestfailed", (r) => problems.push(`${label}: request failed: ${r.url().slice(0, 100)}`));
}
function noProblems(when) {
  check(problems.length === 0, `no console/page errors or network requests ${when}`, problems.join("; "));
}

const browser = await chromium.launch({
  executablePath,
  headless: true,
  args: ["--autoplay-policy=no-user-gesture-required", "--enable-unsafe-swiftshader"],
});
const watchdog = setTimeout(() => {
  console.error("FAIL browser preview test: timed out after 150 s");
  process.exit(1);
}, 150_000);
let failed = null;
try {
  const context = await browser.newContext({ viewport: { width: 900, height: 640 } });
  // Anything that is not file:/data: is refused as well as reported, so nothing can hang on it.
  await context.route((u) => !/^(file|data):$/.test(u.protocol), (route) => route.abort());
  // Screenshots are compared pixel by pixel in a blank page of their own.
  const scratch = await context.newPage();
  async function differingPixels(a, b) {
    return scratch.evaluate(async ([a, b]) => {
      const pixels = async (b64) => {
        const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
        const bmp = await createImageBitmap(new Blob([bytes], { type: "image/png" }));
        const c = new OffscreenCanvas(bmp.width, bmp.height).getContext("2d");
        c.drawImage(bmp, 0, 0);
        return c.getImageData(0, 0, bmp.width, bmp.height).data;
      };
      const [pa, pb] = [await pixels(a), await pixels(b)];
      if (pa.length !== pb.length) return Infinity;
      let n = 0;
      for (let i = 0; i < pa.length; i += 4) {
        if (pa[i] !== pb[i] || pa[i + 1] !== pb[i + 1] || pa[i + 2] !== pb[i + 2]) n++;
      }
      return n;
    }, [a.toString("base64"), b.toString("base64")]);
  }
  const MIN_CHANGED = 200; // pixels: a visible change of the figure, not one antialiased edge

  // FIGURE: how much of the canvas the figure covers. A pixel is the figure's when one of its
  // channels differs from the background (#1e2126) by more than 32 levels: the floor grid
  // (#343943, at most 29 away) never is, the darkest shading of the figure (ambient only, 32%
  // of its colours) is. Bounds, for the default view of the 44-joint figure: 3–60% of the
  // canvas's pixels (a visible figure that is not a close-up of one part), and the figure's
  // bounding box at least 30% of the canvas's height (framed, not a speck in the distance).
  const FIGURE = { threshold: 32, minFraction: 0.03, maxFraction: 0.6, minHeight: 0.3 };
  async function figureStats(png) {
    return scratch.evaluate(async ([b64, bg, threshold]) => {
      const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
      const bmp = await createImageBitmap(new Blob([bytes], { type: "image/png" }));
      const c = new OffscreenCanvas(bmp.width, bmp.height).getContext("2d");
      c.drawImage(bmp, 0, 0);
      const d = c.getImageData(0, 0, bmp.width, bmp.height).data;
      let n = 0, top = Infinity, bottom = -1, left = Infinity, right = -1;
      for (let y = 0; y < bmp.height; y++) {
        for (let x = 0; x < bmp.width; x++) {
          const i = 4 * (y * bmp.width + x);
          const diff = Math.max(Math.abs(d[i] - bg[0]), Math.abs(d[i + 1] - bg[1]), Math.abs(d[i + 2] - bg[2]));
          if (diff > threshold) {
            n++;
            top = Math.min(top, y); bottom = Math.max(bottom, y);
            left = Math.min(left, x); right = Math.max(right, x);
          }
        }
      }
      return { fraction: n / (bmp.width * bmp.height), height: n ? (bottom - top + 1) / bmp.height : 0,
        width: n ? (right - left + 1) / bmp.width : 0, size: [bmp.width, bmp.height] };
    }, [png.toString("base64"), [0x1e, 0x21, 0x26], FIGURE.threshold]);
  }
  // Intersection over union of two screenshots' figure pixels (same threshold).
  async function figureOverlap(a, b) {
    return scratch.evaluate(async ([a, b, bg, threshold]) => {
      const mask = async (b64) => {
        const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
        const bmp = await createImageBitmap(new Blob([bytes], { type: "image/png" }));
        const c = new OffscreenCanvas(bmp.width, bmp.height).getContext("2d");
        c.drawImage(bmp, 0, 0);
        const d = c.getImageData(0, 0, bmp.width, bmp.height).data;
        const m = new Uint8Array(bmp.width * bmp.height);
        for (let i = 0; i < m.length; i++) {
          m[i] = Math.max(Math.abs(d[4 * i] - bg[0]), Math.abs(d[4 * i + 1] - bg[1]),
            Math.abs(d[4 * i + 2] - bg[2])) > threshold ? 1 : 0;
        }
        return m;
      };
      const [ma, mb] = [await mask(a), await mask(b)];
      if (ma.length !== mb.length) return 0;
      let both = 0, either = 0;
      for (let i = 0; i < ma.length; i++) {
        both += ma[i] & mb[i];
        either += ma[i] | mb[i];
      }
      return either ? both / either : 0;
    }, [a.toString("base64"), b.toString("base64"), [0x1e, 0x21, 0x26], FIGURE.threshold]);
  }
  async function checkFigure(png, what) {
    const f = await figureStats(png);
    const detail = `${(100 * f.fraction).toFixed(1)}% of the ${f.size.join("×")} canvas, ` +
      `bounding box ${(100 * f.height).toFixed(0)}% of its height and ${(100 * f.width).toFixed(0)}% of its width`;
    check(f.fraction >= FIGURE.minFraction && f.fraction <= FIGURE.maxFraction && f.height >= FIGURE.minHeight,
      `${what}: the figure occupies the frame`, detail);
  }

  // ---------------------------------------------------------------- the page, with audio
  const page = await context.newPage();
  watch(page, "page");
  await page.goto(pageUrl, { waitUntil: "load" });
  await page.waitForFunction(() => window.s2mPreview?.ready, null, { timeout: 10_000 })
    .catch(() => { throw new Failure(`page did not start: ${problems.join("; ") || "window.s2mPreview.ready never set"}`); });
  noProblems("after loading");
  const canvas = page.locator("#s2m-canvas");
  let shots = 0;
  async function shot(name) {
    const png = await canvas.screenshot();
    if (outDir) fs.writeFileSync(path.join(outDir, `${String(++shots).padStart(2, "0")}-${name}.png`), png);
    return png;
  }
  const state = () => page.evaluate(() => {
    const p = window.s2mPreview, a = document.getElementById("s2m-audio");
    return {
      time: p.time, frame: p.frame, playing: p.playing, source: p.clockSource, camera: p.camera,
      frames: p.frames, fps: p.fps, duration: p.duration,
      audio: { paused: a.paused, currentTime: a.currentTime, duration: a.duration, readyState: a.readyState, error: a.error && a.error.code },
      frameText: document.getElementById("s2m-frame").textContent,
      timeText: document.getElementById("s2m-time").textContent,
      clockText: document.getElementById("s2m-clock").textContent,
      errorShown: !document.getElementById("s2m-error").hidden,
    };
  });

  let s = await state();
  check(!s.errorShown, "page shows no error message");
  const renderer = await page.evaluate(() => window.s2mPreview.renderer);
  check(renderer === "webgl", "the page draws with WebGL", renderer);
  check(s.frames >= 60 && s.fps > 0, "motion parsed", `${s.frames} frames at ${s.fps} fps`);
  check(!s.playing && s.time === 0 && s.frameText === `frame 0 / ${s.frames - 1}`, "starts paused at frame 0", s.frameText);
  await page.waitForFunction(() => document.getElementById("s2m-audio").readyState >= 1, null, { timeout: 5_000 })
    .catch(() => {});
  s = await state();
  check(s.audio.error === null && Math.abs(s.audio.duration - s.duration) < 0.05,
    "embedded WAV decodes to the motion's length", `audio ${s.audio.duration} s, motion ${s.duration} s, error ${s.audio.error}`);

  // Play: the clock advances and the picture changes.
  const still = await shot("frame0");
  await checkFigure(still, "frame 0");
  await page.click("#s2m-play");
  await sleep(700);
  s = await state();
  check(s.playing && s.time > 0.3 && s.time < 2.0, "play advances the clock", `t = ${s.time.toFixed(3)} s after 0.7 s, clock ${s.source}`);
  check(s.frameText !== `frame 0 / ${s.frames - 1}`, "frame counter advances", s.frameText);
  if (s.source === "audio") {
    check(Math.abs(s.time - s.audio.currentTime) < 0.1, "motion clock follows audio.currentTime",
      `motion ${s.time.toFixed(3)} s, audio ${s.audio.currentTime.toFixed(3)} s`);
  } else {
    console.log(`note audio is not driving the clock here (${s.clockText}); the timer is`);
  }
  const a = await shot("playing-a");
  await sleep(600);
  const b = await shot("playing-b");
  let n = await differingPixels(a, b);
  check(n >= MIN_CHANGED, "screenshots 0.6 s apart differ while playing", `${n} pixels differ`);
  n = await differingPixels(still, b);
  check(n >= MIN_CHANGED, "playing picture differs from frame 0", `${n} pixels differ`);

  // Pause: clock and picture stop, audio pauses.
  await page.click("#s2m-pause");
  const p0 = await state();
  const pa = await shot("paused-a");
  await sleep(500);
  const p1 = await state();
  const pb = await shot("paused-b");
  check(!p1.playing && p0.time === p1.time && p0.frameText === p1.frameText, "pause stops the clock",
    `t = ${p0.time} then ${p1.time} s, "${p0.frameText}" then "${p1.frameText}", playing ${p1.playing}`);
  check(p1.audio.paused, "pause pauses the audio");
  n = await differingPixels(pa, pb);
  check(n === 0, "paused picture does not change", `${n} pixels differ`);

  // Scrub: the slider seeks motion and audio.
  const seekShots = [];
  for (const f of [20, 60]) {
    await page.locator("#s2m-slider").fill(String(f));
    await sleep(150);
    s = await state();
    check(s.frame === f && s.frameText === `frame ${f} / ${s.frames - 1}` && Math.abs(s.time - f / s.fps) < 1e-6,
      `slider seeks to frame ${f}`, `${s.frameText}, ${s.timeText}`);
    check(Math.abs(s.audio.currentTime - f / s.fps) < 0.05, `slider seeks the audio to ${(f / s.fps).toFixed(2)} s`,
      `audio at ${s.audio.currentTime.toFixed(3)} s`);
    seekShots.push(await shot(`frame${f}`));
    await checkFigure(seekShots[seekShots.length - 1], `frame ${f}`);
  }
  n = await differingPixels(seekShots[0], seekShots[1]);
  check(n >= MIN_CHANGED, "frames 20 and 60 look different", `${n} pixels differ`);
  await page.click("#s2m-play");
  await sleep(400);
  s = await state();
  await page.click("#s2m-pause");
  check(s.time > 60 / s.fps + 0.15 && s.time < 60 / s.fps + 1.5, "play resumes from the slider position", `t = ${s.time.toFixed(3)} s`);

  // Orbit and zoom.
  const box = await canvas.boundingBox();
  const beforeOrbit = await shot("before-orbit");
  const cam0 = (await state()).camera;
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 160, box.y + box.height / 2 + 40, { steps: 8 });
  await page.mouse.up();
  await sleep(150);
  const afterOrbit = await shot("after-orbit");
  const cam1 = (await state()).camera;
  n = await differingPixels(beforeOrbit, afterOrbit);
  check(n >= MIN_CHANGED && cam1.yaw !== cam0.yaw, "mouse drag orbits the view",
    `yaw ${cam0.yaw.toFixed(2)} -> ${cam1.yaw.toFixed(2)}, ${n} pixels differ`);
  await page.mouse.wheel(0, 500);
  await sleep(150);
  const afterZoom = await shot("after-zoom");
  const cam2 = (await state()).camera;
  n = await differingPixels(afterOrbit, afterZoom);
  check(n >= MIN_CHANGED && cam2.dist > cam1.dist, "wheel zooms", `distance ${cam1.dist.toFixed(2)} -> ${cam2.dist.toFixed(2)} m, ${n} pixels differ`);

  // The end: playback stops on the last frame.
  s = await state();
  await page.locator("#s2m-slider").fill(String(s.frames - 6));
  await page.click("#s2m-play");
  await page.waitForFunction(() => !window.s2mPreview.playing, null, { timeout: 3_000 }).catch(() => {});
  s = await state();
  check(!s.playing && s.frame === s.frames - 1, "playback stops at the last frame", s.frameText);
  noProblems("on the main page");

  // ------------------------------------------- audio refused: the timer drives the motion
  const blocked = await context.newPage();
  watch(blocked, "blocked-audio page");
  await blocked.addInitScript(() => {
    HTMLMediaElement.prototype.play = function () {
      return Promise.reject(new DOMException("play() refused by the test", "NotAllowedError"));
    };
  });
  await blocked.goto(pageUrl, { waitUntil: "load" });
  await blocked.waitForFunction(() => window.s2mPreview?.ready, null, { timeout: 10_000 });
  const before = await blocked.locator("#s2m-canvas").screenshot();
  await blocked.click("#s2m-play");
  await sleep(700);
  const fb = await blocked.evaluate(() => ({
    time: window.s2mPreview.time, source: window.s2mPreview.clockSource,
    text: document.getElementById("s2m-clock").textContent,
  }));
  const after = await blocked.locator("#s2m-canvas").screenshot();
  check(fb.time > 0.3 && fb.source === "timer", "with audio.play() refused the clock falls back to the timer",
    `t = ${fb.time.toFixed(3)} s, ${fb.text}`);
  n = await differingPixels(before, after);
  check(n >= MIN_CHANGED, "with audio refused the figure still moves", `${n} pixels differ`);

  // ------------------------------------------- no WebGL: the Canvas 2D fallback draws it
  const plain = await context.newPage();
  watch(plain, "no-WebGL page");
  await plain.addInitScript(() => {
    const getContext = HTMLCanvasElement.prototype.getContext;
    HTMLCanvasElement.prototype.getContext = function (type, ...rest) {
      return /webgl/i.test(type) ? null : getContext.call(this, type, ...rest);
    };
  });
  await plain.goto(pageUrl, { waitUntil: "load" });
  await plain.waitForFunction(() => window.s2mPreview?.ready, null, { timeout: 10_000 });
  const r2 = await plain.evaluate(() => window.s2mPreview.renderer);
  check(r2 === "canvas2d", "without WebGL the page falls back to Canvas 2D", r2);
  await plain.evaluate(() => window.s2mPreview.seek(20 / window.s2mPreview.fps));
  const flat20 = await plain.locator("#s2m-canvas").screenshot();
  if (outDir) fs.writeFileSync(path.join(outDir, `${String(++shots).padStart(2, "0")}-canvas2d-frame20.png`), flat20);
  await checkFigure(flat20, "Canvas 2D, frame 20");
  const iou = await figureOverlap(seekShots[0], flat20);
  check(iou >= 0.85, "Canvas 2D draws the same figure as WebGL",
    `figure pixels at frame 20 overlap ${(100 * iou).toFixed(1)}% (intersection over union)`);
  await plain.evaluate(() => window.s2mPreview.seek(60 / window.s2mPreview.fps));
  const flat60 = await plain.locator("#s2m-canvas").screenshot();
  n = await differingPixels(flat20, flat60);
  check(n >= MIN_CHANGED, "Canvas 2D: frames 20 and 60 look different", `${n} pixels differ`);
  noProblems("at the end");
} catch (e) {
  failed = e;
} finally {
  clearTimeout(watchdog);
  await browser.close();
}
const secs = ((Date.now() - started) / 1000).toFixed(1);
if (failed) {
  console.error(`FAIL browser preview test: ${failed instanceof Failure ? failed.message : failed.stack}`);
  if (problems.length && !(failed instanceof Failure && failed.message.includes(problems[0]))) {
    console.error("also seen: " + problems.join("; "));
  }
  process.exit(1);
}
console.log(`browser preview test: ${checks} checks passed in ${secs} s (${executablePath})`);
