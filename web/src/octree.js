// LOD streaming of one session's octree: the hierarchy arrives in chunks
// (GET tiles/hierarchy/KEY.bin: a few levels each, hierarchy_format.js), the
// root chunk first and a deeper one only when the selection wants to refine
// one of its proxy nodes; nodes come from tiles/nodes/KEY.bin. Picks the
// nodes to draw by screen-space error under a point budget, loads a few at a
// time by priority, keeps an LRU of loaded nodes, and reloads a node when its
// colors' version or the merge mode changes (the old points stay on screen
// until the new ones arrive).
//
// Every position is relative to the octree cube's origin (`offset`, kept in
// float64 here): nodes are placed at (node origin - offset) and their points
// are 16-bit offsets inside the node, so UTM-sized maps do not jitter.
import * as THREE from 'three';
import { getChunk, nodeUrl } from './api.js';
import { decodeChunk, PROXY } from './hierarchy_format.js';
import { createPointMaterial } from './materials.js';
import { decodeNode, NO_IMAGE } from './node_format.js';

const MAX_CONCURRENT_LOADS = 4;
const MAX_CONCURRENT_CHUNKS = 2;
const REFINE_PIXELS = 1.0; // refine while a node's spacing covers more than this on screen
export const ROOT_KEY = '0-0-0-0';

export class PointOctree {
  // `root`: the decoded root chunk (decodeChunk).
  constructor({ sid, root, rootBytes = 0, sharedUniforms, onChange }) {
    this.sid = sid;
    this.shared = sharedUniforms;
    this.onChange = onChange;
    this.mode = 'reliability';
    this.pointBudget = 2_000_000;
    this.group = new THREE.Group();
    this.group.matrixAutoUpdate = false;
    this.loading = 0;
    // Scores of the colored points of every node seen once (any mode): the
    // heat map's scale.
    this.scoreHistogram = new Float64Array(256);
    this.scoredNodes = new Set();
    this.loadedPoints = 0;
    this.renderedPoints = 0;
    this.fetched = 0;
    this.failed = 0;
    this.chunksLoading = 0;
    this.chunksFetched = 1; // the root
    this.chunkBytes = rootBytes;
    this.chunks = new Set(); // root keys of the chunks loaded
    this.wantedChunks = 0; // proxies the last selection wanted to refine
    this.selected = [];
    this.clock = 0;
    const h = root.header;
    this.offset = h.cubeOrigin.slice(); // float64
    this.cubeSize = h.cubeSize;
    this.rootSpacing = h.spacing;
    this.points = h.points;
    this.totalNodes = h.nodes;
    this.identity = h.identity;
    this.nodes = new Map();
    this.addChunk(ROOT_KEY, root);
    this.root = this.nodes.get(ROOT_KEY) || [...this.nodes.values()][0];
  }

  get bounds() {
    return this.root ? this.root.bounds : new THREE.Box3();
  }

  // Nodes of a decoded chunk into the tree; returns how many known nodes
  // got a new version.
  addChunk(rootKey, chunk) {
    this.chunks.add(rootKey);
    let changed = 0;
    for (const r of chunk.records) {
      let node = this.nodes.get(r.key);
      const b = r.bounds;
      if (!node) {
        node = {
          key: r.key,
          depth: r.depth,
          points: r.points,
          version: r.version,
          children: [],
          parent: null,
          // Its children are in a chunk not loaded yet.
          needsChunk: r.type === PROXY && !this.chunks.has(r.key),
          chunkInFlight: false,
          spacing: this.rootSpacing / 2 ** r.depth,
          bounds: new THREE.Box3(new THREE.Vector3(b[0], b[1], b[2]), new THREE.Vector3(b[3], b[4], b[5])),
          object: null, // THREE.Points once loaded
          data: null, // decoded arrays (for picking)
          loadedVersion: '',
          loadedMode: '',
          inFlight: false,
          failedAt: '',
          lastUsed: 0,
        };
        this.nodes.set(r.key, node);
        const [d, x, y, z] = r.key.split('-').map(Number);
        const parent = d > 0 ? this.nodes.get(`${d - 1}-${x >> 1}-${y >> 1}-${z >> 1}`) : null;
        if (parent) {
          node.parent = parent;
          parent.children.push(node);
        }
      } else {
        if (node.version !== r.version) {
          node.version = r.version;
          changed++;
        }
        if (r.key === rootKey) node.needsChunk = false;
      }
    }
    return changed;
  }

  async loadChunk(node) {
    node.chunkInFlight = true;
    this.chunksLoading++;
    try {
      const buffer = await getChunk(this.sid, node.key);
      this.chunkBytes += buffer.byteLength;
      this.chunksFetched++;
      this.addChunk(node.key, decodeChunk(buffer, node.key));
      node.needsChunk = false;
    } catch (error) {
      this.failed++;
      node.chunkFailed = true; // retried after the next refresh, not every frame
      console.warn('hierarchy chunk load failed', error);
    } finally {
      node.chunkInFlight = false;
      this.chunksLoading--;
      this.onChange();
    }
  }

  // Fresh versions of every loaded chunk (while colors change): changed
  // nodes reload. Resolves to { changed, identity } (a new identity means
  // the map was re-ingested: the caller starts over).
  async refresh() {
    let changed = 0;
    let identity = this.identity;
    for (const node of this.nodes.values()) node.chunkFailed = false;
    for (const key of [...this.chunks]) {
      const chunk = decodeChunk(await getChunk(this.sid, key, { revalidate: true }), key);
      identity = chunk.header.identity;
      if (identity !== this.identity) break;
      this.points = chunk.header.points;
      changed += this.addChunk(key, chunk);
    }
    if (changed) this.onChange();
    return { changed, identity };
  }

  setMode(mode) {
    if (mode === this.mode) return;
    this.mode = mode;
    this.onChange();
  }

  setPointBudget(points) {
    this.pointBudget = points;
    this.onChange();
  }

  // Selection and scheduling for the current camera; cheap (the hierarchy
  // is walked once), called whenever the view or the data changed.
  update(camera, viewportHeight) {
    if (!this.root) return;
    const frustum = new THREE.Frustum().setFromProjectionMatrix(
      new THREE.Matrix4().multiplyMatrices(camera.projectionMatrix, camera.matrixWorldInverse),
    );
    const screenScale = viewportHeight / (2 * Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2));
    const eye = camera.position;
    const priorityOf = (node) => {
      const d = Math.max(node.bounds.distanceToPoint(eye), camera.near);
      return (node.spacing * screenScale) / d; // the node's spacing in pixels
    };
    const queue = [{ node: this.root, priority: priorityOf(this.root) }];
    const selected = [];
    const wanted = []; // proxies to refine, by priority
    let used = 0;
    while (queue.length) {
      // The largest screen-space error first (a binary heap is not needed
      // for a few thousand nodes).
      let best = 0;
      for (let i = 1; i < queue.length; i++) if (queue[i].priority > queue[best].priority) best = i;
      const { node, priority } = queue[best];
      queue[best] = queue[queue.length - 1];
      queue.pop();
      if (!frustum.intersectsBox(node.bounds)) continue;
      if (used + node.points > this.pointBudget) break;
      used += node.points;
      node.priority = priority;
      selected.push(node);
      if (priority > REFINE_PIXELS) {
        if (node.needsChunk) wanted.push(node);
        else for (const child of node.children) queue.push({ node: child, priority: priorityOf(child) });
      }
    }
    const tick = ++this.clock;
    for (const node of selected) {
      node.lastUsed = tick;
      node.renderDepth = node.depth;
    }
    // LOD levels add up: where finer nodes are drawn too, a node's points
    // are as dense as the finest level there, so they are drawn that small
    // (per node, a coarse version of Potree's adaptive point size).
    for (let i = selected.length - 1; i >= 0; i--) {
      const p = selected[i].parent;
      if (p && p.lastUsed === tick) p.renderDepth = Math.max(p.renderDepth, selected[i].renderDepth);
    }
    this.selected = selected;
    this.group.clear();
    let rendered = 0;
    for (const node of selected) {
      if (node.object) {
        node.object.material.uniforms.spacing.value = this.rootSpacing / 2 ** node.renderDepth;
        this.group.add(node.object);
        rendered += node.data.count;
      }
    }
    this.renderedPoints = rendered;
    this.schedule();
    this.scheduleChunks(wanted);
    this.evict();
  }

  // Deeper chunks wait for the first frame (or for every selected node to
  // have points): the first frame needs only the root chunk and the
  // visible coarse nodes, and a chunk request would take one of the
  // daemon's threads from them. Chunks are a few kB; refining a moment
  // later costs little.
  scheduleChunks(wanted) {
    this.wantedChunks = wanted.filter((n) => !n.chunkFailed).length;
    const missing = this.selected.some((n) => !n.object && n.failedAt !== n.version + this.mode);
    if (missing && this.renderedPoints === 0) return;
    for (const node of wanted) {
      if (this.chunksLoading >= MAX_CONCURRENT_CHUNKS) break;
      if (!node.chunkInFlight && !node.chunkFailed) this.loadChunk(node);
    }
  }

  needsLoad(node) {
    if (node.failedAt === node.version + this.mode) return false; // retried on the next version
    return !node.object || node.loadedVersion !== node.version || node.loadedMode !== this.mode;
  }

  schedule() {
    const pending = this.selected
      .filter((n) => !n.inFlight && this.needsLoad(n))
      // Missing nodes before stale ones, then by screen-space error.
      .sort((a, b) => !!a.object - !!b.object || b.priority - a.priority);
    for (const node of pending) {
      if (this.loading >= MAX_CONCURRENT_LOADS) break;
      this.load(node);
    }
  }

  async load(node) {
    node.inFlight = true;
    this.loading++;
    const version = node.version;
    const mode = this.mode;
    try {
      const url = nodeUrl(this.sid, node.key, mode, version);
      // The page may have started this one already (index.html).
      const pre = window.limnerPrefetch && window.limnerPrefetch.node;
      let res = null;
      if (pre && pre.url === url) {
        window.limnerPrefetch.node = null;
        res = await pre.response.catch(() => null);
      }
      if (!res) res = await fetch(url);
      if (!res.ok) throw new Error(`${node.key}: HTTP ${res.status}`);
      const data = decodeNode(await res.arrayBuffer());
      this.fetched++;
      this.replaceObject(node, data);
      node.loadedVersion = version;
      node.loadedMode = mode;
    } catch (error) {
      this.failed++;
      console.warn('node load failed', error);
      node.failedAt = version + mode;
    } finally {
      node.inFlight = false;
      this.loading--;
      this.schedule(); // keep the pipe full without waiting for a frame
      this.onChange();
    }
  }

  // The q-quantile of the loaded colored points' scores (0..1), or 0.
  scoreQuantile(q) {
    let total = 0;
    for (const c of this.scoreHistogram) total += c;
    if (!total) return 0;
    let sum = 0;
    for (let b = 0; b < 256; ++b) {
      sum += this.scoreHistogram[b];
      if (sum >= q * total) return Math.min(1, (b + 1) / 255);
    }
    return 1;
  }

  replaceObject(node, data) {
    if (data.colored && !this.scoredNodes.has(node.key)) {
      this.scoredNodes.add(node.key);
      for (let i = 0; i < data.count; ++i) if (data.image[i] !== 65535) this.scoreHistogram[data.score[i]]++;
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(data.position, 3, true));
    geometry.setAttribute('color', new THREE.BufferAttribute(data.rgb, 3, true));
    geometry.setAttribute('imageId', new THREE.BufferAttribute(data.image, 1, false));
    geometry.setAttribute('score', new THREE.BufferAttribute(data.score, 1, true));
    const object = new THREE.Points(geometry, createPointMaterial(this.shared, node.spacing));
    object.frustumCulled = false; // selection already culled by node bounds
    object.matrixAutoUpdate = false;
    object.position.set(
      data.origin[0] - this.offset[0],
      data.origin[1] - this.offset[1],
      data.origin[2] - this.offset[2],
    );
    object.scale.setScalar(data.scale * 65535);
    object.updateMatrix();
    object.updateMatrixWorld(true);
    if (node.object) this.dispose(node);
    node.object = object;
    node.data = data;
    this.loadedPoints += data.count;
  }

  dispose(node) {
    node.object.geometry.dispose();
    node.object.material.dispose();
    this.loadedPoints -= node.data.count;
    node.object = null;
    node.data = null;
  }

  // Keeps loaded nodes that are not drawn up to the budget again, least
  // recently drawn out first.
  evict() {
    if (this.loadedPoints <= 2 * this.pointBudget) return;
    const idle = [...this.nodes.values()]
      .filter((n) => n.object && n.lastUsed !== this.clock)
      .sort((a, b) => a.lastUsed - b.lastUsed);
    for (const node of idle) {
      if (this.loadedPoints <= 2 * this.pointBudget) break;
      this.dispose(node);
    }
  }

  // Nothing in flight and every selected node current (test hook).
  get idle() {
    return (
      this.loading === 0 &&
      this.chunksLoading === 0 &&
      !this.wantedChunks &&
      this.selected.every((n) => !this.needsLoad(n))
    );
  }

  // The drawn point nearest to the viewer within `radius` pixels of (x, y)
  // (CSS pixels in the canvas): { node, index, world (float64), local }.
  pick(camera, width, height, x, y, radius = 6) {
    const vp = new THREE.Matrix4();
    const m = new THREE.Matrix4();
    let best = null;
    const corner = new THREE.Vector3();
    for (const node of this.selected) {
      if (!node.object) continue;
      m.multiplyMatrices(camera.projectionMatrix, camera.matrixWorldInverse);
      vp.multiplyMatrices(m, node.object.matrixWorld);
      // Skip nodes whose projected box misses the click.
      let minX = Infinity,
        minY = Infinity,
        maxX = -Infinity,
        maxY = -Infinity,
        behind = false;
      for (let c = 0; c < 8; c++) {
        corner.set(
          c & 1 ? node.bounds.max.x : node.bounds.min.x,
          c & 2 ? node.bounds.max.y : node.bounds.min.y,
          c & 4 ? node.bounds.max.z : node.bounds.min.z,
        );
        corner.applyMatrix4(m);
        const sx = ((corner.x + 1) / 2) * width,
          sy = ((1 - corner.y) / 2) * height;
        if (!Number.isFinite(sx) || !Number.isFinite(sy)) behind = true;
        minX = Math.min(minX, sx);
        maxX = Math.max(maxX, sx);
        minY = Math.min(minY, sy);
        maxY = Math.max(maxY, sy);
      }
      if (!behind && (x < minX - radius || x > maxX + radius || y < minY - radius || y > maxY + radius))
        continue;
      const e = vp.elements;
      const q = node.data.position;
      const k = 1 / 65535;
      for (let i = 0; i < node.data.count; i++) {
        const px = q[3 * i] * k,
          py = q[3 * i + 1] * k,
          pz = q[3 * i + 2] * k;
        const w = e[3] * px + e[7] * py + e[11] * pz + e[15];
        if (w <= camera.near) continue;
        const sx = (((e[0] * px + e[4] * py + e[8] * pz + e[12]) / w + 1) / 2) * width;
        const sy = ((1 - (e[1] * px + e[5] * py + e[9] * pz + e[13]) / w) / 2) * height;
        const d2 = (sx - x) ** 2 + (sy - y) ** 2;
        if (d2 > radius * radius) continue;
        // Nearest to the viewer among the points under the cursor; the
        // pixel distance breaks ties between points at similar depth.
        const cost = w * (1 + 0.02 * Math.sqrt(d2));
        if (!best || cost < best.cost) best = { cost, node, index: i };
      }
    }
    if (!best) return null;
    const d = best.node.data;
    const q = d.position;
    const i = best.index;
    const world = [0, 1, 2].map((a) => d.origin[a] + q[3 * i + a] * d.scale);
    return {
      node: best.node,
      index: i,
      sourceIndex: d.sourceIndex[i],
      imageId: d.image[i],
      colored: d.image[i] !== NO_IMAGE,
      rgb: [d.rgb[3 * i], d.rgb[3 * i + 1], d.rgb[3 * i + 2]],
      world,
      local: new THREE.Vector3(
        world[0] - this.offset[0],
        world[1] - this.offset[1],
        world[2] - this.offset[2],
      ),
    };
  }
}
