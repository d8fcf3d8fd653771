// Distance between two clicked points (float64 world coordinates), drawn as
// a line; also the marker of the last picked point.
import * as THREE from 'three';

export class Measurement {
  constructor(overlay, output) {
    this.overlay = overlay;
    this.output = output;
    this.points = [];
    this.distance = null;
    this.objects = [];
    this.marker = null;
  }

  clear() {
    for (const o of this.objects) {
      this.overlay.remove(o);
      o.geometry.dispose();
    }
    this.objects = [];
    this.points = [];
    this.distance = null;
    this.output.textContent = '';
  }

  dot(local, color) {
    const g = new THREE.BufferGeometry().setAttribute(
      'position',
      new THREE.Float32BufferAttribute(local.toArray(), 3),
    );
    const m = new THREE.PointsMaterial({ color, size: 10, sizeAttenuation: false, depthTest: false });
    const p = new THREE.Points(g, m);
    p.renderOrder = 10;
    this.overlay.add(p);
    return p;
  }

  mark(hit) {
    this.unmark();
    this.marker = this.dot(hit.local, 0xff30e0);
  }

  unmark() {
    if (!this.marker) return;
    this.overlay.remove(this.marker);
    this.marker.geometry.dispose();
    this.marker = null;
  }

  add(hit) {
    if (this.points.length === 2) this.clear();
    this.points.push(hit);
    this.objects.push(this.dot(hit.local, 0xffe030));
    if (this.points.length === 2) {
      const [a, b] = this.points;
      this.distance = Math.hypot(a.world[0] - b.world[0], a.world[1] - b.world[1], a.world[2] - b.world[2]);
      const g = new THREE.BufferGeometry().setFromPoints([a.local, b.local]);
      const line = new THREE.Line(g, new THREE.LineBasicMaterial({ color: 0xffe030, depthTest: false }));
      line.renderOrder = 10;
      this.overlay.add(line);
      this.objects.push(line);
      const dz = Math.abs(a.world[2] - b.world[2]);
      this.output.textContent = `distance ${this.distance.toFixed(3)} m (horizontal ${Math.hypot(a.world[0] - b.world[0], a.world[1] - b.world[1]).toFixed(3)} m, vertical ${dz.toFixed(3)} m)`;
    } else {
      this.output.textContent = 'click the second point';
    }
  }
}
