// mapkeep's web page: maps, version timeline, jobs, bird's-eye views (tiles rendered by
// mapkeepd, daemon/http_tiles.h), a diff view and region history. Plain JS, no outside files.
// URL parameters: map, v (version shown), a, b (diff pair), color, box (region history),
// token (bearer token).
'use strict';

const params = new URLSearchParams(location.search);
const token = params.get('token') || sessionStorage.getItem('mapkeep_token') || '';
if (params.get('token')) sessionStorage.setItem('mapkeep_token', token);

const CHANGE_COLORS = {  // core/render ChangeColor
  previously_explored: '#969696', newly_explored: '#3c78e6', co_existing: '#5a5a5a',
  obsolete: '#dc1e1e', emerging: '#1ebe3c', unknown: '#c8c8c8',
};
const TILE_PX = 256;
const MAX_LEVEL = 16;
const state = { map: null, versions: [], role: 'robot', view: null, jobsTimer: null };

function $(sel) { return document.querySelector(sel); }
function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === 'class') e.className = v; else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (k === 'style') e.style.cssText = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}
function say(text) { $('#message').textContent = text || ''; }

async function api(path, options) {
  const opts = Object.assign({ headers: {} }, options || {});
  if (token) opts.headers.Authorization = 'Bearer ' + token;
  const res = await fetch(path, opts);
  const body = await res.json().catch(() => ({}));
  if (!res.ok) throw new Error((body.error && body.error.message) || res.statusText);
  return body;
}
function post(path, doc) {
  return api(path, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(doc) });
}
function withToken(url) { return token ? url + (url.includes('?') ? '&' : '?') + 'token=' + encodeURIComponent(token) : url; }
function roleAtLeast(r) { const order = ['robot', 'operator', 'admin']; return order.indexOf(state.role) >= order.indexOf(r); }

// ---- bird's-eye viewer: pan (drag), zoom (wheel, buttons), tiles from /api/.../tiles ----
class Viewer {
  constructor(root, tileUrl) {
    this.root = root;
    this.tileUrl = tileUrl;  // (z, x, y) -> URL, or null when nothing to show
    this.cx = 0; this.cy = 0; this.mpp = 1;  // centre (m) and metres per CSS pixel
    this.tiles = new Map();
    this.followers = [];
    this.onBox = null;  // set while drawing a box: called with [x0, y0, x1, y1] metres
    this.scale = el('div', { class: 'scale' });
    root.append(this.scale);
    let drag = null;
    root.addEventListener('mousedown', (e) => {
      e.preventDefault();
      const p = this.metres(e);
      drag = { x: e.clientX, y: e.clientY, cx: this.cx, cy: this.cy, start: p, box: null };
      if (this.onBox) { drag.box = el('div', { class: 'box' }); root.append(drag.box); }
    });
    window.addEventListener('mousemove', (e) => {
      if (!drag) return;
      if (drag.box) {
        const r = root.getBoundingClientRect();
        const x0 = Math.min(drag.x, e.clientX) - r.left, y0 = Math.min(drag.y, e.clientY) - r.top;
        drag.box.style.cssText = `left:${x0}px;top:${y0}px;width:${Math.abs(e.clientX - drag.x)}px;height:${Math.abs(e.clientY - drag.y)}px`;
        return;
      }
      this.cx = drag.cx - (e.clientX - drag.x) * this.mpp;
      this.cy = drag.cy + (e.clientY - drag.y) * this.mpp;
      this.update(true);
    });
    window.addEventListener('mouseup', (e) => {
      if (!drag) return;
      if (drag.box) {
        const p = this.metres(e), s = drag.start;
        const cb = this.onBox;
        this.onBox = null;
        root.classList.remove('drawing');
        const box = drag.box;
        setTimeout(() => box.remove(), 4000);
        cb([Math.min(s[0], p[0]), Math.min(s[1], p[1]), Math.max(s[0], p[0]), Math.max(s[1], p[1])]);
      }
      drag = null;
    });
    root.addEventListener('wheel', (e) => {
      e.preventDefault();
      const p = this.metres(e);
      const f = e.deltaY > 0 ? 1.25 : 0.8;
      this.mpp *= f;
      this.cx = p[0] + (this.cx - p[0]) * f;
      this.cy = p[1] + (this.cy - p[1]) * f;
      this.update(true);
    }, { passive: false });
    new ResizeObserver(() => this.update(false)).observe(root);
  }
  metres(e) {
    const r = this.root.getBoundingClientRect();
    return [this.cx + (e.clientX - r.left - r.width / 2) * this.mpp, this.cy - (e.clientY - r.top - r.height / 2) * this.mpp];
  }
  fit(extent) {
    const w = this.root.clientWidth || 600, h = this.root.clientHeight || 400;
    const [x0, y0, x1, y1] = extent;
    this.cx = (x0 + x1) / 2; this.cy = (y0 + y1) / 2;
    this.mpp = Math.max((x1 - x0) / w, (y1 - y0) / h, 0.02) * 1.05;
    this.update(true);
  }
  zoom(f) { this.mpp *= f; this.update(true); }
  clear() { for (const img of this.tiles.values()) img.remove(); this.tiles.clear(); }
  update(propagate) {
    if (propagate) for (const f of this.followers) { f.cx = this.cx; f.cy = this.cy; f.mpp = this.mpp; f.update(false); }
    const w = this.root.clientWidth, h = this.root.clientHeight;
    if (!w || !h) return;
    // The level whose pixels are just finer than the screen's.
    const z = Math.max(0, Math.min(MAX_LEVEL, Math.ceil(12 - Math.log2(this.mpp * TILE_PX))));
    const side = Math.pow(2, 12 - z);
    const left = this.cx - (w / 2) * this.mpp, top = this.cy + (h / 2) * this.mpp;
    const right = this.cx + (w / 2) * this.mpp, bottom = this.cy - (h / 2) * this.mpp;
    const want = new Set();
    for (let tx = Math.floor(left / side); tx * side < right; ++tx) {
      for (let ty = Math.floor(bottom / side); ty * side < top; ++ty) {
        const url = this.tileUrl(z, tx, ty);
        if (!url) continue;
        const key = url;
        want.add(key);
        let img = this.tiles.get(key);
        if (!img) {
          img = el('img', { class: 'tile', alt: '', 'data-z': z, 'data-x': tx, 'data-y': ty });
          img.onload = () => { img.dataset.loaded = '1'; checkReady(); };
          img.onerror = () => { img.dataset.error = '1'; };
          img.src = withToken(url);
          this.root.insertBefore(img, this.scale);
          this.tiles.set(key, img);
        }
        const px = side / this.mpp;
        img.style.left = ((tx * side - left) / this.mpp) + 'px';
        img.style.top = ((top - (ty + 1) * side) / this.mpp) + 'px';
        img.style.width = img.style.height = (px + 0.5) + 'px';
      }
    }
    for (const [key, img] of this.tiles) if (!want.has(key)) { img.remove(); this.tiles.delete(key); }
    // Scale bar text: metres per 100 px.
    this.scale.textContent = `${(this.mpp * 100).toFixed(this.mpp < 0.1 ? 2 : 1)} m / 100 px · level ${z}`;
  }
}

let mainView, diffView;

function checkReady() {
  const loaded = (v) => [...v.tiles.values()].filter((i) => i.dataset.loaded).length;
  document.body.dataset.viewTiles = mainView ? loaded(mainView) : 0;
  document.body.dataset.diffTiles = diffView ? loaded(diffView) : 0;
  if (state.versions.length && loaded(mainView) > 0 && (state.versions.length < 2 || loaded(diffView) > 0))
    document.body.dataset.state = 'ready';
}

// ---- timeline ----
function changeCell(v) {
  const td = el('td');
  for (const [k, n] of Object.entries(v.changes || {})) {
    if (!n) continue;
    td.append(el('span', { class: 'chg', title: k.replace('_', ' ') },
      el('i', { style: `background:${CHANGE_COLORS[k] || '#999'}` }), `${k.replace('_', ' ')} ${n}`));
  }
  if (v.rollback_of) td.append(el('span', { class: 'chg' }, `rollback to v${v.rollback_of}`));
  return td;
}

function renderVersions() {
  const tbody = $('#versions tbody');
  tbody.replaceChildren();
  for (const v of [...state.versions].reverse()) {
    const tr = el('tr', { class: 'clickable' + (v.version === state.view ? ' selected' : ''), 'data-version': v.version },
      el('td', { class: 'num' }, v.version),
      el('td', {}, v.created.replace('T', ' ').replace('Z', '')),
      el('td', {}, v.author || '-'),
      el('td', {}, v.message),
      changeCell(v),
      el('td', {}, ...v.tags.map((t) => el('span', { class: 'tag' }, t))));
    const ops = el('td');
    if (roleAtLeast('operator')) {
      ops.append(el('button', { class: 'op', type: 'button', onclick: (e) => { e.stopPropagation(); tagVersion(v.version); } }, 'tag'));
      if (v.version !== state.versions[state.versions.length - 1].version)
        ops.append(el('button', { class: 'op', type: 'button', onclick: (e) => { e.stopPropagation(); rollbackTo(v.version); } }, 'roll back to'));
    }
    tr.append(ops);
    tr.addEventListener('click', () => showVersion(v.version));
    tbody.append(tr);
  }
  for (const id of ['#diff-a', '#diff-b']) {
    const sel = $(id), keep = sel.value;
    sel.replaceChildren(...state.versions.map((v) => el('option', { value: v.version }, `v${v.version}`)));
    if (keep) sel.value = keep;
  }
}

async function tagVersion(version) {
  const label = prompt(`Tag for version ${version} of ${state.map}:`);
  if (!label) return;
  if (!confirm(`Tag version ${version} of '${state.map}' as '${label}'?`)) return;
  try { await post(`/api/maps/${state.map}/tag`, { version, label }); say(`tagged v${version} '${label}'`); await loadVersions(); }
  catch (e) { say('tag failed: ' + e.message); }
}

async function rollbackTo(version) {
  const head = state.versions[state.versions.length - 1].version;
  if (!confirm(`Roll '${state.map}' back to version ${version}?\nThis commits a new version ${head + 1} equal to ${version}; history is kept.`)) return;
  try {
    const r = await post(`/api/maps/${state.map}/rollback`, { to: version, message: `rollback to v${version} (web page)` });
    say(`rolled back: new version ${r.version}`);
    await loadVersions();
  } catch (e) { say('rollback failed: ' + e.message); }
}

function showVersion(v) {
  state.view = v;
  $('#view-version').textContent = v;
  for (const tr of document.querySelectorAll('#versions tbody tr')) tr.classList.toggle('selected', Number(tr.dataset.version) === v);
  mainView.clear();
  mainView.update(false);
}

function updateLegend() {
  const color = $('#color').value;
  $('#legend').replaceChildren(...(color === 'change'
    ? ['co_existing', 'newly_explored', 'emerging', 'previously_explored'].map((k) =>
      el('span', { class: 'chg' }, el('i', { style: `background:${CHANGE_COLORS[k]}` }), k.replace('_', ' ')))
    : [el('span', {}, 'low → high: blue, green, yellow, red')]));
}

async function updateDiffSummary() {
  const a = $('#diff-a').value, b = $('#diff-b').value;
  diffView.clear();
  diffView.update(false);
  if (!a || !b) return;
  try {
    const d = await api(`/api/maps/${state.map}/diff?a=${a}&b=${b}`);
    $('#diff-summary').textContent = `v${a} → v${b}: +${d.points.added} / −${d.points.removed} points, ${d.tiles.modified + d.tiles.added + d.tiles.removed} tiles changed`;
    $('#diff-summary').dataset.added = d.points.added;
    $('#diff-summary').dataset.removed = d.points.removed;
  } catch (e) { $('#diff-summary').textContent = e.message; }
}

async function loadVersions() {
  const doc = await api(`/api/maps/${state.map}/versions`);
  state.versions = doc.versions;
  document.body.dataset.versions = state.versions.length;
  renderVersions();
}

async function selectMap(name) {
  state.map = name;
  await loadVersions();
  if (!state.versions.length) { say(`map '${name}' has no version yet`); return; }
  const head = state.versions[state.versions.length - 1].version;
  const v = Number(params.get('v')) || head;
  $('#diff-a').value = params.get('a') || String(state.versions.length > 1 ? state.versions[state.versions.length - 2].version : head);
  $('#diff-b').value = params.get('b') || String(head);
  showVersion(v);
  const ext = await api(`/api/maps/${name}/extent?version=${v}`);
  mainView.fit(ext.view);
  await updateDiffSummary();
  // ?box=x0,y0,x1,y1 opens the region history of that box (links, tests).
  if (params.get('box')) await regionHistory(params.get('box').split(',').map(Number));
}

// ---- jobs (live stage progress) ----
async function loadJobs() {
  try {
    const doc = await api('/api/jobs?limit=20');
    const tbody = $('#jobs tbody');
    tbody.replaceChildren(...doc.jobs.map((j) => el('tr', {},
      el('td', { class: 'num' }, j.job_id), el('td', {}, j.map),
      el('td', { class: 'state-' + j.state, title: j.error || '' }, j.state),
      el('td', {}, j.stage || ''),
      el('td', {}, el('progress', { max: 1, value: j.state === 'succeeded' ? 1 : j.progress })),
      el('td', {}, j.owner || ''), el('td', { class: 'num' }, j.version || ''))));
    if (doc.jobs.some((j) => j.state === 'succeeded' && j.map === state.map && j.version > (state.versions.at(-1) || { version: 0 }).version))
      await loadVersions();  // a job committed a new version while we watched
  } catch (e) { say('jobs: ' + e.message); }
}

// ---- region history ----
async function regionHistory(box) {
  const b = box.map((x) => x.toFixed(1)).join(',');
  try {
    const doc = await api(`/api/maps/${state.map}/history?bbox=${b}`);
    const region = $('#region');
    region.dataset.bbox = b;
    region.dataset.versions = doc.versions.length;
    region.replaceChildren(el('p', {}, `box x ${box[0].toFixed(1)}..${box[2].toFixed(1)} m, y ${box[1].toFixed(1)}..${box[3].toFixed(1)} m: ${doc.versions.length} versions changed it`),
      el('table', {}, el('thead', {}, el('tr', {}, el('th', {}, 'v'), el('th', {}, 'time'), el('th', {}, 'author'), el('th', {}, 'tiles'), el('th', {}, '+pts'), el('th', {}, '−pts'))),
        el('tbody', {}, ...doc.versions.map((v) => el('tr', { class: 'clickable', 'data-region-version': v.version, onclick: () => showVersion(v.version) },
          el('td', { class: 'num' }, v.version), el('td', {}, v.created.replace('T', ' ').replace('Z', '')), el('td', {}, v.author),
          el('td', { class: 'num' }, v.region.tiles_changed), el('td', { class: 'num' }, v.region.points_added),
          el('td', { class: 'num' }, v.region.points_removed))))));
  } catch (e) { say('history: ' + e.message); }
}

function drawBox() {
  say('drag a box on the version view');
  mainView.root.classList.add('drawing');
  mainView.onBox = (box) => { say(''); regionHistory(box); };
}

async function main() {
  mainView = new Viewer($('#view'), (z, x, y) => state.view
    ? `/api/maps/${state.map}/tiles/${state.view}/${z}/${x}/${y}.png?color=${$('#color').value}` : null);
  diffView = new Viewer($('#diff'), (z, x, y) => {
    const a = $('#diff-a').value, b = $('#diff-b').value;
    return a && b ? `/api/maps/${state.map}/tiles/${b}/${z}/${x}/${y}.png?diff=${a}` : null;
  });
  mainView.followers.push(diffView);
  diffView.followers.push(mainView);
  if (params.get('color')) $('#color').value = params.get('color');
  updateLegend();
  $('#color').addEventListener('change', () => { updateLegend(); mainView.clear(); mainView.update(false); });
  $('#diff-a').addEventListener('change', updateDiffSummary);
  $('#diff-b').addEventListener('change', updateDiffSummary);
  $('#fit').addEventListener('click', async () => {
    const ext = await api(`/api/maps/${state.map}/extent?version=${state.view}`);
    mainView.fit(ext.view);
  });
  for (const b of document.querySelectorAll('[data-zoom]')) b.addEventListener('click', () => mainView.zoom(b.dataset.zoom === 'in' ? 0.5 : 2));
  $('#draw-box').addEventListener('click', drawBox);
  try {
    const who = await api('/api/whoami');
    state.role = who.role;
    $('#who').textContent = `${who.name} (${who.role})`;
    const maps = (await api('/api/maps')).maps;
    $('#map').replaceChildren(...maps.map((m) => el('option', { value: m.name }, m.name)));
    $('#map').addEventListener('change', () => selectMap($('#map').value));
    loadJobs();
    state.jobsTimer = setInterval(loadJobs, 2000);
    if (!maps.length) { say('no maps yet'); document.body.dataset.state = 'empty'; return; }
    const want = params.get('map');
    const name = maps.some((m) => m.name === want) ? want : maps[0].name;
    $('#map').value = name;
    await selectMap(name);
  } catch (e) {
    say(e.message);
    document.body.dataset.state = 'error';
    document.body.dataset.error = e.message;
  }
}

main();
