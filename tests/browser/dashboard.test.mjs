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
let api;
let token;
let tmp;
let db;
const pageErrors = [];

// A tip of the model inside its joint box (fma-2: FMA 2 bends in FMA 1's plane), so reachable.
function modelTip(theta1, phi1, theta2, config) {
  const fmas = backbone([{ theta_rad: theta1, phi_rad: phi1 }, { theta_rad: theta2, phi_rad: 0 }], config.model.length_m, config.model.n);
  return fmas.at(-1).at(-1);
}

async function clientPoint(p, view, point) {
  return p.evaluate(([name, q]) => window.softarm.views.clientPoint(name, q), [view, point]);
}

async function newPage(url) {
  const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 }, acceptDownloads: true });
  const pg = await ctx.newPage();
  pg.on('pageerror', (e) => pageErrors.push(`${e.message}`));
  await pg.goto(url);
  return { ctx, pg };
}

async function connected(pg) {
  await pg.waitForFunction(() => document.getElementById('conn').dataset.state === 'connected', null, { timeout: 15000 });
}

async function converge(label) {
  return until(`${label}: tip within 1.5 mm of the target`, async () => {
    const s = await api.get('/api/state');
    const e = dist(s.tip_m, s.target_m);
    return e < 0.0015 ? s : false;
  }, { timeoutMs: 25000, everyMs: 200 });
}

describe('dashboard', { timeout: 150000 }, () => {
  before(async () => {
    requireEnv();
    tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'softarm-browser-'));
    db = path.join(tmp, 'trials.db');
    token = newToken();
    server = await startServer({ token, db });
    api = apiClient(server.base, token);
    browser = await chromium.launch({ executablePath: chromiumPath(), headless: true });
    ({ ctx: context, pg: page } = await newPage(server.url));
  });

  after(async () => {
    await browser?.close();
    await stopServer(server);
    if (tmp) fs.rmSync(tmp, { recursive: true, force: true });
  });

  it('loads with the token and shows the live state', async () => {
    await connected(page);
    const seq0 = await page.evaluate(() => window.softarm.app.state.seq);
    await page.waitForFunction((s) => window.softarm.app.state.seq > s + 100, seq0, { timeout: 5000 });
    const shown = await page.evaluate(() => ({
      preset: document.getElementById('preset').textContent,
      tipX: document.getElementById('tip-x').textContent,
      loop: document.getElementById('loop-rate').textContent,
      plots: document.querySelectorAll('.plot .uplot').length,
      workspace: window.softarm.views.workspace?.length ?? 0,
    }));
    assert.match(shown.preset, /fma-2/);
    assert.match(shown.tipX, /^-?\d+\.\d\d$/);
    assert.ok(Number(shown.loop) > 0, `loop rate shown: ${shown.loop}`);
    assert.equal(shown.plots, 7, 'seven live plots');
    const workspace = await api.get('/api/workspace');
    assert.equal(shown.workspace, workspace.points_m.length, 'workspace drawn from GET /api/workspace');
    await shot(page, '01-connected');
  });

  it('draws the backbone with the tip the server measures', async () => {
    const config = await api.get('/api/config');
    const state = await api.get('/api/state');
    const fmas = backbone(state.segments, config.model.length_m, config.model.n);
    assert.equal(fmas.length, config.fmas);
    // the model (3 links per FMA) against the plant (5 links) and tracker noise: about 1 mm
    assert.ok(dist(fmas.at(-1).at(-1), state.tip_m) < 0.003, `model tip ${fmas.at(-1).at(-1)} vs measured ${state.tip_m}`);
    const drawn = await page.evaluate(() => {
      const v = window.softarm.views;
      return v.state && v.model;
    });
    assert.equal(drawn.links, config.model.n);
  });

  it('refuses access without a token, with instructions', async () => {
    const { ctx, pg } = await newPage(`${server.base}/`);
    await pg.waitForFunction(() => document.getElementById('conn').dataset.state === 'unauthorized', null, { timeout: 10000 });
    const banner = await pg.textContent('#banner');
    assert.match(banner, /refused the access token/);
    assert.match(banner, /\?token=/);
    assert.ok(await pg.isVisible('#token-form'));
    await shot(pg, '02-no-token');
    await ctx.close();
    // a wrong token in the URL: the server still serves the page (401), which explains
    const wrong = await newPage(`${server.base}/?token=not-the-token-0000`);
    await wrong.pg.waitForFunction(() => document.getElementById('conn').dataset.state === 'unauthorized', null, { timeout: 10000 });
    assert.match(await wrong.pg.textContent('#banner'), /refused the access token/);
    await wrong.ctx.close();
  });

  it('second page is view-only while the first holds the lease', async () => {
    await page.click('#lease-btn');
    await page.waitForFunction(() => window.softarm.leaseState() === 'mine', null, { timeout: 5000 });
    assert.match(await page.textContent('#lease-text'), /you have control/);

    const { ctx, pg } = await newPage(server.url);
    await connected(pg);
    await pg.waitForFunction(() => window.softarm.leaseState() === 'other', null, { timeout: 5000 });
    const holder = await page.evaluate(() => window.softarm.app.client);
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
    await pg.mouse.click(c.x, c.y);
    await pg.waitForFunction(() => /View only/.test(document.getElementById('target-msg').textContent), null, { timeout: 3000 });
    await new Promise((r) => setTimeout(r, 300));
    assert.deepEqual((await api.get('/api/state')).target_m, before, 'a view-only click moves nothing');
    await shot(pg, '03-view-only');

    // released, the second page may act; taken back, it is view-only again
    await page.click('#lease-btn');
    await pg.waitForFunction(() => window.softarm.leaseState() === 'free', null, { timeout: 5000 });
    assert.ok(await pg.isEnabled('#trial-start'), 'controls enabled once the lease is free');
    assert.ok(await pg.isHidden('#control-reason'));
    await page.click('#lease-btn');
    await pg.waitForFunction(() => window.softarm.leaseState() === 'other', null, { timeout: 5000 });
    await page.waitForFunction(() => window.softarm.leaseState() === 'mine', null, { timeout: 5000 });
    await ctx.close();
  });

  it('a click in the top view sets x, y and the tip gets there', async () => {
    const config = await api.get('/api/config');
    const before = (await api.get('/api/state')).target_m;
    const p = modelTip(0.6, 0, 0.5, config);
    p[2] = before[2];
    const c = await clientPoint(page, 'top', p);
    await page.mouse.click(c.x, c.y);
    const state = await until('the new target', async () => {
      const s = await api.get('/api/state');
      return Math.abs(s.target_m[0] - p[0]) < 5e-4 && Math.abs(s.target_m[1] - p[1]) < 5e-4 ? s : false;
    });
    assert.equal(state.target_m[2], before[2], 'z keeps the current target value');
    await converge('top view target');
    await page.waitForFunction(() => Number(document.getElementById('err-readout').dataset.errorM) < 0.0015, null, { timeout: 5000 });
    await shot(page, '04-top-target-reached');
  });

  it('a click in the side view sets x, z and keeps y', async () => {
    const before = (await api.get('/api/state')).target_m;
    const r = Math.hypot(before[0], before[2]);
    const phi = 0.5;  // the same arm rotated about y: reachable with the same y
    const p = [r * Math.cos(phi), before[1], r * Math.sin(phi)];
    const c = await clientPoint(page, 'side', p);
    await page.mouse.click(c.x, c.y);
    const state = await until('the new target', async () => {
      const s = await api.get('/api/state');
      return Math.abs(s.target_m[0] - p[0]) < 5e-4 && Math.abs(s.target_m[2] - p[2]) < 5e-4 ? s : false;
    });
    assert.equal(state.target_m[1], before[1], 'y keeps the current target value');
    await converge('side view target');
    await page.waitForFunction(() => Number(document.getElementById('err-readout').dataset.errorM) < 0.0015, null, { timeout: 5000 });
    await shot(page, '05-side-target-reached');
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
    assert.match(message, /Nearest reachable point \(-?\d+\.\d\d, -?\d+\.\d\d, -?\d+\.\d\d\) mm/);
    const nearest = await page.evaluate(() => window.softarm.views.nearest);
    assert.ok(Array.isArray(nearest) && nearest.length === 3, 'nearest point marked in the views');
    assert.ok(dist(nearest, p) > 0.003);
    assert.deepEqual((await api.get('/api/state')).target_m, before, 'no silent clamp: the target did not move');
    await shot(page, '06-unreachable');
    await page.click('#go-nearest');
    await until('the target at the nearest point', async () => dist((await api.get('/api/state')).target_m, nearest) < 1e-6);
  });

  it('switches the estimator', async () => {
    await page.click('[data-estimator="rbfnn"]');
    await until('rbfnn active', async () => (await api.get('/api/state')).estimator === 'rbfnn');
    await page.waitForSelector('[data-estimator="rbfnn"].active', { timeout: 3000 });
    assert.equal((await api.get('/api/config')).estimator, 'rbfnn');
    await page.click('[data-estimator="integral"]');
    await until('integral active', async () => (await api.get('/api/state')).estimator === 'integral');
    await page.waitForSelector('[data-estimator="integral"].active', { timeout: 3000 });
  });

  it('pushes the simulated tip with a disturbance', async () => {
    await page.fill('#force-x', '5');
    await page.fill('#force-y', '0');
    await page.fill('#force-z', '-3');
    await page.fill('#force-duration', '4');
    await page.click('#force-btn');
    await until('the force on the tip', async () => (await api.get('/api/state')).force_active === true, { timeoutMs: 5000, everyMs: 50 });
    await page.waitForFunction(() => /Pushing the tip with \(5\.0, 0\.0, -3\.0\) mN/.test(document.getElementById('disturbance-msg').textContent), null, { timeout: 3000 });
    await until('the force over', async () => (await api.get('/api/state')).force_active === false, { timeoutMs: 10000 });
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
    assert.equal(await page.evaluate(() => window.softarm.leaseState()), 'mine', 'still in control');
    await shot(page, '07-trial-running');
    await new Promise((r) => setTimeout(r, 1500));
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
    await page.click('#tab-live');
  });

  it('Escape is the e-stop, even from a text field; Reset leaves it', async () => {
    await page.focus('#trial-name');
    await page.keyboard.press('Escape');
    await until('e-stop', async () => (await api.get('/api/state')).mode === 'estop');
    await page.waitForFunction(() => document.getElementById('mode').dataset.mode === 'estop', null, { timeout: 3000 });
    assert.equal(await page.textContent('#mode'), 'E-STOP');
    assert.ok(await page.isEnabled('#reset-btn'));
    await shot(page, '10-estop');
    await page.click('#reset-btn');
    await until('idle again', async () => (await api.get('/api/state')).mode === 'idle');
    await page.waitForFunction(() => document.getElementById('mode').dataset.mode === 'idle', null, { timeout: 3000 });
  });

  it('shows a lost server, reconnects by itself and resyncs', async () => {
    const port = server.port;
    const seqBefore = await page.evaluate(() => window.softarm.app.state.seq);
    await stopServer(server, 'SIGKILL');
    await page.waitForFunction(() => ['disconnected', 'reconnecting'].includes(document.getElementById('conn').dataset.state), null, { timeout: 5000 });
    assert.ok(await page.isVisible('#banner'));
    assert.match(await page.textContent('#banner'), /Connection to the server lost/);
    assert.ok(await page.isDisabled('#trial-start'), 'controls disabled while disconnected');
    await shot(page, '11-disconnected');

    server = await startServer({ token, db, port });
    api = apiClient(server.base, token);
    await connected(page);
    await page.waitForFunction((s) => window.softarm.app.state.seq < s, seqBefore, { timeout: 5000 });
    assert.ok(await page.isHidden('#banner'));
    assert.equal(await page.evaluate(() => window.softarm.leaseState()), 'free', 'the lease ended with the old connection');
    assert.match(await page.textContent('#control-reason'), /Take control again/);
    const listed = await page.evaluate(() => window.softarm.trials.trials.map((t) => t.id));
    assert.ok(listed.includes(stoppedId) && listed.includes(completedId), 'trials resynced from the same log');
    await shot(page, '12-reconnected');
  });

  it('raised no page errors', () => {
    assert.deepEqual(pageErrors, []);
  });
});
