// E-STOP, always visible, and Reset; the mode pill (idle, running, E-STOP, FAULT) beside them.
// E-STOP goes over the open WebSocket first: the message goes out on a connection that already
// exists, and the server acts on it as soon as it reads it. If the socket is down, or no ack comes
// within kEstopWsTimeoutMs (a socket that is open but stuck), POST /api/estop as well.

import { byId as $ } from '../format.js';
import { kLeaseKeys } from './lease.js';

const kEstopWsTimeoutMs = 300;
const kModes = { idle: ['idle', ''], running: ['running', 'pill-ok'], estop: ['E-STOP', 'pill-bad'], fault: ['FAULT', 'pill-bad'] };

export function init(store, api, { link, control, log, showBanner }) {
  async function estop() {
    const button = $('estop-btn');
    button.dataset.sent = String(Date.now());
    if (link.isOpen()) {
      try {
        await link.request({ type: 'estop' }, kEstopWsTimeoutMs);
        button.dataset.via = 'ws';
        log('E-STOP sent', 'bad');
        return;
      } catch {
        // falls through to HTTP
      }
    }
    try {
      await api.post('/api/estop');
      button.dataset.via = 'http';
      log('E-STOP sent', 'bad');
    } catch (e) {
      log(`E-STOP FAILED: ${e.message}`, 'bad');
      showBanner(`<b>E-STOP did not reach the server:</b> ${e.message}. Cut the supply pressure by hand.`);
    }
  }

  function render() {
    const mode = store.get('state')?.mode;
    const pill = $('mode');
    const [label, cls] = kModes[mode] || ['mode —', ''];
    pill.textContent = label;
    pill.className = `pill ${cls}`;
    pill.dataset.mode = mode || '';
    const stopped = mode === 'estop' || mode === 'fault';
    const reset = $('reset-btn');
    reset.disabled = !(stopped && control.canControl());
    reset.classList.toggle('attention', stopped);
    reset.title = stopped ? (control.canControl() ? 'Leave e-stop / fault: the controller takes over again' : 'Needs control (someone else holds the lease)') : 'Only after an e-stop or fault';
  }

  $('estop-btn').addEventListener('click', estop);
  $('reset-btn').addEventListener('click', async () => {
    try {
      await api.post('/api/estop/reset');  // the server's estop event logs it
    } catch (e) {
      log(`reset refused: ${e.message}`, 'bad');
    }
  });
  store.subscribe(kLeaseKeys, render);
  store.subscribe(['state'], (s, previous) => {
    if (s.state?.mode !== previous.state?.mode || (s.state?.trial_id ?? null) !== (previous.state?.trial_id ?? null)) render();
  });

  return { estop, render };
}
