// Time to the first colored frame of a session in headless Debian Chromium
// (SwiftShader WebGL), and the node requests it took:
//   node first_frame.mjs URL SID OUT_JSON [SCREENSHOT.png]
// Prints one JSON object (also written to OUT_JSON): first_colored_frame_ms
// (performance.now() at the frame, i.e. from navigation start),
// nodes_fetched_at_first_frame, node_requests (counted on the wire, not by
// the viewer), the hierarchy requests and bytes before the frame, and after
// the view settles: nodes_fetched, nodes_drawn, nodes_total, nodes_known
// (from the hierarchy chunks fetched), points_drawn, points_total.
import { writeFileSync } from "node:fs";
import { launchChromium } from "./chromium.mjs";

const [url, sid, outJson, screenshot] = process.argv.slice(2);
if (!url || !sid || !outJson) {
  console.error(
    "usage: node first_frame.mjs URL SID OUT_JSON [SCREENSHOT.png]",
  );
  process.exit(2);
}

const browser = await launchChromium();
const context = browser.context;
// VIEW=NAME: open the page looking through that image (?view=).
const view = process.env.VIEW
  ? `&view=${encodeURIComponent(process.env.VIEW)}`
  : "";
const result = { url: `${url}/?session=${sid}${view}` };
let code = 0;
try {
  const page = await context.newPage();
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  // Every node request on the wire, with its time after navigation start.
  const nodeRequests = [];
  let navStart = 0;
  page.on("request", (r) => {
    if (r.url().includes("/tiles/nodes/")) nodeRequests.push(r.url());
  });
  // The hierarchy on the wire (chunks, or hierarchy.json for an older
  // viewer): bytes as sent (gzip when it paid).
  let hierarchyBytes = 0;
  let hierarchyRequests = 0;
  const sources = {}; // X-Node-Source of node responses: file | encoded
  page.on("response", async (r) => {
    if (r.url().includes("/tiles/hierarchy")) {
      hierarchyRequests++;
      hierarchyBytes += Number(r.headers()["content-length"] || 0);
    }
    if (r.url().includes("/tiles/nodes/")) {
      const s = r.headers()["x-node-source"] || String(r.status());
      sources[s] = (sources[s] || 0) + 1;
    }
  });
  navStart = Date.now();
  await page.goto(result.url);
  // FIRST_FRAME=any: wait for any points (a session not colored yet).
  const anyFrame = process.env.FIRST_FRAME === "any";
  await page.waitForFunction(
    (anyFrame) => {
      const s = window.limnerViewer && window.limnerViewer.state;
      return s && (anyFrame ? s.firstFrameMs > 0 : s.firstColoredFrameMs > 0);
    },
    anyFrame,
    { timeout: 180000, polling: 50 },
  );
  let s = await page.evaluate(() => window.limnerViewer.state);
  const timing = await page.evaluate(() => {
    const nav = performance.getEntriesByType("navigation")[0];
    const res = performance
      .getEntriesByType("resource")
      .filter((e) => /\/tiles\/(hierarchy|nodes\/)/.test(e.name))
      .map((e) => ({
        name: e.name.replace(/^.*\/tiles\//, ""),
        start_ms: Math.round(e.startTime),
        end_ms: Math.round(e.responseEnd),
        bytes: e.encodedBodySize,
      }));
    return {
      dom_content_loaded_ms: Math.round(nav.domContentLoadedEventEnd),
      resources: res,
    };
  });
  result.first_frame_ms = Math.round(s.firstFrameMs);
  result.nodes_fetched_at_first_any_frame = s.firstFrameFetched;
  result.first_colored_frame_ms = Math.round(s.firstColoredFrameMs);
  result.nodes_fetched_at_first_frame = s.firstColoredFetched;
  result.points_at_first_frame = s.firstColoredPoints;
  // Resource timing shares performance.now()'s clock with the frame time.
  result.node_requests_at_first_frame = timing.resources.filter(
    (r) =>
      r.name.startsWith("nodes/") &&
      r.start_ms <= (anyFrame ? s.firstFrameMs : s.firstColoredFrameMs),
  ).length;
  const frameAt = anyFrame ? s.firstFrameMs : s.firstColoredFrameMs;
  const hierarchyBefore = timing.resources.filter(
    (r) => r.name.startsWith("hierarchy") && r.start_ms <= frameAt,
  );
  result.hierarchy_requests_at_first_frame = hierarchyBefore.length;
  result.hierarchy_bytes_at_first_frame = hierarchyBefore.reduce(
    (sum, r) => sum + r.bytes,
    0,
  );
  result.node_bytes_at_first_frame = timing.resources
    .filter((r) => r.name.startsWith("nodes/") && r.end_ms <= frameAt)
    .reduce((sum, r) => sum + r.bytes, 0);
  result.dom_content_loaded_ms = timing.dom_content_loaded_ms;
  result.first_resources = timing.resources.slice(0, 12);
  // Then let the view settle: everything the selection wants is loaded
  // (fine nodes of a big map read whole tiles: this can take long; the
  // figures are taken when it settles or at SETTLE_MS).
  const settleMs = Number(process.env.SETTLE_MS || 120000);
  result.settled = await page
    .waitForFunction(
      () => {
        const v = window.limnerViewer && window.limnerViewer.state;
        return v && v.idle && v.drawnNodes > 0;
      },
      null,
      { timeout: settleMs, polling: 250 },
    )
    .then(
      () => true,
      () => false,
    );
  s = await page.evaluate(() => window.limnerViewer.state);
  result.settled_ms = Date.now() - navStart;
  result.nodes_fetched = s.fetched;
  result.node_requests = nodeRequests.length;
  result.nodes_drawn = s.drawnNodes;
  result.nodes_total = s.nodes;
  result.points_drawn = s.renderedPoints;
  result.points_total = s.totalPoints;
  result.hierarchy_bytes = hierarchyBytes;
  result.hierarchy_requests = hierarchyRequests;
  result.nodes_known = s.knownNodes;
  result.hierarchy_chunks = s.chunksFetched;
  result.node_sources = sources;
  result.page_errors = errors;
  if (screenshot) await page.screenshot({ path: screenshot });
} catch (e) {
  result.error = String(e && e.message ? e.message : e);
  code = 1;
} finally {
  await browser.close();
}
writeFileSync(outJson, JSON.stringify(result, null, 2) + "\n");
console.log(JSON.stringify(result));
process.exit(code);
