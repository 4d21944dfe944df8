// Drive the system Chromium with playwright-core for the `toporig view` browser test.
// Reads one JSON command per stdin line, answers one JSON line on stdout:
//   {"cmd": "open", "url": ..., "width": 1280, "height": 800}
//   {"cmd": "wait_canvas", "timeout_ms": 60000}        -> {"ok": true}
//   {"cmd": "shot", "path": "a.png"}                     -> {"ok": true, "ms": ...}
//   {"cmd": "wait_change", "path": "b.png", "timeout_ms": 20000}
//        screenshots until the page differs from the last "shot"; {"ok", "ms" since the command}
//   {"cmd": "wait_stable", "path": "c.png", "interval_ms": 300, "timeout_ms": 30000}
//        screenshots until two in a row are identical (the page has finished redrawing)
//   shot / wait_change / wait_stable take an optional "clip": {x, y, width, height}
//   {"cmd": "ws_frames", "since": epoch_ms} -> {"frames": [[epoch ms, bytes], ...]} websocket
//        frames the page received (viser's websocket lives in a worker; playwright sees it)
//   {"cmd": "eval", "js": "..."}                         -> {"ok": true, "value": ...}
//   {"cmd": "close"}
// Environment: CHROMIUM (default /usr/bin/chromium).
import { chromium } from "playwright-core";
import { createInterface } from "node:readline";
import { writeFileSync } from "node:fs";

const executablePath = process.env.CHROMIUM || "/usr/bin/chromium";
const args = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
  "--disable-component-update", "--disable-sync", "--no-first-run", "--use-angle=swiftshader",
  "--enable-unsafe-swiftshader", "--disable-dev-shm-usage"];
let browser = null;
let page = null;
let last = null;
const frames = []; // [epoch ms, bytes] of websocket frames the page received

function reply(obj) { process.stdout.write(JSON.stringify(obj) + "\n"); }

async function handle(msg) {
  if (msg.cmd === "open") {
    browser = await chromium.launch({ executablePath, args, headless: true });
    page = await browser.newPage({ viewport: { width: msg.width || 1280, height: msg.height || 800 } });
    page.on("console", (m) => process.stderr.write(`[console] ${m.text()}\n`));
    page.setDefaultTimeout(msg.timeout_ms || 120000);
    page.on("websocket", (ws) => ws.on("framereceived", (f) => {
      frames.push([Date.now(), f.payload.length]);
      if (frames.length > 10000) frames.splice(0, 5000);
    }));
    await page.goto(msg.url, { waitUntil: "load", timeout: 60000 });
    return {};
  }
  if (msg.cmd === "wait_canvas") {
    await page.waitForSelector("canvas", { timeout: msg.timeout_ms || 60000 });
    return {};
  }
  if (msg.cmd === "shot") {
    const t0 = Date.now();
    last = await page.screenshot({ type: "png", clip: msg.clip });
    if (msg.path) writeFileSync(msg.path, last);
    return { ms: Date.now() - t0 };
  }
  if (msg.cmd === "wait_change") {
    const t0 = Date.now();
    const timeout = msg.timeout_ms || 20000;
    while (Date.now() - t0 < timeout) {
      const buf = await page.screenshot({ type: "png", clip: msg.clip });
      if (!last || !buf.equals(last)) {
        last = buf;
        if (msg.path) writeFileSync(msg.path, buf);
        return { ms: Date.now() - t0, changed: true };
      }
      await new Promise((r) => setTimeout(r, msg.poll_ms || 20));
    }
    return { ms: Date.now() - t0, changed: false };
  }
  if (msg.cmd === "wait_stable") {
    // screenshots every interval_ms until two in a row are identical
    const t0 = Date.now();
    let prev = await page.screenshot({ type: "png", clip: msg.clip });
    const shots = [Date.now() - t0];
    while (Date.now() - t0 < (msg.timeout_ms || 30000)) {
      await new Promise((r) => setTimeout(r, msg.interval_ms || 300));
      const buf = await page.screenshot({ type: "png", clip: msg.clip });
      shots.push(Date.now() - t0);
      if (buf.equals(prev)) {
        last = buf;
        if (msg.path) writeFileSync(msg.path, buf);
        return { ms: Date.now() - t0, stable: true, shots };
      }
      prev = buf;
    }
    last = prev;
    if (msg.path) writeFileSync(msg.path, prev);
    return { ms: Date.now() - t0, stable: false };
  }
  if (msg.cmd === "ws_frames") {
    // frames received after epoch ms "since" (0: all)
    return { frames: frames.filter((f) => f[0] >= (msg.since || 0)), now: Date.now() };
  }
  if (msg.cmd === "eval") {
    return { value: await page.evaluate(msg.js) };
  }
  if (msg.cmd === "close") {
    if (browser) await browser.close();
    browser = null;
    return {};
  }
  throw new Error(`unknown command ${msg.cmd}`);
}

const rl = createInterface({ input: process.stdin });
for await (const line of rl) {
  if (!line.trim()) continue;
  let msg;
  try {
    msg = JSON.parse(line);
    reply({ ok: true, ...(await handle(msg)) });
  } catch (err) {
    reply({ ok: false, error: String(err && err.message || err) });
  }
  if (msg && msg.cmd === "close") break;
}
if (browser) await browser.close();
