// Opens a rig run (or a live run) in a Lichtblick web build in headless Chromium, takes
// screenshots of the whole layout and of each panel alone, and prints what the app says
// (alerts, notifications, panel errors, panel log badges, console errors). Started by scripts/viewer-check.sh.
//
// Usage: node check.mjs --app DIR --layout FILE --out DIR (--run DIR | --live ws://HOST:PORT)
//        [--at FRACTION] [--wait S]
// Everything is served from one HTTP server on 127.0.0.1 that answers Range requests and sends
// CORS headers (the app's remote-file source reads the MCAP file by ranges).

import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { chromium } from "playwright-core";

function parseArgs(argv) {
  const args = { at: 0.5, wait: 20 };
  for (let i = 0; i < argv.length; i += 2) {
    const key = argv[i].replace(/^--/, "");
    if (argv[i + 1] === undefined) {
      throw new Error(`${argv[i]} needs a value`);
    }
    args[key] = argv[i + 1];
  }
  for (const need of ["app", "layout", "out"]) {
    if (!args[need]) {
      throw new Error(`--${need} is required`);
    }
  }
  if (!args.run === !args.live) {
    throw new Error("give either --run DIR (a run folder with run.mcap) or --live ws://127.0.0.1:PORT");
  }
  args.at = Number(args.at);
  args.wait = Number(args.wait);
  return args;
}

const TYPES = {
  ".html": "text/html",
  ".js": "text/javascript",
  ".css": "text/css",
  ".json": "application/json",
  ".wasm": "application/wasm",
  ".svg": "image/svg+xml",
  ".png": "image/png",
  ".woff2": "font/woff2",
  ".ttf": "font/ttf",
};

/// Serves `routes` (URL prefix -> folder) and `documents` (URL -> JSON text) on 127.0.0.1.
function serve(routes, documents) {
  const server = http.createServer((req, res) => {
    res.setHeader("Access-Control-Allow-Origin", "*");
    res.setHeader("Access-Control-Allow-Headers", "Range");
    res.setHeader("Access-Control-Expose-Headers", "Accept-Ranges, Content-Range, Content-Length");
    if (req.method === "OPTIONS") {
      res.writeHead(204).end();
      return;
    }
    const url = decodeURIComponent(new URL(req.url, "http://127.0.0.1").pathname);
    if (documents.has(url)) {
      res.writeHead(200, { "Content-Type": "application/json" }).end(documents.get(url));
      return;
    }
    const [prefix, dir] = Object.entries(routes).find(([p]) => url.startsWith(p)) ?? [];
    if (!dir) {
      res.writeHead(404).end();
      return;
    }
    let file = path.join(dir, url.slice(prefix.length));
    if (!file.startsWith(dir)) {
      res.writeHead(403).end();
      return;
    }
    if (fs.existsSync(file) && fs.statSync(file).isDirectory()) {
      file = path.join(file, "index.html");
    }
    if (!fs.existsSync(file)) {
      res.writeHead(404).end();
      return;
    }
    const size = fs.statSync(file).size;
    const headers = {
      "Content-Type": TYPES[path.extname(file)] ?? "application/octet-stream",
      "Accept-Ranges": "bytes",
      "Cache-Control": "no-store",
    };
    const range = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
    if (range) {
      const start = range[1] === "" ? Math.max(0, size - Number(range[2])) : Number(range[1]);
      const end = range[1] !== "" && range[2] !== "" ? Math.min(Number(range[2]), size - 1) : size - 1;
      if (start > end || start >= size) {
        res.writeHead(416, { "Content-Range": `bytes */${size}` }).end();
        return;
      }
      res.writeHead(206, { ...headers, "Content-Range": `bytes ${start}-${end}/${size}`, "Content-Length": end - start + 1 });
      fs.createReadStream(file, { start, end }).pipe(res);
      return;
    }
    res.writeHead(200, { ...headers, "Content-Length": size });
    fs.createReadStream(file).pipe(res);
  });
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server)));
}

/// `[start, end]` log times (ns, BigInt) from an MCAP file's Statistics record, if it has one.
function logTimeRange(file) {
  const fd = fs.openSync(file, "r");
  try {
    const size = fs.fstatSync(fd).size;
    const tail = Buffer.alloc(8 + 1 + 8 + 20);
    fs.readSync(fd, tail, 0, tail.length, size - tail.length);
    if (tail.subarray(tail.length - 8).toString("latin1") !== "\x89MCAP0\r\n" || tail[0] !== 0x02) {
      return undefined;
    }
    const summaryStart = tail.readBigUInt64LE(9);
    if (summaryStart === 0n) {
      return undefined;
    }
    const summary = Buffer.alloc(size - tail.length - Number(summaryStart));
    fs.readSync(fd, summary, 0, summary.length, Number(summaryStart));
    for (let at = 0; at + 9 <= summary.length; ) {
      const op = summary[at];
      const len = Number(summary.readBigUInt64LE(at + 1));
      if (op === 0x0b) {
        const body = at + 9;
        return [summary.readBigUInt64LE(body + 26), summary.readBigUInt64LE(body + 34)];
      }
      at += 9 + len;
    }
    return undefined;
  } finally {
    fs.closeSync(fd);
  }
}

/// A layout with `id` alone in it (the panel fullscreen, without the app's own fullscreen).
function alone(layout, id) {
  return JSON.stringify({ ...layout, configById: { [id]: layout.configById[id] }, layout: id });
}

/// Lines of the page's text that read as a problem.
const PROBLEM = /error|mismatch|not found|no coordinate frames|detected|failed|unable|invalid|missing/i;

/// Each panel's log badge: the toolbar's logs button reads "Show logs (N)" when the panel logged
/// something (the 3D panel's "Frame ... not found"), a dot a person sees but no text on the page
/// until it is opened. Opens each such list and returns `{ panel, count, lines }`.
async function panelLogs(page) {
  const found = [];
  const panels = page.locator('[data-testid^="panel-mouseenter-container"]');
  for (let i = 0; i < (await panels.count()); i += 1) {
    const panel = panels.nth(i);
    const id = ((await panel.getAttribute("data-testid")) ?? "").replace(/^panel-mouseenter-container\s*/, "");
    const button = panel.locator('button[title^="Show logs ("]').first();
    if ((await button.count()) === 0) {
      continue;
    }
    const count = Number(/\((\d+)\)/.exec((await button.getAttribute("title")) ?? "")?.[1] ?? 0);
    // The toolbar shows on hover only: a forced click opens the list all the same.
    await button.click({ force: true, timeout: 10000 });
    await page.waitForTimeout(500);
    const text = await panel.innerText();
    const lines = text.split("\n").map((l) => l.trim()).filter((l) => /^\[(ERROR|INFO)\] /.test(l));
    found.push({ panel: id, count, lines: [...new Set(lines)] });
    const hide = panel.locator('button[title="Hide logs"]').first();
    if ((await hide.count()) > 0) {
      await hide.click({ force: true, timeout: 10000 });
    }
  }
  return found;
}

/// What the app says on this page: problem lines shown in the panels, each panel's log badge, and
/// the content of the Alerts tab (the lines it adds to the page), with a screenshot of it open when
/// `alertsShot`.
async function appMessages(page, alertsShot) {
  const lines = async () =>
    (await page.evaluate(() => document.body.innerText)).split("\n").map((l) => l.trim()).filter((l) => l !== "");
  const before = await lines();
  const problems = before.filter((l) => PROBLEM.test(l));
  const logs = await panelLogs(page);
  let alerts = [];
  const tab = page.getByText(/^Alerts/).first();
  if ((await tab.count()) > 0) {
    const shown = new Set(await lines());
    await tab.click();
    await page.waitForTimeout(1000);
    alerts = (await lines()).filter((l) => !shown.has(l));
    if (alertsShot) {
      await page.screenshot({ path: alertsShot, timeout: 180000 });
    }
  }
  return { problems: [...new Set(problems)], logs, alerts };
}

/// A page loading `url`, with its console errors collected.
async function load(browser, url) {
  const context = await browser.newContext({ viewport: { width: 1920, height: 1080 } });
  const page = await context.newPage();
  const consoleErrors = [];
  page.on("console", (m) => {
    if (m.type() === "error") {
      consoleErrors.push(m.text().slice(0, 300));
    }
  });
  page.on("pageerror", (e) => consoleErrors.push(`page error: ${e.message.slice(0, 300)}`));
  await page.goto(url, { waitUntil: "load" });
  return { context, page, consoleErrors };
}

/// Screenshots a loaded page and reports what it says, then closes it.
async function shoot({ context, page, consoleErrors }, shot, alertsShot, log) {
  // A tiled plot in a headless window repaints once its panel is resized.
  await page.setViewportSize({ width: 1900, height: 1070 });
  await page.waitForTimeout(3000);
  // SwiftShader draws the 3D panel on the CPU: a loaded machine takes a while per frame.
  await page.screenshot({ path: shot, timeout: 180000 });
  const said = await appMessages(page, alertsShot);
  await context.close();
  log(said, consoleErrors);
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
  const app = path.resolve(args.app);
  if (!fs.existsSync(path.join(app, "index.html"))) {
    throw new Error(`${app} has no index.html: give --app the folder of a built Lichtblick web app`);
  }
  const layout = JSON.parse(fs.readFileSync(args.layout, "utf8"));
  fs.mkdirSync(args.out, { recursive: true });
  const documents = new Map();
  // A live run goes on while the pages load: the whole layout, then the 3D and Log panels alone.
  const ids = Object.keys(layout.configById).filter((id) => !args.live || /^(3D|RosOut)!/.test(id));
  documents.set("/layout/all.json", JSON.stringify(layout));
  for (const id of ids) {
    documents.set(`/layout/${encodeURIComponent(id)}.json`, alone(layout, id));
  }
  const routes = { "/": app };
  if (args.run) {
    routes["/run/"] = path.resolve(args.run);
  }
  // Longest prefix first.
  const sorted = Object.fromEntries(Object.entries(routes).sort((a, b) => b[0].length - a[0].length));
  const server = await serve(sorted, documents);
  const base = `http://127.0.0.1:${server.address().port}`;

  let source;
  let logTime;
  let logPlay = 0;
  if (args.run) {
    const mcap = path.join(args.run, "run.mcap");
    if (!fs.existsSync(mcap)) {
      throw new Error(`${args.run} has no run.mcap`);
    }
    source = `ds=remote-file&ds.url=${encodeURIComponent(`${base}/run/run.mcap`)}`;
    const range = logTimeRange(mcap);
    if (range) {
      const stamp = (t) => `${t / 1000000000n}.${String(t % 1000000000n).padStart(9, "0")}`;
      const at = stamp(range[0] + BigInt(Math.round(Number(range[1] - range[0]) * args.at)));
      // After a seek the Log panel lists only the latest line; it gathers the lines it plays
      // through. Alone, it opens at the start and plays the whole log.
      logTime = `&time=${stamp(range[0])}`;
      logPlay = Number(range[1] - range[0]) / 1e9;
      source += `&time=${at}`;
      console.log(`log from ${range[0]} to ${range[1]} ns; opened at ${at} s (${args.at} of the way), the Log panel at its start, played through`);
    } else {
      console.log("the log has no statistics record: opened at its start");
    }
  } else {
    source = `ds=foxglove-websocket&ds.url=${encodeURIComponent(args.live)}`;
  }

  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    headless: true,
    args: [
      "--use-angle=swiftshader",
      "--enable-unsafe-swiftshader",
      "--ignore-gpu-blocklist",
      "--no-sandbox",
      "--disable-dev-shm-usage",
    ],
  });
  const report = (name) => (said, consoleErrors) => {
    console.log(`\n== ${name}`);
    for (const l of said.alerts) console.log(`  alert: ${l}`);
    for (const l of said.problems) console.log(`  shown: ${l}`);
    for (const { panel, count, lines } of said.logs) {
      console.log(`  panel log: ${panel} has ${count} (badge)`);
      for (const l of lines) console.log(`    ${l.slice(0, 300)}`);
    }
    for (const l of [...new Set(consoleErrors)].slice(0, 8)) console.log(`  console: ${l}`);
  };
  try {
    const url = (doc, time) =>
      `${base}/?${time ? source.replace(/&time=[0-9.]+/, time) : source}&layoutUrl=${encodeURIComponent(`${base}${doc}`)}`;
    const pages = [
      { doc: "/layout/all.json", shot: "layout.png", alertsShot: "alerts.png", name: "whole layout" },
      ...ids.map((id) => {
        const file = `${id.replace(/[^A-Za-z0-9_-]+/g, "_")}.png`;
        const title = layout.configById[id].lichtblickPanelTitle ?? id;
        const log = /^RosOut!/.test(id);
        const [time, play] = log ? [logTime, logPlay] : [undefined, 0];
        return { doc: `/layout/${encodeURIComponent(id)}.json`, time, play, shot: file, name: `${id} "${title}" -> ${file}` };
      }),
    ];
    const take = (p, loaded) =>
      shoot(loaded, path.join(args.out, p.shot), p.alertsShot && path.join(args.out, p.alertsShot), report(p.name));
    if (args.live) {
      // A live run does not wait: every page joins it at once, so each sees the same run.
      const loaded = await Promise.all(pages.map((p) => load(browser, url(p.doc, p.time))));
      console.log(`${loaded.length} pages joined ${args.live}`);
      await new Promise((r) => setTimeout(r, args.wait * 1000));
      for (const [i, p] of pages.entries()) {
        await take(p, loaded[i]);
      }
    } else {
      // A file keeps: one page at a time leaves the CPU to the page being drawn.
      for (const p of pages) {
        const loaded = await load(browser, url(p.doc, p.time));
        await loaded.page.waitForTimeout(args.wait * 1000);
        if (p.play > 0) {
          await loaded.page.locator('[data-testid="play-button"]').first().click({ timeout: 10000 });
          // At 1x, with a margin for a page that plays slower than the clock on a loaded machine.
          await loaded.page.waitForTimeout(Math.min(p.play * 1.5 + 2, 120) * 1000);
        }
        await take(p, loaded);
      }
    }
  } finally {
    await browser.close();
    server.close();
  }
  console.log(`\nscreenshots in ${args.out}`);
}

main().catch((e) => {
  console.error(`viewer-check: ${e.message}`);
  process.exit(2);
});
