// The Limner viewer: session list with job progress, the session's colored
// map streamed as LOD nodes, live color modes, point provenance with the
// source-image crop, distance measurement. `/?session=SID` opens a session.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import * as api from './api.js';
import { createPointMaterial, createSharedUniforms, DISPLAY_MODES, EyeDome } from './materials.js';
import { decodeChunk } from './hierarchy_format.js';
import { PointOctree, ROOT_KEY } from './octree.js';
import { ProvenancePanel } from './provenance.js';
import { Measurement } from './measure.js';

const $ = (id) => document.getElementById(id);
const SESSION_POLL_MS = 2000;
const HIERARCHY_POLL_MS = 3000; // while processing
const IDLE_POLL_MS = 15000; // otherwise: colors can still change (a re-merge); 304s are cheap

// Node colors are sRGB bytes shown as they are: no color management.
THREE.ColorManagement.enabled = false;

const canvas = $('canvas');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
renderer.setClearColor(0x1b1d22, 1);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(60, 1, 0.1, 1000);
camera.up.set(0, 0, 1); // maps are z-up
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = false;
const shared = createSharedUniforms();
const edl = new EyeDome(renderer);
const overlay = new THREE.Group(); // picked point, measurement
scene.add(overlay);

const state = {
  sid: new URLSearchParams(location.search).get('session') || '',
  session: null,
  octree: null,
  dirty: true,
  edl: true,
  colorMode: 'reliability',
  measuring: false,
  sessionTimer: 0,
  firstFrameMs: -1, // any points drawn (colored or gray)
  firstFrameFetched: 0,
  firstFrameChunks: 0,
  firstColoredFrameMs: -1,
  firstColoredFetched: 0,
  firstColoredPoints: 0,
};

const provenance = new ProvenancePanel(() => state.sid);
const measurement = new Measurement(overlay, $('measure-result'));

function requestRender() {
  state.dirty = true;
}
controls.addEventListener('change', requestRender);

function resize() {
  const rect = canvas.getBoundingClientRect();
  const width = Math.max(1, Math.floor(rect.width));
  const height = Math.max(1, Math.floor(rect.height));
  renderer.setSize(width, height, false);
  const ratio = renderer.getPixelRatio();
  edl.setSize(width * ratio, height * ratio);
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
  // The first view of a map follows the canvas until the user moves it; a
  // picked point the side panel would push out of view is panned back in.
  if (state.octree && state.autoFramed) frameView(state.octree.bounds);
  else if (measurement.marker) keepInView(measurement.marker.geometry.attributes.position);
  requestRender();
}

function keepInView(attribute) {
  const p = new THREE.Vector3().fromBufferAttribute(attribute, 0);
  const ndc = p.clone().project(camera);
  if (Math.abs(ndc.x) <= 0.9 && Math.abs(ndc.y) <= 0.9 && ndc.z < 1) return;
  const shift = p.sub(controls.target);
  controls.target.add(shift);
  camera.position.add(shift);
  controls.update();
}
controls.addEventListener('start', () => (state.autoFramed = false));
window.addEventListener('resize', resize);
// The side panels change the canvas size without a window resize.
new ResizeObserver(resize).observe(canvas);

// Renders when something changed; while nodes stream in, at most every
// 150 ms, so a slow (software) GL does not hold back the loads.
function frame(now) {
  const loading = state.octree && state.octree.loading > 0;
  // Until the first colored frame, a node that arrives is drawn at once.
  const waitingForColor = state.octree && state.firstColoredFrameMs < 0 && (state.renders || 0) < 30;
  if (state.dirty && (!loading || waitingForColor || now - (state.lastRender || 0) > 150)) {
    state.dirty = false;
    state.lastRender = now;
    render();
  }
  requestAnimationFrame(frame);
}

function render() {
  const t0 = performance.now();
  renderInner();
  state.renderMs = performance.now() - t0;
  state.renders = (state.renders || 0) + 1;
}

function renderInner() {
  const height = canvas.getBoundingClientRect().height || 1;
  if (state.octree) {
    // Near/far follow the distance to the target: depth precision for EDL.
    const distance = camera.position.distanceTo(controls.target);
    const size = state.octree.bounds.getSize(new THREE.Vector3()).length();
    camera.near = Math.max(distance / 2000, 0.01);
    camera.far = distance + size * 2;
    camera.updateProjectionMatrix();
    camera.updateMatrixWorld();
    shared.screenScale.value =
      (height * renderer.getPixelRatio()) / (2 * Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2));
    state.octree.update(camera, height);
  }
  // Nothing to light before the map arrives: a plain clear keeps the
  // eye-dome shader's compile off the path to the first frame.
  if (state.octree && state.colorMode === 'score') updateScoreScale();
  if (state.edl && state.octree) edl.render(scene, camera);
  else renderer.render(scene, camera);
  updateStats();
  // performance.now() counts from navigation start: the figure of the
  // "first colored frame" target, with the node requests it took.
  if (state.firstFrameMs < 0 && state.octree && state.octree.renderedPoints > 0) {
    state.firstFrameMs = performance.now();
    state.firstFrameFetched = state.octree.fetched;
    state.firstFrameChunks = state.octree.chunksFetched;
  }
  if (state.firstColoredFrameMs < 0 && state.octree && state.octree.renderedPoints > 0 && anyColoredDrawn()) {
    state.firstColoredFrameMs = performance.now();
    state.firstColoredFetched = state.octree.fetched;
    state.firstColoredChunks = state.octree.chunksFetched;
    state.firstColoredPoints = state.octree.renderedPoints;
  }
}

function anyColoredDrawn() {
  return state.octree.selected.some((n) => n.data && n.data.colored > 0);
}

function updateStats() {
  const o = state.octree;
  if (!o) return;
  $('stats').textContent =
    `${o.points.toLocaleString()} points in ${o.totalNodes.toLocaleString()} nodes ` +
    `(${o.nodes.size.toLocaleString()} known from ${o.chunks.size} hierarchy chunks)\n` +
    `drawn: ${o.renderedPoints.toLocaleString()} points, ${o.group.children.length} nodes\n` +
    `loaded: ${o.loadedPoints.toLocaleString()} points; loading ${o.loading}; fetched ${o.fetched}` +
    (o.failed ? `; ${o.failed} failed` : '');
}

// ---- sessions ----

async function refreshSessions() {
  let sessions = [];
  try {
    sessions = await api.listSessions();
  } catch (error) {
    $('message').textContent = `cannot list sessions: ${error.message}`;
    return;
  }
  const list = $('sessions');
  list.textContent = '';
  for (const s of sessions) {
    const li = document.createElement('li');
    li.dataset.sid = s.id;
    li.className = s.id === state.sid ? 'selected' : '';
    const progress = s.state === 'processing' ? ` ${Math.round(s.progress * 100)} %` : '';
    li.innerHTML = `<span class="state"></span><span class="name"></span>`;
    li.querySelector('.name').textContent = s.name;
    li.querySelector('.state').textContent = s.state + progress;
    li.title = s.id;
    li.addEventListener('click', () => openSession(s.id));
    list.appendChild(li);
  }
  if (!sessions.length)
    list.innerHTML = '<li>no sessions yet: <code>limner upload BUNDLE --process</code></li>';
}

async function openSession(sid) {
  if (sid !== state.sid) {
    history.pushState(null, '', `/?session=${encodeURIComponent(sid)}`);
    state.sid = sid;
  }
  dropMap();
  state.hierarchyTries = 0;
  state.firstColoredFrameMs = -1;
  state.firstFrameMs = -1;
  for (const li of $('sessions').children) li.className = li.dataset.sid === sid ? 'selected' : '';
  $('session-panel').hidden = false;
  $('controls').hidden = false;
  clearTimeout(state.sessionTimer);
  await pollSession();
}

// Session status and jobs; the hierarchy until it exists, then its versions
// while the session processes (nodes whose colors changed reload).
async function pollSession() {
  const sid = state.sid;
  if (!sid) return;
  try {
    // The map does not wait for the session's status: both at once.
    // Later tries wait until the session has a map (no 404 every poll).
    const opening = !state.octree;
    const early = opening && !state.hierarchyTries++ ? loadHierarchy(sid) : null;
    let session;
    try {
      session = await api.getSession(sid);
    } catch (error) {
      if (error.status !== 404 || sid !== state.sid) throw error;
      // No such session (a stale link, or deleted while open): say so, drop
      // its map and stop asking.
      closeSession();
      $('message').textContent = `${error.message}: pick one from the list`;
      return;
    }
    if (sid !== state.sid) return;
    state.session = session;
    $('session-title').textContent = session.name;
    const j = session.jobs;
    $('session-state').textContent =
      `${session.state}: ${session.colored.toLocaleString()} of ${session.points.toLocaleString()} points colored`;
    $('session-progress').value = session.progress;
    $('jobs').textContent = j.total
      ? `jobs: ${j.done} done, ${j.running} running, ${j.queued} queued, ${j.failed} failed`
      : 'no jobs yet';
    if (session.state === 'processing') {
      const jobs = await api.getJobs(sid);
      const running = jobs
        .filter((x) => x.state === 'running')
        .map((x) => `${x.kind || 'job'} ${x.id}: ${Math.round((x.progress || 0) * 100)} %`);
      if (running.length) $('jobs').textContent += '\n' + running.join('\n');
    }
    // Not refreshed right after it was loaded.
    if (early) await early;
    else if (opening && session.map) await loadHierarchy(sid);
    else if (opening) $('message').textContent = 'no map uploaded yet (PUT map): it appears once it is';
    else await refreshHierarchy(sid);
    refreshSessions();
  } catch (error) {
    $('message').textContent = error.message;
  }
  if (sid === state.sid)
    state.sessionTimer = setTimeout(
      pollSession,
      !state.octree
        ? SESSION_POLL_MS
        : state.session && state.session.state === 'processing'
          ? HIERARCHY_POLL_MS
          : IDLE_POLL_MS,
    );
}

// The root chunk of the hierarchy; deeper chunks load as the view wants them.
async function loadHierarchy(sid) {
  let root, rootBytes;
  try {
    const buffer = await api.getChunk(sid, ROOT_KEY);
    rootBytes = buffer.byteLength;
    root = decodeChunk(buffer, ROOT_KEY);
  } catch (error) {
    if (sid !== state.sid) return; // another session, or none, by now
    $('message').textContent =
      error.status === 404 ? `${error.message} (the map appears once it is uploaded)` : error.message;
    return;
  }
  if (sid !== state.sid) return;
  $('message').textContent = '';
  const octree = new PointOctree({ sid, root, rootBytes, sharedUniforms: shared, onChange: requestRender });
  octree.setMode(serverMode(state.colorMode));
  octree.setPointBudget(Number($('budget').value));
  state.octree = octree;
  scene.add(octree.group);
  frameView(octree.bounds);
  await loadImageViews(sid);
}

// ---- views from the session's images ----

// The images' poses (refined where refined), to look at the map through
// any of them: the quickest check that an image's colors landed where its
// pixels are. ?view=NAME opens the page that way.
async function loadImageViews(sid) {
  const select = $('view-from');
  select.length = 1;
  state.images = [];
  try {
    state.images = await api.getImages(sid);
  } catch (error) {
    return; // the orbit view still works
  }
  if (sid !== state.sid) return;
  for (const im of state.images) {
    const option = document.createElement('option');
    option.value = im.name;
    option.textContent = `${im.name} (${im.status})`;
    select.appendChild(option);
  }
  const wanted = new URLSearchParams(location.search).get('view');
  if (wanted && state.images.some((im) => im.name === wanted)) viewFromImage(wanted);
  else if (wanted) $('message').textContent = `?view=${wanted}: no such image in this session`;
}

function viewFromImage(name) {
  $('view-from').value = name;
  const im = (state.images || []).find((x) => x.name === name);
  if (!im || !state.octree) {
    if (state.octree) frameView(state.octree.bounds);
    return;
  }
  // T_world_camera, row-major: the centre is its last column, the optical
  // axis (camera +z) its third; positions in the scene are relative to the
  // octree's offset.
  const T = im.T_world_camera;
  const o = state.octree.offset;
  const centre = new THREE.Vector3(T[3] - o[0], T[7] - o[1], T[11] - o[2]);
  const axis = new THREE.Vector3(T[2], T[6], T[10]).normalize();
  const box = state.octree.bounds;
  // Orbit about a point ahead on the axis, as far as the map's middle.
  const ahead = Math.max(1, box.getCenter(new THREE.Vector3()).sub(centre).dot(axis));
  state.autoFramed = false;
  camera.position.copy(centre);
  controls.target.copy(centre).addScaledVector(axis, ahead);
  camera.lookAt(controls.target);
  controls.update();
  requestRender();
}
$('view-from').addEventListener('change', (e) => viewFromImage(e.target.value));

async function refreshHierarchy(sid) {
  try {
    const octree = state.octree;
    const { identity } = await octree.refresh();
    if (sid === state.sid && state.octree === octree && identity !== octree.identity) {
      scene.remove(octree.group); // re-ingested: start over
      state.octree = null;
      return loadHierarchy(sid);
    }
  } catch (error) {
    console.warn('hierarchy refresh failed', error);
  }
}

// The whole map in view: its bounding sphere fits the narrower of the two
// fields of view, seen from above and behind.
function frameView(box) {
  const center = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3());
  const radius = Math.max(size.length() / 2, 1);
  const vertical = THREE.MathUtils.degToRad(camera.fov);
  const horizontal = 2 * Math.atan(Math.tan(vertical / 2) * camera.aspect);
  const distance = (radius / Math.sin(Math.min(vertical, horizontal) / 2)) * 1.05;
  const direction = new THREE.Vector3(-0.35, -0.75, 0.55).normalize();
  controls.target.copy(center);
  camera.position.copy(center).addScaledVector(direction, distance);
  camera.lookAt(center);
  controls.update();
  state.autoFramed = true;
  requestRender();
}

// ---- controls ----

const serverMode = (mode) => (mode === 'first' || mode === 'mean' ? mode : 'reliability');

$('color-mode').addEventListener('change', (e) => setColorMode(e.target.value));
// The heat map runs from 0 to the loaded points' 95th-percentile score.
function updateScoreScale() {
  const p95 = state.octree ? state.octree.scoreQuantile(0.95) : 0;
  const top = p95 > 0 ? Math.max(p95, 0.02) : 1;
  shared.scoreMax.value = top;
  if (state.scoreLegend === top) return;
  state.scoreLegend = top;
  $('legend').innerHTML =
    `score <span class="ramp"></span> 0 → ${top.toFixed(2)} (95th percentile; above it red); ` +
    'gray: not colored';
}

function setColorMode(mode) {
  state.colorMode = mode;
  $('color-mode').value = mode;
  shared.displayMode.value =
    mode === 'score' ? DISPLAY_MODES.score : mode === 'image' ? DISPLAY_MODES.image : DISPLAY_MODES.rgb;
  if (state.octree) state.octree.setMode(serverMode(mode));
  const legend = $('legend');
  legend.hidden = mode !== 'score' && mode !== 'image';
  state.scoreLegend = -1;
  if (mode === 'score') updateScoreScale();
  else if (mode === 'image')
    legend.textContent = 'a hue per source image; click a point to see which image colored it';
  requestRender();
}
$('budget').addEventListener(
  'change',
  (e) => state.octree && state.octree.setPointBudget(Number(e.target.value)),
);
$('point-size').addEventListener('input', (e) => {
  shared.pointSize.value = Number(e.target.value);
  requestRender();
});
$('edl').addEventListener('change', (e) => {
  state.edl = e.target.checked;
  requestRender();
});
$('measure').addEventListener('change', (e) => {
  state.measuring = e.target.checked;
  if (!state.measuring) measurement.clear();
  requestRender();
});
window.addEventListener('popstate', () => {
  const sid = new URLSearchParams(location.search).get('session') || '';
  if (sid && sid !== state.sid) {
    state.sid = sid;
    openSession(sid);
  } else if (!sid && state.sid) {
    closeSession(); // back to the list
  }
});

// The open session's map, panels and marks go (another session or none).
function dropMap() {
  if (state.octree) {
    scene.remove(state.octree.group);
    state.octree = null;
  }
  provenance.hide();
  measurement.clear();
  measurement.unmark();
  $('message').textContent = '';
}

function closeSession() {
  clearTimeout(state.sessionTimer);
  state.sid = '';
  state.session = null;
  dropMap();
  $('session-panel').hidden = true;
  $('controls').hidden = true;
  for (const li of $('sessions').children) li.className = '';
  requestRender();
}
$('provenance-close').addEventListener('click', () => {
  measurement.unmark();
  requestRender();
});

// A click (not a drag) picks the nearest drawn point under the cursor.
let downAt = null;
canvas.addEventListener('pointerdown', (e) => (downAt = [e.clientX, e.clientY]));
canvas.addEventListener('pointerup', (e) => {
  if (!downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return;
  const rect = canvas.getBoundingClientRect();
  clickAt(e.clientX - rect.left, e.clientY - rect.top);
});

function pickAt(x, y) {
  if (!state.octree) return null;
  const rect = canvas.getBoundingClientRect();
  return state.octree.pick(camera, rect.width, rect.height, x, y);
}

function clickAt(x, y) {
  const hit = pickAt(x, y);
  if (!hit) return null;
  if (state.measuring) measurement.add(hit);
  else {
    measurement.mark(hit);
    provenance.show(hit);
  }
  requestRender();
  return hit;
}

// ---- test hooks (tests/browser/viewer_test.mjs) ----

const snapshots = new Map();

function readPixels() {
  render(); // read back in the same task, before the frame is presented
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth,
    h = gl.drawingBufferHeight;
  const pixels = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  return { w, h, pixels };
}

// Keeps the current frame under `name`; with `against`, the fraction of
// pixels that changed (by more than 12 summed levels) since that frame.
function snapshot(name, against) {
  const { pixels } = readPixels();
  snapshots.set(name, pixels);
  const old = against && snapshots.get(against);
  if (!old || old.length !== pixels.length) return null;
  // Of the pixels the map covers in either frame, so that the figure does not
  // depend on how much of the canvas the map fills.
  const bg = [0x1b, 0x1d, 0x22];
  const isBackground = (p, i) =>
    Math.abs(p[i] - bg[0]) + Math.abs(p[i + 1] - bg[1]) + Math.abs(p[i + 2] - bg[2]) < 6;
  let changed = 0,
    covered = 0;
  for (let i = 0; i < pixels.length; i += 4) {
    if (isBackground(pixels, i) && isBackground(old, i)) continue;
    covered++;
    if (
      Math.abs(pixels[i] - old[i]) +
        Math.abs(pixels[i + 1] - old[i + 1]) +
        Math.abs(pixels[i + 2] - old[i + 2]) >
      12
    )
      changed++;
  }
  return covered ? changed / covered : 0;
}

function pixelStats() {
  const { w, h, pixels } = readPixels();
  const bg = [0x1b, 0x1d, 0x22];
  let covered = 0,
    chroma = 0;
  const colors = new Set();
  let sum = [0, 0, 0];
  for (let i = 0; i < pixels.length; i += 4) {
    const r = pixels[i],
      g = pixels[i + 1],
      b = pixels[i + 2];
    if (Math.abs(r - bg[0]) + Math.abs(g - bg[1]) + Math.abs(b - bg[2]) < 6) continue;
    covered++;
    if (Math.max(r, g, b) - Math.min(r, g, b) > 24) chroma++;
    colors.add(((r >> 3) << 10) | ((g >> 3) << 5) | (b >> 3));
    sum[0] += r;
    sum[1] += g;
    sum[2] += b;
  }
  return {
    width: w,
    height: h,
    covered,
    coveredFraction: covered / (w * h),
    chroma,
    distinctColors: colors.size,
    mean: sum.map((s) => s / Math.max(covered, 1)),
  };
}

// Screen position (CSS pixels in the canvas) of a drawn colored point that a
// click there would pick.
function findColoredPoint() {
  const o = state.octree;
  if (!o) return null;
  const rect = canvas.getBoundingClientRect();
  const v = new THREE.Vector3();
  for (let attempt = 0; attempt < 400; attempt++) {
    const nodes = o.selected.filter((n) => n.data && n.data.colored > 0);
    if (!nodes.length) return null;
    const node = nodes[attempt % nodes.length];
    const i = Math.floor(Math.random() * node.data.count);
    if (node.data.image[i] === 0xffff) continue;
    const q = node.data.position;
    v.set(q[3 * i] / 65535, q[3 * i + 1] / 65535, q[3 * i + 2] / 65535)
      .applyMatrix4(node.object.matrixWorld)
      .project(camera);
    const x = ((v.x + 1) / 2) * rect.width,
      y = ((1 - v.y) / 2) * rect.height;
    if (v.z > 1 || x < 20 || y < 20 || x > rect.width - 20 || y > rect.height - 20) continue;
    const hit = pickAt(x, y);
    if (hit && hit.colored) return { x, y, sourceIndex: hit.sourceIndex };
  }
  return null;
}

window.limnerViewer = {
  get state() {
    const o = state.octree;
    return {
      sid: state.sid,
      session: state.session && state.session.state,
      hierarchy: !!o,
      idle: !!o && o.idle,
      nodes: o ? o.totalNodes : 0,
      knownNodes: o ? o.nodes.size : 0,
      chunksFetched: o ? o.chunksFetched : 0,
      chunkBytes: o ? o.chunkBytes : 0,
      drawnNodes: o ? o.group.children.length : 0,
      renderedPoints: o ? o.renderedPoints : 0,
      fetched: o ? o.fetched : 0,
      failed: o ? o.failed : 0,
      colorMode: state.colorMode,
      renderMs: state.renderMs,
      renders: state.renders,
      firstFrameMs: state.firstFrameMs,
      firstFrameFetched: state.firstFrameFetched,
      firstColoredFrameMs: state.firstColoredFrameMs,
      firstColoredFetched: state.firstColoredFetched,
      firstFrameChunks: state.firstFrameChunks,
      firstColoredChunks: state.firstColoredChunks || 0,
      firstColoredPoints: state.firstColoredPoints,
      totalPoints: o ? o.points : 0,
      provenance: provenance.state,
      measurement: measurement.distance,
      marked: !!measurement.marker,
    };
  },
  // The share of the map's bounding-box corners inside the view (1 = all).
  boundsInView() {
    const o = state.octree;
    if (!o) return 0;
    const { min, max } = o.bounds;
    let inside = 0;
    for (let i = 0; i < 8; ++i) {
      const p = new THREE.Vector3(i & 1 ? max.x : min.x, i & 2 ? max.y : min.y, i & 4 ? max.z : min.z);
      p.project(camera);
      inside += Math.abs(p.x) <= 1 && Math.abs(p.y) <= 1 && p.z < 1 ? 1 : 0;
    }
    return inside / 8;
  },
  pixelStats,
  snapshot,
  findColoredPoint,
  clickAt,
  setColorMode,
};

// Compiles the point and eye-dome shaders while the hierarchy and the first nodes
// download, on the GPU process's thread where the browser can
// (KHR_parallel_shader_compile): with a software GL (SwiftShader) compiling
// it at the first node costs a few hundred milliseconds of the first frame.
function warmUpShaders() {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(new Uint16Array(3), 3, true));
  geometry.setAttribute('color', new THREE.BufferAttribute(new Uint8Array(3), 3, true));
  geometry.setAttribute('imageId', new THREE.BufferAttribute(new Uint16Array(1), 1, false));
  geometry.setAttribute('score', new THREE.BufferAttribute(new Uint8Array(1), 1, true));
  // Kept: three.js frees a program with its last material.
  state.warmMaterial = createPointMaterial(shared, 1);
  const warm = new THREE.Scene();
  warm.add(new THREE.Points(geometry, state.warmMaterial));
  renderer.compileAsync(warm, camera).catch(() => {});
  renderer.compileAsync(edl.quadScene, edl.quadCamera).catch(() => {});
}

resize();
warmUpShaders();
requestAnimationFrame(frame);
refreshSessions();
if (state.sid) openSession(state.sid);
else setInterval(refreshSessions, 5000);
