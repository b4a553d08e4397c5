#!/usr/bin/env node
// Live check: open a running delta-rt live view (supervisor run --live) in the open-source
// Foxglove Studio 1.48 web app of the viewer kit (shared/tools/foxglove_view), headless, by
// its deep link ?ds=foxglove-websocket&ds.url=ws://HOST:PORT, and report what it shows.
//
// A modified copy of the kit's view.mjs (same server, browser set-up and evidence); it must
// sit in the kit's directory to find its node_modules:
//   cp tests/live/studio_live.mjs target/foxglove_view/ &&
//   node target/foxglove_view/studio_live.mjs ws://127.0.0.1:8765 OUTDIR [LAYOUT.json] \
//        [--expect-topics a,b] [--watch-s N] [--timeout-s N]
// Prints one JSON summary on stdout (also OUTDIR/summary.json); screenshots 01_connected.png,
// 02_later.png (N s later). Exit code 0: connected, every expected topic listed, no problems,
// no error notifications, no page errors; 1 otherwise; 2 usage or infrastructure.

import http from "node:http";
import fs from "node:fs";
import fsp from "node:fs/promises";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { createRequire } from "node:module";
import { chromium } from "playwright-core";
import { PNG } from "pngjs";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const require = createRequire(import.meta.url);
const t0 = Date.now();
const elapsed = () => +((Date.now() - t0) / 1000).toFixed(2);

function usage(msg) {
  if (msg) console.error(`view.mjs: ${msg}`);
  console.error("usage: node studio_live.mjs ws://HOST:PORT OUTDIR [LAYOUT.json] [--watch-s N] [--timeout-s N] [--expect-topics a,b]");
  process.exit(2);
}

// ---------- args ----------
const positional = [];
const opt = {
  mode: "live", watchS: 3, timeoutS: 60, expectTopics: [],
  width: 1600, height: 1000, chromium: process.env.CHROMIUM || "/usr/bin/chromium", keepOpenS: 0,
};
{
  const a = process.argv.slice(2);
  for (let i = 0; i < a.length; i++) {
    const k = a[i];
    const next = () => { if (i + 1 >= a.length) usage(`missing value for ${k}`); return a[++i]; };
    if (k === "--watch-s") opt.watchS = Number(next());
    else if (k === "--timeout-s") opt.timeoutS = Number(next());
    else if (k === "--expect-topics") opt.expectTopics = next().split(",").filter(Boolean);
    else if (k === "--width") opt.width = Number(next());
    else if (k === "--height") opt.height = Number(next());
    else if (k === "--chromium") opt.chromium = next();
    else if (k === "--keep-open-s") opt.keepOpenS = Number(next());
    else if (k === "-h" || k === "--help") usage();
    else if (k.startsWith("--")) usage(`unknown option ${k}`);
    else positional.push(k);
  }
}
if (positional.length < 2 || positional.length > 3) usage();
const wsUrl = positional[0];
if (!/^ws:\/\/[^/]+\/?$/.test(wsUrl)) usage(`not a ws://HOST:PORT URL: ${wsUrl}`);
const mcapPath = wsUrl;
const outDir = path.resolve(positional[1]);
const layoutPath = path.resolve(positional[2] ?? path.join(HERE, "default_layout.json"));
if (!fs.existsSync(layoutPath)) usage(`no such layout ${layoutPath}`);
if (!fs.existsSync(opt.chromium)) usage(`no browser at ${opt.chromium} (apt-get install -y chromium)`);
fs.mkdirSync(outDir, { recursive: true });

// ---------- static server (127.0.0.1 only) ----------
const studioAssets = path.join(path.dirname(require.resolve("@foxglove/studio-base/package.json")), "assets");
const reactUmd = path.join(path.dirname(require.resolve("react/package.json")), "umd/react.production.min.js");
const reactDomUmd = path.join(path.dirname(require.resolve("react-dom/package.json")), "umd/react-dom.production.min.js");
const dataName = "none.mcap";
const MIME = {
  ".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".json": "application/json",
  ".wasm": "application/wasm", ".png": "image/png", ".svg": "image/svg+xml", ".css": "text/css",
  ".woff2": "font/woff2", ".woff": "font/woff", ".ttf": "font/ttf", ".mcap": "application/octet-stream",
};
const served = { count: 0, bytes: 0, notFound: [], ranges: 0 };

// The kit's boot.js registers the two file data sources only; the live check needs Studio's
// Foxglove WebSocket source (exported by @foxglove/studio-base as
// FoxgloveWebSocketDataSourceFactory). The kit is left as it is: a patched copy is served.
const kitBoot = fs.readFileSync(path.join(HERE, "web/boot.js"), "utf8");
const bootLine = "const dataSources = [new FG.McapLocalDataSourceFactory(), new FG.RemoteDataSourceFactory()];";
if (!kitBoot.includes(bootLine)) usage("the kit's web/boot.js has changed: cannot add the WebSocket data source");
const liveBoot = path.join(outDir, "boot_live.js");
fs.writeFileSync(liveBoot, kitBoot.replace(bootLine,
  "const dataSources = [new FG.FoxgloveWebSocketDataSourceFactory(), new FG.McapLocalDataSourceFactory(), new FG.RemoteDataSourceFactory()];"));

function resolveRoute(urlPath) {
  if (urlPath === "/" || urlPath === "/index.html") return path.join(HERE, "web/index.html");
  if (urlPath === "/boot.js") return liveBoot;
  if (urlPath === "/vendor/react.js") return reactUmd;
  if (urlPath === "/vendor/react-dom.js") return reactDomUmd;
  if (urlPath === "/layout.json") return layoutPath;
  if (urlPath.startsWith("/assets/")) {
    const p = path.normalize(path.join(studioAssets, urlPath.slice("/assets/".length)));
    if (p.startsWith(studioAssets + path.sep)) return p;
  }
  return undefined;
}

const server = http.createServer(async (req, res) => {
  let urlPath;
  try { urlPath = decodeURIComponent(new URL(req.url, "http://x").pathname); } catch { urlPath = ""; }
  const file = resolveRoute(urlPath);
  let st;
  try { st = file ? await fsp.stat(file) : undefined; } catch { st = undefined; }
  if (!st || !st.isFile()) {
    served.notFound.push(urlPath);
    res.writeHead(404, { "content-type": "text/plain" }).end("not found");
    return;
  }
  const headers = {
    "content-type": MIME[path.extname(file).toLowerCase()] ?? "application/octet-stream",
    "accept-ranges": "bytes",
    "cache-control": "no-store",
    "last-modified": st.mtime.toUTCString(),
    "etag": `"${st.size}-${st.mtimeMs}"`,
  };
  let start = 0, end = st.size - 1, status = 200;
  const range = req.headers.range && /^bytes=(\d*)-(\d*)$/.exec(req.headers.range);
  if (range) {
    if (range[1] === "") { start = Math.max(0, st.size - Number(range[2])); }
    else { start = Number(range[1]); if (range[2] !== "") end = Math.min(Number(range[2]), st.size - 1); }
    if (start > end || start >= st.size) {
      res.writeHead(416, { "content-range": `bytes */${st.size}` }).end();
      return;
    }
    status = 206;
    headers["content-range"] = `bytes ${start}-${end}/${st.size}`;
    served.ranges++;
  }
  headers["content-length"] = String(end - start + 1);
  res.writeHead(status, headers);
  served.count++;
  served.bytes += end - start + 1;
  if (req.method === "HEAD") { res.end(); return; }
  const stream = fs.createReadStream(file, { start, end });
  stream.on("error", () => res.destroy());
  res.on("close", () => stream.destroy());
  stream.pipe(res);
});
await new Promise((r) => server.listen(0, "127.0.0.1", r));
const port = server.address().port;
const origin = `http://127.0.0.1:${port}`;

// ---------- browser ----------
const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), "fv-chromium-"));
const summary = {
  viewer: "Foxglove Studio (open source) 1.48.0 web bundle from npm @foxglove/studio-base",
  source: "foxglove-websocket",
  file: mcapPath, layout: layoutPath, mode: opt.mode, url: undefined,
  loaded: false, load_s: undefined, topics: [], panels: [], playback_time: [],
  errors_shown: [], problems: [], console_errors: [], page_errors: [], blocked_requests: [],
  screenshots: [], panel_stats: {}, missing_topics: [], driver_notes: [], ok: false, elapsed_s: undefined,
};
const consoleLog = [];
let context;
async function shutdown(code) {
  try { if (context) await context.close(); } catch {}
  server.close();
  try { fs.rmSync(userDataDir, { recursive: true, force: true }); } catch {}
  process.exit(code);
}
process.on("SIGINT", () => shutdown(2));
process.on("SIGTERM", () => shutdown(2));

try {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: opt.chromium,
    headless: true,
    viewport: { width: opt.width, height: opt.height },
    deviceScaleFactor: 1,
    timezoneId: "UTC",
    locale: "en-US",
    args: [
      "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
      "--disable-default-apps", "--disable-extensions", "--no-default-browser-check",
      "--disable-domain-reliability", "--disable-client-side-phishing-detection",
      "--disable-features=Translate,OptimizationHints,MediaRouter,AutofillServerCommunication",
      // WebGL2 for the 3D panel via software rendering (no GPU here).
      "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
    ],
  });
} catch (err) {
  console.error(`view.mjs: cannot start Chromium: ${err.message}`);
  await shutdown(2);
}

// Only 127.0.0.1 is reachable; everything else is aborted and recorded.
await context.route("**/*", (route) => {
  const u = route.request().url();
  if (u.startsWith(origin + "/") || u.startsWith("data:") || u.startsWith("blob:")) return route.continue();
  summary.blocked_requests.push(u.slice(0, 200));
  return route.abort();
});

const page = context.pages()[0] ?? (await context.newPage());
page.on("console", (m) => {
  const text = m.text();
  consoleLog.push(`[${m.type()}] ${text}`);
  if (m.type() === "error") summary.console_errors.push(text.slice(0, 500));
});
page.on("pageerror", (e) => summary.page_errors.push(String(e.stack || e).slice(0, 800)));
page.on("crash", () => summary.page_errors.push("page crashed"));
context.on("weberror", (e) => { if (e.error) summary.page_errors.push(String(e.error()).slice(0, 500)); });

const q = new URLSearchParams({ layoutId: "view-check" });
q.set("ds", "foxglove-websocket");
q.set("ds.url", wsUrl);
summary.url = `${origin}/?${q.toString()}`;

async function shot(name) {
  const p = path.join(outDir, `${name}.png`);
  await page.screenshot({ path: p });
  summary.screenshots.push(p);
  return p;
}

// Pixel statistics of a region of a PNG: how many pixels differ from the dominant colour,
// and how many distinct (quantised) colours there are. Blank panels give ~0.
function regionStats(png, box) {
  const x0 = Math.max(0, Math.floor(box.x)), y0 = Math.max(0, Math.floor(box.y));
  const x1 = Math.min(png.width, Math.ceil(box.x + box.width)), y1 = Math.min(png.height, Math.ceil(box.y + box.height));
  const hist = new Map();
  let n = 0;
  for (let y = y0; y < y1; y++) {
    for (let x = x0; x < x1; x++) {
      const i = (y * png.width + x) * 4;
      const key = ((png.data[i] >> 3) << 10) | ((png.data[i + 1] >> 3) << 5) | (png.data[i + 2] >> 3);
      hist.set(key, (hist.get(key) ?? 0) + 1);
      n++;
    }
  }
  let dominant = 0;
  for (const c of hist.values()) dominant = Math.max(dominant, c);
  // "saturated" = clearly coloured pixels (plot lines, scene primitives), not grey UI chrome.
  let saturated = 0;
  for (const [key, c] of hist) {
    const r = (key >> 10) << 3, g = ((key >> 5) & 31) << 3, b = (key & 31) << 3;
    if (Math.max(r, g, b) - Math.min(r, g, b) > 80) saturated += c;
  }
  return {
    pixels: n, distinct_colors: hist.size,
    non_dominant_frac: n ? +((n - dominant) / n).toFixed(4) : 0,
    saturated_frac: n ? +(saturated / n).toFixed(4) : 0,
  };
}

async function panelBoxes() {
  return await page.evaluate(() => {
    const out = [];
    for (const el of document.querySelectorAll("[data-testid^='panel-mouseenter-container']")) {
      const r = el.getBoundingClientRect();
      const id = el.getAttribute("data-testid").replace(/^panel-mouseenter-container\s*/, "");
      const title = (el.querySelector("header [class*=MuiTypography]")?.textContent ?? "").trim();
      const errorText = /encountered an (unexpected )?error|Something went wrong/i.test(el.innerText) ? el.innerText.slice(0, 300) : undefined;
      out.push({ id, title, x: r.x, y: r.y, width: r.width, height: r.height, canvases: el.querySelectorAll("canvas").length, errorText });
    }
    return out;
  });
}

async function statsFor(pngPath, label) {
  const png = PNG.sync.read(fs.readFileSync(pngPath));
  const boxes = await panelBoxes();
  const res = {};
  for (const b of boxes) {
    if (b.width < 20 || b.height < 40) continue;
    // Skip the 30 px panel header so only the panel body is measured.
    const body = { x: b.x, y: b.y + 30, width: b.width, height: b.height - 30 };
    res[b.id] = { title: b.title, ...regionStats(png, body), box: [b.x, b.y, b.width, b.height].map(Math.round) };
  }
  summary.panel_stats[label] = res;
}

async function extract() {
  return await page.evaluate(() => {
    const txt = (el) => (el?.innerText ?? el?.textContent ?? "").trim();
    const notifications = [...document.querySelectorAll("[id^=notistack-snackbar], .SnackbarItem-message, .notistack-MuiContent, .MuiAlert-message, [role=alert]")]
      .map(txt).filter(Boolean);
    const playback = [...document.querySelectorAll("[data-testid=PlaybackTime-text] input")].map((e) => e.value);
    // Topic rows carry data-topic / data-topic-stat attributes (sidebar list and Data Source Info table).
    const topics = {};
    for (const el of document.querySelectorAll("[data-topic][data-topic-stat]")) {
      const t = el.getAttribute("data-topic");
      const row = el.closest("tr, li");
      const entry = (topics[t] = topics[t] ?? { topic: t });
      entry[el.getAttribute("data-topic-stat")] = txt(el);
      if (row && !entry.schema) {
        const cells = row.tagName === "TR" ? [...row.querySelectorAll("td")].map(txt) : txt(row).split("\n").map((x) => x.trim());
        if (cells[0] === t && cells[1]) entry.schema = cells[1];
      }
    }
    const tabs = [...document.querySelectorAll("[role=tab]")].map((e) => ({ label: txt(e), selected: e.getAttribute("aria-selected") === "true" }));
    return {
      bodyText: document.body.innerText,
      notifications: [...new Set(notifications)],
      playback,
      topics: Object.values(topics),
      tabs,
      events: self.__fvEvents ?? [],
      bootError: self.__fvBootError,
      title: document.title,
    };
  });
}

// The data-source sidebar has a "Problems" tab (player problems: schema / parse / load errors).
async function readProblems() {
  const tab = page.locator("[role=tab]", { hasText: /^Problems/ }).first();
  if (!(await tab.count())) return { found: false, items: [] };
  const badge = (await tab.innerText()).replace(/Problems/, "").trim();
  await tab.click();
  await page.waitForTimeout(500);
  const items = await tab.evaluate((tabEl) => {
    const list = tabEl.closest(".MuiTabs-root")?.parentElement?.querySelector("[class*=tabContent]");
    if (!list) return [];
    return [...list.querySelectorAll("li")].map((li) => {
      const icon = li.querySelector("svg[data-testid]")?.getAttribute("data-testid") ?? "";
      const severity = /Error/i.test(icon) ? "error" : /Warn/i.test(icon) ? "warn" : /Info/i.test(icon) ? "info" : icon;
      return `${severity}: ${(li.innerText ?? "").trim().replace(/\s+/g, " ")}`;
    }).filter((x) => !/No problems/i.test(x));
  });
  const shotPath = await shot("09_problems_tab");
  fs.writeFileSync(path.join(outDir, "problems_tab.html"), await page.content());
  const topicsTab = page.locator("[role=tab]", { hasText: /^Topics/ }).first();
  if (await topicsTab.count()) await topicsTab.click();
  await page.waitForTimeout(300);
  return { found: true, badge, items, shot: shotPath };
}

async function dismissTooltips() {
  // First-run hint on the 3D panel ("Open settings to configure topics and layers.").
  for (const b of await page.locator(".MuiTooltip-tooltip button").all()) await b.click().catch(() => {});
}

let code = 1;
try {
  await page.goto(summary.url, { waitUntil: "load", timeout: 60_000 });

  // Loaded = playback time shown and every topic of the file (or the expected ones) listed.
  const want = opt.expectTopics;
  const deadline = Date.now() + opt.timeoutS * 1000;
  let ex;
  let stableSince = 0, lastKey = "";
  const loopStart = Date.now();
  while (Date.now() < deadline) {
    ex = await extract();
    if (ex.bootError) break;
    // Live: Studio 1.48 shows no playback time for a WebSocket source; listed topics suffice.
    const hasTime = ex.playback.some((v) => v && v.length > 0) || ex.topics.length > 0;
    const badge = (ex.tabs.find((t) => /^Problems/.test(t.label))?.label ?? "").replace("Problems", "").trim();
    // A source that failed to open shows a Problems badge and never gets a playback time.
    if (!hasTime && badge && Date.now() - loopStart > 8000) break;
    const names = ex.topics.map((t) => t.topic).sort();
    const key = names.join(",");
    if (key !== lastKey) { lastKey = key; stableSince = Date.now(); }
    if (hasTime && names.length > 0) {
      summary.loaded = true;
      summary.topics_at_load = ex.topics;
      // Done once every expected topic is listed, or the list is unchanged for 3 s.
      if (want.every((t) => names.includes(t)) && (want.length > 0 || Date.now() - stableSince > 3000)) break;
      if (Date.now() - stableSince > 10000) break;
    }
    await page.waitForTimeout(250);
  }
  summary.load_s = elapsed();
  await page.waitForTimeout(2500); // let panels render first frame
  await dismissTooltips();
  await page.waitForTimeout(300);
  const p0 = await shot("01_connected");
  await statsFor(p0, "01_connected");
  summary.playback_time.push({ after: "connected", value: (await extract()).playback });
  // Live: the panels keep changing while the run goes on.
  await page.waitForTimeout(opt.watchS * 1000);
  const p1 = await shot("02_later");
  await statsFor(p1, "02_later");
  summary.playback_time.push({ after: `${opt.watchS} s`, value: (await extract()).playback });

  const problems = await readProblems();
  summary.problems.push(...problems.items);
  summary.problems_badge = problems.badge;
  ex = await extract();
  const boxes = await panelBoxes();
  summary.panels = boxes.map((b) => ({ id: b.id, title: b.title, canvases: b.canvases, error: b.errorText }));
  summary.errors_shown = [...ex.notifications, ...boxes.filter((b) => b.errorText).map((b) => `${b.id}: ${b.errorText}`)];
  summary.topics = ex.topics.sort((a, b) => a.topic.localeCompare(b.topic));
  summary.playback_time.push({ after: "end", value: ex.playback });
  summary.boot_events = ex.events;
  if (ex.bootError) summary.page_errors.push(`boot: ${ex.bootError}`);
  fs.writeFileSync(path.join(outDir, "page_text.txt"), ex.bodyText);
  fs.writeFileSync(path.join(outDir, "page.html"), await page.content());
  // 3D panels log "Initialized WxH renderer" once their WebGL2 context is up (software GL here).
  summary.webgl_renderers = consoleLog.filter((l) => /Initialized \d+x\d+ renderer/.test(l)).length;
  summary.webgl_errors = consoleLog.filter((l) => /WebGL.*(not supported|context lost|error)|Failed to create WebGL/i.test(l)).slice(0, 10);
  // Live: the topics listed while connected (the run may have ended by now).
  const names = new Set([...summary.topics, ...(summary.topics_at_load ?? [])].map((t) => t.topic));
  summary.missing_topics = want.filter((t) => !names.has(t));
  if (problems.badge && summary.problems.length === 0) summary.problems.push(`(Problems tab badge: ${problems.badge})`);
  code = summary.loaded && summary.missing_topics.length === 0 && summary.errors_shown.length === 0 &&
    summary.problems.length === 0 && summary.page_errors.length === 0 ? 0 : 1;
} catch (err) {
  summary.page_errors.push(`driver: ${String(err.stack || err).slice(0, 800)}`);
  try { await shot("99_failure"); } catch {}
  code = 1;
}

if (opt.keepOpenS > 0) await new Promise((r) => setTimeout(r, opt.keepOpenS * 1000));
summary.served = { requests: served.count, bytes: served.bytes, range_requests: served.ranges, not_found: [...new Set(served.notFound)] };
summary.ok = code === 0;
summary.elapsed_s = elapsed();
fs.writeFileSync(path.join(outDir, "console.log"), consoleLog.join("\n"));
fs.writeFileSync(path.join(outDir, "summary.json"), JSON.stringify(summary, null, 2));
console.log(JSON.stringify(summary, null, 2));
await shutdown(code);
