// Bundles src/main.js (three.js from node_modules) into dist/assets/ and
// copies the page. `node build.mjs --watch` rebuilds on change.
// LIMNER_WEB_OUT=DIR builds into DIR instead of dist/ (a second checkout
// state beside one a running daemon serves).
import * as esbuild from 'esbuild';
import { copyFileSync, mkdirSync, rmSync } from 'node:fs';

const watch = process.argv.includes('--watch');
const out = process.env.LIMNER_WEB_OUT || 'dist';
rmSync(out, { recursive: true, force: true });
mkdirSync(`${out}/assets`, { recursive: true });
copyFileSync('src/index.html', `${out}/index.html`);
copyFileSync('src/style.css', `${out}/assets/style.css`);
const options = {
  entryPoints: ['src/main.js'],
  bundle: true,
  format: 'esm',
  target: ['chrome100', 'firefox100', 'safari15'],
  minify: !watch,
  sourcemap: true,
  outfile: `${out}/assets/viewer.js`,
  logLevel: 'info',
};
if (watch) {
  const ctx = await esbuild.context(options);
  await ctx.watch();
} else {
  await esbuild.build(options);
}
