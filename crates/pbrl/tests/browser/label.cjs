// Drives a `pbrl label serve` page in headless chromium, as a person would: waits for the
// first query, checks that the clip plays and scrubs, then answers five queries with a
// click, the → key, the = key, the 1 key and a click, and waits for the final page.
// argv: URL, the chromium executable, the screenshot folder. Needs playwright-core on
// NODE_PATH.
"use strict";
const { chromium } = require("playwright-core");
const [url, executablePath, shots] = process.argv.slice(2);
const LONG = { timeout: 120000 };

(async () => {
  const browser = await chromium.launch({ executablePath, args: ["--no-sandbox"] });
  const page = await browser.newPage({ viewport: { width: 1000, height: 860 } });
  page.on("pageerror", (e) => { console.error("page error:", e.message); process.exitCode = 1; });
  await page.goto(url);
  const waitQuery = (n) => page.waitForSelector(`#pair[data-query="${n}"]:not(.hidden)`, LONG);

  await waitQuery(0);
  const marker = () => page.$eval("#first circle.marker", (e) => `${e.getAttribute("cx")},${e.getAttribute("cy")}`);
  const before = await marker();
  await page.waitForTimeout(800);
  const after = await marker();
  if (before === after) throw new Error(`the clip does not play: the marker stays at ${before}`);
  console.log(`clip plays: marker ${before} -> ${after}`);
  await page.$eval("#first input.scrub", (e) => { e.value = 0; e.dispatchEvent(new Event("input")); });
  const at = await page.textContent("#first .controls .meta");
  if (!at.startsWith("step 1 of")) throw new Error(`scrubbing to the start shows "${at}"`);
  const strips = await page.$$eval("svg.weights", (s) => s.length);
  const note = await page.isVisible("#weights-note");
  console.log(`weights strips: ${strips}, explained: ${note}`);
  if (strips > 0 && !note) throw new Error("weights are drawn but not explained");
  await page.screenshot({ path: `${shots}/query.png` });

  const answers = [
    () => page.click("#left"),
    () => page.keyboard.press("ArrowRight"),
    () => page.keyboard.press("="),
    () => page.keyboard.press("1"),
    () => page.click("#right"),
  ];
  for (let i = 0; i < answers.length; i++) {
    await waitQuery(i);
    await answers[i]();
    await page.waitForFunction((n) => document.getElementById("progress").textContent.startsWith(`${n} of`), i + 1, LONG);
    console.log(`answered query ${i}`);
  }
  await page.waitForSelector("#finished:not(.hidden)", LONG);
  const next = await page.textContent("#next");
  if (!next.includes("pbrl run")) throw new Error(`the final page shows no next step: ${next}`);
  console.log(`finished: ${next}`);
  await page.screenshot({ path: `${shots}/finished.png` });
  await browser.close();
})().catch((e) => { console.error(e); process.exit(1); });
