// The convergence panel of a sweep's page: for each study of GET /api/sweeps/{id}/convergence,
// |deviation| from the finest value of F0, F_post and alpha against the cost relative to the
// finest (log-log), error bars = realisation noise, each point labelled by its knob value,
// the finest as a star, and a dashed band at 2 x noise below which a deviation cannot be told
// from the scatter of the realisations; then a table of the same numbers. Loaded by app.js
// the first time a sweep has a study; uses its helpers (el, fmt, baseLayout, PLOT_CONFIG, FIELD, prettyUnit).
'use strict';

const CONV_METRICS = [
  ['f0', 'F₀', '#1f77b4'],
  ['f_post', 'F_post', '#2ca02c'],
  ['alpha', 'α', '#d62728'],
];

/** The title of a study: the knob's label and unit from /api/fields (app.js's FIELD). */
function convTitle(knob) {
  if (knob === 'realizations') return 'Realisations';
  const f = FIELD[knob];
  return f ? `${f.label} [${prettyUnit(f.unit)}]` : knob;
}

/** A knob value as shown: 'off' for an unset optional field, 'k = 3' for realisations. */
function convLabel(study, value) {
  if (value === null || value === undefined) return 'off';
  return study.knob === 'realizations' ? `k = ${value}` : fmt(value);
}

/** Whether a metric's bias is detectable, in words. */
function detectText(m) {
  if (m.detectable === null || m.detectable === undefined) return 'no pairs';
  return m.detectable ? 'detectable' : 'not detectable';
}

/** The traces of one study (per metric, the points and the dashed 2 x noise band) and the
 * range of the log y axis [log10]: around the points and bands, so that an error bar
 * reaching zero does not stretch it over decades. */
function convTraces(study) {
  const traces = [];
  const ys = [];
  for (const [key, name, color] of CONV_METRICS) {
    const pts = study.points.filter((p) => p[key]).sort((a, b) => a.cost.relative - b.cost.relative);
    if (!pts.length) continue;
    // The finest has deviation 0, which a log axis cannot show: it sits on its own noise
    // (or, with a single realisation, a decade below the smallest deviation drawn).
    const positive = pts.map((p) => Math.abs(p[key].deviation)).filter((d) => d > 0);
    const floor = positive.length ? Math.min(...positive) / 10 : 1e-4;
    const y = pts.map((p) => {
      const d = Math.abs(p[key].deviation);
      if (d > 0) return d;
      return p[key].noise > 0 ? p[key].noise : floor;
    });
    traces.push({
      x: pts.map((p) => p.cost.relative), y, meta: 'convergence', name, legendgroup: key,
      type: 'scatter', mode: 'markers+text', text: pts.map((p) => convLabel(study, p.value)),
      textposition: 'top center', textfont: { size: 10, color },
      marker: {
        color, size: pts.map((p) => (p.is_finest ? 14 : 9)),
        symbol: pts.map((p) => (p.is_finest ? 'star' : (p[key].detectable ? 'circle' : 'circle-open'))),
      },
      error_y: { type: 'data', array: pts.map((p) => (p[key].paired_noise ?? p[key].noise)), visible: true, color, thickness: 1.2, width: 4 },
      customdata: pts.map((p) => [convLabel(study, p.value), p[key].bias, p[key].noise, p[key].within_noise ? 'within the noise' : 'beyond the noise', p.is_finest ? ' (finest)' : '',
        p[key].paired_noise ?? NaN, detectText(p[key])]),
      hovertemplate: `${name} at %{customdata[0]}%{customdata[4]}<br>cost %{x:.3g} of the finest<br>|deviation| %{y:.3g}, bias %{customdata[1]:.3g} ± %{customdata[5]:.2g} paired: %{customdata[6]}<br>noise %{customdata[2]:.3g}: %{customdata[3]}<extra></extra>`,
    });
    const band = pts.map((p) => Math.max(p[key].noise, floor));
    ys.push(...y, ...band);
    traces.push({
      x: pts.map((p) => p.cost.relative), y: band,
      meta: 'noise', name: `${name}: noise`, legendgroup: key, showlegend: false,
      type: 'scatter', mode: 'lines', line: { color, width: 1, dash: 'dash' }, hoverinfo: 'skip',
    });
  }
  const range = ys.length ? [Math.log10(Math.min(...ys)) - 0.5, Math.log10(Math.max(...ys)) + 0.5] : undefined;
  return { traces, range };
}

/** The numbers of one study as a table, one row per knob value: the relative cost (steps
 * and wall time per run in its tooltip), then deviation ± noise of each metric that has one
 * (bias ± paired error and points compared in the tooltip), ✓ within the noise (a user's
 * answer does not change beyond it), and "bias detectable" where the paired differences show
 * it at this number of seeds. */
function convTable(study) {
  const metrics = CONV_METRICS.filter(([key]) => study.points.some((p) => p[key]));
  const metric = (m) => (m
    ? el('td', { class: m.within_noise ? 'ok' : 'warn', 'data-detectable': String(m.detectable), title: `bias ${fmt(m.bias, 3)} ± ${m.paired_noise === null || m.paired_noise === undefined ? '–' : fmt(m.paired_noise, 2)} (paired over ${m.seeds} seeds), ${m.points} point(s) compared` },
      `${fmt(m.deviation, 2)} ± ${fmt(m.noise, 2)}`, m.within_noise ? ' ✓' : ' ✗', m.detectable ? ' · bias detectable' : '')
    : el('td', { class: 'muted' }, '–'));
  const per = study.knob === 'realizations' ? 'point' : 'run';
  return el('div', { class: 'table-wrap' }, el('table', { 'data-study': study.knob },
    el('thead', {}, el('tr', {}, ...['value', 'runs', 'cost (rel.)', ...metrics.map(([, name]) => `${name} dev. ± noise`)].map((t) => el('th', {}, t)))),
    el('tbody', {}, ...study.points.map((p) => el('tr', { class: p.is_finest ? 'finest' : '', 'data-value': p.value === null ? 'off' : p.value },
      el('td', {}, convLabel(study, p.value), p.is_finest ? ' ★' : ''), el('td', {}, p.runs),
      el('td', { title: `${fmt(p.cost.steps, 4)} steps, ${fmt(p.cost.grain_steps, 3)} grain-steps, ${fmt(p.cost.wall_s, 3)} s per ${per}` }, fmt(p.cost.relative, 3)),
      ...metrics.map(([key]) => metric(p[key])))))));
}

/** Draws every study into `box` (a section of the sweep's page). */
function renderConvergence(box, knobs) {
  const cards = knobs.map((study) => {
    const pid = `plot-conv-${study.knob}`;
    return {
      study, pid,
      card: el('div', { class: 'card plot-card', 'data-knob': study.knob },
        el('h3', {}, convTitle(study.knob)),
        el('p', { class: 'muted' }, `Finest: ${convLabel(study, study.finest)} (★). |Deviation| from it against the cost relative to it; bars: standard error of the bias from paired seeds; filled: bias detectable; dashed: realisation noise of the answer (below it, a user's answer does not change beyond its noise).`),
        el('div', { class: 'plot', id: pid }), convTable(study)),
    };
  });
  box.replaceChildren(el('h2', {}, 'Convergence'),
    el('p', { class: 'muted' }, 'How far F₀, F_post and α move when a numerical knob (or the number of realisations) is traded for speed. ✓: the deviation is within the realisation noise of the answer; "bias detectable": the per-seed paired differences show the bias at this number of seeds (95 %).'),
    el('div', { class: 'plots' }, ...cards.map((c) => c.card)));
  const layout = (traces, range) => baseLayout('cost relative to the finest [–]', '|deviation| from the finest [–]', {
    xaxis: logAxis('cost relative to the finest [–]', axisValues(traces, 'x')),
    yaxis: range
      ? Object.assign({ title: { text: '|deviation| from the finest [–]' }, type: 'log', automargin: true, range, autorange: false }, logTicks(range[0], range[1]))
      : logAxis('|deviation| from the finest [–]', axisValues(traces, 'y')),
  });
  return Promise.all(cards.map((c) => {
    const { traces, range } = convTraces(c.study);
    const empty = emptyLayout('No finished run to compare yet.');
    return Plotly.react(c.pid, traces, traces.length ? layout(traces, range) : empty, PLOT_CONFIG);
  }))
    .then(() => { box.dataset.knobs = String(knobs.length); });
}
