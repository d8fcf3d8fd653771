// Drives the Limner viewer in headless Debian Chromium (SwiftShader WebGL):
//   node viewer_test.mjs URL SID OUT_DIR
// on a processed session: the canvas shows colored points, a click opens
// the provenance panel with the candidates and the crop, color modes change
// the picture, two clicks measure a distance. Screenshots go to OUT_DIR.
import { writeFileSync } from "node:fs";
import { join } from "node:path";
import { launchChromium } from "./chromium.mjs";

const [url, sid, out] = process.argv.slice(2);
if (!url || !sid || !out) {
  console.error("usage: node viewer_test.mjs URL SID OUT_DIR");
  process.exit(2);
}

const results = {};
function check(ok, message, detail) {
  if (!ok) {
    throw new Error(
      `${message}${detail === undefined ? "" : ": " + JSON.stringify(detail)}`,
    );
  }
  console.log(`ok: ${message}`);
}

const browser = await launchChromium();
const context = browser.context;
const errors = [];
try {
  const page = await context.newPage();
  page.on("pageerror", (e) => errors.push(e.message));
  page.on("console", (m) => {
    if (m.type() === "error" && !/favicon/.test(m.location().url || ""))
      errors.push(m.text());
  });
  const viewer = () => page.evaluate(() => window.limnerViewer.state);
  const waitIdle = async (what, timeout = 120000) => {
    await page.waitForFunction(
      () => {
        const s = window.limnerViewer && window.limnerViewer.state;
        return s && s.hierarchy && s.idle && s.drawnNodes > 0;
      },
      null,
      { timeout, polling: 250 },
    );
    // One more frame after the last load.
    await page.evaluate(
      () =>
        new Promise((r) =>
          requestAnimationFrame(() => requestAnimationFrame(r)),
        ),
    );
    return viewer();
  };
  const shot = async (name) => {
    const path = join(out, name);
    await page.screenshot({ path });
    console.log(`screenshot: ${path}`);
  };

  // 1. Load: the session's map streams in, colored.
  const t0 = Date.now();
  await page.goto(`${url}/?session=${sid}`);
  let state = await waitIdle("first load");
  results.load_ms = Date.now() - t0;
  results.first_colored_frame_ms = Math.round(state.firstColoredFrameMs);
  results.nodes = state.nodes;
  results.nodes_fetched = state.fetched;
  results.points_drawn = state.renderedPoints;
  console.log(
    `viewer idle after ${results.load_ms} ms: ${state.drawnNodes}/${state.nodes} nodes drawn, ` +
      `${state.fetched} fetched, ${state.renderedPoints} points, first colored frame at ${results.first_colored_frame_ms} ms`,
  );
  check(state.sid === sid && state.failed === 0, "every node loaded", state);
  const framed = await page.evaluate(() => window.limnerViewer.boundsInView());
  check(framed === 1, "the orbit view frames the whole map", framed);
  const merged = await page.evaluate(() => window.limnerViewer.pixelStats());
  await shot("viewer_merged.png");
  results.merged = {
    covered: merged.coveredFraction,
    distinct: merged.distinctColors,
    chroma: merged.chroma,
  };
  check(
    merged.coveredFraction > 0.03,
    "the canvas is not blank",
    merged.coveredFraction,
  );
  check(
    merged.distinctColors > 100,
    "the canvas is not one color",
    merged.distinctColors,
  );
  check(
    merged.chroma > 0.05 * merged.covered,
    "the points are colored (not only intensity gray)",
    { chroma: merged.chroma, covered: merged.covered },
  );

  // 2. Click a colored point: provenance with candidates, one chosen, crop.
  const target = await page.evaluate(() =>
    window.limnerViewer.findColoredPoint(),
  );
  check(target !== null, "a colored point is on screen");
  const box = await page.locator("#canvas").boundingBox();
  await page.mouse.click(box.x + target.x, box.y + target.y);
  await page.waitForFunction(
    () => {
      const p = window.limnerViewer.state.provenance;
      return (
        p.open &&
        (p.error ||
          (p.candidates > 0 && (p.crop === "loaded" || p.crop === "error")))
      );
    },
    null,
    { timeout: 30000 },
  );
  const prov = (await viewer()).provenance;
  check(!prov.error, "provenance answered", prov.error);
  check(
    prov.sourceIndex === target.sourceIndex,
    "the panel shows the clicked point",
    { prov, target },
  );
  const rows = await page.locator("#prov-candidates tbody tr").count();
  const chosen = await page.locator("#prov-candidates tbody tr.chosen").count();
  check(
    rows >= 1 && rows === prov.candidates,
    "the panel lists every candidate",
    { rows, prov },
  );
  check(chosen === 1, "exactly one candidate is highlighted as chosen", chosen);
  check(
    prov.crop === "loaded",
    "the crop of the source image loaded",
    prov.crop,
  );
  const crop = await page
    .locator("#prov-crop")
    .evaluate((img) => [img.naturalWidth, img.naturalHeight]);
  check(crop[0] >= 64 && crop[1] >= 64, "the crop is an image", crop);
  const chosenImage = await page
    .locator("#prov-candidates tbody tr.chosen td")
    .first()
    .textContent();
  check(chosenImage === prov.chosen, "the chosen row names the chosen image", {
    chosenImage,
    prov,
  });
  results.provenance = {
    source_index: prov.sourceIndex,
    candidates: rows,
    chosen: prov.chosen,
  };
  await shot("viewer_provenance.png");

  // 3. Color modes: client-side ones change the picture at once, server
  // ones after their nodes reloaded. The provenance panel stays open, so
  // the reference frame is taken again at this canvas size.
  await page.selectOption("#color-mode", "reliability");
  await waitIdle("reliability");
  await page.evaluate(() => window.limnerViewer.snapshot("reliability"));
  const diffs = {};
  for (const mode of ["score", "image", "first", "mean"]) {
    await page.selectOption("#color-mode", mode);
    state = await waitIdle(mode);
    check(
      state.colorMode === mode && state.failed === 0,
      `mode ${mode} loaded`,
      state,
    );
    diffs[mode] = await page.evaluate(
      (m) => window.limnerViewer.snapshot(m, "reliability"),
      mode,
    );
    await shot(`viewer_${mode}.png`);
    if (mode === "score") {
      // The heat map spans the loaded scores' 95th percentile, not 0..1.
      const legend = await page.locator("#legend").textContent();
      const top = Number((legend.match(/→ ([0-9.]+)/) || [])[1]);
      check(top > 0 && top < 1, "the score legend names its scale", legend);
    }
  }
  results.changed_pixels_vs_reliability = diffs;
  console.log(
    `fraction of pixels that changed from the merged colors: ${JSON.stringify(diffs)}`,
  );
  check(
    diffs.score > 0.3 && diffs.image > 0.3, // of the map's pixels; measured 0.92
    "the heat map and source-image modes change the picture",
    diffs,
  );
  check(
    diffs.mean > 0.003 && diffs.first > 0.003, // measured 0.009-0.010
    "the first and mean modes change the picture",
    diffs,
  );
  await page.selectOption("#color-mode", "reliability");
  await waitIdle("reliability again");

  // 4. Measure between two clicked points.
  check((await viewer()).marked, "the picked point is marked");
  await page.locator("#provenance-close").click();
  check(!(await viewer()).marked, "closing the panel removes the pick marker");
  await page.locator("#measure").check();
  const a = await page.evaluate(() => window.limnerViewer.findColoredPoint());
  const b = await page.evaluate(() => window.limnerViewer.findColoredPoint());
  check(a && b, "two points to measure between");
  await page.mouse.click(box.x + a.x, box.y + a.y);
  await page.mouse.click(box.x + b.x, box.y + b.y);
  const distance = (await viewer()).measurement;
  const text = await page.locator("#measure-result").textContent();
  check(
    typeof distance === "number" &&
      (distance > 0 || a.sourceIndex === b.sourceIndex),
    "two clicks measure a distance",
    { distance, text },
  );
  check(text.includes(distance.toFixed(3)), "the distance is shown", text);
  results.measured_m = distance;
  await shot("viewer_measure.png");

  check(errors.length === 0, "no page errors", errors);

  // 5. A stale link: the page says the session is not found and stops
  // asking (the 404s it logs are expected here, after the check above).
  const stale = "deadbeefdeadbeef";
  let asked = 0;
  page.on("request", (r) => (asked += r.url().includes(stale) ? 1 : 0));
  await page.goto(`${url}/?session=${stale}`);
  await page.waitForFunction(
    () => /not found/.test(document.getElementById("message").textContent),
    null,
    { timeout: 20000 },
  );
  const before = asked;
  await page.waitForTimeout(5000);
  check(asked === before, "a stale session link stops polling", {
    before,
    asked,
  });
  check(
    await page.locator("#controls").isHidden(),
    "a stale session link hides the view controls",
  );
  // Back to the session, then Back to the list closes it.
  await page.goto(`${url}/`);
  await page.locator(`#sessions li[data-sid="${sid}"]`).click();
  await page.waitForFunction(() => window.limnerViewer.state.hierarchy, null, {
    timeout: 60000,
  });
  await page.goBack();
  await page.waitForFunction(() => !window.limnerViewer.state.sid, null, {
    timeout: 10000,
  });
  check(
    await page.locator("#session-panel").isHidden(),
    "Back to the list closes the session",
  );
  writeFileSync(
    join(out, "viewer_results.json"),
    JSON.stringify(results, null, 2) + "\n",
  );
  console.log("ok: viewer test");
} finally {
  await browser.close();
}
