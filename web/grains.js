// A run's grains at its peak (GET /api/runs/{id}/snapshot) drawn to scale on a <canvas>:
// the disks (free grains coloured by speed, the floor and the plate in colours of their
// own), the contact force network (a line between the centres of each loaded contact, its
// width proportional to the normal force) and an HTML legend with units. Loaded by
// sweep.js the first time a user asks for the grains of a run, so that no other view pays
// for it. Every frame is drawn from the snapshot's columns straight into the canvas'
// pixels, which is what keeps 15,000 grains above 30 frames a second without a GPU.
'use strict';

/** The speed colour map (viridis, 10 stops), from 0 to the scale's top. */
const GRAIN_MAP = [[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
  [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37]];
/** Colours of the free grains' speeds (a lookup table over [0, vmax]). */
const SPEED_LEVELS = 256;
const FLOOR_RGB = [154, 163, 178];
const PLATE_RGB = [200, 66, 59];
const NETWORK_RGB = [20, 20, 20];
/** The widest force line, for the largest normal force, as a fraction of the mean diameter. */
const WIDEST_LINE = 0.6;

/** A colour as a pixel of a Uint32Array over ImageData (little-endian: A B G R). */
function pixel([r, g, b]) {
  return ((255 << 24) | (b << 16) | (g << 8) | r) >>> 0;
}

/** [r, g, b] of the colour map at `f` in [0, 1]. */
function mapColour(f) {
  const x = Math.min(Math.max(f, 0), 1) * (GRAIN_MAP.length - 1);
  const k = Math.min(Math.floor(x), GRAIN_MAP.length - 2);
  const t = x - k;
  return GRAIN_MAP[k].map((c, j) => Math.round(c + (GRAIN_MAP[k + 1][j] - c) * t));
}

/** The pixel of each speed level: the map at the level's centre. */
const SPEED_LUT = new Uint32Array(SPEED_LEVELS).map((_, k) => pixel(mapColour((k + 0.5) / SPEED_LEVELS)));

/** The largest of a column (0 for none). */
function maxOf(xs) {
  let m = 0;
  for (let k = 0; k < xs.length; k++) if (xs[k] > m) m = xs[k];
  return m;
}

/** A round number at or above x (1, 2 or 5 times a power of ten): the top of a scale. */
function niceCeil(x) {
  if (!(x > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(x));
  for (const m of [1, 2, 5, 10]) if (m * p >= x * (1 - 1e-9)) return m * p;
  return 10 * p;
}

/** Sizes `canvas` to draw `view` across `box`'s content width (less its padding and the
 * canvas' border), no taller than 80 % of the window: a narrow domain is drawn narrower,
 * never stretched. A new bitmap only when the size changed (a resize clears it). Shared by
 * the peak's view and the frames player (frames.js). */
function fitCanvas(canvas, box, view) {
  const style = getComputedStyle(box);
  const inner = box.clientWidth - parseFloat(style.paddingLeft) - parseFloat(style.paddingRight) - 2;
  const heightOverWidth = (view.y1 - view.y0) / view.width;
  const tallest = Math.max(240, 0.8 * window.innerHeight);
  const cssWidth = Math.max(200, Math.floor(Math.min(inner, tallest / heightOverWidth)));
  const ratio = window.devicePixelRatio || 1;
  const w = Math.round(cssWidth * ratio), h = Math.round(cssWidth * heightOverWidth * ratio);
  if (canvas.width !== w || canvas.height !== h) {
    canvas.style.width = `${cssWidth}px`;
    canvas.style.height = `${cssWidth * heightOverWidth}px`;
    canvas.width = w;
    canvas.height = h;
  }
}

/** The view of a snapshot: its extent in d, [x0, x1] = [0, L] and [y0, y1] from the lowest
 * to the highest grain edge, and the scales of its colours and lines. */
function grainsView(snap) {
  const g = snap.grains;
  let y0 = Infinity, y1 = -Infinity, rsum = 0;
  for (let k = 0; k < g.x.length; k++) {
    y0 = Math.min(y0, g.y[k] - g.radius[k]);
    y1 = Math.max(y1, g.y[k] + g.radius[k]);
    rsum += g.radius[k];
  }
  const speeds = new Float64Array(g.x.length);
  for (let k = 0; k < g.x.length; k++) speeds[k] = g.kind[k] === 0 ? Math.hypot(g.vx[k], g.vy[k]) : 0;
  return {
    width: snap.width, y0, y1, meanRadius: g.x.length ? rsum / g.x.length : 0.5,
    vmax: niceCeil(maxOf(speeds)), fmax: maxOf(snap.contacts.f_n),
  };
}

/** Fills the pixels of row `y` from x = a to b (pixel centres inside, clipped) with `colour`. */
function span(buf, w, y, a, b, colour) {
  const x0 = Math.max(0, Math.ceil(a - 0.5)), x1 = Math.min(w - 1, Math.floor(b - 0.5));
  // A plain loop: most spans are a few pixels, for which a call of fill costs more.
  for (let q = y * w + x0, end = y * w + x1; q <= end; q++) buf[q] = colour;
}

/** A disk of centre (cx, cy) and radius r [px]: every pixel whose centre lies inside. */
function fillDisk(buf, w, h, cx, cy, r, colour) {
  const y0 = Math.max(0, Math.ceil(cy - r - 0.5)), y1 = Math.min(h - 1, Math.floor(cy + r - 0.5));
  for (let y = y0; y <= y1; y++) {
    const dy = y + 0.5 - cy;
    const half = Math.sqrt(Math.max(0, r * r - dy * dy));
    span(buf, w, y, cx - half, cx + half, colour);
  }
}

/** The corners of the line being drawn (x0, y0, ... x3, y3), kept to allocate nothing. */
const CORNERS = new Float64Array(8);

/** Blends pixel `q` of `buf` towards `rgb` by `alpha` (0 to 1). */
function blend(buf, q, R, G, B, alpha) {
  const p = buf[q];
  const r = p & 255, g = (p >>> 8) & 255, b = (p >>> 16) & 255;
  buf[q] = ((255 << 24) | (((b + (B - b) * alpha + 0.5) | 0) << 16)
    | (((g + (G - g) * alpha + 0.5) | 0) << 8) | ((r + (R - r) * alpha + 0.5) | 0)) >>> 0;
}

/** A line from (ax, ay) to (bx, by) of `width` [px] in colour (R, G, B). Below 1.5 px, one pixel per
 * step along its longer axis, blended at the width's fraction below 1 px so that its ink
 * stays proportional to its width; wider, every pixel whose centre lies in its rectangle.
 * It runs 30,000 times a frame: scalars only. */
function strokeLine(buf, w, h, ax, ay, bx, by, width, R, G, B) {
  const dx = bx - ax, dy = by - ay;
  const len = Math.sqrt(dx * dx + dy * dy);
  if (len === 0) return;
  if (width < 1.5) {
    const alpha = Math.min(1, width);
    const steps = Math.ceil(Math.max(Math.abs(dx), Math.abs(dy)));
    const sx = dx / steps, sy = dy / steps;
    let x = ax, y = ay;
    for (let t = 0; t <= steps; t++, x += sx, y += sy) {
      if (x >= 0 && x < w && y >= 0 && y < h) blend(buf, (y | 0) * w + (x | 0), R, G, B, alpha);
    }
    return;
  }
  // The rectangle's corners: the segment moved by ±n, n its normal of length width / 2.
  const nx = -dy / len * width / 2, ny = dx / len * width / 2;
  const c = CORNERS;
  c[0] = ax + nx; c[1] = ay + ny; c[2] = bx + nx; c[3] = by + ny;
  c[4] = bx - nx; c[5] = by - ny; c[6] = ax - nx; c[7] = ay - ny;
  const top = Math.max(0, Math.ceil(Math.min(c[1], c[3], c[5], c[7]) - 0.5));
  const bottom = Math.min(h - 1, Math.floor(Math.max(c[1], c[3], c[5], c[7]) - 0.5));
  const solid = pixel([R, G, B]);
  for (let y = top; y <= bottom; y++) {
    const yc = y + 0.5;
    let lo = Infinity, hi = -Infinity;
    // The rectangle is convex: its row is the span between its edges' crossings (a
    // horizontal edge needs none: its neighbours cross at its ends).
    for (let e = 0; e < 8; e += 2) {
      const f = e === 6 ? 0 : e + 2;
      const xa = c[e], ya = c[e + 1], xb = c[f], yb = c[f + 1];
      if (ya !== yb && ((ya <= yc && yb >= yc) || (yb <= yc && ya >= yc))) {
        const x = xa + (yc - ya) / (yb - ya) * (xb - xa);
        if (x < lo) lo = x;
        if (x > hi) hi = x;
      }
    }
    if (lo <= hi) span(buf, w, y, lo, hi, solid);
  }
}

/** Draws `snap` on `canvas` (whose size in pixels is already set, its aspect the view's):
 * to scale, x to the right and y up, with the periodic images of the grains that cross
 * x = 0 or x = L. `opts.network` draws the force network over the grains. Every pixel is
 * set here, in one ImageData put on the canvas at the end: the browser's own path
 * rasteriser, without a GPU, takes about 250 ms for 15,000 disks and 30,000 lines, this
 * a few. Returns what it drew. */
function drawGrains(canvas, snap, view, opts) {
  const ctx = canvas.getContext('2d');
  const g = snap.grains, c = snap.contacts;
  const n = g.x.length, L = view.width;
  const w = canvas.width, h = canvas.height;
  const s = w / L;
  if (!view.image || view.image.width !== w || view.image.height !== h) view.image = ctx.createImageData(w, h);
  const buf = new Uint32Array(view.image.data.buffer);
  buf.fill(0xffffffff);
  const floor = pixel(FLOOR_RGB), plate = pixel(PLATE_RGB);
  for (let k = 0; k < n; k++) {
    let colour;
    if (g.kind[k] === 1) colour = floor;
    else if (g.kind[k] === 2) colour = plate;
    else {
      const speed = Math.sqrt(g.vx[k] * g.vx[k] + g.vy[k] * g.vy[k]);
      colour = SPEED_LUT[Math.min(SPEED_LEVELS - 1, Math.floor(speed / view.vmax * SPEED_LEVELS))];
    }
    const x = g.x[k] * s, y = (view.y1 - g.y[k]) * s, r = g.radius[k] * s;
    fillDisk(buf, w, h, x, y, r, colour);
    // A grain across a periodic edge shows on both sides.
    if (g.x[k] < g.radius[k]) fillDisk(buf, w, h, x + L * s, y, r, colour);
    else if (g.x[k] > L - g.radius[k]) fillDisk(buf, w, h, x - L * s, y, r, colour);
  }
  let lines = 0;
  if (opts.network && view.fmax > 0) {
    // Width proportional to f_n: the largest force gets WIDEST_LINE of a mean diameter.
    const perForce = WIDEST_LINE * 2 * view.meanRadius * s / view.fmax;
    const [R, G, B] = NETWORK_RGB;
    for (let k = 0; k < c.i.length; k++) {
      if (!(c.f_n[k] > 0)) continue;
      const i = c.i[k], j = c.j[k];
      let dx = g.x[j] - g.x[i];
      // A contact across the periodic edge: each half drawn from its own grain.
      const wrap = dx > L / 2 ? -L : (dx < -L / 2 ? L : 0);
      dx += wrap;
      const width = c.f_n[k] * perForce;
      const yi = (view.y1 - g.y[i]) * s, yj = (view.y1 - g.y[j]) * s;
      strokeLine(buf, w, h, g.x[i] * s, yi, (g.x[i] + dx) * s, yj, width, R, G, B);
      if (wrap) strokeLine(buf, w, h, g.x[j] * s, yj, (g.x[j] - dx) * s, yi, width, R, G, B);
      lines++;
    }
    view.perForce = perForce;
  }
  ctx.putImageData(view.image, 0, 0);
  return { grains: n, lines, scale: s };
}

/** The legend: the speed scale as a gradient with its ends and unit, the floor and plate
 * swatches, and a force line of the largest normal force with its value. */
function grainsLegend(view, opts) {
  const stops = GRAIN_MAP.map((c, k) => `rgb(${c.join(',')}) ${(100 * k / (GRAIN_MAP.length - 1)).toFixed(0)}%`).join(', ');
  const swatch = (rgb) => el('span', { class: 'swatch', style: `background:rgb(${rgb.join(',')})` });
  // The sample line at the canvas' scale (CSS pixels): the largest force's width, or, when
  // that is more than 24 px, the force whose line is 24 px wide.
  const ratio = window.devicePixelRatio || 1;
  const widest = view.perForce ? view.fmax * view.perForce / ratio : 0;
  const sampleWidth = Math.min(widest, 24);
  const sampleForce = widest > 0 ? view.fmax * sampleWidth / widest : 0;
  return el('div', { class: 'grains-legend', id: 'grains-legend' },
    el('span', { 'data-legend': 'speed' }, 'speed |v| of free grains [√(g d)]: ', el('span', {}, '0'),
      el('span', { class: 'gradient', style: `background:linear-gradient(to right, ${stops})` }),
      el('span', { 'data-vmax': view.vmax }, fmt(view.vmax))),
    el('span', { 'data-legend': 'floor' }, swatch(FLOOR_RGB), ' floor'),
    el('span', { 'data-legend': 'plate' }, swatch(PLATE_RGB), ' plate'),
    opts.network && view.fmax > 0
      ? el('span', { 'data-legend': 'force' }, 'contact normal force: line width ∝ f_n, ',
        el('span', { class: 'force-line', style: `height:${Math.max(1, sampleWidth).toFixed(1)}px` }),
        ` f_n = ${fmt(sampleForce, 3)} mg (largest ${fmt(view.fmax, 3)} mg)`)
      : null);
}

/** Shows the grains of `snap` (a run's snapshot) in `box`: the canvas to scale across the
 * box's width, the legend, and a switch for the force network. */
function showGrains(box, snap, runId) {
  const view = grainsView(snap);
  const opts = { network: true };
  const canvas = el('canvas', { id: 'grains-canvas', 'aria-label': `grains of run ${runId} at t_peak` });
  const network = el('input', { type: 'checkbox', id: 'grains-network', checked: true });
  const legendBox = el('div', {});
  const head = el('p', { class: 'muted' },
    `Run ${runId} at t = ${fmt(snap.t)} t_g (δ_y = ${fmt(snap.delta_y)} d, F = ${fmt(snap.f)} mg): `
    + `${snap.grains.x.length} grains, ${snap.contacts.i.length} loaded contacts, to scale (L = ${fmt(snap.width)} d).`);
  box.replaceChildren(el('h3', {}, 'Grains at the peak'), head,
    el('label', { class: 'check' }, network, ' force network'), legendBox, canvas);
  const redraw = () => {
    fitCanvas(canvas, box, view);
    const drawn = drawGrains(canvas, snap, view, opts);
    const legendKey = `${opts.network}|${canvas.width}`;
    if (legendBox.dataset.key !== legendKey) {
      legendBox.dataset.key = legendKey;
      legendBox.replaceChildren(grainsLegend(view, opts));
    }
    canvas.dataset.grains = String(drawn.grains);
    canvas.dataset.lines = String(drawn.lines);
    canvas.dataset.scale = String(drawn.scale);
    canvas.dataset.y1 = String(view.y1);
    canvas.dataset.vmax = String(view.vmax);
    box.dataset.run = String(runId);
  };
  network.addEventListener('change', () => { opts.network = network.checked; redraw(); });
  redraw();
  return redraw;
}

/** A synthetic snapshot of `n` grains: a triangular packing of unit-ish disks in a
 * periodic domain 4 times as wide as deep, a floor row, a plate of 10 grains in the middle,
 * every neighbour pair in contact with a force and the grains moving; for the frame-rate
 * test. */
function syntheticSnapshot(n) {
  const cols = Math.round(Math.sqrt(4 * n / 0.866));
  const rows = Math.ceil(n / cols);
  const g = { x: [], y: [], radius: [], vx: [], vy: [], spin: [], kind: [] };
  const c = { i: [], j: [], f_n: [], f_t: [] };
  for (let r = 0; r < rows; r++) {
    for (let q = 0; q < cols && g.x.length < n; q++) {
      const k = g.x.length;
      g.x.push(q + (r % 2) * 0.5);
      g.y.push(r * 0.866);
      g.radius.push(0.5 - 0.1 * ((k * 7919) % 13) / 13);
      const plate = r === Math.floor(rows / 2) && Math.abs(q - cols / 2) < 5;
      g.kind.push(r === 0 ? 1 : (plate ? 2 : 0));
      g.vx.push(Math.sin(k) * 0.5);
      g.vy.push(Math.cos(0.7 * k) * (r / rows));
      g.spin.push(0);
      if (q > 0) { c.i.push(k - 1); c.j.push(k); c.f_n.push(1 + (k % 17)); c.f_t.push(0); }
      if (r > 0) { c.i.push(k - cols); c.j.push(k); c.f_n.push(1 + ((k * 3) % 23)); c.f_t.push(0); }
    }
  }
  return { t: 1, delta_y: 0.5, f: 100, width: cols, grains: g, contacts: c };
}

/** Draws a synthetic snapshot of `n` grains in `box` once per animation frame for
 * `seconds`, each frame a full draw from the columns (bins, paths, strokes; the speeds
 * changed every frame, as an animation would), and resolves to {grains, contacts, frames,
 * seconds, fps}. */
function grainsFrameRate(box, n, seconds) {
  const snap = syntheticSnapshot(n);
  const redraw = showGrains(box, snap, 0);
  const g = snap.grains;
  return new Promise((resolve) => {
    let frames = 0;
    let start = null;
    const step = (now) => {
      if (start === null) start = now;
      const elapsed = (now - start) / 1000;
      if (elapsed >= seconds) {
        resolve({ grains: g.x.length, contacts: snap.contacts.i.length, frames, seconds: elapsed, fps: frames / elapsed });
        return;
      }
      for (let k = 0; k < g.x.length; k++) g.vx[k] = Math.sin(k + frames * 0.1) * 0.5;
      redraw();
      frames++;
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  });
}
