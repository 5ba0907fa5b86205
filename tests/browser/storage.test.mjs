// The dashboard when the trial log's disk runs short (issue 9, item 3): a real `softarm serve` with
// its database on a small tmpfs that another program fills. The page shows why the trial ended
// (event log, Trials tab) and that the disk is low (status bar), and a trial it asks for is
// refused with the reason; once there is room again the badge goes. Mounting needs root: without
// it the test says so and is skipped.
import { after, before, describe, it } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { chromium } from 'playwright-core';

import { apiClient, chromiumPath, newToken, requireEnv, shot, startServer, stopServer, until } from './support.mjs';

let tmp;
let disk;
let mounted = false;
let server;
let browser;
let page;
let api;
const pageErrors = [];

function freeBytes(dir) {
  const s = fs.statfsSync(dir);
  return s.bavail * s.bsize;
}

describe('dashboard on a filling disk', { timeout: 120000 }, () => {
  before(async () => {
    requireEnv();
    tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'softarm-browser-disk-'));
    disk = path.join(tmp, 'disk');
    fs.mkdirSync(disk);
    mounted = process.getuid?.() === 0 && spawnSync('mount', ['-t', 'tmpfs', '-o', 'size=40m', 'tmpfs', disk]).status === 0;
    if (!mounted) return;
    const token = newToken();
    server = await startServer({ token, db: path.join(disk, 'trials.db'), extra: ['--min-free-mb', '16'] });
    api = apiClient(server.base, token);
    browser = await chromium.launch({ executablePath: chromiumPath(), headless: true });
    const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 } });
    page = await ctx.newPage();
    page.on('pageerror', (e) => pageErrors.push(e.message));
    await page.goto(server.url);
    await page.waitForFunction(() => document.getElementById('conn').textContent === 'connected', null, { timeout: 15000 });
  });

  after(async () => {
    await browser?.close();
    await stopServer(server);
    if (mounted) spawnSync('umount', ['-l', disk]);
    if (tmp) fs.rmSync(tmp, { recursive: true, force: true });
  });

  it('shows why the trial failed and that the disk is low, and refuses a trial with the reason', async (t) => {
    if (!mounted) return t.skip('mounting a tmpfs needs root');
    assert.ok(await page.isHidden('#storage-badge'), 'no storage badge while the disk has room');
    const started = await api.call('POST', '/api/trials', { name: 'on a small disk', estimator: 'integral' });
    assert.equal(started.status, 201, started.text);
    const id = started.json.id;
    await until('samples logged', async () => (await api.get(`/api/trials/${id}`)).samples > 500);

    // another program leaves 10 MiB free: below the 16 MiB margin, with room enough that the log's
    // own writes cannot run out of space before the server sees the margin crossed
    fs.writeFileSync(path.join(disk, 'filler'), Buffer.alloc(freeBytes(disk) - (10 << 20)));
    await until('the trial failed', async () => (await api.get(`/api/trials/${id}`)).status === 'failed');
    await page.waitForFunction((i) => [...document.querySelectorAll('#events li')].some((li) => li.textContent.includes(`trial #${i} failed`) && /disk space low/.test(li.textContent)), id, { timeout: 15000 });
    await page.waitForFunction(() => !document.getElementById('storage-badge').hidden, null, { timeout: 15000 });
    assert.equal(await page.textContent('#storage-badge'), 'disk low');
    assert.match(await page.getAttribute('#storage-badge', 'title'), /MiB free, below the 16.0 MiB margin/);

    // the page's own start is refused, and says why
    await page.fill('#trial-name', 'refused');
    await page.click('#trial-start');
    await page.waitForFunction(() => /Not started \(insufficient_storage\): disk space low/.test(document.getElementById('trial-msg').textContent), null, { timeout: 15000 });
    await shot(page, 'storage-1-disk-low');

    // the Trials tab: the status and, on the row and in the detail, the reason
    await page.click('#tab-trials');
    const row = `#trials-table tr[data-id="${id}"]`;
    await page.waitForSelector(row, { timeout: 15000 });
    assert.equal(await page.textContent(`${row} .status`), 'failed');
    assert.match(await page.getAttribute(`${row} .status`, 'title'), /disk space low/);
    await page.click(row);
    await page.waitForFunction(() => /failed \(disk space low/.test(document.getElementById('detail-sub').textContent), null, { timeout: 15000 });
    await shot(page, 'storage-2-trial-failed');

    // room again: the badge goes
    fs.rmSync(path.join(disk, 'filler'));
    await page.waitForFunction(() => document.getElementById('storage-badge').hidden, null, { timeout: 15000 });
    assert.deepEqual(pageErrors, []);
  });
});
