// CAIRN operator console. Uses the same JSON API as scripts (see gcs/src/oversight/mod.rs).
// Every text from the mission (clue descriptions, words on signs) is data: it is escaped
// before it reaches the page.
import L from 'leaflet';
import 'leaflet/dist/leaflet.css';
import './style.css';

const STRATS = ['trail', 'shelter', 'waterways', 'contour', 'region'];
const COLORS = { region: '#6a1b9a', trail: '#8a4b00', waterways: '#0050c8', shelter: '#00695c', contour: '#37474f' };
const $ = (id) => document.getElementById(id);
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
const pct = (x) => `${(100 * x).toFixed(1)} %`;
const fmtT = (s) => { const m = Math.floor(s / 60); return `${m}:${String(Math.floor(s % 60)).padStart(2, '0')}`; };
const sName = (s) => `<span class="strategy s-${esc(s)}">${esc(s)}</span>`;

let token = sessionStorage.getItem('cairn-token');
let operator = sessionStorage.getItem('cairn-operator');
let state = null;
let belief = null;
let selectedChange = null;
let logFilter = new Set();

async function api(path, opts = {}) {
  const headers = { 'content-type': 'application/json' };
  if (token) headers.authorization = `Bearer ${token}`;
  const r = await fetch(`./api${path}`, { ...opts, headers: { ...headers, ...(opts.headers || {}) } });
  const body = r.headers.get('content-type')?.includes('json') ? await r.json() : await r.text();
  if (!r.ok) throw Object.assign(new Error(body?.error || `${r.status}`), { status: r.status });
  return body;
}

function say(text, ok = false) {
  const m = $('msg');
  m.textContent = text;
  m.className = `msg${ok ? ' ok' : ''}`;
  clearTimeout(say.t);
  say.t = setTimeout(() => m.classList.add('hidden'), 6000);
}

async function post(path, body, done) {
  try {
    const r = await api(path, { method: 'POST', body: JSON.stringify(body || {}) });
    say(done || r.result || 'done', true);
    await refresh();
    return r;
  } catch (e) {
    if (e.status === 401) signedOut();
    say(`Refused: ${e.message}`);
    return null;
  }
}

// ---------- sign-in ----------
function signedIn(name) {
  operator = name;
  sessionStorage.setItem('cairn-operator', name);
  $('signin').classList.add('hidden');
  $('who').classList.remove('hidden');
  $('who-name').textContent = `operator: ${name}`;
  render();
}
function signedOut() {
  token = null; operator = null;
  sessionStorage.removeItem('cairn-token'); sessionStorage.removeItem('cairn-operator');
  $('signin').classList.remove('hidden');
  $('who').classList.add('hidden');
  render();
}
$('signin').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  try {
    const r = await api('/session', { method: 'POST', body: JSON.stringify({ username: $('user').value, password: $('pass').value }) });
    token = r.token;
    sessionStorage.setItem('cairn-token', token);
    $('pass').value = '';
    signedIn(r.operator);
    say(`Signed in as ${r.operator}`, true);
  } catch (e) { say(`Sign-in failed: ${e.message}`); }
});
$('signout').addEventListener('click', async () => {
  try { await api('/session', { method: 'DELETE' }); } catch (_) { /* already gone */ }
  signedOut();
});
const can = () => (operator ? '' : 'disabled title="sign in to decide"');

// ---------- tabs ----------
document.querySelectorAll('#tabs button').forEach((b) => b.addEventListener('click', () => showTab(b.dataset.tab)));
function showTab(name) {
  document.querySelectorAll('#tabs button').forEach((b) => b.classList.toggle('on', b.dataset.tab === name));
  document.querySelectorAll('.panel').forEach((p) => p.classList.toggle('on', p.id === `panel-${name}`));
}

// ---------- map ----------
const map = L.map('map', { zoomControl: true, preferCanvas: false, attributionControl: false });
const base = L.layerGroup().addTo(map);
const tasksLayer = L.layerGroup().addTo(map);
const tracksLayer = L.layerGroup().addTo(map);
const cluesLayer = L.layerGroup().addTo(map);
const dronesLayer = L.layerGroup().addTo(map);
const focusLayer = L.layerGroup().addTo(map);
L.control.scale({ imperial: false }).addTo(map);
L.control.layers(null, { Tasks: tasksLayer, Tracks: tracksLayer, Clues: cluesLayer, Drones: dronesLayer }, { collapsed: false }).addTo(map);
const legend = L.control({ position: 'bottomleft' });
legend.onAdd = () => {
  const d = L.DomUtil.create('div', 'legend');
  d.innerHTML = '<div><i style="background:#8a4b00"></i>trail</div><div><i style="background:#0050c8"></i>water</div>'
    + '<div><i style="background:#d00000"></i>geofence</div><div><i style="background:#c05800"></i>search ring</div>'
    + STRATS.map((s) => `<div><i style="background:${COLORS[s]}"></i>${s} task</div>`).join('');
  return d;
};
legend.addTo(map);

const cover = { forest: '#7fb77e', meadow: '#d8e8a8', rock: '#c8c2b8', tundra: '#e0dcc8', scrub: '#b8c98a', wetland: '#9fd3c7', field: '#e8e0a0' };
function baseStyle(f) {
  const p = f.properties || {};
  switch (p.kind) {
    case 'landcover': return { stroke: false, fillColor: cover[p.cover] || '#ddd', fillOpacity: 0.55 };
    case 'lake': return { color: '#0050c8', weight: 2, fillColor: '#5b9bff', fillOpacity: 0.75 };
    case 'waterway': return { color: '#0050c8', weight: 3 };
    case 'trail': return { color: '#8a4b00', weight: 3, dashArray: '6 4' };
    case 'road': return { color: '#222', weight: 5 };
    case 'contour': return { color: '#a07850', weight: 0.7, opacity: 0.7 };
    case 'structure': case 'shelter': return { color: '#000', weight: 2, fillColor: '#444', fillOpacity: 0.8 };
    case 'geofence': return { color: '#d00000', weight: 3, dashArray: '10 6', fill: false };
    case 'mission_area': return { color: '#000', weight: 2, dashArray: '2 4', fill: false };
    case 'zone': return { color: '#b00000', weight: 2, fillColor: '#ff8080', fillOpacity: 0.25 };
    case 'ring': return { color: '#c05800', weight: 2, dashArray: '4 6', fill: false };
    default: return { color: '#000', weight: 1 };
  }
}
function basePoint(f, ll) {
  const k = f.properties?.kind;
  if (k === 'lkp') return L.marker(ll, { icon: L.divIcon({ className: 'drone-label', html: '★ LKP', iconSize: null }) });
  if (k === 'home') return L.marker(ll, { icon: L.divIcon({ className: 'drone-label', html: 'H home', iconSize: null }) });
  return L.circleMarker(ll, { radius: 5, color: '#000', weight: 2, fillColor: k === 'shelter' ? '#00695c' : '#444', fillOpacity: 1 });
}
async function loadMap() {
  const gj = await api('/map');
  const order = ['landcover', 'contour', 'lake', 'waterway', 'road', 'trail', 'structure', 'shelter', 'zone', 'mission_area', 'ring', 'geofence', 'lkp', 'home'];
  const rank = (f) => { const i = order.indexOf(f.properties?.kind); return i < 0 ? order.length : i; };
  const feats = [...gj.features].sort((a, b) => rank(a) - rank(b));
  const layer = L.geoJSON({ type: 'FeatureCollection', features: feats }, {
    style: baseStyle,
    pointToLayer: basePoint,
    onEachFeature: (f, l) => { if (f.properties?.name) l.bindTooltip(esc(f.properties.name)); },
  }).addTo(base);
  const fence = gj.features.find((f) => f.properties?.kind === 'geofence');
  const b = fence ? L.geoJSON(fence).getBounds() : layer.getBounds();
  map.fitBounds(b.isValid() ? b : [[0, 0], [1, 1]], { padding: [10, 10] });
}

function taskGeometry(kind) {
  const ll = (p) => [p.lat, p.lon];
  switch (kind.kind) {
    case 'area_sweep': return { poly: kind.area.exterior.map(ll) };
    case 'follow_line': return { line: kind.line.map(ll) };
    case 'waypoint_path': return { line: kind.waypoints.map(ll) };
    case 'orbit': return { circle: [ll(kind.center), kind.radius_m] };
    default: return {};
  }
}
function drawTasks() {
  tasksLayer.clearLayers();
  for (const t of state.tasks) {
    if (t.phase === 'dropped') continue;
    const g = taskGeometry(t.kind);
    const c = COLORS[t.strategy] || '#000';
    const live = t.phase === 'assigned';
    const done = t.phase === 'completed';
    // Flying and awaiting tasks stand out; the rest of the plan stays in the background.
    const quiet = t.phase === 'pending' || t.phase === 'deferred';
    const style = { color: c, weight: live ? 3 : (quiet ? 0.6 : 1.5), opacity: live ? 1 : (quiet ? 0.35 : 0.7), dashArray: t.phase === 'awaiting_human' ? '3 5' : null,
      fillColor: c, fillOpacity: done ? 0.35 : (t.progress > 0 ? 0.1 + 0.3 * t.progress : 0.04) };
    let l = null;
    if (g.poly) l = L.polygon(g.poly, style);
    else if (g.line) l = L.polyline(g.line, { ...style, weight: live ? 4 : 2 });
    else if (g.circle) l = L.circle(g.circle[0], { ...style, radius: g.circle[1] });
    if (!l) continue;
    l.bindTooltip(`${esc(t.task)} · ${esc(t.strategy)} · ${esc(t.phase)}${t.drone ? ` · ${esc(t.drone)}` : ''} · ${(100 * t.progress).toFixed(0)} %`);
    l.addTo(tasksLayer);
  }
}
function droneIcon(d) {
  const h = d.telemetry?.heading_deg || 0;
  const fill = !d.online ? '#888' : d.recalled ? '#ff9800' : '#ffe600';
  return L.divIcon({
    className: 'drone-icon', iconSize: [26, 26], iconAnchor: [13, 13],
    html: `<svg width="26" height="26" viewBox="-13 -13 26 26"><g transform="rotate(${h})"><path d="M0,-11 L8,9 L0,4 L-8,9 Z" fill="${fill}" stroke="#000" stroke-width="2"/></g></svg>`,
  });
}
function drawDrones() {
  dronesLayer.clearLayers(); tracksLayer.clearLayers();
  for (const d of state.drones) {
    if (d.track.length > 1) L.polyline(d.track.map((p) => [p.lat, p.lon]), { color: '#000', weight: 1.5, opacity: 0.7 }).addTo(tracksLayer);
    const p = d.telemetry?.position;
    if (!p) continue;
    const m = L.marker([p.lat, p.lon], { icon: droneIcon(d), zIndexOffset: 1000 });
    m.bindTooltip(esc(d.drone), { permanent: true, direction: 'right', offset: [12, 0], className: 'drone-label' });
    m.bindPopup(`${esc(d.drone)} · ${esc(d.telemetry.mission_state)} · ${d.battery_pct.toFixed(0)} %${d.task ? ` · task ${esc(d.task)}` : ''}`);
    m.addTo(dronesLayer);
  }
}
const decisionColor = { ignore: '#777', act: '#006b1f', act_and_notify: '#006b1f', ask_human: '#d00000', queue: '#c05800' };
function drawClues() {
  cluesLayer.clearLayers();
  for (const c of state.clues) {
    const m = L.circleMarker([c.position.lat, c.position.lon], { radius: 8, color: '#000', weight: 2, fillColor: decisionColor[c.decision] || '#fff', fillOpacity: 1 });
    m.bindTooltip(`${esc(c.label)} (C_cv ${c.c_cv.toFixed(2)}) → ${esc(c.decision || '?')}`);
    m.on('click', () => inspect(c.clue));
    m.addTo(cluesLayer);
  }
}
function focusOn(lat, lon) {
  focusLayer.clearLayers();
  L.circleMarker([lat, lon], { radius: 18, color: '#ff00ff', weight: 4, fill: false }).addTo(focusLayer);
  map.setView([lat, lon], Math.max(map.getZoom(), 16));
}

// ---------- panels ----------
function renderHeader() {
  $('mission').textContent = `mission ${state.mission}`;
  $('clock').textContent = `t = ${fmtT(state.now_s)}`;
  $('active').textContent = `executing: ${state.active_strategy}`;
  $('paused-flag').classList.toggle('hidden', !state.paused);
  $('found-flag').classList.toggle('hidden', !state.found);
  const pb = $('pause-btn');
  pb.textContent = state.paused ? 'Resume swarm' : 'Pause swarm';
  pb.disabled = !operator;
  const eb = $('end-btn');
  eb.textContent = state.recall ? (state.recall.pending.length ? 'Recalling…' : 'Mission complete') : 'End mission';
  eb.disabled = !operator || !!state.recall;
  const n = state.approvals.length;
  $('badge').textContent = n;
  $('badge').classList.toggle('zero', n === 0);
}
$('pause-btn').addEventListener('click', () => post(state.paused ? '/swarm/resume' : '/swarm/pause', {}));
$('end-btn').addEventListener('click', () => {
  // Ends the search for good: every drone is recalled home.
  if (window.confirm('End the mission and recall every drone?')) post('/mission/end', {});
});

function deadlineBadge(a) {
  const waited = state.now_s - a.requested_at_s;
  if (a.time_left_s == null) {
    return `<span class="deadline wait" data-testid="deadline">no deadline — waits for you (${fmtT(waited)} waiting)</span>`;
  }
  const left = Math.max(0, a.time_left_s);
  return `<span class="deadline ${left < 15 ? 'urgent' : ''}" data-testid="deadline">${fmtT(left)} left, then the unattended policy approves</span>`;
}
let approvalsKey = null;
function renderApprovals() {
  const el = $('panel-approvals');
  // Re-draw only when the set of approvals (or who is signed in) changes, so a note being
  // typed keeps its focus; the deadline badges tick in place.
  const key = `${operator}|${state.approvals.map((a) => a.approval).join(',')}`;
  if (key === approvalsKey) {
    state.approvals.forEach((a) => {
      const b = el.querySelector(`[data-approval="${CSS.escape(a.approval)}"] [data-testid=deadline]`);
      if (b) b.outerHTML = deadlineBadge(a);
    });
    return;
  }
  approvalsKey = key;
  if (!state.approvals.length) { el.innerHTML = '<p data-testid="no-approvals">No decisions waiting.</p>'; return; }
  // Keep typed notes across refreshes.
  const notes = {};
  el.querySelectorAll('textarea[data-approval]').forEach((t) => { notes[t.dataset.approval] = t.value; });
  el.innerHTML = state.approvals.map((a) => {
    const s = a.request.subject;
    const head = s.kind === 'strategy_switch' ? `Switch ${sName(s.from)} → ${sName(s.to)}` : esc(s.kind.replaceAll('_', ' '));
    const c = a.clue;
    const cost = a.cost ? `${a.cost.flight_minutes.toFixed(1)} flight min, ${a.cost.abandoned_minutes.toFixed(1)} min of current work set aside, ${a.cost.battery_pct.toFixed(0)} % battery of ${a.cost.battery_available_pct.toFixed(0)} %` : '—';
    const concerns = (a.decision?.concerns || []).map((x) => `<li class="concern">${esc(x)}</li>`).join('')
      + (a.advocates || []).flatMap((r) => r.concerns.map((x) => `<li class="concern">${esc(r.advocate)}: ${esc(x.text)} [${esc(x.rule)}]${x.blocking ? ' (objection)' : ''}</li>`)).join('');
    const tasks = (a.plan?.tasks || []).map((t) => `<li>${esc(t.action)} at ${t.lat.toFixed(5)}, ${t.lon.toFixed(5)} r ${t.radius_m.toFixed(0)} m${t.feature ? ` along ${esc(t.feature)}` : ''}</li>`).join('');
    const upd = a.belief_update ? `γ = ${a.belief_update.gamma.toFixed(3)} on ${sName(a.belief_update.strategy)}` : 'none';
    const after = a.decision?.numbers?.belief_after;
    const opts = STRATS.map((x) => `<option value="${x}">${x}</option>`).join('');
    return `<div class="card" data-testid="approval" data-approval="${esc(a.approval)}">
      <h3 data-testid="approval-title">${head}</h3>
      <div class="row">${deadlineBadge(a)} <span>asked at ${fmtT(a.requested_at_s)}</span></div>
      <p class="why"><b>${esc(a.request.question)}</b></p>
      <p class="why" data-testid="approval-rationale"><b>Rationale:</b> ${esc(a.request.rationale)}</p>
      ${c ? `<div class="row"><b>Clue:</b> ${esc(c.label)} · C_cv ${c.c_cv.toFixed(2)} · ${esc(c.drone)}
        <button data-inspect="${esc(c.clue)}">Inspect clue</button>
        <button data-focus="${c.position.lat},${c.position.lon}">Show on map</button></div>
        ${c.has_thumbnail ? `<img alt="clue thumbnail" src="./api/clues/${encodeURIComponent(c.clue)}/thumbnail" style="max-height:120px">` : ''}` : ''}
      <div class="kv"><b>Plan</b><span>${esc(a.plan?.rationale || '—')}</span>
        <b>Tasks</b><span><ul class="tight">${tasks || '<li>none</li>'}</ul></span>
        <b>Cost</b><span data-testid="approval-cost">${cost}</span>
        <b>Belief update</b><span>${upd}${after ? ` → ${STRATS.map((x) => `${x} ${pct(after[x])}`).join(', ')}` : ''}</span></div>
      ${concerns ? `<b>Concerns</b><ul class="tight">${concerns}</ul>` : ''}
      <textarea data-approval="${esc(a.approval)}" rows="2" style="width:100%" placeholder="note (optional)" data-testid="approval-note">${esc(notes[a.approval] || '')}</textarea>
      <div class="row">
        <button class="approve" data-decide="approve" data-id="${esc(a.approval)}" data-testid="approve-btn" ${can()}>Approve</button>
        <button class="reject" data-decide="reject" data-id="${esc(a.approval)}" data-testid="reject-btn" ${can()}>Reject</button>
        <select data-modify-strategy="${esc(a.approval)}" data-testid="modify-strategy">${opts}</select>
        <button data-decide="modify" data-id="${esc(a.approval)}" data-testid="modify-btn" ${can()}>Modify: use this strategy</button>
      </div></div>`;
  }).join('');
}
$('panel-approvals').addEventListener('click', (ev) => {
  const b = ev.target.closest('button');
  if (!b) return;
  if (b.dataset.inspect) inspect(b.dataset.inspect);
  if (b.dataset.focus) { const [la, lo] = b.dataset.focus.split(',').map(Number); focusOn(la, lo); }
  if (b.dataset.decide) {
    const id = b.dataset.id;
    const note = document.querySelector(`textarea[data-approval="${CSS.escape(id)}"]`)?.value || null;
    const body = { verdict: b.dataset.decide, note };
    if (b.dataset.decide === 'modify') body.strategy = document.querySelector(`select[data-modify-strategy="${CSS.escape(id)}"]`).value;
    post(`/approvals/${encodeURIComponent(id)}/decision`, body, `Decision recorded: ${b.dataset.decide} ${id}`);
  }
});

function chart(hist) {
  const W = 560, H = 170, P = 28;
  if (!hist.length) return '';
  const t0 = hist[0].at / 1000, t1 = Math.max(state.now_s, hist[hist.length - 1].at / 1000, t0 + 1);
  const x = (t) => P + (W - 2 * P) * (t - t0) / (t1 - t0);
  const y = (v) => H - P + (-(H - 2 * P) * v);
  const lines = STRATS.map((s) => {
    let d = `M${x(t0)},${y(hist[0].after[s])}`;
    for (const u of hist) d += ` H${x(u.at / 1000)} V${y(u.after[s])}`;
    d += ` H${x(t1)}`;
    return `<path d="${d}" fill="none" stroke="${COLORS[s]}" stroke-width="2.5"/>`;
  }).join('');
  const ent = hist.map((u, i) => `${i ? 'L' : 'M'}${x(u.at / 1000)},${y(u.entropy_after)}`).join(' ');
  const axes = `<line x1="${P}" y1="${y(0)}" x2="${W - P}" y2="${y(0)}" stroke="#000"/><line x1="${P}" y1="${y(0)}" x2="${P}" y2="${y(1)}" stroke="#000"/>
    <text x="2" y="${y(1) + 4}">1</text><text x="2" y="${y(0) + 4}">0</text><text x="${W - P - 40}" y="${H - 6}">t ${fmtT(t1)}</text>`;
  return `<svg class="chart" width="${W}" height="${H}" data-testid="belief-chart">${axes}${lines}<path d="${ent}" fill="none" stroke="#000" stroke-dasharray="4 3" stroke-width="1.5"/></svg>
    <div class="row">${STRATS.map((s) => `<span><i style="display:inline-block;width:14px;height:4px;background:${COLORS[s]}"></i> ${s}</span>`).join('')}<span>- - entropy</span></div>`;
}
function causeText(u) {
  const c = u.cause;
  switch (c.kind) {
    case 'initial': return 'Eq. 1 prior from the briefing';
    case 'clue': return `clue ${esc(c.evidence.clue || '?')} (Eq. 2, γ = α = ${c.alpha.toFixed(3)})`;
    case 'coverage': return `coverage ${pct(c.coverage)} without a find (γ = −β, β = ${c.beta.toFixed(2)})`;
    case 'operator': return `operator ${esc(c.operator)}${c.note ? `: ${esc(c.note)}` : ''} (Eq. 2, γ = ${u.gamma?.toFixed(3)})`;
    case 'reset': return `reset to Eq. 1 by ${esc(c.operator)}`;
    case 'environment': return `environment: ${c.changes.map((x) => `${esc(x.node)} → ${esc(x.to)}`).join(', ')}`;
    default: return esc(c.kind);
  }
}
function renderBelief() {
  const el = $('panel-belief');
  if (!belief) { el.textContent = 'loading…'; return; }
  const d = belief.distribution;
  const cov = state.coverage;
  const gamma = esc($('gamma')?.value || '0.3');
  const rows = STRATS.map((s) => `<tr data-testid="belief-row" data-strategy="${s}"><td>${sName(s)}${s === belief.dominant ? ' ★' : ''}</td>
      <td style="width:45%"><span class="bar" style="width:${(100 * d[s]).toFixed(1)}%;background:${COLORS[s]}"></span></td>
      <td data-testid="belief-value">${pct(d[s])}</td><td>${pct(cov.per_strategy[s])}</td>
      <td><button data-adjust="boost" data-s="${s}" ${can()}>Boost</button> <button data-adjust="reduce" data-s="${s}" ${can()}>Reduce</button></td></tr>`).join('');
  const hist = belief.history;
  const items = [...hist].reverse().map((u) => `<li data-rev="${u.revision}" class="${selectedChange === u.revision ? 'sel' : ''}" data-testid="belief-change">
      <b>${fmtT(u.at / 1000)}</b> rev ${u.revision}: ${causeText(u)}</li>`).join('');
  const sel = hist.find((u) => u.revision === selectedChange);
  const detail = sel ? `<div class="card" data-testid="belief-change-detail"><h3>Change rev ${sel.revision} at ${fmtT(sel.at / 1000)}</h3>
      <p>${causeText(sel)}${sel.strategy ? `; δ on ${sName(sel.strategy)}` : ''}${sel.gamma != null ? `; γ = ${sel.gamma.toFixed(3)}` : ''}</p>
      ${sel.cause.kind === 'clue' && sel.cause.evidence.clue ? `<button data-inspect="${esc(sel.cause.evidence.clue)}">Inspect clue ${esc(sel.cause.evidence.clue)}</button>
        <p>Evidence: relevance ${esc(sel.cause.evidence.relevance)}, C_cv ${esc(sel.cause.evidence.c_cv)}, C_interp ${esc(sel.cause.evidence.c_interp)}</p>` : ''}
      <table><tr><th>strategy</th><th>before</th><th>after</th></tr>${STRATS.map((s) => `<tr><td>${s}</td><td>${pct(sel.before[s])}</td><td>${pct(sel.after[s])}</td></tr>`).join('')}
      <tr><td>entropy</td><td>${sel.entropy_before.toFixed(3)}</td><td>${sel.entropy_after.toFixed(3)}</td></tr></table></div>` : '';
  el.innerHTML = `<div class="row"><b>Dominant:</b> ${sName(belief.dominant)} <b>Executing:</b> ${sName(belief.active_strategy)}
      <b>Entropy:</b> <span data-testid="entropy">${belief.entropy.toFixed(3)}</span> <b>rev</b> <span data-testid="belief-revision">${belief.revision}</span></div>
    <table><tr><th>strategy</th><th>P(s)</th><th></th><th>covered</th><th>operator</th></tr>${rows}</table>
    <div class="row"><button data-reset="1" ${can()}>Reset belief (Eq. 1)</button> γ for boost/reduce: <input id="gamma" type="number" step="0.05" min="0.05" max="0.95" value="${gamma}" style="width:70px"></div>
    ${chart(hist)}${detail}<h3>Changes (newest first; click for details)</h3><ul class="hist tight">${items}</ul>`;
}
$('panel-belief').addEventListener('click', (ev) => {
  const li = ev.target.closest('li[data-rev]');
  if (li) { selectedChange = Number(li.dataset.rev); renderBelief(); return; }
  const b = ev.target.closest('button');
  if (!b) return;
  if (b.dataset.inspect) inspect(b.dataset.inspect);
  if (b.dataset.adjust) post('/belief/adjust', { strategy: b.dataset.s, action: b.dataset.adjust, gamma: Number($('gamma').value) });
  if (b.dataset.reset) post('/belief/reset', {});
});

function renderClues() {
  const el = $('panel-clues');
  if (!state.clues.length) { el.innerHTML = '<p>No clues yet.</p>'; return; }
  el.innerHTML = `<table><tr><th>t</th><th>clue</th><th>C_cv</th><th>drone</th><th>relevance</th><th>decision</th><th></th></tr>${
    [...state.clues].reverse().map((c) => `<tr data-testid="clue-row"><td>${fmtT(c.detected_at_s)}</td><td>${esc(c.label)}</td><td>${c.c_cv.toFixed(2)}</td><td>${esc(c.drone)}</td>
      <td>${esc(c.relevance || '')}</td><td>${esc(c.decision || '')}</td><td><button data-inspect="${esc(c.clue)}">Inspect</button></td></tr>`).join('')}</table>`;
}
$('panel-clues').addEventListener('click', (ev) => { const b = ev.target.closest('button[data-inspect]'); if (b) inspect(b.dataset.inspect); });

async function inspect(id) {
  let d;
  try { d = await api(`/clues/${encodeURIComponent(id)}`); } catch (e) { say(e.message); return; }
  const a = d.assessment;
  const s = d.summary;
  focusOn(s.position.lat, s.position.lon);
  const stages = (a?.stages || []).map((t) => `<div class="stage ${t.source === 'fallback' ? 'fallback' : ''}" data-testid="stage">
      <b>Stage ${esc(t.paper_stage)} · ${esc(t.stage)}</b> [${esc(t.source)}]${t.note ? ` — ${esc(t.note)}` : ''}
      ${t.retrieved?.length ? `<div>KB retrieved: ${t.retrieved.map(esc).join(', ')}</div>` : ''}
      ${t.backend ? `<div data-testid="stage-backend">by ${esc(t.backend)} in ${esc(((t.elapsed_ms || 0) / 1000).toFixed(1))} s</div>` : ''}
      ${t.attempts?.length ? `<div>${t.attempts.length} attempt(s): ${t.attempts.map((x) => esc(x.outcome) + (x.error ? ` (${esc(x.error)})` : '')).join(', ')}</div>` : ''}</div>`).join('');
  const adv = (a?.advocates || []).map((r) => `<li><b>${esc(r.advocate)}</b>: ${esc(JSON.stringify(r.vote))}${r.concerns.map((c) => `<div class="concern">${esc(c.text)} [${esc(c.rule)}]</div>`).join('')}</li>`).join('');
  $('inspector-body').innerHTML = `<h2 data-testid="inspector-title">${esc(s.label)} <small>${esc(s.clue)}</small></h2>
    ${s.has_thumbnail ? `<img alt="clue thumbnail" src="./api/clues/${encodeURIComponent(s.clue)}/thumbnail">` : '<p><i>No thumbnail was sent with this report.</i></p>'}
    <div class="kv"><b>Detector label</b><span>${esc(s.label)}</span><b>C_cv</b><span data-testid="inspector-ccv">${s.c_cv.toFixed(2)}</span>
      <b>Drone</b><span>${esc(s.drone)}</span><b>Position</b><span>${s.position.lat.toFixed(6)}, ${s.position.lon.toFixed(6)} (±${s.error_radius_m} m)</span>
      <b>Description</b><span>${esc(s.description || '')}</span></div>
    ${!a && d.reasoning ? `<p data-testid="inspector-reasoning"><i>The model is reasoning about this clue (waiting on ${esc(d.reasoning.join(', '))}); the mission goes on.</i></p>` : ''}
    ${a ? `<h3>Pipeline trace (backend ${esc(a.backend)}, retrieval ${esc(a.retrieval)})</h3>${stages}
      <div class="kv"><b>Relevance</b><span>${esc(a.relevance.relevance)} — ${esc(a.relevance.rationale)}</span>
      <b>Tactics</b><span>${esc(a.tactics.implication)} (strategy ${esc(a.tactics.strategy)}, C_interp ${esc(a.tactics.c_interp)})</span>
      <b>Plan</b><span>${sName(a.plan.strategy)}: ${esc(a.plan.rationale)}</span>
      <b>Decision</b><span data-testid="inspector-decision"><b>${esc(a.decision.kind)}</b><ul class="tight">${a.decision.rationale.map((r) => `<li>${esc(r)}</li>`).join('')}</ul></span>
      <b>Concerns</b><span>${a.decision.concerns.map((c) => `<div class="concern">${esc(c)}</div>`).join('') || 'none'}</span>
      <b>KB citations</b><span data-testid="inspector-cited">${a.decision.cited.map(esc).join(', ') || 'none'}</span></div>
      <h3>Advocates</h3><ul class="tight">${adv}</ul>` : '<p>Not assessed.</p>'}
    <h3>Belief updates from this clue</h3>${d.belief_updates.length ? d.belief_updates.map((u) => `<div>rev ${u.revision} at ${fmtT(u.at / 1000)}: γ ${u.gamma?.toFixed(3)} on ${esc(u.strategy)}</div>`).join('') : '<p>none</p>'}`;
  $('inspector').classList.remove('hidden');
}
$('inspector-close').addEventListener('click', () => $('inspector').classList.add('hidden'));
$('inspector-body').addEventListener('click', () => {});

let queueKey = null;
function renderQueue() {
  const el = $('panel-queue');
  const q = state.queue;
  const key = `${operator}|${q.map((t) => t.task + t.state).join(',')}|${state.drones.map((d) => d.drone + d.online + d.recalled).join(',')}`;
  if (key === queueKey) return;
  queueKey = key;
  const drones = state.drones.filter((d) => d.online && !d.recalled).map((d) => `<option>${esc(d.drone)}</option>`).join('');
  el.innerHTML = q.length ? `<p>Tasks not flying yet. Deferred tasks belong to strategies with no drones at the current belief; dispatch sends one now.</p>
    <table><tr><th>task</th><th>strategy</th><th>state</th><th>why</th><th>dispatch to</th></tr>${q.map((t) => `<tr data-testid="queue-row">
      <td>${esc(t.task)}</td><td>${sName(t.strategy)}</td><td>${esc(t.state)}</td><td>${esc(t.rationale)}</td>
      <td>${t.state === 'awaiting_human' ? 'awaits approval' : `<select data-task="${esc(t.task)}">${drones}</select> <button data-dispatch="${esc(t.task)}" ${can()}>Dispatch</button>`}</td></tr>`).join('')}</table>` : '<p>Queue empty.</p>';
}
$('panel-queue').addEventListener('click', (ev) => {
  const b = ev.target.closest('button[data-dispatch]');
  if (!b) return;
  const drone = document.querySelector(`select[data-task="${CSS.escape(b.dataset.dispatch)}"]`).value;
  post(`/queue/${encodeURIComponent(b.dataset.dispatch)}/dispatch`, { drone });
});

function renderDrones() {
  $('panel-drones').innerHTML = `<table><tr><th>drone</th><th>state</th><th>battery</th><th>task</th><th></th></tr>${state.drones.map((d) => `<tr data-testid="drone-row">
    <td>${esc(d.drone)}</td><td>${d.online ? esc(d.telemetry?.mission_state || 'online') : '<b class="concern">LOST</b>'}${d.recalled ? ' (recalled)' : ''}</td>
    <td>${d.battery_pct.toFixed(0)} %</td><td>${esc(d.task || '—')}</td>
    <td>${d.recalled ? `<button data-release="${esc(d.drone)}" ${can()}>Release</button>` : `<button data-recall="${esc(d.drone)}" ${can()}>Recall</button>`}
      ${d.telemetry ? `<button data-focus="${d.telemetry.position.lat},${d.telemetry.position.lon}">Show</button>` : ''}</td></tr>`).join('')}</table>`;
}
$('panel-drones').addEventListener('click', (ev) => {
  const b = ev.target.closest('button');
  if (!b) return;
  if (b.dataset.recall) post(`/drones/${encodeURIComponent(b.dataset.recall)}/recall`, {});
  if (b.dataset.release) post(`/drones/${encodeURIComponent(b.dataset.release)}/release`, {});
  if (b.dataset.focus) { const [la, lo] = b.dataset.focus.split(',').map(Number); focusOn(la, lo); }
});

const CATS = ['approval', 'clue', 'belief', 'operator', 'alert', 'drone', 'task', 'found', 'mission', 'link'];
async function renderLog() {
  const el = $('panel-log');
  const cats = [...logFilter].join(',');
  let rows = [];
  try { rows = await api(`/timeline?limit=400${cats ? `&category=${cats}` : ''}`); } catch (_) { return; }
  const boxes = CATS.map((c) => `<label><input type="checkbox" data-cat="${c}" ${logFilter.has(c) ? 'checked' : ''}> ${c}</label>`).join('');
  const what = (e) => {
    if (e.text) return esc(e.text);
    const k = { ...e }; for (const x of ['seq', 'category', 'at_s', 'at', 'kind', 'rationale']) delete k[x];
    return `<b>${esc(e.kind.replaceAll('_', ' '))}</b> ${esc(Object.entries(k).map(([a, b]) => `${a}=${typeof b === 'object' ? JSON.stringify(b) : b}`).join(' '))}`;
  };
  el.innerHTML = `<div class="filters">Show only: ${boxes}</div><table class="log" data-testid="log"><tr><th>t</th><th>event</th><th>why</th></tr>${rows.map((e) => `<tr data-testid="log-row" data-category="${esc(e.category)}">
    <td>${fmtT(e.at_s)}</td><td>${what(e)}</td><td>${esc(e.rationale)}</td></tr>`).join('')}</table>`;
}
$('panel-log').addEventListener('change', (ev) => {
  const c = ev.target.dataset.cat;
  if (!c) return;
  if (ev.target.checked) logFilter.add(c); else logFilter.delete(c);
  renderLog();
});

function render() {
  if (!state) return;
  renderHeader(); renderApprovals(); renderBelief(); renderClues(); renderQueue(); renderDrones();
  drawTasks(); drawDrones(); drawClues();
  if ($('panel-log').classList.contains('on')) renderLog();
}

let refreshing = null;
async function refresh() {
  if (refreshing) return refreshing;
  refreshing = (async () => {
    try {
      const s = await api('/state');
      const beliefChanged = !belief || !state || s.belief.revision !== belief.revision;
      state = s;
      if (beliefChanged) belief = await api('/belief');
      document.body.dataset.revision = s.revision;
      render();
    } finally { refreshing = null; }
  })();
  return refreshing;
}
document.querySelector('#tabs [data-tab="log"]').addEventListener('click', renderLog);

function live() {
  const es = new EventSource('./api/events');
  let pending = false;
  es.addEventListener('revision', () => {
    $('link').textContent = 'live';
    if (pending) return;
    pending = true;
    setTimeout(() => { pending = false; refresh().catch(() => {}); }, 500);
  });
  es.onerror = () => { $('link').textContent = 'link lost — retrying'; };
}

(async () => {
  if (token) {
    try { const w = await api('/session'); signedIn(w.operator); } catch (_) { signedOut(); }
  }
  await loadMap().catch((e) => say(`map: ${e.message}`));
  await refresh().catch((e) => say(`state: ${e.message}`));
  live();
})();
