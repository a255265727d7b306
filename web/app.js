// The sweep page: three views behind the URL hash (#/ the list, #/sweep/ID a sweep,
// #/submit the form), plain DOM, Plotly for the plots. Everything it loads comes from the
// server that serves it; live updates come over Server-Sent Events. The view of one sweep
// is in sweep.js (loaded first); here the helpers, the field table, the router, the list
// and the form.
'use strict';

// ---------------------------------------------------------------------------------------
// Helpers

/** Builds an element: el('div', {class: 'x', onclick: f}, child, 'text', ...). */
function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith('on')) node.addEventListener(k.slice(2), v);
    else if (k === 'class') node.className = v;
    else if (k === 'html') node.innerHTML = v;
    else node.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

/** Fetches JSON: {status, body}; never throws on an HTTP error status. */
async function api(path, options) {
  const opts = Object.assign({ headers: {} }, options || {});
  if (opts.json !== undefined) {
    opts.method = opts.method || 'POST';
    opts.body = JSON.stringify(opts.json);
    opts.headers['content-type'] = 'application/json';
    delete opts.json;
  }
  const token = localStorage.getItem('sweepToken');
  if (token && opts.method && opts.method !== 'GET') opts.headers.authorization = 'Bearer ' + token;
  const resp = await fetch(path, opts);
  let body = null;
  try { body = await resp.json(); } catch (_) { body = null; }
  return { status: resp.status, body };
}

/** A number with 4 significant digits, '–' for null. */
function fmt(x, digits) {
  if (x === null || x === undefined || Number.isNaN(x)) return '–';
  if (typeof x !== 'number') return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e6) return String(x);
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential((digits || 4) - 1);
  return String(Number(x.toPrecision(digits || 4)));
}

function fmtDuration(s) {
  if (s === null || s === undefined) return '–';
  if (s < 60) return `${Math.round(s)} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${Math.round(s % 60)} s`;
  if (s < 86400) return `${Math.floor(s / 3600)} h ${Math.round((s % 3600) / 60)} min`;
  return `${(s / 86400).toFixed(1)} d`;
}

function fmtTime(ms) {
  return ms ? new Date(ms).toLocaleString() : '–';
}

function mean(xs) { return xs.reduce((a, b) => a + b, 0) / xs.length; }
/** Sample standard deviation (0 for one value). */
function std(xs) {
  if (xs.length < 2) return 0;
  const m = mean(xs);
  return Math.sqrt(xs.reduce((a, b) => a + (b - m) * (b - m), 0) / (xs.length - 1));
}
function logspace(lo, hi, n) {
  const a = Math.log10(lo), b = Math.log10(hi);
  return Array.from({ length: n }, (_, i) => 10 ** (a + (b - a) * i / (n - 1)));
}

/** The label of a log axis' tick: 0.02, 500, 2e-4 (exponent form below 1e-3 and from 1e5). */
function tickLabel(v) {
  const a = Math.abs(v);
  return a < 1e-3 || a >= 1e5 ? v.toExponential(0).replace('e+', 'e') : String(Number(v.toPrecision(1)));
}

/** The ticks of a log axis over [a, b] (log10 of the data): decades when it spans more than
 * 2.2 of them (every other, or sparser, beyond 6 decades), 1, 2 and 5 per decade from 0.8
 * decade, 1 to 6 and 8 below; never a label at every minor tick (plotly's default 2, 3,
 * ... 9 over a decade, whose labels collide). A plotly axis' {tickmode, tickvals, ticktext}. */
function logTicks(a, b) {
  const span = b - a;
  let mantissas = [1, 2, 3, 4, 5, 6, 8];
  let step = 1;
  if (span > 2.2) { mantissas = [1]; step = Math.max(1, Math.ceil(span / 6)); } else if (span >= 0.8) mantissas = [1, 2, 5];
  const tickvals = [];
  for (let k = Math.floor(a); k <= Math.ceil(b); k++) {
    if (k % step !== 0) continue;
    for (const m of mantissas) {
      const l = Math.log10(m) + k;
      if (l >= a && l <= b) tickvals.push(Number((m * 10 ** k).toPrecision(1)));
    }
  }
  return { tickmode: 'array', tickvals, ticktext: tickvals.map(tickLabel) };
}

/** A log axis over the positive `values` (the data, error bars included), padded by 5 % and
 * at least 0.6 decade wide, with the ticks of `logTicks`; `extra` overrides. */
function logAxis(title, values, extra) {
  const axis = { title: { text: title }, type: 'log', automargin: true };
  const xs = values.filter((v) => Number.isFinite(v) && v > 0);
  if (!xs.length) return Object.assign(axis, extra || {});
  let a = Math.log10(xs.reduce((m, v) => Math.min(m, v), Infinity));
  let b = Math.log10(xs.reduce((m, v) => Math.max(m, v), 0));
  const pad = Math.max(0.05 * (b - a) + 0.08, (0.6 - (b - a)) / 2);
  a -= pad; b += pad;
  return Object.assign(axis, { range: [a, b], autorange: false }, logTicks(a, b), extra || {});
}

/** Every x (or y) value of `traces`, with the ends of their y error bars: what a log axis
 * must show. */
function axisValues(traces, key) {
  const out = [];
  for (const t of traces) {
    const vs = t[key] || [];
    const err = key === 'y' && t.error_y && t.error_y.visible ? t.error_y.array || [] : [];
    vs.forEach((v, i) => {
      out.push(v);
      if (err[i]) out.push(v + err[i], v - err[i]);
    });
  }
  return out;
}

// ---------------------------------------------------------------------------------------
// Scene fields and run columns: what GET /api/fields says (dem's field table), loaded once
// before the first view. The page lists no field of its own.

/** {scene: [...], results: [...], runs: [names], fit_group: [names]} from /api/fields. */
let FIELDS = { scene: [], results: [], runs: [], fit_group: [] };
/** Scene fields and stored measurements by name: {name, label, symbol, unit, type, ...}. */
let FIELD = {};

/** A unit as the page shows it: '–' for none, powers and square roots as symbols. */
function prettyUnit(u) {
  if (!u || u === '-') return '–';
  return u.replace(/\^2/g, '²').replace(/\^3/g, '³').replace(/sqrt\(([^)]*)\)/g, '√($1)');
}

/** The unit of a field or column, '–' when it has none or is not known. */
function unitOf(name) { return FIELD[name] ? prettyUnit(FIELD[name].unit) : '–'; }

/** Symbol and unit of a field or column: 'v∞ [√(g d)]'; the bare symbol when it has none. */
function titleOf(name) {
  const f = FIELD[name];
  if (!f) return name;
  const u = unitOf(name);
  return u === '–' ? f.symbol : `${f.symbol} [${u}]`;
}

async function loadFields() {
  const r = await api('/api/fields');
  if (r.status !== 200 || !r.body) throw new Error(`GET /api/fields: ${r.status}`);
  FIELDS = r.body;
  FIELD = Object.fromEntries([...FIELDS.scene, ...FIELDS.results].map((f) => [f.name, f]));
}

/** Axis title with its unit. */
const AXIS = {
  alpha: 'α [m √(g/d)]',
  collapse_x: 'τ / t<sub>w</sub> [–]',
  collapse_y: 'α t<sub>w</sub> / M<sub>h</sub> [–]',
  delta_y: 'δ<sub>y</sub> [d]',
  force: 'F [mg]',
};

const PALETTE = ['#1f77b4', '#d62728', '#2ca02c', '#9467bd', '#ff7f0e', '#17becf', '#8c564b',
  '#e377c2', '#7f7f7f', '#bcbd22'];

const PLOT_CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ['select2d', 'lasso2d'] };

/** `text` broken into lines of at most `width` characters (at spaces), joined by <br> for
 * a plotly annotation, whose text does not wrap by itself. */
function wrapLines(text, width) {
  const lines = [];
  let line = '';
  for (const word of text.split(' ')) {
    if (line && line.length + 1 + word.length > width) { lines.push(line); line = word; } else line = line ? `${line} ${word}` : word;
  }
  if (line) lines.push(line);
  return lines.join('<br>');
}

/** A layout with no axes and a message in the middle: a plot with nothing to draw says why. */
function emptyLayout(message) {
  return {
    margin: { l: 12, r: 12, t: 10, b: 12 },
    xaxis: { visible: false }, yaxis: { visible: false },
    annotations: [{ text: message, showarrow: false, xref: 'paper', yref: 'paper', x: 0.5, y: 0.5, font: { size: 13, color: '#555' } }],
    font: { family: 'system-ui, sans-serif', size: 12 },
    paper_bgcolor: '#fff', plot_bgcolor: '#fff',
  };
}

function baseLayout(xTitle, yTitle, extra) {
  return Object.assign({
    margin: { l: 64, r: 12, t: 10, b: 52 },
    xaxis: { title: { text: xTitle }, zeroline: false, automargin: true },
    yaxis: { title: { text: yTitle }, zeroline: false, automargin: true },
    legend: { orientation: 'h', y: -0.22, font: { size: 11 } },
    hovermode: 'closest',
    font: { family: 'system-ui, sans-serif', size: 12 },
    paper_bgcolor: '#fff', plot_bgcolor: '#fff',
  }, extra || {});
}

// ---------------------------------------------------------------------------------------
// Router

let cleanup = [];
function leaveView() {
  for (const f of cleanup) { try { f(); } catch (_) { /* already closed */ } }
  cleanup = [];
}

function route() {
  leaveView();
  const view = document.getElementById('view');
  view.replaceChildren();
  const hash = location.hash || '#/';
  document.getElementById('nav-list').classList.toggle('active', hash === '#/' || hash.startsWith('#/?'));
  document.getElementById('nav-submit').classList.toggle('active', hash.startsWith('#/submit'));
  const m = hash.match(/^#\/sweep\/([0-9a-f-]{36})/);
  if (m) return sweepView(view, m[1]);
  if (hash.startsWith('#/submit')) return submitView(view);
  return listView(view);
}

// ---------------------------------------------------------------------------------------
// Progress bar and counts (shared by the list and a sweep's page)

function progressBar(p, total) {
  const u = p.uplift;
  const n = Math.max(total, 1);
  const pct = (x) => `${(100 * x / n).toFixed(2)}%`;
  const bar = el('div', {
    class: 'bar', role: 'progressbar', 'aria-valuemin': 0, 'aria-valuemax': 1,
    'aria-valuenow': p.fraction.toFixed(4),
    title: `${Math.round(100 * p.fraction)}% ended`,
  },
  el('span', { class: 'done', style: `width:${pct(u.done)}` }),
  el('span', { class: 'failed', style: `width:${pct(u.failed)}` }),
  el('span', { class: 'cancelled', style: `width:${pct(u.cancelled)}` }),
  el('span', { class: 'leased', style: `width:${pct(u.leased * (p.leased_progress || 0))}` }));
  return bar;
}

function countsLine(p) {
  const u = p.uplift;
  const item = (cls, label, n) => el('span', { 'data-count': cls },
    el('span', { class: 'dot', style: `background:var(--${cls === 'expired' ? 'cancelled' : cls})` }),
    `${label} `, el('b', {}, n));
  return el('div', { class: 'counts' },
    item('queued', 'queued', u.waiting + u.queued),
    item('leased', 'leased', u.leased),
    item('done', 'done', u.done),
    item('failed', 'failed', u.failed),
    item('expired', 'expired', u.expired),
    u.cancelled ? item('cancelled', 'cancelled', u.cancelled) : null,
    el('span', {}, 'ETA ', el('b', { 'data-eta': '' }, p.state === 'active' ? fmtDuration(p.eta_s) : '–')));
}

// ---------------------------------------------------------------------------------------
// View: the list of sweeps

function listView(view) {
  const filter = el('select', { id: 'state-filter', 'aria-label': 'filter by state' },
    ...[['all', 'all states'], ['active', 'active'], ['done', 'done'], ['cancelled', 'cancelled'],
      ['failed', 'with failed jobs']].map(([v, t]) => el('option', { value: v }, t)));
  filter.value = sessionStorage.getItem('stateFilter') || 'all';
  const list = el('div', { id: 'sweeps' }, el('p', { class: 'muted' }, 'Loading…'));
  const status = el('span', { class: 'muted', id: 'live' }, '');
  view.append(
    el('div', { class: 'toolbar' }, el('h1', {}, 'Sweeps'), filter, status,
      el('a', { href: '#/submit' }, 'Submit a sweep…')),
    list);
  let last = [];
  const render = () => {
    const f = filter.value;
    const shown = last.filter((s) => f === 'all' || (f === 'failed' ? s.progress.uplift.failed + s.progress.packing.failed > 0 : s.state === f));
    if (!shown.length) {
      list.replaceChildren(el('p', { class: 'muted' }, last.length ? 'No sweep in this state.' : 'No sweep yet.'));
      return;
    }
    list.replaceChildren(...shown.map((s) => el('div', { class: 'card sweep-row', 'data-sweep': s.id },
      el('div', {},
        el('a', { class: 'name', href: `#/sweep/${s.id}` }, s.name || '(unnamed)'),
        el('span', { class: `state ${s.state}` }, s.state),
        el('div', { class: 'muted', style: 'font-size:.8rem' },
          `${s.uplift_tests} uplift tests · ${fmtTime(s.created_ms)}`)),
      el('div', {}, progressBar(s.progress, s.uplift_tests), countsLine(s.progress)))));
  };
  filter.addEventListener('change', () => { sessionStorage.setItem('stateFilter', filter.value); render(); });
  // One stream for the whole list; the first event is the current list.
  const events = new EventSource('/api/events');
  events.addEventListener('sweeps', (e) => {
    last = JSON.parse(e.data);
    status.textContent = `live · ${new Date().toLocaleTimeString()}`;
    render();
  });
  events.onerror = () => { status.textContent = 'reconnecting…'; };
  cleanup.push(() => events.close());
}

// ---------------------------------------------------------------------------------------
// View: submit a sweep

function submitView(view) {
  const rows = [];
  const form = el('form', { id: 'submit-form', novalidate: true });
  const errorBox = el('p', { class: 'field-error', id: 'form-error', 'data-field': '' });
  const estimate = el('div', { class: 'card estimate', id: 'estimate' }, 'Fill in the grid to see the estimate.');
  const name = el('input', { id: 'f-name', name: 'name', placeholder: 'e.g. tau scan B=10', maxlength: 200 });
  const realizations = el('input', { id: 'f-realizations', name: 'realizations', type: 'number', min: 1, max: 1000, value: 2 });
  const OUTPUTS = ['f0', 't_peak', 'f_post', 'series', 'snapshot', 'frames'];
  const DEFAULT_OUTPUTS = ['f0', 't_peak', 'f_post', 'series'];
  const outputBoxes = OUTPUTS.map((o) => el('input', { type: 'checkbox', id: `f-requires-${o}`, 'data-output': o, checked: DEFAULT_OUTPUTS.includes(o) }));
  // Each box inside its label, so that the two sit together (and a click on the name ticks it).
  const requiresEl = el('span', { id: 'f-requires', class: 'checks' }, ...outputBoxes.map((b) => el('label', { class: 'check', 'data-output': b.dataset.output }, b, b.dataset.output)));
  const token = el('input', { id: 'f-token', type: 'password', placeholder: 'only if the server has one', value: localStorage.getItem('sweepToken') || '' });
  const gridEl = el('div', { class: 'form-grid' },
    el('span', { class: 'head' }, 'scene field [unit]'), el('span', { class: 'head' }, 'value (empty: default)'),
    el('span', { class: 'head' }, 'grid values (comma separated)'));
  const example = { v_inf: '0.5, 1, 2', tau: '0.1, 1' };
  for (const f of FIELDS.scene) {
    if (f.type === 'bool') {
      const box = el('input', { id: `f-scene-${f.name}`, 'data-path': `scene.${f.name}`, type: 'checkbox' });
      const err = el('p', { class: 'field-error', hidden: true });
      gridEl.append(el('label', { for: box.id }, f.label, el('small', {}, f.name)), el('span', {}, box), el('span', {}), err);
      rows.push({ f, base: box, gridInput: null, err });
      continue;
    }
    const base = el('input', { id: `f-scene-${f.name}`, 'data-path': `scene.${f.name}`, inputmode: 'decimal', placeholder: f.default === null ? 'off' : String(f.default), title: f.doc });
    const gridInput = el('input', { id: `f-grid-${f.name}`, 'data-path': `grid.${f.name}`, inputmode: 'decimal', disabled: !f.grid, placeholder: !f.grid ? 'set by realisations' : (f.optional ? 'e.g. off, 1, 0.5' : ''), value: example[f.name] || '' });
    const err = el('p', { class: 'field-error', hidden: true });
    gridEl.append(el('label', { for: base.id, title: f.doc }, `${f.label} [${prettyUnit(f.unit)}]`, el('small', {}, f.name)), base, gridInput, err);
    rows.push({ f, base, gridInput, err });
  }
  const nameErr = el('p', { class: 'field-error', hidden: true });
  const realErr = el('p', { class: 'field-error', hidden: true });
  const submit = el('button', { type: 'submit', id: 'f-submit' }, 'Submit sweep');
  form.append(
    el('div', { class: 'card form-grid' },
      el('label', { for: 'f-name' }, 'Name'), name, el('span', {}), nameErr,
      el('label', { for: 'f-realizations' }, 'Realisations', el('small', {}, 'seeds seed, seed+1, …')), realizations, el('span', {}), realErr,
      el('label', { for: 'f-requires-f0' }, 'Outputs required', el('small', {}, 'the service derives the cheapest settings')), requiresEl, el('span', {}),
      el('label', { for: 'f-token' }, 'Access token', el('small', {}, 'kept in this browser')), token, el('span', {})),
    el('div', { class: 'card' }, gridEl),
    estimate, errorBox,
    el('div', { class: 'toolbar' }, submit));
  view.append(el('h1', {}, 'Submit a sweep'),
    el('p', { class: 'muted' }, 'Every field in the reduced units of the paper. The grid expands to the product of its fields × realisations; the estimate comes from the server before anything is sent.'),
    form);

  /** The definition, or {error, input} for what cannot be read as numbers. */
  const readForm = () => {
    const def = { name: name.value.trim(), scene: {}, grid: {}, realizations: Number(realizations.value || 1) };
    const wanted = outputBoxes.filter((b) => b.checked).map((b) => b.dataset.output);
    if (wanted.join() !== DEFAULT_OUTPUTS.join()) def.requires = wanted;
    // 'off' (or 'null') leaves an optional field unset.
    const off = (t) => /^(off|null)$/i.test(t);
    for (const { f, base, gridInput } of rows) {
      if (f.type === 'bool') {
        if (base.checked) def.scene[f.name] = true;
        continue;
      }
      const v = base.value.trim();
      if (v !== '' && !(f.optional && off(v))) {
        const x = Number(v);
        if (!Number.isFinite(x)) return { error: `not a number: ${v}`, input: base };
        def.scene[f.name] = x;
      }
      const g = gridInput.value.trim();
      if (g !== '') {
        const xs = g.split(/[\s,;]+/).filter((s) => s !== '').map((t) => (f.optional && off(t) ? null : Number(t)));
        const bad = xs.findIndex((x) => x !== null && !Number.isFinite(x));
        if (bad >= 0) return { error: `value ${bad + 1} is not a number`, input: gridInput };
        def.grid[f.name] = xs;
      }
    }
    return { def };
  };

  const clearErrors = () => {
    for (const p of form.querySelectorAll('.field-error')) { p.hidden = true; p.textContent = ''; p.dataset.field = ''; }
    errorBox.hidden = false;
    for (const i of form.querySelectorAll('[aria-invalid]')) i.removeAttribute('aria-invalid');
  };
  /** Shows an error next to the field it names (scene.tau, grid.v_inf[1], realizations, ...). */
  const showError = (field, message, input) => {
    let target = errorBox;
    let bad = input || null;
    const m = /^(scene|grid)\.([a-z_]+)/.exec(field || '');
    if (m) {
      const row = rows.find((r) => r.f.name === m[2]);
      if (row) { target = row.err; bad = m[1] === 'scene' || !row.gridInput ? row.base : row.gridInput; }
    } else if (field === 'name') { target = nameErr; bad = name; } else if (field === 'realizations') { target = realErr; bad = realizations; }
    if (input) { const row = rows.find((r) => r.base === input || (r.gridInput && r.gridInput === input)); if (row) target = row.err; }
    target.hidden = false;
    target.dataset.field = field || '';
    target.textContent = field ? `${field}: ${message}` : message;
    if (bad) bad.setAttribute('aria-invalid', 'true');
  };

  let seq = 0;
  const updateEstimate = async () => {
    const my = ++seq;
    clearErrors();
    const read = readForm();
    if (read.error) { showError('', read.error, read.input); estimate.className = 'card estimate error'; estimate.textContent = 'No estimate: fix the marked field.'; return; }
    const r = await api('/api/sweeps/estimate', { json: read.def });
    if (my !== seq) return;
    if (r.status === 200) {
      const e = r.body;
      estimate.className = 'card estimate';
      // replaceChildren writes a null as the text "null": leave the absent parts out.
      const missing = (e.delivers || []).filter((x) => x.required && x.tests < x.of);
      estimate.replaceChildren(...[el('b', {}, 'Estimate: '),
        `${e.uplift_tests} uplift tests (${e.reused_uplift_tests} reused, ${e.new_uplift_tests} to run), `,
        `${e.packings} packings (${e.new_packings} to prepare), ${fmt(e.grain_steps, 3)} grain-steps ≈ `,
        el('b', { 'data-core-seconds': e.core_seconds }, fmtDuration(e.core_seconds)), ` of one core (${e.rate_source} rate).`,
        e.settings && e.settings.length
          ? el('ul', { class: 'settings', id: 'estimate-settings' }, ...e.settings.map((x) => el('li', { 'data-field': x.field, 'data-source': x.source }, x.summary)))
          : null,
        missing.length
          ? el('ul', { class: 'settings', id: 'estimate-missing' }, ...missing.map((x) => el('li', { class: 'warn', 'data-output': x.output, 'data-field': x.field }, x.summary)))
          : null].filter((c) => c !== null));
    } else {
      estimate.className = 'card estimate error';
      estimate.textContent = 'The server refuses this sweep:';
      showError(r.body && r.body.field, (r.body && r.body.error) || `error ${r.status}`);
    }
  };
  let timer = null;
  form.addEventListener('input', () => { clearTimeout(timer); timer = setTimeout(updateEstimate, 300); });
  cleanup.push(() => clearTimeout(timer));
  token.addEventListener('change', () => { if (token.value) localStorage.setItem('sweepToken', token.value); else localStorage.removeItem('sweepToken'); });
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    clearErrors();
    const read = readForm();
    if (read.error) { showError('', read.error, read.input); return; }
    submit.disabled = true;
    const r = await api('/api/sweeps', { json: read.def });
    submit.disabled = false;
    if (r.status === 201) { location.hash = `#/sweep/${r.body.id}`; return; }
    showError(r.body && r.body.field, (r.body && r.body.error) || `error ${r.status}`);
  });
  updateEstimate();
}

window.addEventListener('hashchange', route);
loadFields().then(route, (e) => {
  document.getElementById('view').replaceChildren(el('p', { class: 'field-error' }, String(e)));
});
