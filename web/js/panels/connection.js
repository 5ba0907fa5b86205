// The connection: the pill in the status bar, the banner (connection lost, token refused) with
// its token form and retry button, and the page's side of a WebSocket going down or saying hello.

import { rememberToken, tokenFromInput } from '../api.js';
import { byId as $, clockTime, fixed } from '../format.js';

const kStaleStateMs = 1000;        // no state for this long while connected: say so

export function init(store, api, { link, log }) {
  function showBanner(html, { kind = 'bad', tokenForm = false, retry = false } = {}) {
    const banner = $('banner');
    banner.hidden = false;
    banner.className = `banner ${kind === 'info' ? 'info' : ''}`;
    $('banner-text').innerHTML = html;
    $('token-form').hidden = !tokenForm;
    $('retry-btn').hidden = !retry;
  }

  function hideBanner() { $('banner').hidden = true; }

  function render() {
    const s = store.get();
    const pill = $('conn');
    const now = performance.now();
    let state;
    let text;
    let cls;
    if (s.authProblem) {
      state = 'unauthorized'; text = 'token refused (401)'; cls = 'pill-bad';
    } else if (link.status === 'open' && s.hello) {
      const age = now - s.lastStateAt;
      if (age > kStaleStateMs) { state = 'stale'; text = `connected, no data ${fixed(age / 1000, 0)} s`; cls = 'pill-warn'; }
      else { state = 'connected'; text = 'connected'; cls = 'pill-ok'; }
    } else if (link.status === 'waiting') {
      const wait = Math.max(0, (link.retryAt - now) / 1000);
      state = 'disconnected'; text = `disconnected · retry in ${fixed(wait, 0)} s`; cls = 'pill-bad';
    } else {
      state = s.downSince ? 'reconnecting' : 'connecting'; text = s.downSince ? 'reconnecting…' : 'connecting…'; cls = 'pill-wait';
    }
    pill.textContent = text;
    pill.className = `pill ${cls}`;
    pill.dataset.state = state;
    document.body.classList.toggle('offline', state !== 'connected' && state !== 'stale');
    if (s.downSince && !s.authProblem && state !== 'connected' && state !== 'stale') {
      const since = clockTime(new Date(Date.now() - (now - s.downSince)));
      showBanner(`<b>Connection to the server lost</b> at ${since}; reconnecting by itself (attempt ${link.attempt}). ` +
        'The arm holds its last target; an E-STOP pressed now only reaches the server once it answers.', { retry: true });
    }
  }

  function onUnauthorized() {
    if (store.get('authProblem')) return;
    store.update({ authProblem: true });
    const origin = `${location.protocol}//${location.host}`;
    showBanner(`<b>The server refused the access token (401).</b> This page needs the URL that <code>softarm serve</code> prints when it starts, ` +
      `<code>dashboard: ${origin}/?token=…</code> (the token changes at every start unless the server is given <code>--token T</code>). ` +
      'Open that URL, or paste it or the token here:', { tokenForm: true });
    render();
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

  // The socket closed: the lease went with it (the server ends it on disconnect).
  async function onDown() {
    const s = store.get();
    const wasUp = s.hello;
    api.leaseKey = '';
    store.update({
      hadLease: s.hadLease || (s.hello && !!s.client && s.holder === s.client),
      hello: false,
      holder: undefined,
      downSince: wasUp ? performance.now() : s.downSince,
    });
    if (wasUp) log('connection lost', 'bad');
    render();
    if (!store.get('authProblem')) await checkAccess();
  }

  // A hello: the connection's facts; true if it follows a lost connection (what the page said
  // about the old one no longer holds).
  function onHello(msg) {
    const resumed = !!store.get('downSince');
    store.update({
      hello: true,
      helloAt: performance.now(),
      authProblem: false,
      client: msg.client || null,
      leaseTimeoutS: msg.lease?.timeout_s ?? store.get('leaseTimeoutS'),
    });
    if (resumed) log('reconnected; state resynced from hello', 'warn');
    else log(`connected as ${store.get('client')}`);
    return resumed;
  }

  function onResynced() {
    store.update({ downSince: 0 });
    hideBanner();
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
  link.addEventListener('status', render);
  api.onUnauthorized = onUnauthorized;

  return { render, onDown, onHello, onResynced, showBanner };
}
