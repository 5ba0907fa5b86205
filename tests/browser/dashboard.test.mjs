// The dashboard in headless Chromium against a real `softarm serve` (simulated fma-2, time ×4):
// what a researcher does in a session, checked on screen and through the API. Screenshots of
// the main states go to SOFTARM_ARTEFACTS.

import { after, before, describe, it } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { chromium } from 'playwright-core';

import { backbone } from '../../web/js/kinematics.js';
import { apiClient, chromiumPath, dist, env, newToken, requireEnv, shot, startServer, stopServer, until } from './support.mjs';

const kSampleColumns = ['seq', 't_s', 'mode', 'estimator', 'tip_x_m', 'tip_y_m', 'tip_z_m', 'target_x_m', 'target_y_m', 'target_z_m',
  'theta1_rad', 'phi1_rad', 'theta_hat1_rad', 'phi_hat1_rad', 'u1', 'delta_hat1', 'p11_kpa', 'p12_kpa', 'p13_kpa',
  'theta2_rad', 'phi2_rad', 'theta_hat2_rad', 'phi_hat2_rad', 'u2', 'delta_hat2', 'p21_kpa', 'p22_kpa', 'p23_kpa'];

let server;
let browser;
let context;
let page;
let pageLog;
let api;
let token;
let tmp;
let db;
const pageErrors = [];
const cspViolations = [];  // the server's Content-Security-Policy refused something the page did

// A tip of the model inside its joint box (fma-2: FMA 2 bends in FMA 1's plane), so reachable.
function modelTip(theta1, phi1, theta2, config) {
  const fmas = backbone([{ theta_rad: theta1, phi_rad: phi1 }, { theta_rad: theta2, phi_rad: 0 }], config.model.length_m, config.model.n);
  return fmas.at(-1).at(-1);
}

async function clientPoint(p, view, point) {
  return p.evaluate(([name, q]) => window.softarm.views.clientPoint(name, q), [view, point]);
}

// Every WebSocket frame and HTTP request a page sends, in order (attached before it loads).
function recordTraffic(pg) {
  const log = { frames: [], requests: [] };
  pg.on('websocket', (ws) => ws.on('framesent', (f) => log.frames.push(String(f.payload))));
  pg.on('request', (r) => log.requests.push({ method: r.method(), url: r.url() }));
  return log;
}
const targetFrames = (frames) => frames.filter((f) => /"type"\s*:\s*"target"/.test(f));

async function newPage(url) {
  const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 }, acceptDownloads: true });
  const pg = await ctx.newPage();
  pg.on('pageerror', (e) => pageErrors.push(`${e.message}`));
  // Chromium reports each refusal on the console, and as an event in the page.
  pg.on('console', (m) => {
    if (m.type() === 'error' && /Content Security Policy/i.test(m.text())) cspViolations.push(m.text());
  });
  await pg.addInitScript(() => document.addEventListener('securitypolicyviolation',
    (e) => console.error(`Content Security Policy: ${e.violatedDirective} refused ${e.blockedURI}`)));
  const log = recordTraffic(pg);
  await pg.goto(url);
  return { ctx, pg, log };
}

async function connected(pg) {
  await pg.waitForFunction(() => document.getElementById('conn').textContent === 'connected', null, { timeout: 15000 });
}

async function converge(label) {
  return until(`${label}: tip within 1.5 mm of the target`, async () => {
    const s = await api.get('/api/state');
    const e = dist(s.tip_m, s.target_m);
    return e < 0.0015 ? s : false;
  }, { timeoutMs: 25000, everyMs: 200 });
}

// What the page shows: the lease pill's state class, the simulated time, the readouts (mm).
async function leaseShown(pg, lease) {
  await pg.waitForSelector(`#lease-text.${lease}`, { timeout: 5000 });
}
async function simTimeShown(pg) {
  return Number(await pg.textContent('#sim-time'));
}
async function tipShown(pg) {
  return Promise.all(['x', 'y', 'z'].map(async (a) => Number(await pg.textContent(`#tip-${a}`))));
}
// The readouts show this target (m) and an error under mm.
async function errorShownBelow(pg, target, mm, timeout = 5000) {
  await pg.waitForFunction(([t, limit]) => {
    const at = ['x', 'y', 'z'].every((a, i) => Math.abs(Number(document.getElementById(`target-${a}`).textContent) - t[i] * 1000) < 0.006);
    const m = /^\|e\| (\d+\.\d+)/.exec(document.getElementById('err-readout').textContent);
    return at && m && Number(m[1]) < limit;
  }, [target, mm], { timeout });
}
const parseMm = (text) => {
  const m = /\((-?\d+\.\d+), (-?\d+\.\d+), (-?\d+\.\d+)\) mm/.exec(text);
  return m && [1, 2, 3].map((i) => Number(m[i]) / 1000);
};

// --- the canvases, read back pixel by pixel

// The colours of web/js/views.js (kColors).
const kColour = { fma: ['#243b6b', '#168a6a'], tip: '#1f6feb', nearest: '#d97706', background: '#fbfcfd' };
const rgb = (hex) => [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));

// The canvas pixels around where each probe is drawn: a world point p (m) through the view's own
// transform, plus an offset (dx, dy) in CSS px; r CSS px either side; device pixels (the canvas
// backing store is devicePixelRatio times its CSS size). A probe may name its own view. One
// [r, g, b, a] list per probe; one page.evaluate and one read of each canvas.
async function pixelsAt(pg, view, probes, r) {
  // as JSON text both ways: Playwright's own serialisation of thousands of small arrays is slow
  return JSON.parse(await pg.evaluate(([defaultView, json, radius]) => {
    const list = JSON.parse(json);
    const frames = new Map();
    const frameOf = (name) => {
      if (!frames.has(name)) {
        const canvas = document.getElementById(`view-${name}`);
        const rect = canvas.getBoundingClientRect();
        const { width: w, height: h } = canvas;
        frames.set(name, { rect, w, h, sx: w / rect.width, sy: h / rect.height, data: canvas.getContext('2d').getImageData(0, 0, w, h).data });
      }
      return frames.get(name);
    };
    return JSON.stringify(list.map(({ p, dx = 0, dy = 0, view: name = defaultView }) => {
      const { rect, w, h, sx, sy, data } = frameOf(name);
      const c = window.softarm.views.clientPoint(name, p);
      const x = Math.round((c.x - rect.left + dx) * sx);
      const y = Math.round((c.y - rect.top + dy) * sy);
      const rx = Math.round(radius * sx);
      const ry = Math.round(radius * sy);
      const out = [];
      for (let j = Math.max(0, y - ry); j <= Math.min(h - 1, y + ry); ++j) {
        for (let i = Math.max(0, x - rx); i <= Math.min(w - 1, x + rx); ++i) {
          const k = 4 * (j * w + i);
          out.push([data[k], data[k + 1], data[k + 2], data[k + 3]]);
        }
      }
      return out;
    }));
  }, [view, JSON.stringify(probes), r]));
}
// Some pixel of the neighbourhood within tol of the colour in every channel (antialiased edges).
const hasColour = (pixels, hex, tol = 24) => {
  const want = rgb(hex);
  return pixels.some((px) => px[3] === 255 && want.every((v, i) => Math.abs(px[i] - v) <= tol));
};
const mid = (a, b) => a.map((v, i) => (v + b[i]) / 2);

// The arm on the top view: every link of the model's backbone for the streamed state
// (GET /api/state, independent of the page) in its FMA's colour at its midpoint, the tip marker
// at the measured tip.
async function assertBackboneDrawn(pg, label) {
  const config = await api.get('/api/config');
  return until(`${label}: the backbone drawn on #view-top`, async () => {
    const state = await api.get('/api/state');
    const probes = [];
    backbone(state.segments, config.model.length_m, config.model.n).forEach((points, j) => {
      for (let i = 1; i < points.length; ++i) probes.push({ what: `FMA ${j + 1} link ${i}`, p: mid(points[i - 1], points[i]), colour: kColour.fma[j] });
    });
    probes.push({ what: 'tip', p: state.tip_m, colour: kColour.tip });
    const seen = await pixelsAt(pg, 'top', probes, 2);
    const wrong = probes.filter((q, k) => !hasColour(seen[k], q.colour));
    if (wrong.length) throw new Error(`not drawn: ${wrong.map((q) => `${q.what} (${q.colour}) at ${q.p.map((v) => (v * 1000).toFixed(1))} mm`).join('; ')}`);
    return probes.length;
  }, { timeoutMs: 3000, everyMs: 100 });
}

// The workspace layer of both views: the points of GET /api/workspace are tinted, the plot area
// away from every one of them keeps the background.
async function assertWorkspaceDrawn(pg) {
  const points = (await api.get('/api/workspace')).points_m;
  const every = Math.ceil(points.length / 300);
  const sample = points.filter((_, i) => i % every === 0);
  const visible = await pg.evaluate(() => ({ top: window.softarm.views.visible('top'), side: window.softarm.views.visible('side') }));
  const probes = [];
  const gap = 0.004;  // an outside probe is this far (in the view's plane) from every point
  for (const [view, axis] of [['top', 1], ['side', 2]]) {
    for (const p of sample) probes.push({ view, p, inside: true });
    const cells = new Map();  // the points in gap-sized cells of the plane
    const cell = (h, v) => `${Math.floor(h / gap)},${Math.floor(v / gap)}`;
    for (const q of points) {
      const key = cell(q[0], q[axis]);
      if (!cells.has(key)) cells.set(key, []);
      cells.get(key).push(q);
    }
    const near = (h, v) => [-1, 0, 1].some((i) => [-1, 0, 1].some((j) =>
      (cells.get(cell(h + i * gap, v + j * gap)) ?? []).some((q) => (q[0] - h) ** 2 + (q[axis] - v) ** 2 < gap ** 2)));
    const { h: hr, v: vr } = visible[view];
    const step = 0.003;
    const inset = 0.006;  // clear of the frame and the axis labels
    for (let h = hr[0] + inset; h < hr[1] - inset; h += step) {
      for (let v = vr[0] + inset; v < vr[1] - inset; v += step) {
        if (near(h, v)) continue;
        const p = [h, 0, 0];
        p[axis] = v;
        probes.push({ view, p, inside: false });
      }
    }
  }
  const seen = await pixelsAt(pg, 'top', probes, 0);
  const bg = (px) => hasColour(px, kColour.background, 3);
  for (const view of ['top', 'side']) {
    const of = (inside) => probes.map((q, k) => ({ q, px: seen[k] })).filter(({ q }) => q.view === view && q.inside === inside);
    const inside = of(true);
    const outside = of(false);
    assert.ok(outside.length > 30, `${view} view: ${outside.length} probes outside the workspace`);
    const tinted = inside.filter(({ px }) => !bg(px)).length / inside.length;
    const clear = outside.filter(({ px }) => bg(px)).length / outside.length;
    assert.ok(tinted > 0.9, `${view} view: ${(tinted * 100).toFixed(0)} % of ${inside.length} workspace points tinted`);
    assert.ok(clear > 0.8, `${view} view: ${(clear * 100).toFixed(0)} % of ${outside.length} points outside the workspace show the background`);
  }
}

// A click in a view sets the two in-plane coordinates of the target and keeps the third (keptAxis);
// the page sends it as a target frame, the tip gets there and the error readout says so.
async function clickSetsTarget(view, point, keptAxis, shotName) {
  const before = (await api.get('/api/state')).target_m;
  const inPlane = [0, 1, 2].filter((i) => i !== keptAxis);
  const sent = pageLog.frames.length;
  const c = await clientPoint(page, view, point);
  await page.mouse.click(c.x, c.y);
  const state = await until(`the new target from the ${view} view`, async () => {
    const s = await api.get('/api/state');
    return inPlane.every((i) => Math.abs(s.target_m[i] - point[i]) < 5e-4) ? s : false;
  });
  assert.equal(state.target_m[keptAxis], before[keptAxis], `${'xyz'[keptAxis]} keeps the current target value`);
  await until('the click recorded as a target frame', async () => targetFrames(pageLog.frames.slice(sent)).length >= 1, { timeoutMs: 3000, everyMs: 20 });
  await converge(`${view} view target`);
  await errorShownBelow(page, state.target_m, 1.5);
  await assertBackboneDrawn(page, `${view} view target`);
  await shot(page, shotName);
}

// Under CTest's 300 s: the tune step runs its simulated copy at nice +19, so on a loaded 2-core
// machine it alone can take two minutes (seen at load 10); 15–20 s when the machine is free.
describe('dashboard', { timeout: 420000 }, () => {
  before(async () => {
    requireEnv();
    tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'softarm-browser-'));
    db = path.join(tmp, 'trials.db');
    token = newToken();
    server = await startServer({ token, db });
    api = apiClient(server.base, token);
    browser = await chromium.launch({ executablePath: chromiumPath(), headless: true });
    ({ ctx: context, pg: page, log: pageLog } = await newPage(server.url));
  });

  after(async () => {
    await browser?.close();
    await stopServer(server);
    if (tmp) fs.rmSync(tmp, { recursive: true, force: true });
  });

  it('loads with the token and shows the live state', async () => {
    await connected(page);
    await page.waitForFunction(() => /^\d+\.\d$/.test(document.getElementById('sim-time').textContent), null, { timeout: 5000 });
    const t0 = await simTimeShown(page);
    // the simulated time shown advances (time x4: 2 s simulated is half a second)
    await page.waitForFunction((t) => Number(document.getElementById('sim-time').textContent) >= t + 2, t0, { timeout: 5000 });
    const shown = await page.evaluate(() => ({
      preset: document.getElementById('preset').textContent,
      tipX: document.getElementById('tip-x').textContent,
      loop: document.getElementById('loop-rate').textContent,
      plots: document.querySelectorAll('.plot .uplot').length,
    }));
    assert.match(shown.preset, /fma-2/);
    assert.match(shown.tipX, /^-?\d+\.\d\d$/);
    assert.ok(Number(shown.loop) > 0, `loop rate shown: ${shown.loop}`);
    assert.equal(shown.plots, 7, 'seven live plots');
    // the workspace of GET /api/workspace, tinted in both views
    await assertWorkspaceDrawn(page);
    await shot(page, '01-connected');
  });

  it('draws the backbone with the tip the server measures', async () => {
    const config = await api.get('/api/config');
    const state = await api.get('/api/state');
    const fmas = backbone(state.segments, config.model.length_m, config.model.n);
    assert.equal(fmas.length, config.fmas);
    // the model (3 links per FMA) against the plant (5 links) and tracker noise: about 1 mm
    assert.ok(dist(fmas.at(-1).at(-1), state.tip_m) < 0.003, `model tip ${fmas.at(-1).at(-1)} vs measured ${state.tip_m}`);
    // on the canvas: each of the 2 x n links in its FMA's colour, and the tip marker
    assert.equal(await assertBackboneDrawn(page, 'rest pose'), config.fmas * config.model.n + 1);
  });

  it('refuses access without a token, with instructions', async () => {
    const { ctx, pg } = await newPage(`${server.base}/`);
    await pg.waitForFunction(() => /token refused/.test(document.getElementById('conn').textContent), null, { timeout: 10000 });
    const banner = await pg.textContent('#banner');
    assert.match(banner, /refused the access token/);
    assert.match(banner, /\?token=/);
    assert.ok(await pg.isVisible('#token-form'));
    await shot(pg, '02-no-token');
    await ctx.close();
    // a wrong token in the URL: the server still serves the page (401), which explains
    const wrong = await newPage(`${server.base}/?token=not-the-token-0000`);
    await wrong.pg.waitForFunction(() => /token refused/.test(document.getElementById('conn').textContent), null, { timeout: 10000 });
    assert.match(await wrong.pg.textContent('#banner'), /refused the access token/);
    await wrong.ctx.close();
  });

  it('second page is view-only while the first holds the lease', async () => {
    await page.click('#lease-btn');
    await leaseShown(page, 'mine');
    const holder = /you have control \((.+)\)/.exec(await page.textContent('#lease-text'))?.[1];
    assert.ok(holder, 'the lease text names this page');

    const { ctx, pg, log } = await newPage(server.url);
    await connected(pg);
    await leaseShown(pg, 'other');
    assert.match(await pg.textContent('#lease-text'), new RegExp(`view only.*${holder}`));
    assert.ok(await pg.isVisible('#control-reason'));
    assert.match(await pg.textContent('#control-reason'), new RegExp(holder));
    assert.ok(await pg.isDisabled('#trial-start'), 'trial start disabled');
    assert.ok(await pg.isDisabled('[data-estimator="rbfnn"]'), 'estimator disabled');
    assert.ok(await pg.isDisabled('#gains-apply'), 'gains disabled');
    assert.ok(await pg.isDisabled('#lease-btn'), 'cannot take the lease');
    assert.ok(await pg.isEnabled('#estop-btn'), 'e-stop stays enabled');

    const before = (await api.get('/api/state')).target_m;
    const config = await api.get('/api/config');
    const p = modelTip(0.5, 0, 0.4, config);
    const c = await clientPoint(pg, 'top', p);
    const mark = { frames: log.frames.length, requests: log.requests.length };
    await pg.mouse.click(c.x, c.y);
    await pg.waitForFunction(() => /View only/.test(document.getElementById('target-msg').textContent), null, { timeout: 3000 });
    // A request the page makes after the click, as a marker: once it is in the log, whatever the
    // click handler sent is too (Playwright reports a page's traffic in the order it went out).
    // Anything sent later still shows in the whole-log check at the end of this test.
    const marker = `${server.base}/css/dashboard.css?after-view-only-click`;
    await pg.evaluate((url) => fetch(url).then((r) => r.status), marker);
    await until('the marker request recorded', async () => log.requests.some((r) => r.url === marker), { timeoutMs: 3000, everyMs: 20 });
    assert.deepEqual(targetFrames(log.frames.slice(mark.frames)), [], 'no target frame sent');
    assert.deepEqual(log.requests.slice(mark.requests).filter((r) => r.method !== 'GET'), [], 'no POST /api/target (nor any other write)');
    assert.deepEqual((await api.get('/api/state')).target_m, before, 'a view-only click moves nothing');
    await shot(pg, '03-view-only');

    // released, the second page may act; taken back, it is view-only again
    await page.click('#lease-btn');
    await leaseShown(pg, 'free');
    assert.ok(await pg.isEnabled('#trial-start'), 'controls enabled once the lease is free');
    assert.ok(await pg.isHidden('#control-reason'));
    await page.click('#lease-btn');
    await leaseShown(pg, 'other');
    await leaseShown(page, 'mine');
    assert.deepEqual(targetFrames(log.frames), [], 'the view-only page never sent a target');
    await ctx.close();
  });

  it('a click in the top view sets x, y and the tip gets there', async () => {
    const config = await api.get('/api/config');
    const p = modelTip(0.6, 0, 0.5, config);
    p[2] = (await api.get('/api/state')).target_m[2];
    await clickSetsTarget('top', p, 2, '04-top-target-reached');
  });

  it('a click in the side view sets x, z and keeps y', async () => {
    const before = (await api.get('/api/state')).target_m;
    const r = Math.hypot(before[0], before[2]);
    const phi = 0.5;  // the same arm rotated about y: reachable with the same y
    await clickSetsTarget('side', [r * Math.cos(phi), before[1], r * Math.sin(phi)], 1, '05-side-target-reached');
  });

  it('arrow keys nudge the target by the step', async () => {
    const before = (await api.get('/api/state')).target_m;
    await page.fill('#step-mm', '0.5');
    await page.focus('#pause-btn');
    await page.keyboard.press('ArrowRight');
    await page.keyboard.press('ArrowRight');
    await page.keyboard.press('PageDown');
    const s = await until('the nudged target', async () => {
      const st = await api.get('/api/state');
      return Math.abs(st.target_m[0] - (before[0] + 0.001)) < 1e-6 && Math.abs(st.target_m[2] - (before[2] - 0.0005)) < 1e-6 ? st : false;
    }, { timeoutMs: 5000 });
    assert.ok(Math.abs(s.target_m[1] - before[1]) < 1e-9);

    // typed in mm
    const typed = [s.target_m[0] - 0.0004, s.target_m[1] + 0.0003, s.target_m[2]];
    await page.fill('#set-x', (typed[0] * 1000).toFixed(2));
    await page.fill('#set-y', (typed[1] * 1000).toFixed(2));
    await page.fill('#set-z', (typed[2] * 1000).toFixed(2));
    await page.click('#target-form button[type="submit"]');
    await until('the typed target', async () => dist((await api.get('/api/state')).target_m, typed) < 1e-5, { timeoutMs: 5000 });
  });

  it('an unreachable click shows the nearest reachable point and offers it', async () => {
    const before = (await api.get('/api/state')).target_m;
    const workspace = (await api.get('/api/workspace')).points_m;
    const visible = await page.evaluate(() => window.softarm.views.visible('top'));
    const p = [visible.h[0] + 0.002, visible.v[1] - 0.002, before[2]];
    const nearestSample = Math.min(...workspace.map((q) => dist(q, p)));
    assert.ok(nearestSample > 0.005, `the corner (${p}) is ${nearestSample} m from the workspace`);
    const c = await clientPoint(page, 'top', p);
    await page.mouse.click(c.x, c.y);
    await page.waitForSelector('#target-msg [data-code="unreachable"]', { timeout: 5000 });
    const message = await page.textContent('#target-msg');
    assert.match(message, /Unreachable/);
    const nearest = parseMm(/Nearest reachable point (.*)/.exec(message)?.[1] ?? '');
    assert.ok(nearest, `the nearest point in mm: ${message}`);
    assert.ok(dist(nearest, p) > 0.003);
    // the orange diamond (8 px to each corner) around the point the text gives, in the top view
    const corners = [[0, -8], [8, 0], [0, 8], [-8, 0]].map(([dx, dy]) => ({ p: nearest, dx, dy }));
    const marked = (await pixelsAt(page, 'top', corners, 2)).filter((px) => hasColour(px, kColour.nearest)).length;
    assert.ok(marked >= 3, `nearest-point marker at the point shown: ${marked} of 4 corners orange`);
    assert.deepEqual((await api.get('/api/state')).target_m, before, 'no silent clamp: the target did not move');
    await shot(page, '06-unreachable');
    await page.click('#go-nearest');
    // the text rounds to 0.01 mm
    await until('the target at the nearest point shown', async () => {
      const t = (await api.get('/api/state')).target_m;
      return t.every((v, i) => Math.abs(v - nearest[i]) <= 6e-6);
    });
  });

  it('draws a path on both views before sending it, runs it, refuses an unreachable one, and takes clicked waypoints', async () => {
    // A centre with room for a 3 mm sine on x (fma-2, checked with control::reach_path).
    const config = await api.get('/api/config');
    const c = modelTip(0.5, 0.4, 0.9, config);
    await page.fill('#set-x', (c[0] * 1000).toFixed(3));
    await page.fill('#set-y', (c[1] * 1000).toFixed(3));
    await page.fill('#set-z', (c[2] * 1000).toFixed(3));
    await page.click('#target-form button[type="submit"]');
    const center = (await until('the centre as target', async () => {
      const st = await api.get('/api/state');
      return dist(st.target_m, c) < 2e-6 ? st : false;
    })).target_m;
    // The path is centred on the page's own latest state (its stream), which may trail the API.
    await until('the page has the centre as target', () =>
      page.evaluate((want) => {
        const t = window.softarm.app.state?.target_m;
        return !!t && t.every((v, i) => Math.abs(v - want[i]) < 1e-9);
      }, center));

    await page.selectOption('#path-kind', 'sine');
    await page.selectOption('#path-axis', 'x');
    await page.fill('#path-size', '3');
    await page.fill('#path-period', '4');
    // Drawn (dashed, the target's red) on both views before anything is sent.
    const framesBefore = pageLog.frames.length;
    const preview = await page.evaluate(() => window.softarm.views.pathPreview);
    assert.ok(Array.isArray(preview) && preview.length > 100, 'a path preview');
    const xs = preview.map((q) => q[0]);
    assert.ok(Math.abs(Math.max(...xs) - (center[0] + 0.003)) < 1e-6 && Math.abs(Math.min(...xs) - (center[0] - 0.003)) < 1e-6, `preview x ${Math.min(...xs)}..${Math.max(...xs)} centre ${center} first ${JSON.stringify(preview.slice(0,2))}`);
    await page.evaluate(() => window.softarm.views.draw());
    for (const view of ['top', 'side']) {
      const probes = [-1, -0.9, 0.9, 1].map((f) => ({ p: [center[0] + 0.003 * f, center[1], center[2]] }));
      const red = (await pixelsAt(page, view, probes, 3)).filter((px) => hasColour(px, '#d1242f', 40)).length;
      assert.ok(red >= 2, `the path drawn on the ${view} view: ${red} of 4 probes red`);
    }
    assert.equal(pageLog.frames.slice(framesBefore).filter((f) => /"path"/.test(f)).length, 0, 'nothing sent while drawing');
    await shot(page, '06b-path-preview');

    await page.click('#path-run');
    await page.waitForFunction(() => /Path sine running/.test(document.getElementById('path-msg').textContent), null, { timeout: 5000 });
    const sent = JSON.parse(pageLog.frames.filter((f) => /"path"/.test(f)).at(-1));
    assert.deepEqual(sent.path, { kind: 'sine', axis: 'x', amplitude_m: 0.003, period_s: 4, phase_rad: 0, center_m: center });
    const a = await until('the state shows the sine', async () => {
      const st = await api.get('/api/state');
      return st.path?.kind === 'sine' ? st : false;
    });
    const b = await until('the target moving', async () => {
      const st = await api.get('/api/state');
      return st.path && Math.abs(st.target_m[0] - a.target_m[0]) > 1e-5 ? st : false;
    });
    assert.ok(Math.abs(b.target_m[0] - center[0]) <= 0.003 + 1e-9);
    await page.waitForFunction(() => /sine running/.test(document.getElementById('path-now').textContent), null, { timeout: 3000 });
    assert.ok(await page.evaluate(() => window.softarm.views.activePath?.length > 100), 'the active path drawn');

    // Too large: refused with the first unreachable point and the nearest reachable one.
    await page.fill('#path-size', '40');
    await page.click('#path-run');
    await page.waitForSelector('#path-msg [data-code="unreachable"]', { timeout: 5000 });
    assert.match(await page.textContent('#path-msg'), /at t = \d+\.\d\d s the path is at .* nearest reachable point/);
    assert.equal((await api.get('/api/state')).path.amplitude_m, 0.003, 'the running path stays');

    // Waypoints: the current target (on the sine), then two clicks in the top view, 2 s apart.
    await page.click('#path-hold');
    await until('the path held', async () => (await api.get('/api/state')).path === null);
    const held = (await api.get('/api/state')).target_m;
    await page.selectOption('#path-kind', 'waypoints');
    for (const dx of [0.002, -0.002]) {  // on the sine's segment, so reachable
      const q = await clientPoint(page, 'top', [center[0] + dx, center[1], held[2]]);
      await page.mouse.click(q.x, q.y);
    }
    const way = await page.evaluate(() => window.softarm.pathEdit.waypoints);
    assert.equal(way.length, 3);
    assert.deepEqual(way.map((w) => w[0]), [0, 2, 4]);
    assert.deepEqual((await api.get('/api/state')).target_m, held, 'clicks add waypoints, they do not move the target');
    assert.ok((await page.evaluate(() => window.softarm.views.pathPreview?.length)) > 10, 'the waypoints drawn');
    await page.click('#path-run');
    await page.waitForFunction(() => /Path waypoints running/.test(document.getElementById('path-msg').textContent), null, { timeout: 5000 })
      .catch(async (e) => { throw new Error(`${e.message}: ${await page.textContent('#path-msg')} ${JSON.stringify(way)}`); });
    await until('the waypoints running', async () => (await api.get('/api/state')).path?.kind === 'waypoints');
    await shot(page, '06c-path-waypoints');
    await page.click('#path-hold');
    await until('the path held', async () => (await api.get('/api/state')).path === null);
    await page.selectOption('#path-kind', 'sine');  // clicks set targets again
  });

  it('switches the estimator', async () => {
    for (const name of ['rbfnn', 'rbfnn-residual', 'rbfnn-joint']) {
      await page.click(`[data-estimator="${name}"]`);
      await until(`${name} active`, async () => (await api.get('/api/state')).estimator === name);
      await page.waitForSelector(`[data-estimator="${name}"].active`, { timeout: 3000 });
      assert.equal((await api.get('/api/config')).estimator, name);
    }
    await page.click('[data-estimator="integral"]');
    await until('integral active', async () => (await api.get('/api/state')).estimator === 'integral');
    await page.waitForSelector('[data-estimator="integral"].active', { timeout: 3000 });
  });

  it('switches the RBFNN set, and the estimator keeps it', async () => {
    assert.equal((await api.get('/api/config')).rbfnn.set, 'default');
    assert.equal(await page.inputValue('#rbfnn-set'), 'default');
    await page.selectOption('#rbfnn-set', 'paper');
    await until('the paper set in force', async () => (await api.get('/api/config')).rbfnn.set === 'paper', { timeoutMs: 5000 });
    // the page shows the set and its parameters (GET /api/config after the estimator event)
    const paper = (await api.get('/api/config')).rbfnn;
    await page.waitForFunction((n) => {
      const params = document.getElementById('estimator-params').textContent;
      return params.includes('RBFNN “paper”') && params.includes(`${n} neurons`);
    }, paper.neurons, { timeout: 5000 });
    assert.equal(await page.inputValue('#rbfnn-set'), 'paper');
    await page.waitForFunction(() => /RBFNN set “paper”/.test(document.getElementById('events').textContent), null, { timeout: 3000 });
    assert.equal((await api.get('/api/state')).estimator, 'integral', 'the estimator in use stays');
    await shot(page, '06b-rbfnn-set');
    // an estimator switch sends the set shown, which stays
    const sent = pageLog.frames.length;
    await page.click('[data-estimator="rbfnn"]');
    await until('rbfnn active', async () => (await api.get('/api/state')).estimator === 'rbfnn');
    const frame = pageLog.frames.slice(sent).map((f) => JSON.parse(f)).find((m) => m.type === 'estimator');
    assert.deepEqual([frame?.estimator, frame?.rbfnn], ['rbfnn', 'paper']);
    assert.equal((await api.get('/api/config')).rbfnn.set, 'paper');
    // back to the default set and the integral estimator
    await page.selectOption('#rbfnn-set', 'default');
    await until('the default set in force', async () => (await api.get('/api/config')).rbfnn.set === 'default', { timeoutMs: 5000 });
    await page.waitForFunction(() => document.getElementById('estimator-params').textContent.includes('RBFNN “default”'), null, { timeout: 5000 });
    await page.click('[data-estimator="integral"]');
    await until('integral active', async () => (await api.get('/api/state')).estimator === 'integral');
  });

  it('toggles anti-windup, and an estimator switch keeps it', async () => {
    // fma-2 has real limits: anti-windup on by default, and the box shows the loop's setting
    assert.equal((await api.get('/api/config')).anti_windup, true);
    await page.waitForFunction(() => document.getElementById('anti-windup').checked === true, null, { timeout: 3000 });
    const sent = pageLog.frames.length;
    await page.click('#anti-windup');
    await until('anti-windup off in the loop', async () => (await api.get('/api/state')).anti_windup === false, { timeoutMs: 5000 });
    assert.equal((await api.get('/api/config')).anti_windup, false);
    const frame = pageLog.frames.slice(sent).map((f) => JSON.parse(f)).find((m) => m.type === 'estimator');
    assert.deepEqual([frame?.estimator, frame?.anti_windup], ['integral', false], 'the toggle sends the estimator in use');
    await page.waitForFunction(() => /no anti-windup/.test(document.getElementById('estimator-now').textContent), null, { timeout: 3000 });
    await page.waitForFunction(() => /anti-windup off/.test(document.getElementById('events').textContent), null, { timeout: 3000 });
    assert.equal(await page.isChecked('#anti-windup'), false, 'the box stays as the loop has it');
    await shot(page, '06c-anti-windup-off');
    // an estimator switch sends the setting shown, which stays
    await page.click('[data-estimator="rbfnn"]');
    await until('rbfnn active', async () => (await api.get('/api/state')).estimator === 'rbfnn');
    assert.equal((await api.get('/api/state')).anti_windup, false);
    await page.click('[data-estimator="integral"]');
    await until('integral active', async () => (await api.get('/api/state')).estimator === 'integral');
    // and back on
    await page.click('#anti-windup');
    await until('anti-windup on again', async () => (await api.get('/api/state')).anti_windup === true, { timeoutMs: 5000 });
    await page.waitForFunction(() => !/no anti-windup/.test(document.getElementById('estimator-now').textContent), null, { timeout: 3000 });
  });

  it('toggles reference shaping beside anti-windup', async () => {
    // fma-2 shapes its reference by default; the box shows the loop's setting and sends its own
    assert.equal((await api.get('/api/config')).shaping, true);
    await page.waitForFunction(() => document.getElementById('shaping').checked === true, null, { timeout: 3000 });
    const sent = pageLog.frames.length;
    await page.click('#shaping');
    await until('shaping off in the loop', async () => (await api.get('/api/state')).shaping === false, { timeoutMs: 5000 });
    assert.equal((await api.get('/api/config')).shaping, false);
    const frame = pageLog.frames.slice(sent).map((f) => JSON.parse(f)).find((m) => m.type === 'estimator');
    assert.deepEqual([frame?.estimator, frame?.shaping, frame?.anti_windup], ['integral', false, true], 'the other settings ride along');
    await page.waitForFunction(() => /shaping off/.test(document.getElementById('events').textContent), null, { timeout: 3000 });
    assert.equal(await page.isChecked('#shaping'), false, 'the box stays as the loop has it');
    await page.click('#shaping');
    await until('shaping on again', async () => (await api.get('/api/state')).shaping === true, { timeoutMs: 5000 });
    await page.waitForFunction(() => /shaped reference/.test(document.getElementById('estimator-now').textContent), null, { timeout: 3000 });
  });

  it('pushes the simulated tip with a disturbance', async () => {
    // From the straight arm, 20 mN along (4, 0, -3) for 4 s simulated (1 s here) pushes the tip
    // ~17 mm along the force at first and ~6 mm until it ends (tip readout noise: < 0.5 mm).
    const forceMn = [16, 0, -12];
    const thresholdMm = 3;
    const u = forceMn.map((f) => f / Math.hypot(...forceMn));
    const start = [0, 0.04, 0];
    for (const [i, a] of ['x', 'y', 'z'].entries()) await page.fill(`#set-${a}`, (start[i] * 1000).toFixed(2));
    await page.click('#target-form button[type="submit"]');
    await errorShownBelow(page, start, 1.5, 25000);
    const tip0 = await tipShown(page);
    await page.fill('#force-x', String(forceMn[0]));
    await page.fill('#force-y', String(forceMn[1]));
    await page.fill('#force-z', String(forceMn[2]));
    await page.fill('#force-duration', '4');
    await page.click('#force-btn');
    // the tip readout while the force badge shows: its displacement along the force
    let seenPushing = false;
    let peakMm = -Infinity;
    const deadline = Date.now() + 5000;
    for (;;) {
      const [tip, pushing] = await Promise.all([tipShown(page), page.isVisible('#force-badge')]);
      const along = tip.reduce((sum, v, i) => sum + (v - tip0[i]) * u[i], 0);
      if (pushing) {
        seenPushing = true;
        peakMm = Math.max(peakMm, along);
        if (along > thresholdMm) break;
      } else if (seenPushing || Date.now() > deadline) {
        assert.fail(seenPushing ? `the force ended with the tip at most ${peakMm.toFixed(2)} mm along it from (${tip0}) mm` : 'the force badge never showed');
      }
      await new Promise((r) => setTimeout(r, 20));
    }
    await page.waitForFunction(() => /Pushing the tip with \(16\.0, 0\.0, -12\.0\) mN for 4\.0 s/.test(document.getElementById('disturbance-msg').textContent), null, { timeout: 3000 });
    await page.waitForSelector('#force-badge', { state: 'hidden', timeout: 10000 });
    assert.equal((await api.get('/api/state')).force_active, false);
    // and back at the target
    await errorShownBelow(page, start, 1.5, 15000);
  });

  it('refuses unproven gains with the report, applies them only when forced', async () => {
    await page.fill('[data-gain="km"]', '1');
    // the report follows the editor before anything is applied (GET /api/stability?km=1)
    await page.waitForFunction(() => /edited gains, not applied — NOT proven/.test(document.getElementById('report-title').textContent), null, { timeout: 5000 });
    await page.click('#gains-apply');
    await page.waitForFunction(() => /Refused: fails/.test(document.getElementById('gains-msg').textContent), null, { timeout: 5000 });
    assert.match(await page.textContent('#report-title'), /proposed gains/);
    assert.ok(await page.locator('#stability tr.fail').count() >= 1, 'failing condition marked');
    assert.equal((await api.get('/api/config')).gains.km, 20, 'not applied');
    await page.click('#gains-revert');
    assert.equal(await page.inputValue('[data-gain="km"]'), '20');
  });

  it('tunes on a simulated copy of the preset and fills the editor, without applying', async () => {
    const before = (await api.get('/api/config')).gains;
    await page.fill('#tune-budget', '6');
    await page.click('#gains-tune');
    await page.waitForFunction(() => /Tuned gains in the editor/.test(document.getElementById('gains-msg').textContent), null, { timeout: 180000 });
    const status = await api.get('/api/tune');
    assert.equal(status.status, 'done');
    assert.ok(status.result.runs <= 6 && status.result.stability.ok, 'certified, within its budget');
    for (const k of ['kp', 'km', 'kv', 'alpha', 'ki']) {
      assert.equal(Number(await page.inputValue(`[data-gain="${k}"]`)), status.result.gains[k], `${k} in the editor`);
    }
    assert.match(await page.textContent('#tune-status'), /tuned in \d+ runs/);
    assert.deepEqual((await api.get('/api/config')).gains, before, 'the loop keeps its gains until Apply');
    await page.click('#gains-revert');
    assert.equal(await page.inputValue('[data-gain="km"]'), String(before.km));
  });

  it('fills the gains editor and logs gains by the names the server gives (gain_names)', async () => {
    // A second page whose server names four gains, without ki: GET /api/config is rewritten on its
    // way to the page, and the hello inside the page, by a WebSocket that edits it before the page's
    // own handler sees it. Everything else passes as it is. (Playwright's routeWebSocket would carry
    // every 50 Hz state message through this process, which under the suite's load took a minute.)
    const names = ['kp', 'km', 'kv', 'alpha'];
    const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 } });
    await ctx.route('**/api/config', async (route) => {
      const response = await route.fetch();
      await route.fulfill({ response, json: { ...(await response.json()), gain_names: names } });
    });
    await ctx.addInitScript((gainNames) => {
      const rewrite = (event) => {
        if (typeof event.data !== 'string' || !event.data.includes('"hello"')) return event;
        const m = JSON.parse(event.data);
        if (m.type !== 'hello' || !m.config) return event;
        m.config.gain_names = gainNames;
        return new MessageEvent('message', { data: JSON.stringify(m) });
      };
      const Native = window.WebSocket;
      window.WebSocket = class extends Native {
        get onmessage() { return super.onmessage; }
        set onmessage(handler) { super.onmessage = handler && ((event) => handler.call(this, rewrite(event))); }
        addEventListener(type, handler, options) {
          if (type !== 'message' || typeof handler !== 'function') return super.addEventListener(type, handler, options);
          return super.addEventListener(type, (event) => handler.call(this, rewrite(event)), options);
        }
      };
    }, names);
    const pg = await ctx.newPage();
    pg.on('pageerror', (e) => pageErrors.push(`${e.message}`));
    await pg.goto(server.url);
    await connected(pg);
    const gains = (await api.get('/api/config')).gains;
    await pg.waitForFunction(() => document.querySelector('[data-gain="kp"]').value !== '', null, { timeout: 5000 });
    for (const k of names) assert.equal(Number(await pg.inputValue(`[data-gain="${k}"]`)), gains[k], `${k} in the editor`);
    assert.equal(await pg.inputValue('[data-gain="ki"]'), '', 'a gain the server does not name stays out of the editor');
    // the first page (it holds the lease) applies the gains in force: the second logs the event
    await page.click('#gains-apply');
    const line = await until('the gains event in the second page\'s log', async () =>
      (await pg.locator('#events li', { hasText: 'gains kp' }).allTextContents())[0]);
    assert.match(line, /gains kp \S+, km \S+, kv \S+, alpha [^,\s]+( \(forced\))?$/, 'the named gains, in their order, and no others');
    await ctx.close();
  });

  let stoppedId;
  let completedId;
  it('starts and stops a trial', async () => {
    await page.fill('#trial-name', 'browser step');
    await page.fill('#trial-duration', '');
    await page.click('#trial-start');
    const running = await until('a running trial', async () => {
      const s = await api.get('/api/state');
      return s.trial_id !== null ? s : false;
    });
    stoppedId = running.trial_id;
    await page.waitForFunction(() => /running/.test(document.getElementById('trial-status').textContent), null, { timeout: 5000 });
    // the name shows, even when the trial's first state came before POST /api/trials answered
    await page.waitForFunction((id) => document.getElementById('trial-status').textContent === `#${id} “browser step” running`,
      stoppedId, { timeout: 5000 });
    assert.match(await page.textContent('#lease-text'), /you have control/, 'still in control');
    assert.equal(await page.locator('#lease-text.mine').count(), 1);
    await shot(page, '07-trial-running');
    await until('more than 1000 samples logged', async () => (await api.get(`/api/trials/${stoppedId}`)).samples > 1000, { timeoutMs: 10000, everyMs: 100 });
    await page.click('#trial-stop');
    await until('the trial stopped', async () => (await api.get(`/api/trials/${stoppedId}`)).status === 'stopped');
    await page.waitForFunction(() => /stopped/.test(document.getElementById('trial-msg').textContent), null, { timeout: 5000 });

    // a second one that ends by itself, to compare with
    await page.fill('#trial-name', 'browser short');
    await page.fill('#trial-duration', '2');
    await page.click('#trial-start');
    completedId = await until('a second trial', async () => {
      const s = await api.get('/api/state');
      return s.trial_id !== null && s.trial_id !== stoppedId ? s.trial_id : false;
    });
    await until('the second trial completed', async () => (await api.get(`/api/trials/${completedId}`)).status === 'completed');
  });

  it('lists trials, downloads the CSV, shows the figure and the comparison', async () => {
    await page.click('#tab-trials');
    await page.waitForSelector(`#trials-table tr[data-id="${completedId}"]`, { timeout: 5000 });
    await page.waitForFunction((id) => /completed/.test(document.querySelector(`#trials-table tr[data-id="${id}"]`).textContent), completedId, { timeout: 5000 });
    await page.click(`#trials-table tr[data-id="${stoppedId}"]`);
    assert.match(await page.textContent(`#trials-table tr[data-id="${stoppedId}"]`), /stopped/);
    await page.waitForSelector('#metrics tbody tr', { timeout: 5000 });
    assert.match(await page.textContent('#metrics'), /final error mm/);

    const trial = await api.get(`/api/trials/${stoppedId}`);
    const [download] = await Promise.all([page.waitForEvent('download'), page.click('#dl-csv')]);
    const file = path.join(env.artefacts, `trial-${stoppedId}.csv`);
    await download.saveAs(file);
    const lines = fs.readFileSync(file, 'utf8').trimEnd().split('\n');
    const header = lines[0].split(',');
    assert.deepEqual(header.slice(0, kSampleColumns.length), kSampleColumns);
    const rows = lines.slice(1);
    assert.ok(rows.length > 1000, `${rows.length} rows`);
    assert.equal(rows.length, trial.samples, 'every logged sample');
    rows.forEach((row, i) => {
      const seq = Number(row.slice(0, row.indexOf(',')));
      if (seq !== i) assert.fail(`seq ${seq} at row ${i}: a gap`);
    });

    const [jsonDownload] = await Promise.all([page.waitForEvent('download'), page.click('#dl-json')]);
    const jsonFile = path.join(env.artefacts, `trial-${stoppedId}.json`);
    await jsonDownload.saveAs(jsonFile);
    const exported = JSON.parse(fs.readFileSync(jsonFile, 'utf8'));
    assert.equal(exported.trial.id, stoppedId);
    assert.deepEqual(exported.columns.slice(0, kSampleColumns.length), kSampleColumns);
    assert.equal(exported.samples.length, rows.length, 'the JSON export has the rows of the CSV');

    const [mcapDownload] = await Promise.all([page.waitForEvent('download'), page.click('#dl-mcap')]);
    assert.equal(mcapDownload.suggestedFilename(), `trial-${stoppedId}.mcap`);
    const mcapFile = path.join(env.artefacts, `trial-${stoppedId}.mcap`);
    await mcapDownload.saveAs(mcapFile);
    const mcap = fs.readFileSync(mcapFile);
    assert.deepEqual([...mcap.subarray(0, 8)], [...Buffer.from('\x89MCAP0\r\n', 'latin1')], 'starts with the MCAP magic');
    assert.deepEqual([...mcap.subarray(-8)], [...Buffer.from('\x89MCAP0\r\n', 'latin1')], 'and ends with it');

    await page.waitForFunction(() => document.getElementById('figure').dataset.loaded === 'true', null, { timeout: 10000 });
    const figure = await page.evaluate(() => {
      const img = document.getElementById('figure');
      return { w: img.naturalWidth, h: img.naturalHeight, path: img.dataset.path };
    });
    assert.ok(figure.w > 0 && figure.h > 0, `PNG ${figure.w}x${figure.h}`);
    assert.match(figure.path, new RegExp(`/api/trials/${stoppedId}/plot\\.png\\?`));
    await shot(page, '08-trials-figure');

    await page.selectOption('#compare-with', String(completedId));
    await page.waitForFunction((id) => {
      const img = document.getElementById('figure');
      return img.dataset.loaded === 'true' && new RegExp(`compare=${id}`).test(img.dataset.path);
    }, completedId, { timeout: 10000 });
    assert.ok(await page.evaluate(() => document.getElementById('figure').naturalWidth) > 0);
    await shot(page, '09-trials-compare');

    // a page at a time (GET /api/trials?limit=&before=): one a page, the list pages on to the older one
    const { total } = await api.get('/api/trials');
    const rowsShown = () => page.evaluate(() => document.querySelectorAll('#trials-table tbody tr').length);
    await page.evaluate(() => {  // as a fresh page would list them, one a page
      window.softarm.trials.pageSize = 1;
      window.softarm.trials.trials = [];
    });
    await page.click('#trials-refresh');
    await until('one trial a page', async () => (await rowsShown()) === 1, { timeoutMs: 5000 });
    assert.equal(await page.textContent('#trials-count'), `1 of ${total} logged`);
    assert.ok(await page.isVisible('#trials-more'));
    await page.click('#trials-more');
    await until('the older page added', async () => (await rowsShown()) === 2, { timeoutMs: 5000 });
    assert.ok(pageLog.requests.some((r) => new URL(r.url).pathname === '/api/trials' && new URL(r.url).searchParams.get('before') === String(completedId)),
      'paged on with next_before');
    assert.equal(await page.isVisible('#trials-more'), total > 2);
    await page.evaluate(() => { window.softarm.trials.pageSize = 200; });
    await page.click('#tab-live');
  });

  it('loads a plan from a file, shows its problems, saves it and runs it, marking its steps', async () => {
    const bad = { preset: 'fma-2', duration_s: 3, steps: [{ t_s: 0, target_m: [0.5, 0, 0.5] }, { t_s: 1, estimator: 'kalman' }] };
    const badFile = path.join(tmp, 'bad-plan.json');
    fs.writeFileSync(badFile, JSON.stringify(bad));
    await page.setInputFiles('#plan-file', badFile);
    await page.waitForFunction(() => /kalman/.test(document.getElementById('plan-text').value), null, { timeout: 3000 });
    assert.equal(await page.inputValue('#plan-name'), 'bad-plan', 'named after the file');
    await page.click('#plan-run');
    await page.waitForFunction(() => document.querySelectorAll('#plan-problems li').length === 2, null, { timeout: 5000 });
    const problems = await page.$$eval('#plan-problems li', (items) => items.map((li) => li.textContent));
    assert.match(problems[0], /^step 0 · target_m: .*nearest reachable point/);
    assert.match(problems[1], /^step 1 · estimator: /);
    assert.match(await page.textContent('#plan-msg'), /invalid_plan/);
    await page.fill('#plan-text', '{"preset": ');
    await page.waitForFunction(() => /not JSON/.test(document.getElementById('plan-problems').textContent), null, { timeout: 3000 });

    const plan = { preset: 'fma-2', duration_s: 3, steps: [
      { t_s: 0, target_m: [0.025, 0.026, 0.01], estimator: 'integral' },
      { t_s: 1, estimator: 'rbfnn' },
      { t_s: 2, estimator: 'integral', gains: { kp: 0.25 } }] };
    await page.fill('#plan-text', JSON.stringify(plan, null, 2));
    await page.fill('#plan-name', 'browser plan');
    assert.equal(await page.locator('#plan-problems li').count(), 0, 'a valid text shows no problem');
    const [download] = await Promise.all([page.waitForEvent('download'), page.click('#plan-save')]);
    assert.equal(download.suggestedFilename(), 'browser plan.json');
    assert.deepEqual(JSON.parse(fs.readFileSync(await download.path(), 'utf8')), plan, 'saved as edited');

    await page.click('#plan-run');
    await page.waitForFunction(() => /runs the plan \(3 steps, 3 s\)/.test(document.getElementById('plan-msg').textContent), null, { timeout: 5000 });
    const id = Number((await page.textContent('#plan-msg')).match(/Trial #(\d+)/)[1]);
    const trial = await until('the plan trial completed', async () => {
      const t = await api.get(`/api/trials/${id}`);
      return t.status === 'completed' && t.plan_steps?.length === 3 ? t : false;
    }, { timeoutMs: 20000 });
    assert.deepEqual(trial.plan_steps.map((s) => Math.round(s.t_s * 1000)), [0, 1000, 2000], 'each step at its tick');
    assert.deepEqual(trial.config.plan.steps.length, 3);
    await page.waitForFunction(() => /step 2 applied/.test(document.getElementById('plan-status').textContent), null, { timeout: 5000 });
    const marks = Number(await page.getAttribute('#plots', 'data-marks'));
    assert.ok(marks >= 3, `the steps marked on the live plots: ${marks}`);
    assert.match(await page.textContent('#events'), /plan step 1 at t = 1\.00 s: estimator/);
    assert.equal((await api.get('/api/config')).gains.kp, 0.25, 'the last step\'s gains in force');
    await shot(page, '07b-plan-run');
  });

  it('Escape is the e-stop, even from a text field; Reset leaves it', async () => {
    const sent = { frames: pageLog.frames.length, requests: pageLog.requests.length };
    await page.focus('#trial-name');
    await page.keyboard.press('Escape');
    await until('e-stop', async () => (await api.get('/api/state')).mode === 'estop');
    // over the open WebSocket, acknowledged there: no HTTP fallback was needed
    await until('the estop frame', async () => pageLog.frames.slice(sent.frames).some((f) => /"type"\s*:\s*"estop"/.test(f)), { timeoutMs: 3000, everyMs: 20 });
    await page.waitForFunction(() => document.getElementById('estop-btn').dataset.via === 'ws', null, { timeout: 3000 });
    assert.ok(!pageLog.requests.slice(sent.requests).some((r) => new URL(r.url).pathname === '/api/estop'), 'no POST /api/estop');
    await page.waitForFunction(() => document.getElementById('mode').textContent === 'E-STOP', null, { timeout: 3000 });
    assert.ok(await page.isEnabled('#reset-btn'));
    await shot(page, '10-estop');
    const [resetReply] = await Promise.all([
      page.waitForResponse((r) => new URL(r.url()).pathname === '/api/estop/reset', { timeout: 3000 }),
      page.click('#reset-btn'),
    ]);
    assert.equal(resetReply.status(), 200);
    await until('idle again', async () => (await api.get('/api/state')).mode === 'idle');
    await page.waitForFunction(() => document.getElementById('mode').textContent === 'idle', null, { timeout: 3000 });
    // logged once (by the server's estop event), also once the page has handled the reply
    const resets = () => page.evaluate(() => [...document.querySelectorAll('#events li')].filter((li) => /e-stop reset$/.test(li.textContent)).length);
    await until('the reset in the event log', async () => (await resets()) >= 1, { timeoutMs: 3000 });
    await resetReply.finished();
    await new Promise((r) => setTimeout(r, 200));
    assert.equal(await resets(), 1, 'one "e-stop reset" in the event log');
  });

  it('shows a lost server, reconnects by itself and resyncs', async () => {
    const port = server.port;
    const timeBefore = await simTimeShown(page);
    await stopServer(server, 'SIGKILL');
    await page.waitForFunction(() => /disconnected|reconnecting/.test(document.getElementById('conn').textContent), null, { timeout: 5000 });
    assert.ok(await page.isVisible('#banner'));
    assert.match(await page.textContent('#banner'), /Connection to the server lost/);
    assert.ok(await page.isDisabled('#trial-start'), 'controls disabled while disconnected');
    // E-STOP with the socket down goes over HTTP; with the server gone that fails, and says so
    const sentDown = pageLog.requests.length;
    await page.click('#estop-btn');
    await until('POST /api/estop as the fallback', async () => pageLog.requests.slice(sentDown).some((r) => r.method === 'POST' && new URL(r.url).pathname === '/api/estop'), { timeoutMs: 3000, everyMs: 20 });
    await page.waitForFunction(() => [...document.querySelectorAll('#events li')].some((li) => /E-STOP FAILED/.test(li.textContent)), null, { timeout: 5000 });
    await shot(page, '11-disconnected');

    const requestsDown = pageLog.requests.length;
    server = await startServer({ token, db, port });
    api = apiClient(server.base, token);
    await connected(page);
    // the page shows the new server's simulated time (which started again at 0), not the last one
    // (within 1 s of wall clock: the readout refreshes at 10 Hz, time runs x4)
    await until('the simulated time of the new server shown', async () => {
      const [shown, { t_s: now }] = await Promise.all([simTimeShown(page), api.get('/api/state')]);
      if (shown === timeBefore || !(Math.abs(shown - now) < 4)) throw new Error(`shown ${shown} s, server ${now.toFixed(1)} s, before ${timeBefore} s`);
      return true;
    }, { timeoutMs: 5000, everyMs: 100 });
    assert.ok(await page.isHidden('#banner'));
    await leaseShown(page, 'free');
    assert.match(await page.textContent('#lease-text'), /control: free/, 'the lease ended with the old connection');
    assert.match(await page.textContent('#control-reason'), /Take control again/);
    // the list asked again of the new server, and its rows (the Trials tab) from the same log
    await until('GET /api/trials after the reconnect', async () => pageLog.requests.slice(requestsDown).some((r) => r.method === 'GET' && new URL(r.url).pathname === '/api/trials'), { timeoutMs: 5000 });
    for (const [id, status] of [[stoppedId, 'stopped'], [completedId, 'completed']]) {
      await page.waitForFunction(([i, st]) => new RegExp(st).test(document.querySelector(`#trials-table tr[data-id="${i}"]`)?.textContent ?? ''), [id, status], { timeout: 5000 });
    }
    await shot(page, '12-reconnected');
  });

  it('raised no page errors and no Content-Security-Policy refusals', () => {
    assert.deepEqual(pageErrors, []);
    assert.deepEqual(cspViolations, []);
  });
});
