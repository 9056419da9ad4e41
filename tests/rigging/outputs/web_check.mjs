// Drive the exported web page in headless chromium with playwright-core (npm) for tests/rigging/outputs/test_web_page.py.
// Usage: node web_check.mjs CHROMIUM PAGE.html OUT_DIR   (playwright-core found through EMA_NODE_MODULES)
// Prints JSON: console errors, the time shown by #t= links, screenshots at two times, and while playing
// the largest gap between the animation time and the audio clock.
import { createRequire } from "node:module";
import path from "node:path";
import { pathToFileURL } from "node:url";

const require = createRequire(path.join(process.env.EMA_NODE_MODULES || process.cwd(), "noop.js"));
const { chromium } = require("playwright-core");
const [exe, page_path, out] = process.argv.slice(2);
const url = pathToFileURL(page_path).href;
const browser = await chromium.launch({
  executablePath: exe, headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--autoplay-policy=no-user-gesture-required"],
});
const result = { errors: [], shots: [] };
try {
  const page = await browser.newPage({ viewport: { width: 960, height: 720 } });
  page.on("console", (m) => { if (m.type() === "error") result.errors.push(m.text()); });
  page.on("pageerror", (e) => result.errors.push(String(e)));
  for (const t of [0.5, 1.5]) {
    await page.goto(`${url}#t=${t}`);
    await page.waitForFunction(() => window.emaPlayer && window.emaPlayer.ready, null, { timeout: 30000 });
    await page.waitForTimeout(200);
    const shown = await page.evaluate(() => ({ anim: window.emaPlayer.animTime,
      text: document.getElementById("time").textContent, label: document.getElementById("label").textContent,
      playing: document.getElementById("play").textContent }));
    const file = path.join(out, `t${t}.png`);
    await page.locator("#view").screenshot({ path: file });
    result.shots.push({ t, file, ...shown });
  }
  result.duration = await page.evaluate(() => window.emaPlayer.duration);
  result.tier = await page.evaluate(() => [...document.querySelectorAll("#tier span")].map((s) => s.textContent));
  result.fps = await page.evaluate(() => window.emaPlayer.fps);
  Object.assign(result, await page.evaluate(async () => {
    const p = window.emaPlayer, audio = document.getElementById("audio");
    p.show(0); p.play();
    const gaps = [];
    const t0 = performance.now();
    await new Promise((done) => { const tick = () => {
      if (!audio.paused && audio.currentTime > 0) gaps.push(Math.abs(p.animTime - audio.currentTime));
      if (performance.now() - t0 < 1500) requestAnimationFrame(tick); else done(); };
      requestAnimationFrame(tick); });
    p.pause();
    return { maxLag: gaps.length ? Math.max(...gaps) : null, lagSamples: gaps.length, audioTime: audio.currentTime,
             pageErrors: p.errors.concat(window.emaErrors || []) };
  }));
} finally {
  await browser.close();
}
console.log(JSON.stringify(result));
