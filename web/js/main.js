// The softarm dashboard: one page on the public HTTP API and the WebSocket /ws, nothing else,
// so whatever it does a script can do too. Live page: the arm in two views (click / drag / keys
// set the target), live plots, and the controls; Trials page: the log, downloads and figures.

import { Api, pageToken, rememberToken, tokenFromInput } from './api.js';
import { Link } from './link.js';
import { ArmViews } from './views.js';
import { LivePlots } from './plots.js';
import { TrialsPage } from './trials.js';
import { pathPolyline } from './path.js';
import { clockTime, el, fixed, fmtMm, fmtPointMm, sig } from './format.js';

const $ = (id) => document.getElementById(id);
const kStatusPeriodMs = 100;     // status texts refresh at 10 Hz
const kStaleStateMs = 1000;      // no state for this long while connected: say so
const kConfigPollMs = 5000;      // gains and estimator parameters changed by someone else
const kGains = ['kp', 'km', 'kv', 'alpha', 'ki'];

const app = {
  token: pageToken(),
  config: null,
  state: null,
  client: null,                  // our name on the server ("client-7")
  holder: undefined,             // lease holder: undefined unknown, null free, or a client name
  leaseTimeoutS: 5,
  authProblem: false,
  hello: false,
  hadLease: false,
  downSince: 0,
  stateTimes: [],
  lastStateAt: 0,
  helloAt: 0,
  trialNames: new Map(),
  page: 'live',
  stability: null,
  forcedGains: false,
  switchPending: new Set(),      // our anti-windup or shaping change on its way to the loop (the box's id)
};

const api = new Api(app.token);
const link = new Link(() => {
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  return `${scheme}://${location.host}/ws${app.token ? `?token=${encodeURIComponent(app.token)}` : ''}`;
});

// --- lease ---------------------------------------------------------------------------------------

function leaseState() {
  if (!link.isOpen() || !app.hello || app.holder === undefined) return 'offline';
  if (app.holder === null) return 'free';
  return app.holder === app.client ? 'mine' : 'other';
}

function canControl() {
  const lease = leaseState();
  return lease === 'mine' || lease === 'free';
}

function setHolder(holder) {
  const before = leaseState();
  app.holder = holder;
  if (holder !== app.client) api.leaseKey = '';
  const after = leaseState();
  if (before !== after) {
    if (after === 'mine') logEvent('you have control');
    else if (after === 'other') logEvent(`${holder} has control`, 'warn');
    else if (after === 'free' && before !== 'offline') logEvent('control released');
  }
  renderControlState();
}

async function toggleLease() {
  const lease = leaseState();
  try {
    if (lease === 'mine') {
      await link.request({ type: 'release' });
      setHolder(null);
    } else if (lease === 'free') {
      const reply = await link.request({ type: 'acquire' });
      if (reply.granted && reply.key) api.leaseKey = reply.key;
      setHolder(reply.holder ?? null);
      if (!reply.granted) logEvent(`control refused: ${reply.holder} has it`, 'warn');
      app.hadLease = false;
    }
  } catch (e) {
    logEvent(`lease: ${e.message}`, 'bad');
  }
}

// The lease ends after lease.timeout_s without a message from its holder: keep it alive.
setInterval(() => {
  if (leaseState() === 'mine') link.post({ type: 'ping' });
}, 1500);

// HTTP requests that need control (trials, gains, disturbance, e-stop reset) are refused with
// 409 lease_held while a WebSocket client holds the lease, unless they name it: every lease the
// server grants comes with a key, which api sends as X-Softarm-Lease while this page holds it.

// --- rendering of the control state ---------------------------------------------------------------

function renderControlState() {
  const lease = leaseState();
  const text = $('lease-text');
  const button = $('lease-btn');
  text.className = `lease-text ${lease}`;
  if (lease === 'mine') {
    text.textContent = `you have control (${app.client})`;
    button.textContent = 'Release control';
    button.disabled = false;
  } else if (lease === 'free') {
    text.textContent = 'control: free — nobody holds it';
    button.textContent = 'Take control';
    button.disabled = false;
  } else if (lease === 'other') {
    text.textContent = `view only — ${app.holder} has control`;
    button.textContent = 'Take control';
    button.disabled = true;
    button.title = `${app.holder} holds the lease; it ends when they release it or close their page`;
  } else {
    text.textContent = 'control: — (not connected)';
    button.textContent = 'Take control';
    button.disabled = true;
  }
  if (lease !== 'other') button.title = lease === 'mine' ? 'Let someone else control' : 'Lock control to this page (others become view-only)';

  const allowed = canControl();
  for (const fs of document.querySelectorAll('fieldset[data-control]')) fs.disabled = !allowed;
  views.setReadonly(!allowed);
  const reason = $('control-reason');
  if (lease === 'other') {
    reason.hidden = false;
    reason.className = 'reason';
    reason.textContent = `View only: ${app.holder} holds the control lease, so targets, estimator, trials, gains and disturbances are disabled here. ` +
      `The lease ends when they release it, close their page, or stay silent for ${fixed(app.leaseTimeoutS, 0)} s. E-STOP still works.`;
  } else if (lease === 'offline') {
    reason.hidden = false;
    reason.className = 'reason bad';
    reason.textContent = app.authProblem ? 'No access: the server refused the token. Controls are disabled.' : 'Not connected to the server: controls are disabled until it is back.';
  } else if (app.hadLease) {
    reason.hidden = false;
    reason.className = 'reason';
    reason.textContent = 'The connection dropped and the server ended your control lease; the arm holds its last target. Take control again to continue.';
  } else {
    reason.hidden = true;
  }
  renderMode();
  renderTrialControls();
  document.getElementById('trial-delete').disabled = !allowed || trials.selected === null ||
    trials.trials.find((t) => t.id === trials.selected)?.status === 'running';
}

function renderMode() {
  const mode = app.state?.mode;
  const pill = $('mode');
  const labels = { idle: ['idle', ''], running: ['running', 'pill-ok'], estop: ['E-STOP', 'pill-bad'], fault: ['FAULT', 'pill-bad'] };
  const [label, cls] = labels[mode] || ['mode —', ''];
  pill.textContent = label;
  pill.className = `pill ${cls}`;
  pill.dataset.mode = mode || '';
  const stopped = mode === 'estop' || mode === 'fault';
  const reset = $('reset-btn');
  reset.disabled = !(stopped && canControl());
  reset.classList.toggle('attention', stopped);
  reset.title = stopped ? (canControl() ? 'Leave e-stop / fault: the controller takes over again' : 'Needs control (someone else holds the lease)') : 'Only after an e-stop or fault';
}

function renderTrialControls() {
  const id = app.state?.trial_id ?? null;
  const running = id !== null && id !== undefined;
  $('trial-start').disabled = running;
  $('trial-stop').disabled = !running;
  const name = running ? app.trialNames.get(id) : null;
  $('trial-status').textContent = running ? `#${id}${name ? ` “${name}”` : ''} running` : 'no trial running';
  $('trial-now').textContent = running ? `#${id} running` : 'none';
}

// --- connection and status ----------------------------------------------------------------------

function showBanner(html, { kind = 'bad', tokenForm = false, retry = false } = {}) {
  const banner = $('banner');
  banner.hidden = false;
  banner.className = `banner ${kind === 'info' ? 'info' : ''}`;
  $('banner-text').innerHTML = html;
  $('token-form').hidden = !tokenForm;
  $('retry-btn').hidden = !retry;
}

function hideBanner() { $('banner').hidden = true; }

function renderConnection() {
  const pill = $('conn');
  const now = performance.now();
  let state;
  let text;
  let cls;
  if (app.authProblem) {
    state = 'unauthorized'; text = 'token refused (401)'; cls = 'pill-bad';
  } else if (link.status === 'open' && app.hello) {
    const age = now - app.lastStateAt;
    if (age > kStaleStateMs) { state = 'stale'; text = `connected, no data ${fixed(age / 1000, 0)} s`; cls = 'pill-warn'; }
    else { state = 'connected'; text = 'connected'; cls = 'pill-ok'; }
  } else if (link.status === 'waiting') {
    const wait = Math.max(0, (link.retryAt - now) / 1000);
    state = 'disconnected'; text = `disconnected · retry in ${fixed(wait, 0)} s`; cls = 'pill-bad';
  } else {
    state = app.downSince ? 'reconnecting' : 'connecting'; text = app.downSince ? 'reconnecting…' : 'connecting…'; cls = 'pill-wait';
  }
  pill.textContent = text;
  pill.className = `pill ${cls}`;
  pill.dataset.state = state;
  document.body.classList.toggle('offline', state !== 'connected' && state !== 'stale');
  if (app.downSince && !app.authProblem && state !== 'connected' && state !== 'stale') {
    const since = clockTime(new Date(Date.now() - (now - app.downSince)));
    showBanner(`<b>Connection to the server lost</b> at ${since}; reconnecting by itself (attempt ${link.attempt}). ` +
      'The arm holds its last target; an E-STOP pressed now only reaches the server once it answers.', { retry: true });
  }
}

async function checkAccess() {
  try {
    await api.get('/api/state');
    return true;
  } catch (e) {
    if (e.status === 401) {
      onUnauthorized();
      return false;
    }
    return e.status !== 0;
  }
}

function onUnauthorized() {
  if (app.authProblem) return;
  app.authProblem = true;
  const origin = `${location.protocol}//${location.host}`;
  showBanner(`<b>The server refused the access token (401).</b> This page needs the URL that <code>softarm serve</code> prints when it starts, ` +
    `<code>dashboard: ${origin}/?token=…</code> (the token changes at every start unless the server is given <code>--token T</code>). ` +
    'Open that URL, or paste it or the token here:', { tokenForm: true });
  renderConnection();
  renderControlState();
}

$('token-form').addEventListener('submit', (event) => {
  event.preventDefault();
  const token = tokenFromInput($('token-input').value);
  if (!token) return;
  rememberToken(token);
  const url = new URL(location.href);
  url.searchParams.set('token', token);
  location.replace(url.toString());  // the server sets its cookie on /?token=
});
$('retry-btn').addEventListener('click', () => link.retryNow());

link.addEventListener('status', () => renderConnection());

link.addEventListener('down', async () => {
  const wasUp = app.hello;
  if (app.hello && app.client && app.holder === app.client) app.hadLease = true;
  app.hello = false;
  app.holder = undefined;
  api.leaseKey = '';
  if (wasUp) {
    app.downSince = performance.now();
    logEvent('connection lost', 'bad');
  }
  renderControlState();
  renderConnection();
  if (!app.authProblem) await checkAccess();
});

link.addEventListener('hello', (event) => {
  const msg = event.detail;
  app.hello = true;
  app.helloAt = performance.now();
  app.authProblem = false;
  app.client = msg.client || null;
  app.leaseTimeoutS = msg.lease?.timeout_s ?? app.leaseTimeoutS;
  if (app.downSince) logEvent('reconnected; state resynced from hello', 'warn');
  else logEvent(`connected as ${app.client}`);
  if (app.downSince) {
    // what the page said about the old connection no longer holds
    for (const id of ['target-msg', 'trial-msg', 'disturbance-msg', 'gains-msg']) formMsg(id, '');
    views.setNearest(null);
    views.clearTrail();
  }
  app.downSince = 0;
  hideBanner();
  if (msg.config) applyConfig(msg.config);
  app.holder = msg.lease ? msg.lease.holder ?? null : null;
  if (msg.state) onState(msg.state);
  renderControlState();
  renderConnection();
  loadWorkspace();
  loadStability();
  pollTune();  // a tune started before (this page or another) shows its progress
  trials.refresh();
});

link.addEventListener('state', (event) => onState(event.detail));
link.addEventListener('lease', (event) => setHolder(event.detail.holder ?? null));
link.addEventListener('event', (event) => onServerEvent(event.detail));

api.onUnauthorized = onUnauthorized;

// --- state ---------------------------------------------------------------------------------------

function onState(state) {
  if (!state || state.type !== 'state') return;
  const previousMode = app.state?.mode;
  const previousTrial = app.state?.trial_id ?? null;
  const previousEstimator = app.state?.estimator;
  app.state = state;
  if (state.estimator !== previousEstimator) renderEstimatorParams();
  const now = performance.now();
  app.lastStateAt = now;
  app.stateTimes.push(now);
  while (app.stateTimes.length && app.stateTimes[0] < now - 2000) app.stateTimes.shift();
  views.setState(state);
  renderActivePath(state);
  plots.push(state);
  if (state.mode !== previousMode || (state.trial_id ?? null) !== previousTrial) {
    renderMode();
    renderTrialControls();
  }
}

let lastStatus = 0;
function renderStatus(now) {
  if (now - lastStatus < kStatusPeriodMs) return;
  lastStatus = now;
  renderConnection();
  const s = app.state;
  if (!s) return;
  const timeScale = app.config?.time_scale;
  $('loop-rate').textContent = fixed(s.loop?.rate_hz, 0);
  $('loop-rate').title = timeScale && timeScale !== 1 ? `wall-clock rate; the simulation runs ×${timeScale}` : '';
  const overruns = $('loop-overruns');
  overruns.textContent = s.loop?.overruns ?? '—';
  const age = s.tracker_frame_age_s;
  const ageEl = $('tracker-age');
  ageEl.textContent = Number.isFinite(age) ? fixed(age * 1000, 0) : '—';
  ageEl.className = !Number.isFinite(age) ? '' : age > 0.5 ? 'bad' : age > 0.1 ? 'warn' : '';
  // states received in the last 2 s, once the connection is 2 s old (the hello burst is not a rate)
  $('stream-rate').textContent = app.hello && now - app.helloAt >= 2000 ? fixed(app.stateTimes.length / 2, 0) : '—';
  $('sim-time').textContent = fixed(s.t_s, 1);
  $('force-badge').hidden = !s.force_active;
  $('gains-badge').hidden = !app.forcedGains;
  // The trial log's disk: low on space or failing (trials are refused, a running one ended).
  const storage = s.storage;
  const storageBadge = $('storage-badge');
  storageBadge.hidden = !storage || storage.state === 'ok';
  if (!storageBadge.hidden) {
    storageBadge.textContent = storage.state === 'low' ? 'disk low' : 'log not writable';
    storageBadge.title = storage.message ?? '';
  }

  const ids = ['x', 'y', 'z'];
  ids.forEach((a, i) => {
    $(`tip-${a}`).textContent = fmtMm(s.tip_m?.[i]);
    $(`target-${a}`).textContent = fmtMm(s.target_m?.[i]);
  });
  if (Array.isArray(s.tip_m) && Array.isArray(s.target_m)) {
    const e = s.tip_m.map((v, i) => v - s.target_m[i]);
    const norm = Math.hypot(...e);
    $('err-readout').textContent = `|e| ${fmtMm(norm, 2)}   (${e.map((v) => fmtMm(v, 2)).join(', ')})`;
    $('err-readout').dataset.errorM = String(norm);
  }
  const est = s.estimator;
  for (const b of document.querySelectorAll('[data-estimator]')) b.classList.toggle('active', b.dataset.estimator === est);
  const set = app.config?.rbfnn?.set;
  $('estimator-now').textContent = est ? `active: ${est}${est.startsWith('rbfnn') && set ? ` (“${set}” set)` : ''}${s.anti_windup === false ? ', no anti-windup' : ''}${s.shaping ? ', shaped reference' : ''}` : '';
  // The loop's settings, except while a change of ours is on its way (no flicker back).
  for (const [id, on] of [['anti-windup', s.anti_windup], ['shaping', s.shaping]])
    if (typeof on === 'boolean' && !app.switchPending.has(id)) $(id).checked = on;
  fillTargetInputs(false);
}

// --- config, workspace, estimator parameters ------------------------------------------------------

function applyConfig(config) {
  const first = !app.config;
  app.config = config;
  $('preset').textContent = `${config.preset} · ${config.plant} plant · ${config.fmas} FMA${config.fmas > 1 ? 's' : ''}${config.time_scale && config.time_scale !== 1 ? ` · time ×${config.time_scale}` : ''}`;
  views.setModel({ lengthM: config.model?.length_m ?? 0.02, links: config.model?.n ?? 3, fmas: config.fmas ?? 1 });
  const hasPressures = (config.limits?.p_max_kpa ?? 0) > 0;
  plots.configure({ fmas: config.fmas ?? 1, uUnit: hasPressures ? 'kPa' : 'model units', hasPressures });
  trials.setRegulated(config.regulated);
  trials.setUnit(config.preset, hasPressures ? 'kPa' : 'model units');
  renderEstimatorParams();
  fillGains(false);
  const sim = config.plant === 'sim';
  $('force-btn').disabled = !sim;
  $('disturbance-msg').textContent = sim ? '' : 'Disturbances act on the simulated plant only.';
  if (first) fillTargetInputs(true);
}

function renderEstimatorParams() {
  const c = app.config;
  if (!c) return;
  const r = c.rbfnn || {};
  const j = c.rbfnn_joint || {};
  const active = app.state?.estimator || c.estimator;
  $('estimator-params').replaceChildren(
    el('div', { class: active === 'integral' ? 'on' : '' }, el('b', { text: 'integral (12)' }),
      `kI ${sig(c.gains?.ki)} · ${c.mapping} mapping · regulates ${(c.regulated || []).join(', ')}`),
    el('div', { class: active === 'rbfnn' ? 'on' : '' }, el('b', { text: `RBFNN “${r.set}”` }),
      `${r.neurons} neurons, width ${sig(r.width, 3)}${r.normalise ? ', normalised inputs' : ''}; first fit after ${r.first_batch} pairs, refit every ${r.batch}, window ${r.window}`),
    el('div', { class: active === 'rbfnn-residual' ? 'on' : '' }, el('b', { text: 'RBFNN + (12)' }),
      `θ̂ = W Φ(x*) + ∫ kI e: the “${r.set}” networks as feedforward, (12) on what error remains`),
    el('div', { class: active === 'rbfnn-joint' ? 'on' : '' }, el('b', { text: 'joint RBFNN + (12)' }),
      `one network (${(c.regulated || []).join(', ')}) → every joint variable: ${j.grid}^${(c.regulated || []).length} centres, ${j.neurons} neurons, width ${sig(j.width, 3)}; plus (12)`));
  if (r.set) $('rbfnn-set').value = r.set;
}

async function loadWorkspace() {
  try {
    const ws = await api.get('/api/workspace');
    views.setWorkspace(ws.points_m);
  } catch (e) {
    views.setWorkspace(null);  // 404 on a server without the route: the views draw no workspace
  }
}

// Gains and estimator parameters changed by someone else (polled) or by an estimator event.
async function refreshConfig() {
  try {
    const config = await api.get('/api/config');
    const changed = JSON.stringify(config.gains) !== JSON.stringify(app.config?.gains) ||
      JSON.stringify(config.rbfnn) !== JSON.stringify(app.config?.rbfnn);
    app.config = config;
    if (changed) {
      renderEstimatorParams();
      fillGains(false);
      loadStability();
    }
  } catch { /* the connection status tells */ }
}

setInterval(() => {
  if (app.hello && !document.hidden) refreshConfig();
}, kConfigPollMs);

// --- messages under the forms ------------------------------------------------------------------------

// text, or a node (the unreachable-target message with its button)
function formMsg(id, content, kind = '') {
  const box = $(id);
  box.className = `msg ${kind}`;
  if (content instanceof Node) box.replaceChildren(content);
  else box.textContent = content;
}

// --- target ----------------------------------------------------------------------------------------

let targetInFlight = false;
let targetQueued = null;
let lastAccepted = null;
let lastRequested = null;

function sendTarget(point) {
  if (!canControl()) {
    formMsg('target-msg', leaseState() === 'other' ? `View only: ${app.holder} has control.` : 'Not connected.', 'error');
    return;
  }
  if (!point.every(Number.isFinite)) return;
  targetQueued = point;
  lastRequested = point;
  if (targetInFlight) return;
  (async () => {
    while (targetQueued) {
      const wanted = targetQueued;
      targetQueued = null;
      targetInFlight = true;
      try {
        const reply = await link.request({ type: 'target', target_m: wanted });
        const accepted = reply.result?.target_m || wanted;
        lastAccepted = { p: accepted, at: performance.now() };
        views.setNearest(null);
        formMsg('target-msg', `Target ${fmtPointMm(accepted)} accepted.`, 'ok');
      } catch (e) {
        lastAccepted = null;
        onTargetRefused(wanted, e);
      } finally {
        targetInFlight = false;
      }
    }
    views.setPreview(null);
  })();
}

function onTargetRefused(wanted, e) {
  if (e.code === 'unreachable' && Array.isArray(e.details?.nearest_m)) {
    const nearest = e.details.nearest_m;
    views.setNearest(nearest);
    const go = el('button', { type: 'button', id: 'go-nearest', text: 'Go to nearest' });
    go.addEventListener('click', () => sendTarget(nearest));
    formMsg('target-msg', el('span', { 'data-code': 'unreachable' },
      el('b', { text: 'Unreachable: ' }), `${fmtPointMm(wanted)} is outside the workspace. Nearest reachable point `,
      el('b', { id: 'nearest-text', text: fmtPointMm(nearest) }), ' (marked ◇).', go), 'error');
  } else {
    formMsg('target-msg', `Target refused (${e.code}): ${e.message}`, 'error');
  }
}

function onViewTarget(point, phase) {
  if (phase === 'refused') {
    formMsg('target-msg', leaseState() === 'other' ? `View only: ${app.holder} has control; the target stays where it is.` : 'Not connected: the target cannot be set.', 'error');
    return;
  }
  if (pathKind() === 'waypoints') {  // clicks add waypoints instead of moving the target
    if (phase === 'end') addWaypoint(point);
    return;
  }
  views.setPreview(phase === 'end' ? null : point);
  sendTarget(point);
}

function nudgeBase() {
  if ((targetInFlight || targetQueued) && lastRequested) return [...lastRequested];
  if (lastAccepted && performance.now() - lastAccepted.at < 300) return [...lastAccepted.p];
  return app.state?.target_m ? [...app.state.target_m] : null;
}

function fillTargetInputs(force) {
  const t = app.state?.target_m;
  if (!t) return;
  const form = $('target-form');
  if (!force && form.contains(document.activeElement)) return;
  ['x', 'y', 'z'].forEach((a, i) => { $(`set-${a}`).value = fixed(t[i] * 1000, 2); });
}

$('target-form').addEventListener('submit', (event) => {
  event.preventDefault();
  const p = ['x', 'y', 'z'].map((a) => Number($(`set-${a}`).value) / 1000);
  sendTarget(p);
  document.activeElement?.blur();
});

// --- path ------------------------------------------------------------------------------------------

// A path as the server takes it (README, "Moving setpoints"): drawn dashed on both views while it
// is edited, sent with its centre (the target when it was drawn) so what runs is what was drawn.
const pathEdit = { waypoints: [], center: null };
const pathKind = () => $('path-kind').value;

function pathFromForm() {
  const kind = pathKind();
  if (kind === 'waypoints') {
    if (!pathEdit.waypoints.length) return null;
    return { kind, points: pathEdit.waypoints.map((w) => [...w]), interpolation: $('path-interpolation').value };
  }
  const center = pathEdit.center || app.state?.target_m;
  if (!center) return null;
  const common = { period_s: Number($('path-period').value), phase_rad: Number($('path-phase').value) || 0, center_m: [...center] };
  const size = Number($('path-size').value) / 1000;
  return kind === 'sine' ? { kind, axis: $('path-axis').value, amplitude_m: size, ...common }
    : { kind, plane: $('path-plane').value, radius_m: size, ...common };
}

function renderPathForm() {
  const kind = pathKind();
  for (const node of document.querySelectorAll('[data-path-for]')) node.hidden = !node.dataset.pathFor.split(' ').includes(kind);
  $('path-size-name').textContent = kind === 'circle' ? 'radius' : 'amplitude';
  $('path-hint').textContent = kind === 'waypoints'
    ? `clicks in the views add waypoints (${pathEdit.waypoints.length} so far; the first is the current target)`
    : 'centred on the current target';
  const path = pathFromForm();
  // Sine and circle are drawn once the form is used (its centre is then fixed).
  const valid = path && (path.kind === 'waypoints' ? path.points.length >= 2
    : pathEdit.center !== null && path.period_s > 0 && Number.isFinite(path.center_m[0]));
  views.setPathPreview(valid ? pathPolyline(path) : null);
}

function addWaypoint(point) {
  if (!pathEdit.waypoints.length) {
    const start = app.state?.target_m;
    if (!start) return;
    pathEdit.waypoints.push([0, ...start]);
  }
  const step = Number($('path-step').value) > 0 ? Number($('path-step').value) : 1;
  pathEdit.waypoints.push([pathEdit.waypoints.at(-1)[0] + step, ...point]);
  renderPathForm();
}

for (const id of ['path-kind', 'path-axis', 'path-plane', 'path-size', 'path-period', 'path-phase', 'path-interpolation']) {
  $(id).addEventListener('input', () => {
    if (id === 'path-kind' || !pathEdit.center) pathEdit.center = app.state?.target_m ? [...app.state.target_m] : null;
    renderPathForm();
  });
}
$('path-form').addEventListener('focusin', () => {
  if (!pathEdit.center && app.state?.target_m) {
    pathEdit.center = [...app.state.target_m];
    renderPathForm();
  }
});
$('path-clear').addEventListener('click', () => { pathEdit.waypoints = []; renderPathForm(); });

$('path-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  if (!canControl()) {
    formMsg('path-msg', leaseState() === 'other' ? `View only: ${app.holder} has control.` : 'Not connected.', 'error');
    return;
  }
  const path = pathFromForm();
  if (!path) {
    formMsg('path-msg', pathKind() === 'waypoints' ? 'Click in the views to add waypoints first.' : 'No target to centre the path on yet.', 'error');
    return;
  }
  try {
    const reply = await link.request({ type: 'target', path });
    views.setNearest(null);
    views.setPathPreview(null);
    pathEdit.center = null;
    pathEdit.waypoints = [];
    renderPathForm();
    formMsg('path-msg', `Path ${reply.result?.path?.kind ?? path.kind} running.`, 'ok');
  } catch (e) {
    if (e.code === 'unreachable' && Array.isArray(e.details?.nearest_m)) {
      views.setNearest(e.details.nearest_m);
      formMsg('path-msg', el('span', { 'data-code': 'unreachable' }, el('b', { text: 'Unreachable: ' }),
        `at t = ${fixed(e.details.t_s, 2)} s the path is at ${fmtPointMm(e.details.position_m)}, outside the workspace; nearest reachable point `,
        el('b', { id: 'path-nearest-text', text: fmtPointMm(e.details.nearest_m) }), ' (marked ◇).'), 'error');
    } else {
      formMsg('path-msg', `Path refused (${e.code}): ${e.message}`, 'error');
    }
  }
});

$('path-hold').addEventListener('click', () => {
  if (app.state?.target_m) sendTarget([...app.state.target_m]);
});

// The active path, from the state: drawn solid while the target follows it.
let activePathKey = '';
function renderActivePath(state) {
  const path = state.path && typeof state.path === 'object' ? state.path : null;
  const { t_s: _t, ...shape } = path || {};
  const key = path ? JSON.stringify(shape) : '';
  if (key !== activePathKey) {
    activePathKey = key;
    views.setActivePath(path ? pathPolyline(path) : null);
  }
  $('path-now').textContent = path ? `${path.kind} running, t = ${fixed(path.t_s, 1)} s` : 'no path';
}

// --- keys ------------------------------------------------------------------------------------------

function typingIn(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable) return true;
  if (target.tagName === 'TEXTAREA' || target.tagName === 'SELECT') return true;
  return target.tagName === 'INPUT' && !['checkbox', 'radio', 'button', 'submit'].includes(target.type);
}

// Escape is the e-stop everywhere on the page, inputs included: it is the one key that must never
// be swallowed by whatever has the focus.
window.addEventListener('keydown', (event) => {
  if (event.key === 'Escape') {
    event.preventDefault();
    estop();
    return;
  }
  if (event.ctrlKey || event.metaKey || event.altKey || typingIn(event.target)) return;
  if (event.key === 'p' || event.key === 'P') {
    togglePause();
    return;
  }
  const moves = { ArrowLeft: [0, -1], ArrowRight: [0, 1], ArrowUp: [1, 1], ArrowDown: [1, -1], PageUp: [2, 1], PageDown: [2, -1] };
  const move = moves[event.key];
  if (!move || app.page !== 'live') return;
  event.preventDefault();
  const base = nudgeBase();
  const stepMm = Number($('step-mm').value);
  if (!base || !(stepMm > 0)) return;
  base[move[0]] += (move[1] * stepMm) / 1000;
  sendTarget(base);
}, true);

// --- e-stop ----------------------------------------------------------------------------------------

// Over the open WebSocket first: the message goes out on a connection that already exists, and
// the server acts on it as soon as it reads it. If the socket is down, or no ack comes within
// kEstopWsTimeoutMs (a socket that is open but stuck), POST /api/estop as well.
const kEstopWsTimeoutMs = 300;

async function estop() {
  const button = $('estop-btn');
  button.dataset.sent = String(Date.now());
  if (link.isOpen()) {
    try {
      await link.request({ type: 'estop' }, kEstopWsTimeoutMs);
      button.dataset.via = 'ws';
      logEvent('E-STOP sent', 'bad');
      return;
    } catch {
      // falls through to HTTP
    }
  }
  try {
    await api.post('/api/estop');
    button.dataset.via = 'http';
    logEvent('E-STOP sent', 'bad');
  } catch (e) {
    logEvent(`E-STOP FAILED: ${e.message}`, 'bad');
    showBanner(`<b>E-STOP did not reach the server:</b> ${e.message}. Cut the supply pressure by hand.`);
  }
}

$('estop-btn').addEventListener('click', estop);
$('reset-btn').addEventListener('click', async () => {
  try {
    await api.post('/api/estop/reset');  // the server's estop event logs it
  } catch (e) {
    logEvent(`reset refused: ${e.message}`, 'bad');
  }
});
$('lease-btn').addEventListener('click', toggleLease);

// --- estimator ---------------------------------------------------------------------------------------

// The estimator goes with the RBFNN set of the selector (a new set starts a fresh network; the
// same one keeps what it learnt), and a new set with the estimator in use.
async function sendEstimator(estimator, what) {
  try {
    await link.request({ type: 'estimator', estimator, rbfnn: $('rbfnn-set').value, anti_windup: $('anti-windup').checked, shaping: $('shaping').checked });
  } catch (e) {
    logEvent(`${what} refused: ${e.message}`, 'bad');
    renderEstimatorParams();  // the selector back on the set in force
  }
}

for (const button of document.querySelectorAll('[data-estimator]')) {
  button.addEventListener('click', () => sendEstimator(button.dataset.estimator, 'estimator'));
}
$('rbfnn-set').addEventListener('change', () =>
  sendEstimator(app.state?.estimator || app.config?.estimator || 'integral', 'RBFNN set'));
for (const id of ['anti-windup', 'shaping']) {
  $(id).addEventListener('change', async () => {
    app.switchPending.add(id);
    try {
      await sendEstimator(app.state?.estimator || app.config?.estimator || 'integral', id);
    } finally {
      app.switchPending.delete(id);
    }
  });
}

// --- trials ---------------------------------------------------------------------------------------

$('trial-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  const name = $('trial-name').value.trim();
  if (!name) return;
  const body = { name, estimator: app.state?.estimator || app.config?.estimator || 'integral', reset: $('trial-reset').checked };
  const duration = Number($('trial-duration').value);
  if ($('trial-duration').value !== '' && duration > 0) body.duration_s = duration;
  if ($('trial-target').checked && Array.isArray(app.state?.target_m)) body.target_m = app.state.target_m;
  try {
    const reply = await api.post('/api/trials', body);
    app.trialNames.set(reply.id, name);
    formMsg('trial-msg', `Trial #${reply.id} started (${body.estimator}${body.duration_s ? `, ${body.duration_s} s` : ', until stopped'}).`, 'ok');
  } catch (e) {
    formMsg('trial-msg', `Not started (${e.code}): ${e.message}`, 'error');
  }
});

$('trial-stop').addEventListener('click', async () => {
  const id = app.state?.trial_id;
  if (id === null || id === undefined) return;
  try {
    const trial = await api.post(`/api/trials/${id}/stop`);
    formMsg('trial-msg', `Trial #${id} ${trial.status}: ${trial.samples ?? trial.metrics?.samples ?? '?'} samples.`, 'ok');
  } catch (e) {
    formMsg('trial-msg', `Stop refused (${e.code}): ${e.message}`, 'error');
  }
});

// --- plans ---------------------------------------------------------------------------------------
// A plan (README "Trial plans"): loaded from a file, edited as JSON, saved, run as a trial. The
// server checks it completely; its problems (step, field, message) are listed under the text.

function showPlanProblems(problems) {
  const list = $('plan-problems');
  list.replaceChildren(...problems.map((p) => el('li', {
    text: `${p.step === null || p.step === undefined ? 'plan' : `step ${p.step}`}${p.field ? ` · ${p.field}` : ''}: ${p.message}`,
  })));
}

// The text as JSON, or null with the parse error shown as the one problem.
function planFromText() {
  const text = $('plan-text').value.trim();
  if (!text) {
    showPlanProblems([{ step: null, field: '', message: 'no plan: load a file or type one' }]);
    return null;
  }
  try {
    const plan = JSON.parse(text);
    showPlanProblems([]);
    return plan;
  } catch (e) {
    showPlanProblems([{ step: null, field: '', message: `not JSON: ${e.message}` }]);
    return null;
  }
}

$('plan-text').addEventListener('input', () => planFromText());
$('plan-file').addEventListener('change', async () => {
  const file = $('plan-file').files?.[0];
  if (!file) return;
  $('plan-text').value = await file.text();
  if (!$('plan-name').value) $('plan-name').value = file.name.replace(/\.json$/i, '');
  if (planFromText()) formMsg('plan-msg', `Loaded ${file.name}.`, 'ok');
});
$('plan-save').addEventListener('click', () => {
  const blob = new Blob([$('plan-text').value], { type: 'application/json' });
  const link = el('a', { href: URL.createObjectURL(blob), download: `${$('plan-name').value.trim() || 'plan'}.json` });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), 1000);
});
$('plan-run').addEventListener('click', async () => {
  const plan = planFromText();
  if (!plan) return;
  const name = $('plan-name').value.trim() || 'plan';
  try {
    const reply = await api.post('/api/trials', { name, plan });
    app.trialNames.set(reply.id, name);
    formMsg('plan-msg', `Trial #${reply.id} runs the plan (${plan.steps?.length ?? 0} steps, ${plan.duration_s} s).`, 'ok');
  } catch (e) {
    if (Array.isArray(e.details?.problems)) showPlanProblems(e.details.problems);
    formMsg('plan-msg', `Not started (${e.code}): ${e.details?.problems ? `${e.details.problems.length} problem(s), listed above` : e.message}`, 'error');
  }
});

// --- disturbance ---------------------------------------------------------------------------------

$('disturbance-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  const force = ['x', 'y', 'z'].map((a) => Number($(`force-${a}`).value) / 1000);
  const duration = Number($('force-duration').value);
  try {
    await api.post('/api/disturbance', { force_n: force, duration_s: duration });
    formMsg('disturbance-msg', `Pushing the tip with (${force.map((f) => fixed(f * 1000, 1)).join(', ')}) mN for ${fixed(duration, 1)} s.`, 'ok');
    logEvent(`disturbance ${fixed(Math.hypot(...force) * 1000, 1)} mN for ${fixed(duration, 1)} s`);
  } catch (e) {
    formMsg('disturbance-msg', `Refused (${e.code}): ${e.message}`, 'error');
  }
});

// --- gains and stability ---------------------------------------------------------------------------

function gainInputs() { return [...document.querySelectorAll('[data-gain]')]; }

function fillGains(force) {
  const gains = app.config?.gains;
  if (!gains) return;
  for (const input of gainInputs()) {
    if (!force && input.classList.contains('changed')) continue;
    input.value = gains[input.dataset.gain] ?? '';
    input.classList.remove('changed');
  }
}

// The report follows the editor as the user types: GET /api/stability?kp=.. is a dry run of the
// proposed gains (nothing is applied until Apply).
let proposedTimer = null;
let proposedSeq = 0;
function proposeGains() {
  clearTimeout(proposedTimer);
  proposedTimer = setTimeout(async () => {
    const changed = gainInputs().filter((input) => input.classList.contains('changed'));
    if (changed.length === 0) {
      renderStability(app.stability, 'current');
      return;
    }
    const query = new URLSearchParams();
    for (const input of changed) {
      if (input.value === '' || !Number.isFinite(Number(input.value))) return;
      query.set(input.dataset.gain, input.value);
    }
    const seq = ++proposedSeq;
    try {
      const report = await api.get(`/api/stability?${query}`);
      if (seq === proposedSeq) renderStability(report, 'draft');
    } catch { /* an invalid value is refused on Apply with its message */ }
  }, 150);
}

for (const input of gainInputs()) {
  input.addEventListener('input', () => {
    const current = app.config?.gains?.[input.dataset.gain];
    input.classList.toggle('changed', Number(input.value) !== current);
    proposeGains();
  });
}

$('gains-revert').addEventListener('click', () => {
  clearTimeout(proposedTimer);
  ++proposedSeq;
  fillGains(true);
  formMsg('gains-msg', '');
  renderStability(app.stability, 'current');
});

$('gains-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  clearTimeout(proposedTimer);
  ++proposedSeq;  // a dry run still in flight must not overwrite the answer to Apply
  const body = {};
  for (const input of gainInputs()) body[input.dataset.gain] = Number(input.value);
  if ($('gains-force').checked) body.force = true;
  try {
    const reply = await api.put('/api/gains', body);
    app.forcedGains = !!reply.forced;
    formMsg('gains-msg', reply.forced ? 'Applied although the stability conditions fail (forced).' : 'Applied: every gating condition holds.', reply.forced ? 'warn' : 'ok');
    if (app.config) app.config.gains = reply.gains;
    fillGains(true);
    renderEstimatorParams();
    app.stability = reply.stability;
    renderStability(reply.stability, 'current');
  } catch (e) {
    if (e.code === 'unstable_gains' && e.details?.report) {
      const failing = e.details.report.inequalities.filter((q) => q.gating && !q.holds).map((q) => `(${q.id})`).join(', ');
      formMsg('gains-msg', `Refused: fails ${failing}. Tick “force unproven” to apply anyway.`, 'error');
      renderStability(e.details.report, 'proposed');
    } else {
      formMsg('gains-msg', `Refused (${e.code}): ${e.message}`, 'error');
    }
  }
});

// --- tune -----------------------------------------------------------------------------------------
// POST /api/tune searches certified gains on a simulated copy of the preset in the background
// (README "Tune"); the page polls GET /api/tune and, when the tune it started is done, fills the
// editor with the tuned gains: they are applied like any edited gains (Apply, with the stability
// check).

let tunePoll = null;
let tuneFill = false;  // this page started the tune: its result goes into the editor

function renderTune(status) {
  const running = status?.status === 'running';
  $('gains-tune').disabled = running;
  $('gains-tune-cancel').hidden = !running;
  const p = status?.progress;
  const best = p && p.best_cost !== null ? ` · best cost ${sig(p.best_cost, 3)} s` : '';
  if (running) {
    $('tune-status').textContent = `tune: round ${(p?.round ?? 0) + 1}/${p?.rounds ?? '?'} · ${p?.runs_done ?? 0}/${p?.runs_total ?? '?'} runs${best}`;
  } else if (status?.status === 'done' && status.result) {
    const r = status.result;
    $('tune-status').textContent = `tuned in ${r.runs} runs (${fixed(r.wall_s, 1)} s): cost ${sig(r.preset_cost, 3)} s → ${sig(r.cost, 3)} s`;
  } else if (status?.status === 'cancelled' || status?.status === 'failed') {
    $('tune-status').textContent = `tune ${status.status}${status.error ? `: ${status.error}` : ''}`;
  }
}

function fillTunedGains(gains) {
  for (const input of gainInputs()) {
    const value = gains?.[input.dataset.gain];
    if (typeof value !== 'number') continue;
    input.value = String(value);
    input.classList.toggle('changed', value !== app.config?.gains?.[input.dataset.gain]);
  }
  formMsg('gains-msg', 'Tuned gains in the editor, not applied: Apply to use them.', 'ok');
  proposeGains();
}

async function pollTune() {
  clearTimeout(tunePoll);
  let status;
  try {
    status = await api.get('/api/tune');
  } catch {
    tunePoll = setTimeout(pollTune, 2000);
    return;
  }
  renderTune(status);
  if (status.status === 'running') {
    tunePoll = setTimeout(pollTune, 500);
    return;
  }
  if (tuneFill && status.status === 'done' && status.result) fillTunedGains(status.result.gains);
  tuneFill = false;
}

$('gains-tune').addEventListener('click', async () => {
  const budget = Number($('tune-budget').value);
  const body = Number.isInteger(budget) && budget > 0 ? { budget } : {};
  try {
    renderTune(await api.post('/api/tune', body));
    tuneFill = true;
    pollTune();
  } catch (e) {
    formMsg('gains-msg', `Tune refused (${e.code}): ${e.message}`, 'error');
  }
});

$('gains-tune-cancel').addEventListener('click', async () => {
  try {
    await api.del('/api/tune');
  } catch (e) {
    formMsg('gains-msg', `Cancel refused (${e.code}): ${e.message}`, 'error');
  }
  pollTune();
});

async function loadStability() {
  try {
    app.stability = await api.get('/api/stability');
    app.forcedGains = app.stability && !app.stability.ok;
    renderStability(app.stability, 'current');
  } catch { /* shown by the connection status */ }
}

function renderStability(report, which) {
  const table = $('stability');
  if (!report) { table.replaceChildren(); return; }
  $('report-title').textContent = which === 'proposed' ? 'stability report: proposed gains (refused)'
    : which === 'draft' ? `stability report: edited gains, not applied — ${report.ok ? 'proven' : 'NOT proven'}`
    : `stability report: current gains — ${report.ok ? 'proven' : 'NOT proven'}`;
  $('report-title').className = which === 'proposed' || !report.ok ? 'msg error' : 'muted';
  $('alpha-interval').textContent = report.alpha_interval_exists ? `α ∈ (${sig(report.alpha_min, 3)}, ${sig(report.alpha_max, 3)})` : 'no admissible α';
  const head = el('tr', {}, el('th', { text: 'cond.' }), el('th', { text: '' }), el('th', { text: 'margin' }), el('th', { text: 'inequality' }));
  const rows = report.inequalities.map((q) => el('tr', { class: q.gating ? (q.holds ? '' : 'fail') : 'info', title: q.note || '' },
    el('td', { text: q.id === 'positive' ? '> 0' : `(${q.id})` }),
    el('td', { class: 'holds', text: q.holds ? '✓' : '✗' }),
    el('td', { class: 'num', text: sig(q.margin, 3) }),
    el('td', { text: `${q.expression}${q.gating ? '' : ' (info)'}` })));
  table.replaceChildren(el('thead', {}, head), el('tbody', {}, ...rows));
}

// --- events ---------------------------------------------------------------------------------------

function logEvent(text, kind = '') {
  const list = $('events');
  list.prepend(el('li', { class: kind }, el('time', { text: clockTime() }), text));
  while (list.children.length > 60) list.lastChild.remove();
}

function onServerEvent(e) {
  switch (e.event) {
    case 'trial':
      if (e.name) app.trialNames.set(e.trial_id, e.name);
      if (e.status === 'running') logEvent(`trial #${e.trial_id}${e.name ? ` “${e.name}”` : ''} started`);
      else logEvent(`trial #${e.trial_id} ${e.status}: ${e.samples} samples, ${e.dropped_samples} dropped${e.reason ? ` (${e.reason})` : ''}`, e.status === 'completed' || e.status === 'stopped' ? '' : 'bad');
      trials.refresh();
      break;
    case 'estimator':
      logEvent(`estimator → ${e.estimator}${e.rbfnn ? `, RBFNN set “${e.rbfnn}”` : ''}${typeof e.anti_windup === 'boolean' ? `, anti-windup ${e.anti_windup ? 'on' : 'off'}` : ''}${typeof e.shaping === 'boolean' ? `, shaping ${e.shaping ? 'on' : 'off'}` : ''}`);
      if (e.rbfnn && e.rbfnn !== app.config?.rbfnn?.set) refreshConfig();  // the set's parameters
      break;
    case 'safety':
      logEvent(`safety ${e.state === 'hold' ? 'HOLD' : e.state}: ${e.message ?? ''}`, e.state === 'hold' ? 'warn' : '');
      break;
    case 'gains':
      logEvent(`gains ${kGains.map((k) => `${k} ${sig(e.gains?.[k])}`).join(', ')}${e.forced ? ' (forced)' : ''}`, e.forced ? 'warn' : '');
      break;
    case 'estop':
      logEvent(e.reset ? 'e-stop reset' : `E-STOP at t = ${fixed(e.t_s, 2)} s`, e.reset ? '' : 'bad');
      break;
    case 'fault':
      logEvent(`FAULT ${e.code ?? ''} at t = ${fixed(e.t_s, 2)} s`, 'bad');
      break;
    case 'storage':
      logEvent(`trial log: ${e.message ?? e.state}`, e.state === 'ok' ? '' : 'bad');
      break;
    case 'tune':
      if (e.status !== 'running') logEvent(`tune ${e.status}${e.error ? `: ${e.error}` : ''}`, e.status === 'failed' ? 'bad' : '');
      if (e.progress && e.status === 'running') renderTune(e);
      break;
    case 'plan_step':
      plots.mark(e.t_s, `${e.index}`);
      logEvent(`plan step ${e.index} at t = ${fixed(e.t_s, 2)} s: ${Object.keys(e.step ?? {}).filter((k) => k !== 't_s').join(', ')}`);
      $('plan-status').textContent = `trial #${e.trial_id}: step ${e.index} applied`;
      break;
    default:
      logEvent(`${e.event ?? 'event'}`);
  }
}

// --- plots controls, tabs --------------------------------------------------------------------------

function togglePause() {
  plots.setPaused(!plots.paused);
  const b = $('pause-btn');
  b.textContent = plots.paused ? 'Resume' : 'Pause';
  b.classList.toggle('paused', plots.paused);
}
$('pause-btn').addEventListener('click', togglePause);
$('window-s').addEventListener('change', () => plots.setWindow(Number($('window-s').value)));

function showPage(page) {
  app.page = page;
  for (const tab of document.querySelectorAll('[data-tab]')) {
    const active = tab.dataset.tab === page;
    tab.classList.toggle('active', active);
    tab.setAttribute('aria-selected', String(active));
  }
  for (const section of document.querySelectorAll('[data-page]')) section.hidden = section.dataset.page !== page;
  trials.show(page === 'trials');
  views.dirty = true;
}
for (const tab of document.querySelectorAll('[data-tab]')) tab.addEventListener('click', () => showPage(tab.dataset.tab));

// --- start -----------------------------------------------------------------------------------------

const views = new ArmViews(
  { top: $('view-top'), side: $('view-side'), hoverTop: $('hover-top'), hoverSide: $('hover-side') },
  { onTarget: onViewTarget, canControl },
);
const plots = new LivePlots($('plots'), $('plots-state'));
plots.setWindow(Number($('window-s').value));
const trials = new TrialsPage(api, {
  canControl,
  onMessage: (text, kind) => logEvent(text, kind),
});

function frame(now) {
  if (app.page === 'live') {
    views.draw();
    plots.render();
  }
  renderStatus(now);
  requestAnimationFrame(frame);
}

document.getElementById('boot-msg').remove();
renderControlState();
renderConnection();
requestAnimationFrame(frame);
link.start();

// For the browser tests and for scripting the page from the console: read-only views of the app.
window.softarm = { app, views, plots, trials, leaseState, canControl, pathEdit };
renderPathForm();
