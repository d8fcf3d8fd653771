// Headless Debian Chromium for the browser tests (viewer_test.mjs,
// first_frame.mjs): one place for the flags, WebGL through SwiftShader.
import { mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { chromium } from "playwright-core";

// A persistent context in a fresh profile directory (no cache carried over
// between runs); close() also removes the profile.
export async function launchChromium({ width = 1280, height = 800 } = {}) {
  const profile = mkdtempSync(join(tmpdir(), "limner-chromium-"));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: "/usr/bin/chromium",
    headless: true,
    viewport: { width, height },
    args: [
      "--headless",
      "--no-sandbox",
      "--disable-gpu",
      "--disable-quic",
      "--no-first-run",
      "--disable-background-networking",
      "--disable-component-update",
      "--disable-sync",
      // WebGL without a GPU: SwiftShader, which newer Chromium only allows
      // when asked for explicitly.
      "--use-gl=swiftshader",
      "--enable-unsafe-swiftshader",
    ],
  });
  return {
    context,
    async close() {
      await context.close();
      rmSync(profile, { recursive: true, force: true });
    },
  };
}
