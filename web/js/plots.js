// Live plots (uPlot) of the state stream over a sliding window of simulated time: tip against
// target per axis, u, chamber pressures, theta against theta_hat, and delta_hat. Data keeps
// arriving while the plots are paused; the window length only changes what is shown (the last
// kKeepS seconds are kept).

import uPlot from '../node_modules/uplot/dist/uPlot.esm.js';
import { el, fixed } from './format.js';

const kKeepS = 130;               // longest window (120 s) plus a margin
const kHeaderPeriodMs = 200;      // the numbers in the plot headers refresh at 5 Hz: readable
const kFmaHue = [
  ['#1f6feb', '#d1242f', '#1a7f37'],   // FMA 1: chambers 1, 2, 3
  ['#6f42c1', '#bf5b04', '#0a7d8c'],   // FMA 2
];
const kFmaColor = ['#243b6b', '#168a6a'];

// theta measured, projected on the bending plane of the estimate: what the law (15) acts on,
// and comparable with a signed theta_hat (fma-2's distal FMA bends both ways).
function projectedTheta(segment) {
  const d = (segment.phi_rad || 0) - (segment.phi_hat_rad || 0);
  return segment.theta_rad * Math.cos(d);
}

function plotDefs(fmas, uUnit, hasPressures) {
  const defs = [];
  ['x', 'y', 'z'].forEach((axis, i) => {
    defs.push({
      id: axis, title: `tip ${axis}`, unit: 'mm', wide: true, digits: 2,
      series: [
        { label: axis, color: '#1f6feb', width: 1.6, get: (s) => s.tip_m[i] * 1000 },
        { label: `${axis}*`, color: '#d1242f', width: 1.4, dash: [6, 3], get: (s) => s.target_m[i] * 1000 },
      ],
    });
  });
  const perFma = (fn) => Array.from({ length: fmas }, (_, j) => fn(j)).flat();
  defs.push({
    id: 'u', title: 'u', unit: uUnit, digits: 1,
    series: perFma((j) => [{ label: `u${j + 1}`, color: kFmaColor[j % 2], width: 1.5, get: (s) => s.segments[j]?.u }]),
  });
  defs.push({
    id: 'p', title: 'pressures', unit: 'kPa', digits: 0, compact: true, empty: hasPressures ? '' : 'no pressure regulators in this preset',
    series: hasPressures ? perFma((j) => [0, 1, 2].map((k) => ({
      label: `p${j + 1}${k + 1}`, color: kFmaHue[j % 2][k], width: 1.2, dash: j ? [4, 2] : undefined,
      get: (s) => s.segments[j]?.pressure_kpa?.[k],
    }))) : [],
  });
  defs.push({
    id: 'theta', title: 'θ, θ̂', unit: 'rad', digits: 2,
    series: perFma((j) => [
      { label: `θ${j + 1}`, color: kFmaColor[j % 2], width: 1.5, get: (s) => (s.segments[j] ? projectedTheta(s.segments[j]) : null) },
      { label: `θ̂${j + 1}`, color: kFmaColor[j % 2], width: 1.3, dash: [5, 3], get: (s) => s.segments[j]?.theta_hat_rad },
    ]),
  });
  defs.push({
    id: 'delta', title: 'δ̂', unit: uUnit, digits: 1,
    series: perFma((j) => [{ label: `δ̂${j + 1}`, color: kFmaColor[j % 2], width: 1.5, get: (s) => s.segments[j]?.delta_hat }]),
  });
  return defs;
}

function lowerBound(array, value) {
  let lo = 0;
  let hi = array.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (array[mid] < value) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

export class LivePlots {
  constructor(container, status) {
    this.container = container;
    this.status = status;           // element for "paused" / point counts
    this.windowS = 10;
    this.paused = false;
    this.plots = [];
    this.t = [];
    this.dirty = false;
    this.key = '';
    this.lastHeader = 0;
    this.latest = null;
    this.frozenAt = null;
    this.marks = [];                // plan steps: { t, label } in plant time, drawn as vertical lines
  }

  // A plan step applied at plant time t: a vertical line on every plot.
  mark(t, label) {
    if (!Number.isFinite(t)) return;
    this.marks.push({ t, label });
    if (this.marks.length > 300) this.marks.shift();
    this.container.dataset.marks = String(this.marks.length);
    this.dirty = true;
  }

  drawMarks(u) {
    if (!this.marks.length) return;
    const { ctx } = u;
    const { left, top, width, height } = u.bbox;
    ctx.save();
    ctx.strokeStyle = '#8250df';
    ctx.fillStyle = '#8250df';
    ctx.lineWidth = Math.max(1, devicePixelRatio);
    ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
    ctx.font = `${10 * devicePixelRatio}px system-ui, sans-serif`;
    for (const m of this.marks) {
      const x = u.valToPos(m.t, 'x', true);
      if (!(x >= left && x <= left + width)) continue;
      ctx.beginPath();
      ctx.moveTo(x, top);
      ctx.lineTo(x, top + height);
      ctx.stroke();
      if (m.label) ctx.fillText(m.label, x + 2 * devicePixelRatio, top + 10 * devicePixelRatio);
    }
    ctx.restore();
  }

  // (Re)builds the plots for a preset; keeps the data if nothing changed.
  configure({ fmas, uUnit, hasPressures }) {
    const key = `${fmas}|${uUnit}|${hasPressures}`;
    if (key === this.key) return;
    this.key = key;
    for (const p of this.plots) p.plot?.destroy();
    this.container.replaceChildren();
    this.plots = [];
    this.t = [];
    for (const def of plotDefs(fmas, uUnit, hasPressures)) {
      const vals = el('span', { class: 'plot-vals' });
      const body = el('div', { class: 'plot-body' });
      const box = el('div', { class: `plot${def.wide ? ' wide' : ''}`, 'data-plot': def.id },
        el('div', { class: 'plot-head' }, el('span', { class: 'plot-title', text: `${def.title} (${def.unit})` }), vals),
        body);
      this.container.append(box);
      const entry = { def, box, body, vals, cols: def.series.map(() => []), plot: null, valueSpans: [] };
      for (const s of def.series) {
        const span = el('span');
        span.style.color = s.color;  // CSSOM, not a style attribute: the page's CSP refuses inline styles
        vals.append(span);
        entry.valueSpans.push(span);
      }
      if (def.series.length === 0) {
        body.append(el('div', { class: 'note', text: def.empty }));
      } else {
        entry.plot = this.makePlot(entry);
        new ResizeObserver(() => this.fit(entry)).observe(body);
      }
      this.plots.push(entry);
    }
  }

  makePlot(entry) {
    const { def } = entry;
    const opts = {
      width: Math.max(100, entry.body.clientWidth),
      height: Math.max(40, entry.body.clientHeight),
      legend: { show: false },
      cursor: { drag: { x: false, y: false }, points: { show: false } },
      scales: {
        x: { time: false, range: () => this.xRange() },
        y: { range: (u, min, max) => this.yRange(min, max, def) },
      },
      axes: [this.axis({ size: 18, space: 60, gap: 2 }), this.axis({ size: 44, space: 22, gap: 3 })],
      series: [{}, ...def.series.map((s) => ({ label: s.label, stroke: s.color, width: s.width || 1.5, dash: s.dash, points: { show: false }, spanGaps: false }))],
      hooks: { draw: [(u) => this.drawMarks(u)] },
    };
    return new uPlot(opts, [[], ...def.series.map(() => [])], entry.body);
  }

  // One uPlot axis (x or y): its size, tick spacing and label gap in px.
  axis({ size, space, gap }) {
    return {
      stroke: '#5d6878', font: '10.5px system-ui, sans-serif', size, space, gap,
      grid: { stroke: '#edf0f4', width: 1 }, ticks: { stroke: '#d5dbe3', width: 1, size: 3 },
      values: (u, splits) => splits.map((v) => fixed(v, this.axisDigits(splits))),
    };
  }

  axisDigits(splits) {
    if (splits.length < 2) return 2;
    const step = Math.abs(splits[1] - splits[0]);
    if (!Number.isFinite(step) || step === 0) return 2;
    return Math.max(0, Math.min(4, -Math.floor(Math.log10(step) + 1e-9)));
  }

  xRange() {
    const t1 = this.paused && this.frozenAt !== null ? this.frozenAt : this.t.length ? this.t[this.t.length - 1] : 0;
    return [Math.max(0, t1 - this.windowS), Math.max(this.windowS, t1)];
  }

  // At least a visible span, so a flat signal (a held target, a resting arm) is not drawn as noise.
  yRange(min, max, def) {
    if (!Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
    const minSpan = def.unit === 'mm' ? 1 : def.unit === 'rad' ? 0.05 : 2;
    let lo = min;
    let hi = max;
    if (hi - lo < minSpan) {
      const c = (hi + lo) / 2;
      lo = c - minSpan / 2;
      hi = c + minSpan / 2;
    }
    const pad = 0.08 * (hi - lo);
    return [lo - pad, hi + pad];
  }

  fit(entry) {
    if (!entry.plot) return;
    const w = Math.floor(entry.body.clientWidth);
    const h = Math.floor(entry.body.clientHeight);
    if (w > 20 && h > 20 && (w !== entry.plot.width || h !== entry.plot.height)) entry.plot.setSize({ width: w, height: h });
  }

  clear() {
    this.t = [];
    if (this.paused) this.frozenAt = 0;
    for (const p of this.plots) p.cols = p.def.series.map(() => []);
    this.dirty = true;
  }

  push(state) {
    const t = state.t_s;
    if (!Number.isFinite(t)) return;
    if (this.t.length && t < this.t[this.t.length - 1]) {
      this.clear();  // plant reset (trial start) or new server
      // A plan's first step may have come before this first state of the new run.
      this.marks = this.marks.filter((m) => m.t <= t);
      this.container.dataset.marks = String(this.marks.length);
    }
    this.t.push(t);
    for (const p of this.plots) {
      p.def.series.forEach((s, i) => {
        let v = null;
        try { v = s.get(state); } catch { v = null; }
        p.cols[i].push(Number.isFinite(v) ? v : null);
      });
    }
    this.latest = state;
    if (this.t.length > 2000 && this.t[0] < t - kKeepS) {
      const cut = lowerBound(this.t, t - kKeepS);
      this.t.splice(0, cut);
      for (const p of this.plots) for (const c of p.cols) c.splice(0, cut);
    }
    this.dirty = true;
  }

  setWindow(seconds) {
    this.windowS = seconds;
    this.dirty = true;
    this.render(true);
  }

  setPaused(paused) {
    this.paused = paused;
    this.frozenAt = paused && this.t.length ? this.t[this.t.length - 1] : null;
    this.dirty = true;
    this.render(true);
  }

  render(force = false) {
    const now = performance.now();
    if (this.latest && (force || now - this.lastHeader > kHeaderPeriodMs) && !this.paused) {
      this.lastHeader = now;
      for (const p of this.plots) {
        p.def.series.forEach((s, i) => {
          const col = p.cols[i];
          const v = col.length ? col[col.length - 1] : null;
          p.valueSpans[i].textContent = p.def.compact ? s.label : `${s.label} ${v === null ? '—' : fixed(v, p.def.digits)}`;
        });
      }
    }
    if (!this.dirty || (this.paused && !force)) return;
    this.dirty = false;
    const [x0] = this.xRange();
    const i0 = Math.max(0, lowerBound(this.t, x0) - 1);
    const t = this.t.slice(i0);
    for (const p of this.plots) {
      if (!p.plot) continue;
      p.plot.setData([t, ...p.cols.map((c) => c.slice(i0))]);
    }
    if (this.status) {
      this.status.textContent = this.paused ? 'paused — data keeps arriving' : `${t.length} points shown`;
    }
  }
}
