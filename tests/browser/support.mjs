// Helpers of the browser tests: a real `softarm serve` on the simulated plant, the HTTP API from
// Node, headless Chromium (Debian's, never a downloaded build) and polling.

import { spawn } from 'node:child_process';
import { once } from 'node:events';
import fs from 'node:fs';
import path from 'node:path';
import { randomBytes } from 'node:crypto';

export const env = {
  bin: process.env.SOFTARM_BIN,
  source: process.env.SOFTARM_SOURCE_DIR,
  artefacts: process.env.SOFTARM_ARTEFACTS,
};

export function requireEnv() {
  const missing = Object.entries({ SOFTARM_BIN: env.bin, SOFTARM_SOURCE_DIR: env.source, SOFTARM_ARTEFACTS: env.artefacts })
    .filter(([, v]) => !v).map(([k]) => k);
  if (missing.length) throw new Error(`set ${missing.join(', ')} (CTest does: ctest -R browser)`);
  fs.mkdirSync(env.artefacts, { recursive: true });
}

// Debian's chromium (CHROMIUM_BIN overrides), found on PATH.
export function chromiumPath() {
  if (process.env.CHROMIUM_BIN) return process.env.CHROMIUM_BIN;
  for (const dir of (process.env.PATH || '').split(path.delimiter)) {
    for (const name of ['chromium', 'chromium-browser']) {
      const candidate = path.join(dir, name);
      try {
        fs.accessSync(candidate, fs.constants.X_OK);
        return candidate;
      } catch { /* next */ }
    }
  }
  throw new Error('chromium not found on PATH: scripts/setup.sh installs Debian\'s chromium');
}

export const newToken = () => randomBytes(12).toString('hex');

// Starts `softarm serve` and resolves once it printed its dashboard URL (the bound port is in it).
export async function startServer({ token, db, port = 0, timeScale = 4, extra = [] }) {
  const args = ['serve', '--preset', 'fma-2', '--plant', 'sim', '--listen', `127.0.0.1:${port}`, '--token', token,
    '--db', db, '--time-scale', String(timeScale), '--web-root', path.join(env.source, 'web'), ...extra];
  const child = spawn(env.bin, args, { stdio: ['ignore', 'pipe', 'pipe'] });
  let stderr = '';
  child.stderr.on('data', (d) => { stderr += d; });
  const url = await new Promise((resolve, reject) => {
    let out = '';
    const timer = setTimeout(() => reject(new Error(`softarm serve printed no URL in 20 s; stderr: ${stderr}`)), 20000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/dashboard: (http:\/\/\S+)/);
      if (m) {
        clearTimeout(timer);
        resolve(m[1]);
      }
    });
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`softarm serve exited (${code}) before printing its URL; stderr: ${stderr}`));
    });
  });
  child.stdout.resume();
  const parsed = new URL(url);
  return { child, url, base: parsed.origin, port: Number(parsed.port), stderr: () => stderr };
}

export async function stopServer(server, signal = 'SIGTERM') {
  if (!server || server.child.exitCode !== null || server.child.signalCode !== null) return;
  const exited = once(server.child, 'exit');
  server.child.kill(signal);
  const timer = setTimeout(() => server.child.kill('SIGKILL'), 10000);
  await exited;
  clearTimeout(timer);
}

export function apiClient(base, token) {
  const call = async (method, route, body) => {
    const response = await fetch(base + route, {
      method,
      headers: { Authorization: `Bearer ${token}`, ...(body ? { 'Content-Type': 'application/json' } : {}) },
      body: body ? JSON.stringify(body) : undefined,
    });
    const text = await response.text();
    let json = null;
    try { json = JSON.parse(text); } catch { json = null; }
    return { status: response.status, json, text };
  };
  return {
    get: async (route) => {
      const r = await call('GET', route);
      if (r.status !== 200) throw new Error(`GET ${route}: ${r.status} ${r.text}`);
      return r.json;
    },
    call,
  };
}

// Polls fn until it returns a truthy value; the last error or value is in the failure message.
export async function until(what, fn, { timeoutMs = 15000, everyMs = 100 } = {}) {
  const deadline = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try {
      last = await fn();
      if (last) return last;
    } catch (e) {
      last = e;
    }
    if (Date.now() > deadline) throw new Error(`timed out after ${timeoutMs} ms waiting for ${what}; last: ${last instanceof Error ? last.message : JSON.stringify(last)}`);
    await new Promise((r) => setTimeout(r, everyMs));
  }
}

export const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

export async function shot(page, name) {
  const file = path.join(env.artefacts, `${name}.png`);
  await page.screenshot({ path: file });
  return file;
}
