// The provenance panel: every color candidate of a clicked point (GET
// points/{source_index}/provenance), the chosen one highlighted, and a crop
// of a candidate's source image with its pixel marked (GET images/{name}/crop).
import { cropUrl, getProvenance } from './api.js';

const $ = (id) => document.getElementById(id);
const fmt = (v, digits) => (typeof v === 'number' ? v.toFixed(digits) : '');
const swatch = (rgb) =>
  rgb ? `<span class="swatch" style="background:rgb(${rgb.join(',')})"></span> ${rgb.join(' ')}` : '';

export class ProvenancePanel {
  constructor(sid) {
    this.sid = sid;
    this.state = { open: false, sourceIndex: -1, candidates: 0, chosen: '', crop: '', error: '' };
    this.request = 0;
    $('provenance-close').addEventListener('click', () => this.hide());
  }

  hide() {
    $('provenance').hidden = true;
    this.state = { ...this.state, open: false };
  }

  async show(hit) {
    const request = ++this.request;
    const panel = $('provenance');
    panel.hidden = false;
    $('prov-index').textContent = hit.sourceIndex;
    $('prov-summary').textContent = `at ${hit.world.map((v) => v.toFixed(3)).join(', ')} — loading…`;
    $('prov-candidates').querySelector('tbody').textContent = '';
    $('prov-crop').removeAttribute('src');
    $('prov-crop-caption').textContent = '';
    this.state = { open: true, sourceIndex: hit.sourceIndex, candidates: 0, chosen: '', crop: '', error: '' };
    let p;
    try {
      p = await getProvenance(this.sid(), hit.sourceIndex);
    } catch (error) {
      if (request !== this.request) return;
      $('prov-summary').textContent = `no provenance: ${error.message}`;
      this.state.error = error.message;
      return;
    }
    if (request !== this.request) return;
    const position = p.position.map((v) => v.toFixed(3)).join(', ');
    $('prov-summary').innerHTML = p.image
      ? `at ${position}<br>color ${swatch(p.rgb)} from <b></b> (score ${fmt(p.score, 3)}, merge ${p.merge})`
      : `at ${position}<br>not colored (no image sees it)`;
    const b = $('prov-summary').querySelector('b');
    if (b) b.textContent = p.image;
    const body = $('prov-candidates').querySelector('tbody');
    let chosenRow = null;
    for (const c of p.candidates) {
      const tr = document.createElement('tr');
      if (c.chosen) tr.className = 'chosen';
      tr.innerHTML =
        `<td></td><td>${fmt(c.pixel[0], 1)}, ${fmt(c.pixel[1], 1)}</td><td>${swatch(c.color_compensated || c.color)}</td>` +
        `<td>${fmt(c.incidence_deg, 1)}</td><td>${fmt(c.range_m, 2)}</td><td>${fmt(c.reprojection_error_px, 2)}</td><td>${fmt(c.score, 3)}</td>`;
      tr.firstChild.textContent = c.image;
      tr.addEventListener('click', () => this.crop(c));
      body.appendChild(tr);
      if (c.chosen) chosenRow = c;
    }
    this.state.candidates = p.candidates.length;
    this.state.chosen = chosenRow ? chosenRow.image : '';
    if (chosenRow || p.candidates.length) this.crop(chosenRow || p.candidates[0]);
  }

  crop(c) {
    const img = $('prov-crop');
    const url = cropUrl(this.sid(), c.image, c.pixel[0], c.pixel[1]);
    img.onload = () => (this.state.crop = 'loaded');
    img.onerror = () => (this.state.crop = 'error');
    this.state.crop = 'loading';
    img.src = url;
    $('prov-crop-caption').textContent =
      `${c.image} around pixel (${fmt(c.pixel[0], 1)}, ${fmt(c.pixel[1], 1)})${c.chosen ? ' — chosen' : ''}`;
  }
}
