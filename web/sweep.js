// The sweep page's view of one sweep (#/sweep/ID): what it requires and the settings
// derived from it, progress, estimate against actual cost, the F0(v_inf) and alpha(tau)
// plots, the runs table, failed jobs, the convergence panel and, when asked for, a run's
// grains at its peak (drawn by grains.js) and the run in motion (frames.js). Loaded before app.js, whose
// helpers, field table and router it uses once the page runs.
'use strict';

// ---------------------------------------------------------------------------------------
// View: one sweep

/** The outputs a sweep requires, what its tests will and will not deliver of each (the
 * server's plan: `delivers`), and each setting derived, with why and what it saves. */
function settingsCard(d) {
  const settings = d.settings || [];
  const named = d.definition && (d.definition.requires || d.definition.preset);
  const delivered = (x) => (x.tests === x.of ? 'all' : (x.tests === 0 ? 'none' : 'some'));
  return el('div', { class: 'card', id: 'settings' },
    el('div', {}, 'requires: ', el('b', { id: 'requires' }, (d.requires || []).join(', ')),
      named ? null : el('span', { class: 'muted' }, ' (the default: the sweep names none)')),
    d.delivers
      ? el('ul', { class: 'delivers', id: 'delivers' }, ...d.delivers.map((x) => el('li', {
        'data-output': x.output, 'data-delivered': delivered(x), 'data-required': String(x.required),
        'data-field': x.field, class: x.required && x.tests < x.of ? 'missing' : null,
      }, x.summary)))
      : null,
    settings.length
      ? el('ul', { class: 'settings' }, ...settings.map((s) => el('li', { 'data-field': s.field, 'data-source': s.source }, s.summary)))
      : el('p', { class: 'muted' }, 'No setting derived: the tests run the scene as given.'));
}

/** What the plan delivers of `output` ({output, required, tests, of, field, why, summary}),
 * or null for a sweep stored before plans said. */
function deliveryOf(detail, output) {
  return (detail.delivers || []).find((x) => x.output === output) || null;
}

/** Predicted against measured core time, once the sweep has ended and its jobs reported. */
function costLine(d) {
  const a = d.actual;
  if (!a || d.progress.state === 'active' || !a.measured_jobs) return null;
  return el('span', { id: 'cost', 'data-predicted': a.predicted_core_seconds, 'data-actual': a.core_seconds },
    'core time: predicted ', el('b', {}, fmtDuration(a.predicted_core_seconds)),
    ', actual ', el('b', {}, fmtDuration(a.core_seconds)),
    a.ratio !== null ? ` (×${fmt(a.ratio, 3)})` : ` (${a.measured_jobs} of ${a.done_jobs} finished jobs measured)`);
}

function sweepView(view, id) {
  const state = { id, detail: null, runs: [], fits: [], failed: [], sortKey: 'run_id', sortDir: 1, picked: null, plotted: false };
  const head = el('div', { id: 'sweep-head' }, el('p', { class: 'muted' }, 'Loading…'));
  const plots = el('div', { class: 'plots' });
  const plotCard = (pid, title, note) => el('div', { class: 'card plot-card' },
    el('h3', {}, title), note ? el('p', { class: 'muted' }, note) : null,
    el('div', { class: 'plot', id: pid, 'data-plot': pid }));
  plots.append(
    plotCard('plot-f0', 'Peak force F₀ against v∞', 'Dots: runs (click one for its trace; × = a run with warnings). Squares: mean ± std over realisations. Line: F_s + α v∞; diamond: F_s.'),
    plotCard('plot-alpha', 'α against τ', 'Fitted α ± spread over realisations; lines: model (M_h/t_w)/(τ/(β t_w)+1), β = 2 solid, fitted β dashed.'),
    plotCard('plot-collapse', 'Collapse: α t_w/M_h against τ/t_w', 'Every group of the sweep; lines: 1/(x/β + 1) for β = 2 and the fitted β (paper Fig. 6c).'),
    plotCard('plot-fpost', 'F_post against v∞', 'Mean force over δ_y = 4–8 d (paper Fig. 10); runs stopped before 8 d have none.'),
    plotCard('plot-tpeak', 't_peak against τ', 'Runs, with the guide (τ/t_g)/(1 + τ/t_g) (paper Fig. 12).'),
    plotCard('plot-trace', 'F(δ_y) of one run', 'Pick a run in a plot or in the table.'));
  // The grains of the picked run at its peak, drawn by grains.js when asked for (a run
  // whose scene recorded a snapshot).
  const grainsButton = el('button', { class: 'secondary', id: 'show-grains', type: 'button', hidden: true }, 'Show the grains at the peak');
  const grainsBox = el('section', { class: 'card grains', id: 'grains', hidden: true });
  // Its frames played (frames.js, when the scene recorded some and they are kept).
  const framesButton = el('button', { class: 'secondary', id: 'play-frames', type: 'button', hidden: true }, 'Play the run');
  const framesBox = el('section', { class: 'card grains', id: 'frames', hidden: true });
  plots.lastElementChild.append(grainsButton, ' ', framesButton);
  const tableWrap = el('div', { class: 'table-wrap', id: 'runs-table' });
  const failedBox = el('div', { id: 'failed' });
  const convBox = el('section', { id: 'convergence', hidden: true });
  const precisionBox = el('section', { id: 'precision', hidden: true });
  view.append(head, precisionBox, plots, grainsBox, framesBox, convBox,
    el('h2', {}, 'Runs ', el('a', { href: `/api/sweeps/${id}/runs.csv`, download: '', id: 'csv-link', style: 'font-size:.85rem;font-weight:400' }, 'download CSV')),
    tableWrap,
    el('h2', {}, 'Failed jobs'), failedBox);

  let alive = true;
  cleanup.push(() => { alive = false; });

  const renderHead = () => {
    const d = state.detail;
    const p = d.progress;
    const grid = Object.entries(d.definition.grid).map(([k, v]) => `${k} ∈ {${v.map((x) => (x === null ? 'off' : fmt(x))).join(', ')}}`).join('; ');
    const cancel = p.state === 'active'
      ? el('button', { class: 'danger', id: 'cancel', onclick: onCancel }, 'Cancel sweep') : null;
    head.replaceChildren(
      el('div', { class: 'toolbar' },
        el('h1', {}, d.name || '(unnamed)'), el('span', { class: `state ${p.state}`, id: 'sweep-state' }, p.state), cancel),
      el('div', { class: 'card' },
        progressBar(p, d.uplift_tests), countsLine(p),
        el('div', { class: 'summary', style: 'margin-top:.5rem' },
          el('span', {}, 'grid: ', el('b', {}, grid)),
          el('span', {}, 'realisations: ', el('b', {}, realisationsText(d.definition))),
          el('span', {}, 'uplift tests: ', el('b', {}, d.uplift_tests), ` (${d.reused} reused)`),
          el('span', {}, 'estimate: ', el('b', {}, fmtDuration(d.core_seconds)), ' core time',
            d.estimate ? ` (${d.estimate.rate_source} rate)` : ''),
          costLine(d),
          el('span', {}, 'created ', fmtTime(d.created_ms)),
          d.finished_ms ? el('span', {}, 'ended ', fmtTime(d.finished_ms)) : null,
          el('span', { class: 'muted' }, 'id ', d.id))),
      settingsCard(d));
  };

  let armed = false;
  async function onCancel(e) {
    const b = e.currentTarget;
    if (!armed) { armed = true; b.textContent = 'Click again to cancel'; setTimeout(() => { armed = false; if (b.isConnected) b.textContent = 'Cancel sweep'; }, 4000); return; }
    b.disabled = true;
    const r = await api(`/api/sweeps/${id}/cancel`, { method: 'POST' });
    if (r.status !== 200) { b.disabled = false; b.textContent = `Cancel failed: ${r.body && r.body.error}`; return; }
    await refreshDetail();
  }

  const refreshDetail = async () => {
    const r = await api(`/api/sweeps/${id}`);
    if (!alive) return;
    if (r.status !== 200) { head.replaceChildren(el('p', { class: 'estimate error' }, (r.body && r.body.error) || `error ${r.status}`)); return; }
    state.detail = r.body;
    renderHead();
  };

  const refreshData = async () => {
    const [runs, fits, failed, conv] = await Promise.all([
      api(`/api/sweeps/${id}/runs`), api(`/api/sweeps/${id}/fits`), api(`/api/sweeps/${id}/failed`),
      api(`/api/sweeps/${id}/convergence`)]);
    if (!alive) return;
    state.runs = runs.status === 200 ? runs.body : [];
    state.fits = fits.status === 200 ? fits.body : [];
    state.failed = failed.status === 200 ? failed.body : [];
    drawPlots(state);
    renderTable(state, tableWrap, pick);
    renderFailed(state, failedBox);
    showConvergence(convBox, conv.status === 200 ? conv.body.knobs : [], () => alive);
    if (state.detail && state.detail.definition.precision) {
      const pr = await api(`/api/sweeps/${id}/precision`);
      if (!alive) return;
      renderPrecision(precisionBox, pr.status === 200 ? pr.body : null);
    }
    if (state.picked === null && state.runs.length) pick(state.runs[0].run_id);
  };

  const pick = async (runId) => {
    state.picked = runId;
    const picked = state.runs.find((x) => x.run_id === runId) || {};
    grainsButton.hidden = !picked.has_snapshot;
    grainsButton.textContent = `Show the grains of run ${runId} at the peak`;
    grainsButton.onclick = () => showRunGrains(grainsBox, runId, () => alive);
    if (framesBox.player) framesBox.player.stop();
    framesBox.player = null;
    framesBox.hidden = true;
    framesButton.hidden = !picked.has_frames;
    framesButton.textContent = `Play run ${runId}`;
    framesButton.onclick = () => showRunFrames(framesBox, runId, () => alive && state.picked === runId);
    for (const tr of tableWrap.querySelectorAll('tr[data-run]')) tr.classList.toggle('picked', Number(tr.dataset.run) === runId);
    const r = await api(`/api/runs/${runId}/series`);
    if (!alive || r.status !== 200) return;
    const run = state.runs.find((x) => x.run_id === runId) || {};
    const s = r.body;
    if (!s.delta_y || s.delta_y.length === 0) {
      const plan = deliveryOf(state.detail, 'series');
      const required = plan ? plan.required : (state.detail.requires || []).includes('series');
      const why = !required ? 'this sweep does not require series, so its tests record none'
        : (plan && plan.tests < plan.of ? plan.why : 'this run recorded no series');
      Plotly.react('plot-trace', [], emptyLayout(`No F(δ_y) series: ${why}.`), PLOT_CONFIG);
    } else {
      Plotly.react('plot-trace', [{
        x: s.delta_y, y: s.f, type: 'scatter', mode: 'lines', name: `run ${runId}`,
        line: { width: 1.5, color: '#1f77b4' }, hovertemplate: 'δy %{x:.3f} d<br>F %{y:.4g} mg<extra></extra>',
      }], baseLayout(AXIS.delta_y, AXIS.force, { showlegend: false }), PLOT_CONFIG);
    }
    const div = document.getElementById('plot-trace');
    div.dataset.run = String(runId);
    div.previousElementSibling.textContent = `Run ${runId}: v∞ = ${fmt(run.v_inf)} √(g d), τ = ${fmt(run.tau)} t_g, seed ${run.seed}, `
      + `F₀ = ${fmt(run.f0)} mg. Pick another in a plot or in the table.`;
  };
  state.pick = pick;

  // Live: progress over SSE; when the number of finished jobs changes, reload the data
  // (at most once a second).
  let lastEnded = -1;
  let pending = null;
  const scheduleData = () => {
    if (pending) return;
    pending = setTimeout(async () => { pending = null; await refreshData(); }, 1000);
  };
  cleanup.push(() => { if (pending) clearTimeout(pending); });
  const onProgress = (p, ended) => {
    if (!state.detail) return;
    state.detail.progress = p;
    if (ended) state.detail.finished_ms = state.detail.finished_ms || Date.now();
    renderHead();
    const n = p.uplift.done + p.uplift.failed;
    if (n !== lastEnded) { lastEnded = n; scheduleData(); }
  };

  (async () => {
    await refreshDetail();
    if (!state.detail) return;
    lastEnded = state.detail.progress.uplift.done + state.detail.progress.uplift.failed;
    await refreshData();
    if (!alive || state.detail.progress.state !== 'active') return;
    const events = new EventSource(`/api/sweeps/${id}/events`);
    cleanup.push(() => events.close());
    events.addEventListener('progress', (e) => onProgress(JSON.parse(e.data), false));
    events.addEventListener('end', async (e) => {
      events.close();
      onProgress(JSON.parse(e.data), true);
      await refreshDetail();
    });
  })();
}

/** The key of a run's or fit's series: the values of the varied fields but `skip`. */
function seriesOf(grid, skip, fallback) {
  const fields = Object.keys(grid).filter((f) => !skip.includes(f) && grid[f].length > 1);
  return {
    key: (row) => fields.map((f) => row[f]).join('|'),
    label: (row) => fields.length
      ? fields.map((f) => `${FIELD[f] ? FIELD[f].symbol : f} = ${fmt(row[f])}${unitOf(f) !== '–' ? ' ' + unitOf(f) : ''}`).join(', ')
      : (fallback || 'all runs'),
  };
}

function groupBy(rows, key) {
  const m = new Map();
  for (const r of rows) {
    const k = key(r);
    if (!m.has(k)) m.set(k, []);
    m.get(k).push(r);
  }
  return m;
}

/** Traces of one per-run quantity against v_inf: the runs, and mean ± std per velocity. */
function perVelocityTraces(runs, series, yKey, withFit, fits) {
  const traces = [];
  let i = 0;
  for (const [k, rows] of groupBy(runs, series.key)) {
    const color = PALETTE[i++ % PALETTE.length];
    const label = series.label(rows[0]);
    const ok = rows.filter((r) => r[yKey] !== null && r[yKey] !== undefined);
    traces.push({
      x: ok.map((r) => r.v_inf), y: ok.map((r) => r[yKey]), customdata: ok.map((r) => r.run_id),
      type: 'scatter', mode: 'markers', name: `${label}: runs`, meta: 'runs', legendgroup: k, showlegend: false,
      marker: { color, size: 6, opacity: 0.45, symbol: ok.map((r) => (warned(r) ? 'x' : 'circle')) },
      text: ok.map((r) => (warned(r) ? `<br>⚠ ${r.warnings.length} warning(s)` : '')),
      hovertemplate: `run %{customdata}<br>v∞ %{x}<br>${yKey} %{y:.4g}%{text}<extra>${label}</extra>`,
    });
    const byV = groupBy(ok, (r) => r.v_inf);
    const vs = [...byV.keys()].sort((a, b) => a - b);
    traces.push({
      x: vs, y: vs.map((v) => mean(byV.get(v).map((r) => r[yKey]))),
      error_y: { type: 'data', array: vs.map((v) => std(byV.get(v).map((r) => r[yKey]))), visible: true, color, thickness: 1.2, width: 4 },
      type: 'scatter', mode: 'markers', name: label, meta: 'mean', legendgroup: k,
      marker: { color, size: 9, symbol: 'square' }, hoverinfo: 'skip',
    });
    if (withFit) {
      const f = fits.find((ft) => series.key(ft) === k);
      if (f && f.alpha !== null) {
        const vmax = Math.max(...vs) * 1.05;
        traces.push({
          x: [0, vmax], y: [f.f_s, f.f_s + f.alpha * vmax], type: 'scatter', mode: 'lines', meta: 'fit',
          name: `${label}: F_s + α v∞, α = ${fmt(f.alpha)}`, legendgroup: k, showlegend: false,
          line: { color, width: 1.5 }, hoverinfo: 'skip',
        });
        traces.push({
          x: [0], y: [f.f_s], type: 'scatter', mode: 'markers', meta: 'fs', name: `F_s = ${fmt(f.f_s)} mg`,
          legendgroup: k, showlegend: false, marker: { color, size: 11, symbol: 'diamond-open', line: { width: 2 } },
          hovertemplate: `F_s = %{y:.4g} mg<extra>${label}</extra>`,
        });
      }
    }
  }
  return traces;
}

function drawPlots(state) {
  const grid = state.detail.definition.grid;
  const runs = state.runs;
  const fits = state.fits;
  const byV = seriesOf(grid, ['v_inf']);
  const plotsDone = [];
  const draw = (pid, traces, layout) => {
    const div = document.getElementById(pid);
    if (!div) return;
    plotsDone.push(Plotly.react(div, traces, layout, PLOT_CONFIG).then(() => {
      if (!state.plotted && runs.length && !performance.getEntriesByName('first-plot').length) performance.mark('first-plot');
      if (!div.dataset.clickBound) {
        div.dataset.clickBound = '1';
        div.on('plotly_click', (ev) => {
          const pt = ev.points && ev.points[0];
          if (pt && pt.data.meta === 'runs' && pt.customdata !== undefined) state.pick(pt.customdata);
        });
      }
    }));
  };

  // F0 against v_inf, per series, with fits and F_s.
  draw('plot-f0', perVelocityTraces(runs, byV, 'f0', true, fits), baseLayout(titleOf('v_inf'), titleOf('f0')));

  // alpha against tau (log-log), with the model for beta = 2 and the fitted beta.
  const byTau = seriesOf(grid, ['v_inf', 'tau'], 'fitted α');
  const alphaTraces = [];
  const collapseTraces = [];
  const positive = fits.filter((f) => f.alpha !== null && f.alpha > 0);
  const beta = fits.length ? fits[0].beta : null;
  let i = 0;
  for (const [k, group] of groupBy(positive, byTau.key)) {
    const color = PALETTE[i++ % PALETTE.length];
    const label = byTau.label(group[0]);
    group.sort((a, b) => a.tau - b.tau);
    alphaTraces.push({
      x: group.map((f) => f.tau), y: group.map((f) => f.alpha), meta: 'fits', name: label, legendgroup: k,
      error_y: { type: 'data', array: group.map((f) => f.alpha_spread ?? f.alpha_error ?? 0), visible: true, color, thickness: 1.2, width: 4 },
      type: 'scatter', mode: 'markers', marker: { color, size: 9 },
      hovertemplate: 'τ %{x}<br>α %{y:.4g}<extra></extra>',
    });
    const mh = mean(group.map((f) => f.m_h));
    const tw = mean(group.map((f) => f.t_w));
    const taus = logspace(Math.min(...group.map((f) => f.tau)) / 2, Math.max(...group.map((f) => f.tau)) * 2, 60);
    const model = (b) => taus.map((t) => (mh / tw) / (t / (b * tw) + 1));
    alphaTraces.push({ x: taus, y: model(2), type: 'scatter', mode: 'lines', meta: 'model', name: 'model β = 2', legendgroup: k, showlegend: i === 1, line: { color, width: 1.2 }, hoverinfo: 'skip' });
    if (beta !== null && beta > 0) {
      alphaTraces.push({ x: taus, y: model(beta), type: 'scatter', mode: 'lines', meta: 'model', name: `model β = ${fmt(beta, 3)} (fitted)`, legendgroup: k, showlegend: i === 1, line: { color, width: 1.2, dash: 'dash' }, hoverinfo: 'skip' });
    }
    collapseTraces.push({
      x: group.map((f) => f.tau / f.t_w), y: group.map((f) => f.alpha * f.t_w / f.m_h), meta: 'fits', name: label,
      type: 'scatter', mode: 'markers', marker: { color, size: 9 },
      error_y: { type: 'data', array: group.map((f) => (f.alpha_spread ?? f.alpha_error ?? 0) * f.t_w / f.m_h), visible: true, color, thickness: 1.2, width: 4 },
      hovertemplate: 'τ/t_w %{x:.4g}<br>α t_w/M_h %{y:.4g}<extra></extra>',
    });
  }
  // Log plots with nothing to draw say so rather than show bare log axes.
  const noFit = 'No α yet: a fit needs finished runs at two velocities or more in a group.';
  draw('plot-alpha', alphaTraces, alphaTraces.length ? baseLayout(titleOf('tau'), AXIS.alpha, {
    xaxis: logAxis(titleOf('tau'), axisValues(alphaTraces, 'x')),
    yaxis: logAxis(AXIS.alpha, axisValues(alphaTraces, 'y')),
  }) : emptyLayout(noFit));
  if (positive.length) {
    const xs = positive.map((f) => f.tau / f.t_w);
    const xr = logspace(Math.min(...xs) / 3, Math.max(...xs) * 3, 80);
    collapseTraces.push({ x: xr, y: xr.map((x) => 1 / (x / 2 + 1)), type: 'scatter', mode: 'lines', meta: 'model', name: 'β = 2', line: { color: '#333', width: 1.2 }, hoverinfo: 'skip' });
    if (beta !== null && beta > 0) {
      collapseTraces.push({ x: xr, y: xr.map((x) => 1 / (x / beta + 1)), type: 'scatter', mode: 'lines', meta: 'model', name: `β = ${fmt(beta, 3)} (fitted)`, line: { color: '#333', width: 1.2, dash: 'dash' }, hoverinfo: 'skip' });
    }
  }
  draw('plot-collapse', collapseTraces, collapseTraces.length ? baseLayout(AXIS.collapse_x, AXIS.collapse_y, {
    xaxis: logAxis(AXIS.collapse_x, axisValues(collapseTraces, 'x')),
    yaxis: logAxis(AXIS.collapse_y, axisValues(collapseTraces, 'y')),
  }) : emptyLayout(noFit));

  // F_post against v_inf; a sweep whose plan delivers it from no test has none to draw, and
  // says why (the plan of the server; for a sweep stored before plans, what it requires).
  const requires = state.detail.requires || [];
  const post = deliveryOf(state.detail, 'f_post');
  const fpost = document.getElementById('plot-fpost');
  if (post ? post.tests > 0 || runs.some((r) => r.f_post !== null && r.f_post !== undefined) : requires.includes('f_post')) {
    if (fpost) delete fpost.dataset.empty;
    draw('plot-fpost', perVelocityTraces(runs, byV, 'f_post', false, fits), baseLayout(titleOf('v_inf'), titleOf('f_post')));
  } else if (post && post.required) {
    if (fpost) fpost.dataset.empty = 'f_post not delivered';
    draw('plot-fpost', [], emptyLayout(`No F_post from any of the ${post.of} tests, although the sweep requires it:<br>${wrapLines(post.why + '.', 56)}`));
  } else {
    if (fpost) fpost.dataset.empty = 'f_post not required';
    draw('plot-fpost', [], emptyLayout(wrapLines('No F_post: this sweep does not require f_post, so its tests end before δ_y = 8 d (see its settings).', 56)));
  }

  // t_peak against tau with the guide.
  const byTauRuns = seriesOf(grid, ['tau']);
  const tpeakTraces = [];
  i = 0;
  for (const [k, rows] of groupBy(runs, byTauRuns.key)) {
    const color = PALETTE[i++ % PALETTE.length];
    tpeakTraces.push({
      x: rows.map((r) => r.tau), y: rows.map((r) => r.t_peak), customdata: rows.map((r) => r.run_id),
      type: 'scatter', mode: 'markers', meta: 'runs', name: byTauRuns.label(rows[0]), legendgroup: k,
      marker: { color, size: 7, opacity: 0.6 }, hovertemplate: 'run %{customdata}<br>τ %{x}<br>t_peak %{y:.4g}<extra></extra>',
    });
  }
  const allPositive = runs.length > 0 && runs.every((r) => r.tau > 0 && r.t_peak > 0);
  if (runs.length) {
    const taus = runs.map((r) => r.tau);
    const lo = Math.min(...taus), hi = Math.max(...taus);
    const xr = allPositive ? logspace(lo / 2, hi * 2, 60) : Array.from({ length: 60 }, (_, j) => hi * 1.1 * j / 59);
    tpeakTraces.push({ x: xr, y: xr.map((x) => x / (1 + x)), type: 'scatter', mode: 'lines', meta: 'guide', name: 'guide (τ/t_g)/(1 + τ/t_g)', line: { color: '#333', width: 1.2, dash: 'dot' }, hoverinfo: 'skip' });
  }
  draw('plot-tpeak', tpeakTraces, baseLayout(titleOf('tau'), titleOf('t_peak'), allPositive ? {
    xaxis: logAxis(titleOf('tau'), axisValues(tpeakTraces, 'x')),
    yaxis: logAxis(titleOf('t_peak'), axisValues(tpeakTraces, 'y')),
  } : {}));

  Promise.all(plotsDone).then(() => {
    if (!state.plotted && runs.length) {
      state.plotted = true;
      performance.mark('plots-drawn');
    }
    document.getElementById('view').dataset.plottedRuns = String(runs.length);
  });
}

/** The columns of a sweep's runs table, [key, head]: the run, its grid point and
 * realisation, the scene fields its grid varies, v∞ and the seed, every stored measurement, the
 * worker (all from /api/fields). */
function tableColumns(grid) {
  const varied = FIELDS.scene.filter((f) => (grid && grid[f.name] && grid[f.name].length > 1) || !f.fit_group);
  return [['run_id', 'run'], ['point', 'point'], ['realization', 'r'],
    ...varied.map((f) => [f.name, titleOf(f.name)]),
    ...FIELDS.results.map((c) => [c.name, titleOf(c.name)]),
    ['worker', 'worker']];
}

/** Whether a run carries warnings (an unsafe time step, a poor energy ledger closure). */
function warned(r) { return Array.isArray(r.warnings) && r.warnings.length > 0; }

function renderTable(state, wrap, pick) {
  const key = state.sortKey;
  const dir = state.sortDir;
  const value = (r) => (key === 'warnings' ? (r.warnings || []).length : r[key]);
  const rows = [...state.runs].sort((a, b) => {
    const x = value(a), y = value(b);
    if (x === y) return a.run_id - b.run_id;
    if (x === null || x === undefined) return 1;
    if (y === null || y === undefined) return -1;
    return (x < y ? -1 : 1) * dir;
  });
  const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));
  const columns = tableColumns(state.detail && state.detail.definition && state.detail.definition.grid);
  const head = columns.map(([k, t]) => `<th data-key="${k}" class="${k === 'worker' ? 'text ' : ''}${k === key ? (dir > 0 ? 'sorted-asc' : 'sorted-desc') : ''}">${esc(t)}</th>`).join('');
  const cell = (r, k) => {
    if (k === 'warnings') {
      return warned(r) ? `<td class="warn" title="${esc(r.warnings.join('\n'))}">⚠ ${r.warnings.length}</td>` : '<td></td>';
    }
    return `<td${k === 'worker' ? ' class="text"' : ''}>${esc(k === 'stop_reason' ? (r[k] || '–').replace('_', ' ') : fmt(r[k]))}</td>`;
  };
  const body = rows.map((r) => {
    const cls = [r.run_id === state.picked ? 'picked' : '', warned(r) ? 'warned' : ''].filter(Boolean).join(' ');
    return `<tr data-run="${r.run_id}"${cls ? ` class="${cls}"` : ''}${warned(r) ? ' data-warned=""' : ''}>${
      columns.map(([k]) => cell(r, k)).join('')}</tr>`;
  }).join('');
  wrap.innerHTML = rows.length
    ? `<table><thead><tr>${head}</tr></thead><tbody>${body}</tbody></table>`
    : '<p class="muted" style="padding:.5rem">No finished run yet.</p>';
  wrap.onclick = (e) => {
    const th = e.target.closest('th');
    if (th) {
      const k = th.dataset.key;
      if (state.sortKey === k) state.sortDir = -state.sortDir; else { state.sortKey = k; state.sortDir = 1; }
      renderTable(state, wrap, pick);
      return;
    }
    const tr = e.target.closest('tr[data-run]');
    if (tr) pick(Number(tr.dataset.run));
  };
}

/** The realisations of a definition: a count, or "3–20 (to a precision)". */
function realisationsText(def) {
  const r = def.realizations ?? 1;
  if (typeof r === 'object' && r !== null) return `${r.min}–${r.max}, added until the precision target is met`;
  return String(r);
}

/**
 * The precision panel of GET /api/sweeps/{id}/precision: the target, each unit's seeds and
 * the relative standard error it reached against the target, and which still sample.
 */
function renderPrecision(box, p) {
  if (!p) { box.hidden = true; box.replaceChildren(); return; }
  box.hidden = false;
  const pct = (x) => (x === null || x === undefined ? '–' : `${(100 * x).toFixed(2)} %`);
  const what = p.target === 'alpha' ? 'α per fit group' : `${p.target === 'f0' ? 'F₀' : 'F_post'} per grid point`;
  const stateText = { sampling: 'still sampling', met: 'target met', max_reached: 'max reached, target not met', no_result: 'no result', stopped: 'stopped (sweep ended)' };
  const label = (u) => {
    if (p.target !== 'alpha') return `point ${u.unit}`;
    const varied = Object.entries(u.group).filter(([k, v]) => v !== null && k !== 'seed');
    return varied.length ? varied.slice(0, 4).map(([k, v]) => `${k} ${fmt(v)}`).join(', ') : u.unit;
  };
  const ex = p.expected;
  box.replaceChildren(el('div', { class: 'card' },
    el('h2', {}, 'Precision'),
    el('p', {}, `Target: relative standard error of ${what} ≤ ${pct(p.value)}, with ${p.min} to ${p.max} seeds. `,
      el('b', { id: 'precision-summary' }, `${p.met} met, ${p.max_reached} at max, ${p.sampling} sampling`), ` of ${p.units.length}; ${p.seeds} seeds in all.`,
      ex ? ` Expected ${ex.expected_seeds} seeds per unit (noise ${pct(ex.relative_sd)} per seed, ${ex.noise_source === 'prior' ? 'a prior' : `from ${ex.noise_samples} earlier ${p.target === 'alpha' ? 'groups' : 'points'}`}).` : ''),
    el('div', { class: 'table-wrap' }, el('table', { id: 'precision-table' },
      el('thead', {}, el('tr', {}, ...['unit', 'seeds', 'reached', 'target', 'state'].map((t) => el('th', { class: t === 'unit' || t === 'state' ? 'text' : '' }, t)))),
      el('tbody', {}, ...p.units.map((u) => el('tr', { 'data-unit': u.unit, class: u.state },
        el('td', { class: 'text' }, label(u)), el('td', {}, u.seeds), el('td', {}, pct(u.achieved)),
        el('td', {}, pct(p.value)), el('td', { class: 'text' }, stateText[u.state] || u.state))))))));
}

function renderFailed(state, box) {
  if (!state.failed.length) { box.replaceChildren(el('p', { class: 'muted' }, 'None.')); return; }
  box.replaceChildren(el('div', { class: 'table-wrap' }, el('table', {},
    el('thead', {}, el('tr', {}, ...['job', 'kind', 'point', 'r', 'attempts', 'expired', 'worker', 'error'].map((t) => el('th', { class: t === 'error' ? 'text' : '' }, t)))),
    el('tbody', {}, ...state.failed.map((f) => el('tr', { 'data-failed': f.id },
      el('td', {}, f.id), el('td', {}, f.kind), el('td', {}, fmt(f.point)), el('td', {}, f.realization),
      el('td', {}, f.attempts), el('td', {}, f.expirations), el('td', { class: 'text' }, f.worker || '–'),
      el('td', { class: 'text' }, el('pre', { class: 'error' }, f.error || '(no text)'))))))));
}

// ---------------------------------------------------------------------------------------
// The convergence panel (drawn by /static/convergence.js, loaded the first time a sweep has
// a study, so the list and the other sweeps do not pay for it)

let convergenceScript = null;
function loadConvergence() {
  if (!convergenceScript) {
    convergenceScript = new Promise((resolve, reject) => {
      const s = el('script', { src: '/static/convergence.js' });
      s.onload = resolve;
      s.onerror = () => { convergenceScript = null; reject(new Error('convergence.js did not load')); };
      document.head.append(s);
    });
  }
  return convergenceScript;
}

/** Shows the studies of GET /api/sweeps/{id}/convergence in `box` (hidden when none). */
async function showConvergence(box, knobs, alive) {
  if (!knobs || !knobs.length) { box.hidden = true; box.replaceChildren(); return; }
  try { await loadConvergence(); } catch (e) { box.hidden = false; box.replaceChildren(el('p', { class: 'estimate error' }, e.message)); return; }
  if (!alive()) return;
  box.hidden = false;
  renderConvergence(box, knobs);
}

// ---------------------------------------------------------------------------------------
// The grains at the peak (drawn by /static/grains.js, loaded the first time a user asks)

const scripts = new Map();
/** Loads /static/NAME once (the promise of its load, kept). */
function loadScript(name) {
  if (!scripts.has(name)) {
    scripts.set(name, new Promise((resolve, reject) => {
      const s = el('script', { src: `/static/${name}` });
      s.onload = resolve;
      s.onerror = () => { scripts.delete(name); reject(new Error(`${name} did not load`)); };
      document.head.append(s);
    }));
  }
  return scripts.get(name);
}
const loadGrains = () => loadScript('grains.js');

/** Shows the snapshot of run `runId` in `box`: the script and the snapshot are fetched now. */
async function showRunGrains(box, runId, alive) {
  box.hidden = false;
  box.replaceChildren(el('p', { class: 'muted' }, `Loading the grains of run ${runId}…`));
  try {
    const [, r] = await Promise.all([loadGrains(), api(`/api/runs/${runId}/snapshot`)]);
    if (!alive()) return;
    if (r.status !== 200) { box.replaceChildren(el('p', { class: 'estimate error' }, (r.body && r.body.error) || `error ${r.status}`)); return; }
    showGrains(box, r.body, runId);
    box.append(el('p', { class: 'muted' }, 'The same snapshot for ParaView or OVITO: ',
      el('a', { href: `/api/runs/${runId}/snapshot.vtp`, id: 'grains-vtp' }, `run-${runId}-peak.vtp`), '.'));
    box.scrollIntoView({ block: 'nearest' });
  } catch (e) {
    box.replaceChildren(el('p', { class: 'estimate error' }, e.message));
  }
}

/** Plays the frames of run `runId` in `box`: the scripts and the frames are fetched now. */
async function showRunFrames(box, runId, alive) {
  box.hidden = false;
  box.replaceChildren(el('p', { class: 'muted' }, `Loading the frames of run ${runId}…`));
  try {
    await loadGrains();
    // Pages of FRAMES_PAGE frames (the coordinator also bounds a page's bytes): the first
    // with the script, the rest from `next` until the last, the count shown as it comes.
    const FRAMES_PAGE = 16;
    const [, r] = await Promise.all([loadScript('frames.js'),
      api(`/api/runs/${runId}/frames?count=${FRAMES_PAGE}`)]);
    if (!alive()) return;
    if (r.status !== 200) { box.replaceChildren(el('p', { class: 'estimate error' }, (r.body && r.body.error) || `error ${r.status}`)); return; }
    const body = r.body;
    while (body.next != null) {
      box.replaceChildren(el('p', { class: 'muted' }, `Loading the frames of run ${runId}: ${body.frames.length} of ${body.total}…`));
      const more = await api(`/api/runs/${runId}/frames?from=${body.next}&count=${FRAMES_PAGE}`);
      if (!alive()) return;
      if (more.status !== 200) { box.replaceChildren(el('p', { class: 'estimate error' }, (more.body && more.body.error) || `error ${more.status}`)); return; }
      for (const f of more.body.frames) body.frames.push(f);
      body.next = more.body.next;
    }
    box.player = showFrames(box, body, runId);
    box.append(el('p', { class: 'muted' }, 'The frames for ParaView: ',
      el('a', { href: `/api/runs/${runId}/frames.pvd`, id: 'frames-pvd' }, `run-${runId}-frames.pvd`),
      ' (its files frames/K.vtp beside it).'));
    box.scrollIntoView({ block: 'nearest' });
  } catch (e) {
    box.replaceChildren(el('p', { class: 'estimate error' }, e.message));
  }
}
