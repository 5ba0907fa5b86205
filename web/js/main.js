// The softarm dashboard: one page on the public HTTP API and the WebSocket /ws, nothing else,
// so whatever it does a script can do too. Live page: the arm in two views (click / drag / keys
// set the target), live plots, and the controls; Trials page: the log, downloads and figures.
//
// This file is the wiring: it makes the store (store.js: the one state of the page, changed only
// by update()), the HTTP API and the WebSocket link, the views, plots and Trials page, and one
// module per panel (panels/*.js: each registers its own handlers and renders its part), and it
// routes what the server says (hello, state, lease, events) to them.

import { Api, pageToken } from './api.js';
import { Link } from './link.js';
import { Store } from './store.js';
import { ArmViews } from './views.js';
import { LivePlots } from './plots.js';
import { TrialsPage } from './trials.js';
import { byId as $, formMsg } from './format.js';
import * as connectionPanel from './panels/connection.js';
import * as leasePanel from './panels/lease.js';
import * as statusPanel from './panels/status.js';
import * as estopPanel from './panels/estop.js';
import * as targetPanel from './panels/target.js';
import * as pathPanel from './panels/path.js';
import * as estimatorPanel from './panels/estimator.js';
import * as trialPanel from './panels/trial.js';
import * as planPanel from './panels/plan.js';
import * as disturbancePanel from './panels/disturbance.js';
import * as gainsPanel from './panels/gains.js';
import * as eventsPanel from './panels/events.js';

const kStatusPeriodMs = 100;       // status texts refresh at 10 Hz
const kConfigPollMs = 5000;        // gains and estimator parameters changed by someone else

const store = new Store({
  config: null,                    // GET /api/config, as the hello brought it
  state: null,                     // the latest state message
  client: null,                    // our name on the server ("client-7")
  holder: undefined,               // lease holder: undefined unknown, null free, or a client name
  leaseTimeoutS: 5,
  authProblem: false,              // the server refused the token (401)
  hello: false,                    // the current connection said hello
  hadLease: false,                 // we held the lease when the connection dropped
  downSince: 0,                    // performance.now() when the connection was lost, 0 while up
  lastStateAt: 0,
  helloAt: 0,
  trialNames: {},                  // trial id -> name, for the trials this page saw start
  page: 'live',
  stability: null,                 // GET /api/stability of the gains in force
  forcedGains: false,              // gains that fail the stability conditions are in force
});

const token = pageToken();
const api = new Api(token);
const link = new Link(() => {
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  return `${scheme}://${location.host}/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`;
});

// Clicks and drags in the views: a waypoint while the path card draws waypoints, else the target.
function onViewTarget(point, phase) {
  if (phase === 'refused') {
    target.refusedInView();
    return;
  }
  if (path.takesClicks()) {
    if (phase === 'end') path.addWaypoint(point);
    return;
  }
  views.setPreview(phase === 'end' ? null : point);
  target.send(point);
}

const canControl = () => lease.canControl();
const views = new ArmViews(
  { top: $('view-top'), side: $('view-side'), hoverTop: $('hover-top'), hoverSide: $('hover-side') },
  { onTarget: onViewTarget, canControl },
);
const plots = new LivePlots($('plots'), $('plots-state'));
plots.setWindow(Number($('window-s').value));

const events = eventsPanel.init(store);
const log = events.log;
const trials = new TrialsPage(api, { canControl, onMessage: log });
const connection = connectionPanel.init(store, api, { link, log });
const lease = leasePanel.init(store, api, { link, views, trials, log });
const status = statusPanel.init(store);
const estop = estopPanel.init(store, api, { link, control: lease, log, showBanner: connection.showBanner });
const target = targetPanel.init(store, api, { link, control: lease, views });
const path = pathPanel.init(store, api, { link, control: lease, views, sendTarget: target.send });
const estimator = estimatorPanel.init(store, api, { link, log });
const trial = trialPanel.init(store, api);
const plan = planPanel.init(store, api, { named: trial.named });
const disturbance = disturbancePanel.init(store, api, { log });
const gains = gainsPanel.init(store, api, { onApplied: () => estimator.renderParams() });
const tickers = [status, disturbance, gains, target, estimator];  // the 10 Hz texts of the state

// --- what the server says --------------------------------------------------------------------------

// The config of a hello: every panel set up for the server's preset and plant.
function applyConfig(config) {
  const first = !store.get('config');
  store.update({ config });
  status.configure(config);
  views.setModel({ lengthM: config.model?.length_m ?? 0.02, links: config.model?.n ?? 3, fmas: config.fmas ?? 1 });
  const hasPressures = (config.limits?.p_max_kpa ?? 0) > 0;
  plots.configure({ fmas: config.fmas ?? 1, uUnit: hasPressures ? 'kPa' : 'model units', hasPressures });
  trials.setRegulated(config.regulated);
  trials.setUnit(config.preset, hasPressures ? 'kPa' : 'model units');
  estimator.renderParams();
  gains.fill(false);
  disturbance.configure(config);
  if (first) target.fillInputs(true);
}

// Gains and estimator parameters changed by someone else (polled) or by an estimator event.
async function refreshConfig() {
  try {
    const config = await api.get('/api/config');
    const before = store.get('config');
    const changed = JSON.stringify(config.gains) !== JSON.stringify(before?.gains) ||
      JSON.stringify(config.rbfnn) !== JSON.stringify(before?.rbfnn);
    store.update({ config });
    if (changed) {
      estimator.renderParams();
      gains.fill(false);
      gains.loadStability();
    }
  } catch { /* the connection status tells */ }
}

async function loadWorkspace() {
  try {
    views.setWorkspace((await api.get('/api/workspace')).points_m);
  } catch (e) {
    views.setWorkspace(null);  // 404 on a server without the route: the views draw no workspace
  }
}

function onState(state) {
  if (!state || state.type !== 'state') return;
  const now = performance.now();
  store.update({ state, lastStateAt: now });
  status.countState(now);
  views.setState(state);
  path.renderActive(state);
  plots.push(state);
}

function onServerEvent(e) {
  if (e.event === 'trial' && e.name) trial.named(e.trial_id, e.name);
  events.onServerEvent(e);
  if (e.event === 'trial') trials.refresh();
  else if (e.event === 'estimator' && e.rbfnn && e.rbfnn !== store.get('config')?.rbfnn?.set) refreshConfig();  // the set's parameters
  else if (e.event === 'tune') gains.onTune(e);
  else if (e.event === 'plan_step') {
    plots.mark(e.t_s, `${e.index}`);
    plan.onStep(e);
  }
}

// Every new connection starts with a hello: a full resync.
link.addEventListener('hello', (event) => {
  const msg = event.detail;
  if (connection.onHello(msg)) {
    // what the page said about the old connection no longer holds
    for (const id of ['target-msg', 'trial-msg', 'disturbance-msg', 'gains-msg']) formMsg(id, '');
    views.setNearest(null);
    views.clearTrail();
  }
  connection.onResynced();
  if (msg.config) applyConfig(msg.config);
  store.update({ holder: msg.lease ? msg.lease.holder ?? null : null });
  if (msg.state) onState(msg.state);
  lease.render();
  connection.render();
  loadWorkspace();
  gains.loadStability();
  gains.pollTune();  // a tune started before (this page or another) shows its progress
  trials.refresh();
});
link.addEventListener('down', () => connection.onDown());
link.addEventListener('state', (event) => onState(event.detail));
link.addEventListener('lease', (event) => lease.setHolder(event.detail.holder ?? null));
link.addEventListener('event', (event) => onServerEvent(event.detail));

setInterval(() => {
  if (store.get('hello') && !document.hidden) refreshConfig();
}, kConfigPollMs);

// --- keys, plots controls, tabs --------------------------------------------------------------------

function typingIn(element) {
  if (!(element instanceof HTMLElement)) return false;
  if (element.isContentEditable) return true;
  if (element.tagName === 'TEXTAREA' || element.tagName === 'SELECT') return true;
  return element.tagName === 'INPUT' && !['checkbox', 'radio', 'button', 'submit'].includes(element.type);
}

// Escape is the e-stop everywhere on the page, inputs included: it is the one key that must never
// be swallowed by whatever has the focus.
const kMoves = { ArrowLeft: [0, -1], ArrowRight: [0, 1], ArrowUp: [1, 1], ArrowDown: [1, -1], PageUp: [2, 1], PageDown: [2, -1] };
window.addEventListener('keydown', (event) => {
  if (event.key === 'Escape') {
    event.preventDefault();
    estop.estop();
    return;
  }
  if (event.ctrlKey || event.metaKey || event.altKey || typingIn(event.target)) return;
  if (event.key === 'p' || event.key === 'P') {
    togglePause();
    return;
  }
  const move = kMoves[event.key];
  if (!move || store.get('page') !== 'live') return;
  event.preventDefault();
  target.nudge(...move);
}, true);

function togglePause() {
  plots.setPaused(!plots.paused);
  const b = $('pause-btn');
  b.textContent = plots.paused ? 'Resume' : 'Pause';
  b.classList.toggle('paused', plots.paused);
}
$('pause-btn').addEventListener('click', togglePause);
$('window-s').addEventListener('change', () => plots.setWindow(Number($('window-s').value)));

function showPage(page) {
  store.update({ page });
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

let lastStatusAt = 0;
function frame(now) {
  if (store.get('page') === 'live') {
    views.draw();
    plots.render();
  }
  if (now - lastStatusAt >= kStatusPeriodMs) {
    lastStatusAt = now;
    connection.render();
    const s = store.get('state');
    if (s) for (const panel of tickers) panel.tick(s, now);
  }
  requestAnimationFrame(frame);
}

$('boot-msg').remove();
lease.render();
estop.render();
trial.render();
connection.render();
requestAnimationFrame(frame);
link.start();

// For the browser tests and for scripting the page from the console: read-only views of the page
// (app is the store's frozen snapshot).
window.softarm = {
  get app() { return store.get(); },
  store, views, plots, trials, leaseState: lease.leaseState, canControl, pathEdit: path.edit,
};
path.render();
