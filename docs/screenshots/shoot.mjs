// Open Rerun's web viewer in headless Chromium (SwiftShader WebGL) and take a screenshot.
//
//   node shoot.mjs URL OUT.png [--report OUT.json] [--settle MS] [--size 1600x1000]
//                  [--click-time FRACTION] [--until-file PATH] [--poll-out PNG] [--max-wait MS]
//
// --until-file: screenshot into --poll-out (default OUT.png) every 2 s until PATH exists (the caller judges
// each screenshot and creates PATH when the viewer has drawn) or --max-wait (default
// 150 s) passes; a loaded machine draws late.
// --click-time clicks the collapsed time panel's bar at that fraction of its length
// (0 the first step, 1 the last), to show a later step than the first.
// The report says whether the page showed Rerun's error overlay (#center_text) and
// whether the viewer's canvas came up, with the page's errors. CHROMIUM names the
// browser (default /usr/bin/chromium); PROFILE_DIR an empty folder for its profile.
import { existsSync, writeFileSync } from "node:fs";
import puppeteer from "puppeteer-core";

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const [url, out] = args;
const settle = Number(opt("--settle", "15000"));
const [width, height] = opt("--size", "1600x1000").split("x").map(Number);
const report = { url, errors: [], canvas: false, overlay: null };

const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  userDataDir: process.env.PROFILE_DIR,
  args: ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", `--window-size=${width},${height}`],
});
try {
  const page = await browser.newPage();
  page.on("pageerror", (e) => report.errors.push(`pageerror: ${e.message}`));
  page.on("console", (m) => {
    if (m.type() === "error" && !m.text().includes("Failed to fetch")
        && !m.text().includes("ERR_NAME_NOT_RESOLVED")) {
      report.errors.push(`console: ${m.text().slice(0, 300)}`);
    }
  });
  await page.setViewport({ width, height });
  await page.goto(url, { waitUntil: "load", timeout: 60000 });
  await page.waitForSelector("#the_canvas_id:not(.hidden)", { timeout: 90000 })
    .then(() => { report.canvas = true; })
    .catch(() => { report.canvas = false; });
  const until = opt("--until-file", null);
  if (until !== null) {
    // screenshot into OUT every 2 s until the caller, who judges OUT, creates the file
    const deadline = Date.now() + Number(opt("--max-wait", "150000"));
    const start = Date.now();
    const poll = opt("--poll-out", out);
    while (!existsSync(until) && Date.now() < deadline) {
      await page.screenshot({ path: poll });
      await new Promise((r) => setTimeout(r, 2000));
    }
    report.waited_ms = Date.now() - start;
    report.ready = existsSync(until);
  }
  await new Promise((r) => setTimeout(r, settle));
  const click = opt("--click-time", null);
  if (click !== null) {
    // the collapsed time panel's bar spans about x = 21 %..93 % of the width, 1.5 % above the bottom
    const [x, y] = [width * (0.21 + 0.72 * Number(click)), height * 0.985];
    for (let i = 0; i < 2; i += 1) {  // the first press may only focus the viewer
      await page.mouse.move(x, y, { steps: 5 });
      await page.mouse.down();
      await new Promise((r) => setTimeout(r, 150));
      await page.mouse.up();
      await new Promise((r) => setTimeout(r, 1500));
    }
    await page.mouse.move(width * 0.6, height * 0.5);  // no hover line left on the timeline
    await new Promise((r) => setTimeout(r, 3000));
  }
  report.overlay = await page.evaluate(() => {
    const el = document.getElementById("center_text");
    return el && el.classList.contains("visible") ? el.innerText.slice(0, 500) : null;
  });
  await page.screenshot({ path: out });
} finally {
  await browser.close();
}
const where = opt("--report", null);
if (where) writeFileSync(where, JSON.stringify(report, null, 2));
console.log(JSON.stringify(report));
