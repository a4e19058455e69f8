// Headless Chromium against a running `lislam map --view`: waits for map tiles, checks
// that the canvas shows walls (dark pixels) and that the pose moves, takes a
// screenshot. Prints one JSON line. Usage: node viewer_check.cjs URL SCREENSHOT.png
// (playwright-core from NODE_PATH; Chromium at /usr/bin/chromium or $CHROMIUM).
"use strict";
const { chromium } = require("playwright-core");

(async () => {
  const [url, shot] = process.argv.slice(2);
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: ["--no-sandbox", "--disable-gpu"],
  });
  const page = await browser.newPage({ viewport: { width: 900, height: 700 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(url);
  await page.waitForFunction(() => window.lislam && window.lislam.tiles > 0 && window.lislam.pose, null, { timeout: 30000 });
  const first = await page.evaluate(() => ({ pose: window.lislam.pose, scans: window.lislam.scans }));
  await page.waitForFunction((s) => window.lislam.scans > s + 20, first.scans, { timeout: 30000 });
  const later = await page.evaluate(() => ({ pose: window.lislam.pose, scans: window.lislam.scans, tiles: window.lislam.tiles }));
  // The run ends and the page shows the final map, the one written to map.pgm.
  await page.waitForFunction(() => window.lislam.finished, null, { timeout: 60000 });
  await page.waitForTimeout(500);
  // Count dark (wall) pixels and unknown-blue pixels on the map canvas.
  const pixels = await page.evaluate(() => {
    const c = document.getElementById("map");
    const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    let dark = 0, blue = 0, light = 0;
    for (let i = 0; i < d.length; i += 4) {
      const [r, g, b] = [d[i], d[i + 1], d[i + 2]];
      if (r < 90 && g < 90 && b < 90) dark++;
      else if (r === 200 && g === 215 && b === 230) blue++;
      else if (r > 240 && g > 240 && b > 240) light++;
    }
    // World positions of up to 300 dark pixels, spread over the canvas.
    const walls = [];
    const step = Math.max(1, Math.floor(dark / 300));
    let seen = 0;
    for (let i = 0; i < d.length && walls.length < 300; i += 4) {
      const p = (i / 4), px = p % c.width, py = Math.floor(p / c.width);
      // Leave out the scale bar's box (bottom right).
      if (px > c.width - 260 && py > c.height - 50) continue;
      if (d[i] < 90 && d[i + 1] < 90 && d[i + 2] < 90 && seen++ % step === 0) {
        walls.push(window.lislamToWorld(px + 0.5, py + 0.5));
      }
    }
    const a = window.lislamToWorld(0, 0), b = window.lislamToWorld(1, 0);
    return { dark, blue, light, total: d.length / 4, walls, pixel_m: Math.abs(b[0] - a[0]) };
  });
  const status = await page.evaluate(() => document.getElementById("s-scans").textContent);
  await page.screenshot({ path: shot });
  const moved = Math.hypot(later.pose[0] - first.pose[0], later.pose[1] - first.pose[1]) + Math.abs(later.pose[2] - first.pose[2]);
  console.log(JSON.stringify({ first, later, moved, pixels, status, errors }));
  await browser.close();
})().catch((e) => { console.log(JSON.stringify({ error: String(e) })); process.exit(1); });
