// Two orthogonal views of the arm and its workspace, drawn on canvases from the live state: top
// (x right, y up: looking down -z) and side (x right, z up: looking along +y). Both use the same
// scale, so x lines up between them. A click or drag sets the two in-plane coordinates of the
// target; the third keeps the current target's value.

import { drawnBackbone } from './kinematics.js';
import { fixed } from './format.js';

const kMargin = { left: 38, right: 8, top: 8, bottom: 20 };
const kTrailLength = 250;          // states (5 s at 50 Hz)
const kColors = {
  grid: '#e6eaf0', gridMajor: '#cfd6df', axis: '#8792a2', label: '#5d6878',
  workspace: 'rgba(88, 104, 128, 0.16)',
  tip: '#1f6feb', trail: '31, 111, 235', target: '#d1242f', nearest: '#d97706',
  fma: ['#243b6b', '#168a6a', '#6b2a7a', '#8a5a16'], joint: '#ffffff', base: '#3b4656',
};

function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

// The multiples of step in [lo, hi]: where the grid lines and tick labels go.
function ticks(lo, hi, step) {
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) out.push(v);
  return out;
}

class PlaneView {
  constructor(canvas, name, axis, hover) {
    this.canvas = canvas;
    this.name = name;              // 'top' | 'side'
    this.axis = axis;              // index of the vertical coordinate: 1 (y) or 2 (z)
    this.hover = hover;
    this.ctx = canvas.getContext('2d');
    this.cssW = 0;
    this.cssH = 0;
    this.dpr = 1;
    this.cache = null;             // workspace layer
    this.cacheKey = '';
  }

  resize() {
    const rect = this.canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(50, Math.round(rect.width));
    const h = Math.max(50, Math.round(rect.height));
    if (w === this.cssW && h === this.cssH && dpr === this.dpr) return false;
    this.cssW = w;
    this.cssH = h;
    this.dpr = dpr;
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
    return true;
  }

  plotSize() {
    return { w: this.cssW - kMargin.left - kMargin.right, h: this.cssH - kMargin.top - kMargin.bottom };
  }

  // Screen position (CSS px in the canvas) of a point in metres.
  toScreen(p) {
    const { h: hRange, v: vRange, scale } = this.frame;
    const { w, h } = this.plotSize();
    const cx = kMargin.left + w / 2;
    const cy = kMargin.top + h / 2;
    return [cx + (p[0] - (hRange[0] + hRange[1]) / 2) * scale, cy - (p[this.axis] - (vRange[0] + vRange[1]) / 2) * scale];
  }

  // (horizontal, vertical) in metres of a canvas position.
  toWorld(x, y) {
    const { h: hRange, v: vRange, scale } = this.frame;
    const { w, h } = this.plotSize();
    const cx = kMargin.left + w / 2;
    const cy = kMargin.top + h / 2;
    return [(x - cx) / scale + (hRange[0] + hRange[1]) / 2, -(y - cy) / scale + (vRange[0] + vRange[1]) / 2];
  }

  visibleRange() {
    const [h0, v1] = this.toWorld(kMargin.left, kMargin.top);
    const { w, h } = this.plotSize();
    const [h1, v0] = this.toWorld(kMargin.left + w, kMargin.top + h);
    return { h: [h0, h1], v: [v0, v1] };
  }
}

export class ArmViews {
  constructor({ top, side, hoverTop, hoverSide }, { onTarget, canControl }) {
    this.views = [new PlaneView(top, 'top', 1, hoverTop), new PlaneView(side, 'side', 2, hoverSide)];
    this.onTarget = onTarget;
    this.canControl = canControl;
    this.model = { lengthM: 0.02, links: 3, fmas: 1 };
    this.workspace = null;         // [[x, y, z], ...] m
    this.bounds = null;            // {x:[..], y:[..], z:[..]} m
    this.state = null;
    this.trail = [];
    this.nearest = null;
    this.preview = null;
    this.pathPreview = null;       // [[x, y, z], ...] m: a path not sent yet (dashed)
    this.activePath = null;        // the path the target follows now (solid)
    this.dirty = true;
    this.drag = null;
    for (const view of this.views) this.bindPointer(view);
    const observer = new ResizeObserver(() => { this.dirty = true; });
    observer.observe(top);
    observer.observe(side);
  }

  setModel(model) {
    this.model = { ...this.model, ...model };
    this.bounds = null;
    this.dirty = true;
  }

  setWorkspace(points) {
    this.workspace = Array.isArray(points) && points.length ? points : null;
    this.bounds = null;
    for (const view of this.views) view.cacheKey = '';
    this.dirty = true;
  }

  setState(state) {
    if (this.state && state.t_s < this.state.t_s) this.trail = [];  // the plant was reset
    this.state = state;
    if (Array.isArray(state.tip_m)) {
      this.trail.push(state.tip_m);
      if (this.trail.length > kTrailLength) this.trail.splice(0, this.trail.length - kTrailLength);
    }
    this.dirty = true;
  }

  clearTrail() { this.trail = []; this.dirty = true; }
  setNearest(p) { this.nearest = p; this.dirty = true; }
  setPreview(p) { this.preview = p; this.dirty = true; }
  setPathPreview(points) { this.pathPreview = points; this.dirty = true; }
  setActivePath(points) { this.activePath = points; this.dirty = true; }

  computeBounds() {
    const reach = this.model.lengthM * Math.max(1, this.model.fmas);
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    const include = (p) => {
      for (let i = 0; i < 3; ++i) {
        lo[i] = Math.min(lo[i], p[i]);
        hi[i] = Math.max(hi[i], p[i]);
      }
    };
    include([0, 0, 0]);
    include([0, reach, 0]);
    if (this.workspace) for (const p of this.workspace) include(p);
    else {
      include([-reach, 0, -reach]);
      include([reach, reach, reach]);
    }
    // A planar preset has no z extent: give the side view a band around z = 0.
    const minSpan = 0.25 * reach;
    for (let i = 0; i < 3; ++i) {
      if (hi[i] - lo[i] < minSpan) {
        const c = (hi[i] + lo[i]) / 2;
        lo[i] = c - minSpan / 2;
        hi[i] = c + minSpan / 2;
      }
      const pad = 0.06 * (hi[i] - lo[i]) + 0.02 * reach;
      lo[i] -= pad;
      hi[i] += pad;
    }
    this.bounds = { x: [lo[0], hi[0]], y: [lo[1], hi[1]], z: [lo[2], hi[2]] };
  }

  layout() {
    if (!this.bounds) this.computeBounds();
    for (const view of this.views) view.resize();
    const b = this.bounds;
    const xr = b.x[1] - b.x[0];
    let scale = Infinity;
    for (const view of this.views) {
      const { w, h } = view.plotSize();
      const vr = view.axis === 1 ? b.y[1] - b.y[0] : b.z[1] - b.z[0];
      scale = Math.min(scale, w / xr, h / vr);
    }
    for (const view of this.views) {
      view.frame = { h: b.x, v: view.axis === 1 ? b.y : b.z, scale };
    }
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    this.layout();
    const shape = this.state ? drawnBackbone(this.state, this.model.lengthM, this.model.links) : null;
    for (const view of this.views) this.drawView(view, shape);
  }

  drawView(view, shape) {
    const ctx = view.ctx;
    ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    ctx.clearRect(0, 0, view.cssW, view.cssH);
    ctx.fillStyle = '#fbfcfd';
    ctx.fillRect(0, 0, view.cssW, view.cssH);
    this.drawGrid(view);
    this.drawWorkspace(view);
    this.drawBase(view);
    this.drawTrail(view);
    if (this.activePath) this.drawPath(view, this.activePath, false);
    if (this.pathPreview) this.drawPath(view, this.pathPreview, true);
    if (shape) this.drawArm(view, shape);
    if (this.state && Array.isArray(this.state.target_m)) this.drawTarget(view, this.state.target_m, false);
    if (this.preview) this.drawTarget(view, this.preview, true);
    if (this.nearest) this.drawNearest(view, this.nearest);
    if (this.state && Array.isArray(this.state.tip_m)) this.drawTip(view, this.state.tip_m);
    this.drawAxesLabels(view);
    if (shape && !shape.consistent) this.drawNote(view, 'joint angles disagree with the tracked tip: straight line shown');
  }

  drawGrid(view) {
    const ctx = view.ctx;
    const { scale } = view.frame;
    const step = niceStep(36 / scale);
    const range = view.visibleRange();
    const { w, h } = view.plotSize();
    ctx.save();
    ctx.beginPath();
    ctx.rect(kMargin.left, kMargin.top, w, h);
    ctx.clip();
    ctx.lineWidth = 1;
    const hTicks = ticks(range.h[0], range.h[1], step);
    const vTicks = ticks(range.v[0], range.v[1], step);
    const xOf = (v) => view.toScreen([v, 0, 0])[0];
    const yOf = (v) => {
      const p = [0, 0, 0];
      p[view.axis] = v;
      return view.toScreen(p)[1];
    };
    for (const v of hTicks) {
      const x = xOf(v);
      ctx.strokeStyle = Math.abs(v) < step / 2 ? kColors.gridMajor : kColors.grid;
      ctx.beginPath();
      ctx.moveTo(Math.round(x) + 0.5, kMargin.top);
      ctx.lineTo(Math.round(x) + 0.5, kMargin.top + h);
      ctx.stroke();
    }
    for (const v of vTicks) {
      const y = yOf(v);
      ctx.strokeStyle = Math.abs(v) < step / 2 ? kColors.gridMajor : kColors.grid;
      ctx.beginPath();
      ctx.moveTo(kMargin.left, Math.round(y) + 0.5);
      ctx.lineTo(kMargin.left + w, Math.round(y) + 0.5);
      ctx.stroke();
    }
    ctx.restore();
    // tick labels in mm
    ctx.fillStyle = kColors.label;
    ctx.font = '10.5px system-ui, sans-serif';
    const digits = step * 1000 >= 1 ? 0 : 1;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    for (const v of hTicks) ctx.fillText(fixed(v * 1000, digits), xOf(v), kMargin.top + h + 4);
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (const v of vTicks) ctx.fillText(fixed(v * 1000, digits), kMargin.left - 5, yOf(v));
    ctx.strokeStyle = kColors.axis;
    ctx.strokeRect(kMargin.left + 0.5, kMargin.top + 0.5, w - 1, h - 1);
  }

  drawAxesLabels(view) {
    const ctx = view.ctx;
    const { w } = view.plotSize();
    ctx.fillStyle = kColors.label;
    ctx.font = '600 11px system-ui, sans-serif';
    ctx.textBaseline = 'top';
    ctx.textAlign = 'right';
    ctx.fillText('x (mm) →', kMargin.left + w - 4, kMargin.top + 4);
    ctx.textAlign = 'left';
    ctx.fillText(view.axis === 1 ? '↑ y (mm)' : '↑ z (mm)', kMargin.left + 4, kMargin.top + 4);
  }

  drawNote(view, text) {
    const ctx = view.ctx;
    const { h } = view.plotSize();
    ctx.font = '11px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.textBaseline = 'bottom';
    const x = kMargin.left + 4;
    const y = kMargin.top + h - 4;
    ctx.fillStyle = 'rgba(255, 255, 255, 0.85)';
    ctx.fillRect(x - 2, y - 14, ctx.measureText(text).width + 4, 15);
    ctx.fillStyle = '#7b8494';
    ctx.fillText(text, x, y);
  }

  drawWorkspace(view) {
    if (!this.workspace) return;
    const key = `${view.cssW}x${view.cssH}@${view.dpr}:${view.frame.scale}:${this.workspace.length}`;
    if (view.cacheKey !== key) {
      const layer = document.createElement('canvas');
      layer.width = view.canvas.width;
      layer.height = view.canvas.height;
      const lctx = layer.getContext('2d');
      lctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
      lctx.fillStyle = kColors.workspace;
      for (const p of this.workspace) {
        const [x, y] = view.toScreen(p);
        lctx.fillRect(x - 1.25, y - 1.25, 2.5, 2.5);
      }
      view.cache = layer;
      view.cacheKey = key;
    }
    const ctx = view.ctx;
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(view.cache, 0, 0);
    ctx.restore();
  }

  drawBase(view) {
    const ctx = view.ctx;
    const [x, y] = view.toScreen([0, 0, 0]);
    ctx.fillStyle = kColors.base;
    if (view.axis === 1) {
      // top view: the mount is a plate across x at y = 0, the arm leaves it upwards on screen
      ctx.fillRect(x - 12, y, 24, 5);
    } else {
      // side view: looking along the arm, the mount is a disc around the origin
      ctx.beginPath();
      ctx.arc(x, y, 6, 0, 2 * Math.PI);
      ctx.fill();
    }
  }

  drawTrail(view) {
    const n = this.trail.length;
    if (n < 2) return;
    const ctx = view.ctx;
    ctx.lineWidth = 1.5;
    let prev = view.toScreen(this.trail[0]);
    for (let i = 1; i < n; ++i) {
      const cur = view.toScreen(this.trail[i]);
      ctx.strokeStyle = `rgba(${kColors.trail}, ${(0.05 + 0.6 * (i / n)).toFixed(3)})`;
      ctx.beginPath();
      ctx.moveTo(prev[0], prev[1]);
      ctx.lineTo(cur[0], cur[1]);
      ctx.stroke();
      prev = cur;
    }
  }

  drawArm(view, shape) {
    const ctx = view.ctx;
    ctx.lineCap = 'round';
    ctx.lineJoin = 'round';
    shape.fmas.forEach((points, j) => {
      ctx.strokeStyle = shape.consistent ? kColors.fma[j % kColors.fma.length] : '#7b8494';
      ctx.lineWidth = 6;
      ctx.setLineDash(shape.consistent ? [] : [6, 4]);
      this.strokePolyline(view, points);
      ctx.setLineDash([]);
      for (const p of points.slice(1, -1)) {
        const [x, y] = view.toScreen(p);
        ctx.fillStyle = kColors.joint;
        ctx.beginPath();
        ctx.arc(x, y, 2, 0, 2 * Math.PI);
        ctx.fill();
      }
    });
  }

  // One open line through points (model metres) in the view's current stroke style.
  strokePolyline(view, points) {
    const ctx = view.ctx;
    ctx.beginPath();
    points.forEach((p, i) => {
      const [x, y] = view.toScreen(p);
      if (i === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    });
    ctx.stroke();
  }

  drawTip(view, p) {
    const ctx = view.ctx;
    const [x, y] = view.toScreen(p);
    ctx.fillStyle = kColors.tip;
    ctx.strokeStyle = '#ffffff';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(x, y, 5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }

  drawTarget(view, p, pending) {
    const ctx = view.ctx;
    const [x, y] = view.toScreen(p);
    ctx.strokeStyle = kColors.target;
    ctx.lineWidth = 2;
    ctx.setLineDash(pending ? [3, 3] : []);
    ctx.beginPath();
    ctx.arc(x, y, 8, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.setLineDash([]);
    if (!pending) {
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(x - 13, y); ctx.lineTo(x - 4, y);
      ctx.moveTo(x + 4, y); ctx.lineTo(x + 13, y);
      ctx.moveTo(x, y - 13); ctx.lineTo(x, y - 4);
      ctx.moveTo(x, y + 4); ctx.lineTo(x, y + 13);
      ctx.stroke();
    }
  }

  drawPath(view, points, pending) {
    if (!points.length) return;
    const ctx = view.ctx;
    ctx.strokeStyle = kColors.target;
    ctx.lineWidth = pending ? 1.5 : 1;
    ctx.setLineDash(pending ? [5, 4] : []);
    ctx.globalAlpha = pending ? 1 : 0.6;
    this.strokePolyline(view, points);
    ctx.setLineDash([]);
    ctx.globalAlpha = 1;
  }

  drawNearest(view, p) {
    const ctx = view.ctx;
    const [x, y] = view.toScreen(p);
    ctx.strokeStyle = kColors.nearest;
    ctx.fillStyle = 'rgba(217, 119, 6, 0.15)';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, y - 8); ctx.lineTo(x + 8, y); ctx.lineTo(x, y + 8); ctx.lineTo(x - 8, y);
    ctx.closePath();
    ctx.fill();
    ctx.stroke();
    ctx.fillStyle = kColors.nearest;
    ctx.font = '600 11px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.textBaseline = 'middle';
    ctx.fillText('nearest', x + 11, y);
  }

  // --- input

  // (horizontal, vertical) in metres under a pointer event.
  worldAt(view, event) {
    const rect = view.canvas.getBoundingClientRect();
    return view.toWorld(event.clientX - rect.left, event.clientY - rect.top);
  }

  pointFor(view, event) {
    const [hv, vv] = this.worldAt(view, event);
    const base = this.drag ? this.drag.base : (this.state && this.state.target_m) || [0, 0, 0];
    const p = [...base];
    p[0] = hv;
    p[view.axis] = vv;
    return p;
  }

  bindPointer(view) {
    const canvas = view.canvas;
    canvas.addEventListener('pointerdown', (event) => {
      if (event.button !== 0 || !view.frame) return;
      if (!this.canControl()) {
        this.onTarget(null, 'refused');
        return;
      }
      canvas.setPointerCapture(event.pointerId);
      this.drag = { view, base: [...((this.state && this.state.target_m) || [0, 0, 0])] };
      this.onTarget(this.pointFor(view, event), 'start');
    });
    canvas.addEventListener('pointermove', (event) => {
      if (view.frame) {
        const [hv, vv] = this.worldAt(view, event);
        view.hover.textContent = `x ${fixed(hv * 1000, 2)}  ${view.axis === 1 ? 'y' : 'z'} ${fixed(vv * 1000, 2)} mm`;
      }
      if (this.drag && this.drag.view === view) this.onTarget(this.pointFor(view, event), 'move');
    });
    const end = (event) => {
      if (!this.drag || this.drag.view !== view) return;
      const p = this.pointFor(view, event);
      this.drag = null;
      this.onTarget(p, 'end');
    };
    canvas.addEventListener('pointerup', end);
    canvas.addEventListener('pointercancel', () => { this.drag = null; this.setPreview(null); });
    canvas.addEventListener('pointerleave', () => { view.hover.textContent = ''; });
  }

  setReadonly(readonly) {
    for (const view of this.views) view.canvas.classList.toggle('readonly', readonly);
  }

  // Where a point is drawn, in page (client) coordinates: what a test clicks.
  clientPoint(name, p) {
    this.layout();
    const view = this.views.find((v) => v.name === name);
    const rect = view.canvas.getBoundingClientRect();
    const [x, y] = view.toScreen(p);
    return { x: rect.left + x, y: rect.top + y };
  }

  // The world coordinates (in-plane pair, m) that a canvas rectangle shows: for tests.
  visible(name) {
    this.layout();
    return this.views.find((v) => v.name === name).visibleRange();
  }
}
