// A run in motion: its frames (GET /api/runs/{id}/frames, the grains and contact forces
// every frame_interval) played as an animation on a <canvas> with grains.js' drawing, a
// time slider, and a marker on the F(δ_y) trace (#plot-trace) at the frame's δ_y and F,
// which moves with the slider. Loaded by sweep.js, after grains.js, the first time a user
// asks to play a run, so that no other view pays for it.
'use strict';

/** Recorded frames shown per second while playing [1/s]. */
const PLAY_RATE = 30;
/** Least time between two moves of the trace's marker while playing [ms]: a Plotly
 * restyle costs a few ms of a frame's 33; the slider and the end of a play move it at once. */
const MARKER_EVERY_MS = 100;
/** The `meta` of the marker's trace on #plot-trace. */
const MARKER_META = 'frame-marker';

/** Frame `k` of a frames body as the snapshot drawGrains takes (its columns shared). */
function frameSnapshot(body, k) {
  const fr = body.frames[k];
  return {
    t: fr.t, delta_y: fr.delta_y, f: fr.f, width: body.width,
    grains: { x: fr.x, y: fr.y, radius: body.radius, vx: fr.vx, vy: fr.vy, kind: body.kind },
    contacts: { i: fr.i, j: fr.j, f_n: fr.f_n },
  };
}

/** One view for every frame: the extent over all of them (the plate rises), the speed
 * scale and the largest force over all of them, so that a colour or a line width means the
 * same in each frame. */
function framesView(body) {
  const r = body.radius, kind = body.kind;
  let y0 = Infinity, y1 = -Infinity, vmax = 0, fmax = 0, rsum = 0;
  for (let k = 0; k < r.length; k++) rsum += r[k];
  for (const fr of body.frames) {
    for (let k = 0; k < fr.x.length; k++) {
      y0 = Math.min(y0, fr.y[k] - r[k]);
      y1 = Math.max(y1, fr.y[k] + r[k]);
      if (kind[k] === 0) vmax = Math.max(vmax, Math.hypot(fr.vx[k], fr.vy[k]));
    }
    fmax = Math.max(fmax, maxOf(fr.f_n));
  }
  return { width: body.width, y0, y1, meanRadius: r.length ? rsum / r.length : 0.5, vmax: niceCeil(vmax), fmax };
}

/** Puts the marker of frame `fr` on #plot-trace when it shows run `runId`: a trace of one
 * point at (δ_y, F), added the first time, moved after. */
function moveMarker(runId, fr) {
  const div = document.getElementById('plot-trace');
  if (!div || !div.data || div.dataset.run !== String(runId)) return;
  const at = div.data.findIndex((t) => t.meta === MARKER_META);
  if (at < 0) {
    Plotly.addTraces(div, {
      x: [fr.delta_y], y: [fr.f], type: 'scatter', mode: 'markers', meta: MARKER_META, name: 'frame',
      marker: { size: 11, color: '#d62728', line: { width: 1.5, color: '#fff' } },
      hovertemplate: 'frame: δy %{x:.3f} d<br>F %{y:.4g} mg<extra></extra>',
    });
  } else {
    Plotly.restyle(div, { x: [[fr.delta_y]], y: [[fr.f]] }, [at]);
  }
  div.dataset.frameDeltaY = String(fr.delta_y);
}

/** Shows the frames of `body` (run `runId`) in `box`: the canvas to scale, Play/Pause, the
 * slider and the frame's time. Returns the player: {show(k), play(rate), stop(), drawn}. */
function showFrames(box, body, runId) {
  const n = body.frames.length;
  const view = framesView(body);
  const opts = { network: true };
  const canvas = el('canvas', { id: 'frames-canvas', 'aria-label': `grains of run ${runId} in motion` });
  const button = el('button', { type: 'button', class: 'secondary', id: 'frames-play' }, 'Play');
  const slider = el('input', { type: 'range', id: 'frames-slider', min: '0', max: String(n - 1), step: '1', value: '0' });
  const label = el('span', { id: 'frames-time', class: 'muted' });
  const network = el('input', { type: 'checkbox', id: 'frames-network', checked: true });
  const legendBox = el('div', {});
  box.replaceChildren(el('h3', {}, `Run ${runId} in motion`),
    el('p', { class: 'muted' }, `${n} frames from t = 0 to ${fmt(body.frames[n - 1].t)} t_g, `
      + `${body.radius.length} grains to scale (L = ${fmt(body.width)} d); the red dot on the F(δ_y) trace is the frame's.`),
    el('div', { class: 'frames-controls' }, button, slider, label,
      el('label', { class: 'check' }, network, ' force network')),
    legendBox, canvas);
  const player = { k: 0, drawn: 0, timer: null };
  let lastMarker = -Infinity;
  const size = () => fitCanvas(canvas, box, view);
  /** Draws frame `k`; `marker` moves the trace's marker now (else at most every MARKER_EVERY_MS). */
  player.show = (k, marker = true) => {
    const q = Math.min(n - 1, Math.max(0, k | 0));
    player.k = q;
    slider.value = String(q);
    const snap = frameSnapshot(body, q);
    size();
    const drawn = drawGrains(canvas, snap, view, opts);
    player.drawn++;
    const key = `${opts.network}|${canvas.width}`;
    if (legendBox.dataset.key !== key) {
      legendBox.dataset.key = key;
      legendBox.replaceChildren(grainsLegend(view, opts));
    }
    Object.assign(canvas.dataset, {
      frame: String(q), t: String(snap.t), deltaY: String(snap.delta_y), grains: String(drawn.grains), lines: String(drawn.lines),
    });
    label.textContent = `frame ${q + 1} of ${n}: t = ${fmt(snap.t)} t_g, δ_y = ${fmt(snap.delta_y)} d, F = ${fmt(snap.f)} mg`;
    const now = performance.now();
    if (marker || now - lastMarker >= MARKER_EVERY_MS) {
      lastMarker = now;
      moveMarker(runId, body.frames[q]);
    }
  };
  /** Plays from the frame shown (from the first at the end) at `rate` frames a second
   * (Infinity: one a display frame); `loop` starts again at the end instead of stopping. */
  player.play = (rate = PLAY_RATE, loop = false) => {
    player.stop();
    if (player.k >= n - 1) player.show(0);
    button.textContent = 'Pause';
    let last = null;
    const step = (now) => {
      if (last === null || now - last >= 1000 / rate - 1) {
        last = now;
        const next = player.k + 1;
        if (next >= n && !loop) { player.show(n - 1); player.stop(); return; }
        player.show(next % n, false);
      }
      player.timer = requestAnimationFrame(step);
    };
    player.timer = requestAnimationFrame(step);
  };
  player.stop = () => {
    if (player.timer !== null) cancelAnimationFrame(player.timer);
    player.timer = null;
    button.textContent = 'Play';
    moveMarker(runId, body.frames[player.k]);
  };
  button.addEventListener('click', () => (player.timer === null ? player.play() : player.stop()));
  slider.addEventListener('input', () => { player.stop(); player.show(Number(slider.value)); });
  network.addEventListener('change', () => { opts.network = network.checked; player.show(player.k); });
  player.show(0);
  return player;
}

/** A synthetic frames body of `n` grains and `count` frames (grains.js' synthetic packing,
 * its grains moving and its plate rising), for the frame-rate test. */
function syntheticFrames(n, count) {
  const snap = syntheticSnapshot(n);
  const g = snap.grains, c = snap.contacts;
  const frames = [];
  for (let q = 0; q < count; q++) {
    const lift = 0.05 * q;
    frames.push({
      k: q, t: 0.1 * q, delta_y: lift, f: 100 + q,
      x: g.x.slice(), y: g.y.map((y, k) => (g.kind[k] === 2 ? y + lift : y)),
      vx: g.vx.map((v, k) => Math.sin(k + q) * 0.5), vy: g.vy.slice(),
      i: c.i, j: c.j, f_n: c.f_n.map((f, k) => f * (1 + 0.1 * Math.sin(k + q))),
    });
  }
  return { run_id: 0, width: snap.width, radius: g.radius, kind: g.kind, frames };
}

/** Plays synthetic frames of `n` grains in `box` as fast as the display allows for
 * `seconds` (the marker moving on the trace of the run it shows), through the player a
 * run's frames use, and resolves to {grains, contacts, frames, seconds, fps}. */
function framesFrameRate(box, n, seconds) {
  const body = syntheticFrames(n, 12);
  const trace = document.getElementById('plot-trace');
  const player = showFrames(box, body, trace ? trace.dataset.run : 0);
  return new Promise((resolve) => {
    const first = player.drawn;
    const start = performance.now();
    player.play(Infinity, true);
    setTimeout(() => {
      player.stop();
      const elapsed = (performance.now() - start) / 1000;
      const frames = player.drawn - first;
      resolve({ grains: n, contacts: body.frames[0].i.length, frames, seconds: elapsed, fps: frames / elapsed });
    }, seconds * 1000);
  });
}
