#!/usr/bin/env node
// Loads an isorl HTML page (a study's report.html or a run folder's index.html) in headless
// Chromium, offline, and checks it as a reader would see it:
//   - no console error, no page error, no request to anything but the page itself;
//   - every image decoded, with a non-zero size;
//   - every number carrying `data-json` (a JSON Pointer) and `data-digits` equals that value
//     of the JSON file, as shown to that many decimals ("–" for null);
//   - on a phone-sized viewport the page does not scroll sideways (tables scroll inside);
//   - a full-page screenshot at each width, written to SHOTS_DIR.
// Prints one JSON line with what it found; exits 1 on any problem.
//
// usage: node scripts/browser_check.cjs PAGE.html PAGE.json SHOTS_DIR NAME
// env:   ISORL_PLAYWRIGHT  folder holding node_modules/playwright-core (scripts/test installs
//                          it into target/browser-check); CHROMIUM  the browser (/usr/bin/chromium)
"use strict";
const fs = require("fs");
const path = require("path");

async function main() {
  const [pagePath, jsonPath, shots, name] = process.argv.slice(2);
  if (!name) {
    console.error("usage: browser_check.cjs PAGE.html PAGE.json SHOTS_DIR NAME");
    process.exit(2);
  }
  const dir = process.env.ISORL_PLAYWRIGHT || path.join(__dirname, "..", "target", "browser-check");
  const { chromium } = require(path.resolve(dir, "node_modules", "playwright-core"));
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: [
      "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
    ],
  });
  const problems = [];
  try {
    const context = await browser.newContext({ viewport: { width: 1280, height: 900 } });
    const pageUrl = "file://" + path.resolve(pagePath);
    await context.route("**/*", (route) => {
      const url = route.request().url();
      if (url === pageUrl || url.startsWith("data:")) return route.continue();
      problems.push("request to " + url);
      return route.abort();
    });
    const page = await context.newPage();
    page.on("console", (m) => { if (m.type() === "error") problems.push("console: " + m.text()); });
    page.on("pageerror", (e) => problems.push("page error: " + e));
    await page.goto(pageUrl, { waitUntil: "load" });

    const images = await page.$$eval("img", (imgs) =>
      imgs.map((i) => ({ alt: i.alt, complete: i.complete, w: i.naturalWidth, h: i.naturalHeight })));
    for (const img of images) {
      if (!img.complete || img.w === 0 || img.h === 0) problems.push("image not decoded: " + img.alt);
    }

    const data = JSON.parse(fs.readFileSync(jsonPath, "utf8"));
    const resolve = (ptr) => ptr.split("/").slice(1)
      .map((k) => k.replace(/~1/g, "/").replace(/~0/g, "~"))
      .reduce((v, k) => (v === undefined || v === null ? undefined : v[k]), data);
    const numbers = await page.$$eval("[data-json]", (els) =>
      els.map((e) => ({ ptr: e.dataset.json, digits: Number(e.dataset.digits), text: e.textContent })));
    for (const n of numbers) {
      const want = resolve(n.ptr);
      if (want === undefined) { problems.push("no " + n.ptr + " in " + jsonPath); continue; }
      if (want === null) {
        if (n.text !== "–") problems.push(n.ptr + ": shows " + n.text + ", the JSON has null");
        continue;
      }
      const shown = Number(n.text);
      if (!(Math.abs(shown - want) <= 0.5 * Math.pow(10, -n.digits) + 1e-9 * Math.abs(want))) {
        problems.push(n.ptr + ": shows " + n.text + ", the JSON has " + want);
      }
    }

    fs.mkdirSync(shots, { recursive: true });
    const wide = path.join(shots, name + "-wide.png");
    await page.screenshot({ path: wide, fullPage: true });
    await page.setViewportSize({ width: 390, height: 844 });
    const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
    if (overflow > 1) problems.push("the page scrolls sideways on a phone by " + overflow + " px");
    const phone = path.join(shots, name + "-phone.png");
    await page.screenshot({ path: phone, fullPage: true });
    const sizes = [wide, phone].map((f) => fs.statSync(f).size);
    console.log(JSON.stringify({ page: pagePath, images: images.length, numbers: numbers.length,
      screenshots: [wide, phone], screenshot_bytes: sizes, problems }));
  } finally {
    await browser.close();
  }
  process.exit(problems.length === 0 ? 0 : 1);
}

main().catch((e) => { console.error(String(e && e.stack || e)); process.exit(1); });
