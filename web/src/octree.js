// LOD streaming of one session's octree (GET tiles/hierarchy.json, then
// tiles/nodes/KEY.bin): picks the nodes to draw by screen-space error under
// a point budget, loads a few at a time by priority, keeps an LRU of loaded
// nodes, and reloads a node when its colors' version or the merge mode
// changes (the old points stay on screen until the new ones arrive).
//
// Every position is relative to the octree cube's origin (`offset`, kept in
// float64 here): nodes are placed at (node origin - offset) and their points
// are 16-bit offsets inside the node, so UTM-sized maps do not jitter.
import * as THREE from 'three';
import { nodeUrl } from './api.js';
import { createPointMaterial } from './materials.js';
import { decodeNode, NO_IMAGE } from './node_format.js';

const MAX_CONCURRENT_LOADS = 4;
const REFINE_PIXELS = 1.0; // refine while a node's spacing covers more than this on screen

export class PointOctree {
  constructor({ sid, hierarchy, sharedUniforms, onChange }) {
    this.sid = sid;
    this.shared = sharedUniforms;
    this.onChange = onChange;
    this.mode = 'reliability';
    this.pointBudget = 2_000_000;
    this.group = new THREE.Group();
    this.group.matrixAutoUpdate = false;
    this.loading = 0;
    this.loadedPoints = 0;
    this.renderedPoints = 0;
    this.fetched = 0;
    this.failed = 0;
    this.selected = [];
    this.clock = 0;
    const g = hierarchy.geometry;
    this.offset = g.cube_origin.slice(); // float64
    this.cubeSize = g.cube_size;
    this.rootSpacing = g.spacing;
    this.nodes = new Map();
    for (const h of hierarchy.nodes) {
      const depth = Number(h.key.split('-')[0]);
      const b = h.bounds;
      this.nodes.set(h.key, {
        key: h.key,
        depth,
        points: h.points,
        version: h.version,
        childKeys: h.children,
        children: [],
        spacing: this.rootSpacing / 2 ** depth,
        bounds: new THREE.Box3(
          new THREE.Vector3(b[0] - this.offset[0], b[1] - this.offset[1], b[2] - this.offset[2]),
          new THREE.Vector3(b[3] - this.offset[0], b[4] - this.offset[1], b[5] - this.offset[2]),
        ),
        object: null, // THREE.Points once loaded
        data: null, // decoded arrays (for picking)
        loadedVersion: '',
        loadedMode: '',
        inFlight: false,
        failedAt: '',
        lastUsed: 0,
      });
    }
    for (const node of this.nodes.values()) {
      node.children = node.childKeys.map((k) => this.nodes.get(k)).filter(Boolean);
      for (const child of node.children) child.parent = node;
    }
    this.root = this.nodes.get('0-0-0-0') || [...this.nodes.values()][0];
    this.points = hierarchy.points;
    this.identity = hierarchy.identity;
  }

  get bounds() {
    return this.root ? this.root.bounds : new THREE.Box3();
  }

  // New versions from a fresher hierarchy.json: changed nodes reload.
  applyHierarchy(hierarchy) {
    let changed = 0;
    for (const h of hierarchy.nodes) {
      const node = this.nodes.get(h.key);
      if (node && node.version !== h.version) {
        node.version = h.version;
        changed++;
      }
    }
    if (changed) this.onChange();
    return changed;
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
      if (priority > REFINE_PIXELS)
        for (const child of node.children) queue.push({ node: child, priority: priorityOf(child) });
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
    this.evict();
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
      const res = await fetch(nodeUrl(this.sid, node.key, mode, version));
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

  replaceObject(node, data) {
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
    return this.loading === 0 && this.selected.every((n) => !this.needsLoad(n));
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
