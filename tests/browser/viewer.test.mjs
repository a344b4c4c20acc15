// Real-browser test of the viewer: Debian's Chromium driven by playwright-core (from
// viewer/node_modules) against a running `mrobot serve`. Run by tests/test_viewer_browser.py;
// by hand: MROBOT_URL=http://127.0.0.1:8000 node tests/browser/viewer.test.mjs
//
// Environment: MROBOT_URL (required), CHROMIUM (default /usr/bin/chromium),
// SCREENSHOT_DIR (optional: writes viewer-ik.png and viewer-trajectory.png there).
// Prints one line per check; exits 1 on the first failed check or on any console error.
import { createRequire } from "node:module";
import path from "node:path";

const require = createRequire(new URL("../../viewer/package.json", import.meta.url));
const { chromium } = require("playwright-core");

const BASE = process.env.MROBOT_URL;
const EXECUTABLE = process.env.CHROMIUM || "/usr/bin/chromium";
const SHOTS = process.env.SCREENSHOT_DIR || "";
const STEP_MS = 20_000;

if (!BASE) {
  console.error("MROBOT_URL is not set");
  process.exit(2);
}

const problems = [];
function check(ok, what) {
  if (!ok) throw new Error(`FAILED: ${what}`);
  console.log(`ok - ${what}`);
}

const browser = await chromium.launch({
  executablePath: EXECUTABLE,
  headless: true,
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
  ],
});
let code = 0;
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
  page.on("console", (msg) => {
    if (msg.type() === "error") problems.push(`console error: ${msg.text()}`);
  });
  page.on("pageerror", (err) => problems.push(`page error: ${err.message}`));
  page.on("response", (r) => {
    if (r.status() >= 400) problems.push(`HTTP ${r.status()} ${r.request().method()} ${r.url()}`);
  });
  page.on("requestfailed", (r) => problems.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));
  page.setDefaultTimeout(STEP_MS);
  const noProblems = (where) => check(problems.length === 0, `no console errors ${where}${problems.length ? `: ${problems.join(" | ")}` : ""}`);

  await page.goto(`${BASE}/`);
  check(new URL(page.url()).pathname === "/viewer", `/ redirects to /viewer (at ${page.url()})`);
  await page.waitForSelector("body[data-ready=true]");
  await page.waitForFunction(() => document.querySelectorAll("#joint-readout tr").length >= 7);
  const readout = () => page.locator("#joint-readout").innerText();
  check((await readout()).includes("elbow"), "joint readout lists the joints");
  check((await page.locator("#branches button").count()) >= 1, "IK branches listed");

  // canvas not blank: luminance variance of the WebGL canvas
  await page.waitForTimeout(300);
  const stats = await page.evaluate(() => {
    const src = document.querySelector("#view canvas");
    const c = document.createElement("canvas");
    c.width = 200;
    c.height = 150;
    const ctx = c.getContext("2d");
    ctx.drawImage(src, 0, 0, c.width, c.height);
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    let s = 0;
    let s2 = 0;
    const n = d.length / 4;
    for (let i = 0; i < d.length; i += 4) {
      const y = 0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2];
      s += y;
      s2 += y * y;
    }
    const mean = s / n;
    return { mean, variance: s2 / n - mean * mean, width: src.width, height: src.height };
  });
  check(stats.width > 100 && stats.variance > 25, `3-D canvas is not blank (${JSON.stringify(stats)})`);

  // a slider moves the arm: fix the trunk at another angle
  const before = await readout();
  await page.locator("#trunk").evaluate((el) => {
    el.value = "25";
    el.dispatchEvent(new Event("input", { bubbles: true }));
  });
  await page.waitForFunction((old) => document.querySelector("#joint-readout").innerText !== old, before);
  const after = await readout();
  check(after !== before && /25\.00°/.test(after), "trunk slider changes the joint readout");

  // an obstacle at the elbow forbids a sector named after it
  check((await page.locator("#sectors li.obstacle").count()) === 0, "no obstacle sector before");
  await page.click("#add-obstacle");
  await page.waitForSelector("#sectors li.obstacle");
  const sources = await page.locator("#sectors li.obstacle").evaluateAll((els) => els.map((e) => e.dataset.source));
  const paths = await page.locator("#circle path.sector.obstacle").count();
  check(paths > 0 && sources.every((s) => s === "obstacle:o1"), `obstacle sector drawn (${paths} paths, ${sources})`);
  const title = await page.locator("#circle path.sector.obstacle title").first().textContent();
  check(title.startsWith("obstacle:o1"), `sector names its source on hover (${title})`);
  check((await page.locator("#circle path.sector.joint").count()) > 0, "joint-limit sectors drawn");
  if (SHOTS) await page.screenshot({ path: path.join(SHOTS, "viewer-ik.png") });
  noProblems("after IK");

  // move the obstacle out of the way of the start (edit its x), then a trajectory
  await page.locator(".obstacle-row input").nth(0).fill("0.75");
  await page.locator(".obstacle-row input").nth(0).dispatchEvent("change");
  await page.fill("#traj-dt", "0.02");
  await page.fill("#traj-tmax", "6");
  await page.selectOption("#traj-speed", "4");
  await page.click("#traj-generate");
  await page.waitForSelector("#traj-play:not([disabled])", { timeout: 40_000 });
  const status = await page.locator("#traj-status").getAttribute("data-status");
  check(["reached", "timeout", "collision", "stuck", "infeasible"].includes(status), `trajectory generated (${status})`);
  const last = Number(await page.locator("#traj-time").getAttribute("max"));
  check(last >= 1, `trajectory has ${last + 1} frames`);
  check((await page.locator("#alpha-plot path.plot-line").getAttribute("d")).length > 10, "alpha plot drawn");
  const startReadout = await readout();
  await page.click("#traj-play");
  await page.waitForSelector("#traj-play[data-finished=true]", { timeout: 30_000 });
  check(Number(await page.locator("#traj-time").inputValue()) === last, "playback reached the end");
  check((await readout()) !== startReadout, "playback moved the arm");
  await page.locator("#traj-time").evaluate((el) => {
    el.value = String(Math.floor(Number(el.max) / 2));
    el.dispatchEvent(new Event("input", { bubbles: true }));
  });
  check((await page.locator("#traj-time-out").textContent()).endsWith(" s"), "time slider scrubs");
  if (SHOTS) await page.screenshot({ path: path.join(SHOTS, "viewer-trajectory.png") });

  // a batch from the form shows up in the job list (no worker here: it stays queued)
  await page.fill("#job-form input[name=experiments]", "3");
  await page.click("#job-form button[type=submit]");
  await page.waitForSelector("#jobs tbody tr[data-status=queued]");
  check(true, "submitted job listed with its progress");
  noProblems("at the end");
} catch (err) {
  console.error(err.message);
  if (problems.length) console.error(problems.join("\n"));
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
